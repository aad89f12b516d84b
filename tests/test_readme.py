"""The README is the front door: at most 150 lines, and every command in it is run as written,
by CI (the ``make`` targets, which ``.ci/run`` runs line for line) or by the integration test
below (the Python quickstart and the shell commands, in a fresh directory)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
README = REPO / "README.md"
CI = REPO / ".ci" / "run"
BIN = Path(sys.executable).parent


def fenced(lang: str) -> list[str]:
    """The README's fenced blocks of ``lang``, in order."""
    return re.findall(rf"^```{lang}\n(.*?)^```", README.read_text(encoding="utf-8"), re.M | re.S)


def shell_commands() -> list[str]:
    """Each command of the README's bash blocks: comments cut, continuation lines joined."""
    out = []
    for block in fenced("bash"):
        joined = re.sub(r"\\\n\s*", " ", block)
        for line in joined.splitlines():
            command = re.split(r"\s+#\s", line, maxsplit=1)[0].strip()
            if command and not command.startswith("#"):
                out.append(command)
    return out


def ci_lines() -> set[str]:
    return {line.strip() for line in CI.read_text(encoding="utf-8").splitlines()}


def test_readme_is_at_most_150_lines():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= 150, f"README.md has {n} lines"


def test_every_readme_command_is_run_by_ci_or_by_this_module():
    commands = shell_commands()
    assert "make demo" in commands and "make test" in commands, commands
    ci = ci_lines()
    for command in commands:
        if command.startswith("make "):
            assert command in ci, f"{command!r} is not a line of .ci/run"
        else:
            # run by test_readme_commands_run_as_written (columna-bench on this checkout)
            assert command.startswith("columna-bench "), f"nothing runs {command!r}"
    assert fenced("python"), "the README has no quickstart"


def test_readme_links_resolve():
    text = README.read_text(encoding="utf-8")
    links = re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text)
    assert len(links) >= 15, links
    missing = [link for link in links if "://" not in link and not (REPO / link).exists()]
    assert not missing, missing


@pytest.mark.integration
def test_readme_commands_run_as_written(tmp_path):
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}"}
    for i, block in enumerate(fenced("python")):
        script = tmp_path / f"readme_{i}.py"
        script.write_text(block, encoding="utf-8")
        proc = subprocess.run(
            [sys.executable, script],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, f"README python block {i}:\n{proc.stderr[-4000:]}"
        assert "admit" in proc.stdout or "block" in proc.stdout, proc.stdout
    ran = []
    for command in shell_commands():
        if command.startswith("make "):
            continue  # .ci/run runs it (test above)
        proc = subprocess.run(
            command,
            shell=True,
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert proc.returncode == 0, f"{command}:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
        ran.append(command)
    assert ran, "no shell command of the README ran"
    report = tmp_path / "results" / "first" / "report" / "report.md"
    assert report.is_file() and "C1_x1" in report.read_text(encoding="utf-8")
