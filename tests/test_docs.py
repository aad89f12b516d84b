"""The documentation site: built with warnings as errors and the tutorial executed; every
public name of the four packages has a rendered entry (the build's inventory against
``__all__``); the index and the env manual render in headless Chromium; no internal link of
the built HTML is broken.

The build is ``make docs`` (``sphinx -b html -W --keep-going``); CI runs it first and points
``COLUMNA_DOCS_HTML`` at its output, so these tests read that build instead of making another;
without the variable the module builds the site itself into a temporary directory.
"""

from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import zlib
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
PACKAGES = ("columna_gym", "gate", "supervisors", "benchmarks")

# the tests that read the built site are integration (a build takes minutes); the checks of
# docs/conf.py's helpers are default-tier


def _conf():
    """``docs/conf.py`` as a module (it generates nothing on import: its ``setup`` does)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("columna_docs_conf", DOCS / "conf.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_docstrings_are_read_as_myst_with_the_roles_translated():
    conf = _conf()
    out = conf.docstring_to_myst(
        [
            "Intro.",
            "",
            "## Action Space",
            "",
            "| a | b |",
            "|---|---|",
            "| 1 | 2 |",
            "see :class:`~columna_gym.Measurement` and :py:func:`gate.gate_summary`",
        ]
    )
    assert out[2] == "```{rubric} Action Space\n```"
    assert out[4:7] == ["| a | b |", "|---|---|", "| 1 | 2 |"]  # tables left to MyST
    assert out[7] == "see {py:class}`~columna_gym.Measurement` and {py:func}`gate.gate_summary`"


def test_a_reference_to_a_name_that_does_not_exist_stays_broken():
    conf = _conf()
    assert conf._exists("columna_gym.columns.Columns", None, None)
    assert conf._exists("Columns", "columna_gym.env", None)  # any module of the project's
    assert not conf._exists("columna_gym.columns.NoSuchThing", None, None)
    assert not conf._exists("NoSuchThing", "columna_gym.env", "ColumnAEnv")


@pytest.fixture(scope="module")
def html(tmp_path_factory) -> Path:
    """The built site: ``$COLUMNA_DOCS_HTML`` (CI's ``make docs``) or a build made here."""
    given = os.environ.get("COLUMNA_DOCS_HTML")
    if given:
        out = Path(given).resolve()
        assert (out / "index.html").is_file(), f"COLUMNA_DOCS_HTML={given} has no index.html"
        return out
    out = tmp_path_factory.mktemp("docs") / "html"
    proc = subprocess.run(
        [sys.executable, "-m", "sphinx", "-b", "html", "-W", "--keep-going", "-q", DOCS, out],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert proc.returncode == 0, f"the docs build failed:\n{proc.stderr[-6000:]}"
    return out


def inventory(path: Path) -> dict[str, str]:
    """``objects.inv`` as {name: 'domain:role uri'} (Sphinx's v2 format)."""
    raw = path.read_bytes()
    header_end = 0
    for _ in range(4):  # four header lines, then the zlib stream
        header_end = raw.index(b"\n", header_end) + 1
    assert raw.startswith(b"# Sphinx inventory version 2")
    entries = {}
    for line in zlib.decompress(raw[header_end:]).decode().splitlines():
        name, role, _prio, uri, *_ = line.split(" ", 4)
        entries.setdefault(name, f"{role} {uri.replace('$', name)}")
    return entries


@pytest.mark.integration
@pytest.mark.xdist_group("docs")
def test_every_public_name_has_a_rendered_reference_entry(html):
    inv = inventory(html / "objects.inv")
    missing = []
    for pkg in PACKAGES:
        names = importlib.import_module(pkg).__all__
        assert names, pkg
        for name in names:
            entry = inv.get(f"{pkg}.{name}")
            if entry is None or not entry.startswith("py:"):
                missing.append(f"{pkg}.{name}")
                continue
            uri = entry.split(" ", 1)[1]
            page, _, anchor = uri.partition("#")
            text = (html / page).read_text(encoding="utf-8")
            assert f'id="{anchor}"' in text, f"{pkg}.{name}: no anchor {anchor} in {page}"
    assert not missing, f"public names without a rendered entry: {missing}"


@pytest.mark.integration
@pytest.mark.xdist_group("docs")
def test_the_tutorial_was_executed_in_the_build(html):
    page = (html / "tutorial.html").read_text(encoding="utf-8")
    outputs = _CellOutputs()
    outputs.feed(page)
    printed = "".join(outputs.text)
    # printed by its cells (not in its source): the four episodes, the custom supervisor's
    # result, the report table, and a figure
    for text in ("follower + gate", "holdup drained", "import:mysup:Tight done", "IAE per arm"):
        assert text in printed, f"the executed tutorial's outputs lack {text!r}"
    assert outputs.images, "no figure among the tutorial's outputs"


class _CellOutputs(HTMLParser):
    """The text and images inside MyST-NB's ``cell_output`` blocks (what the cells printed)."""

    def __init__(self) -> None:
        super().__init__()
        self.depth = 0  # > 0 inside a cell_output block: its nesting depth
        self.text: list[str] = []
        self.images = 0

    def handle_starttag(self, tag, attrs):
        if self.depth:
            self.depth += tag not in _VOID
            self.images += tag == "img"
        elif "cell_output" in (dict(attrs).get("class") or "").split():
            self.depth = 1

    def handle_endtag(self, tag):
        if self.depth and tag not in _VOID:
            self.depth -= 1

    def handle_data(self, data):
        if self.depth:
            self.text.append(data)


_VOID = {"img", "br", "hr", "meta", "link", "input", "source", "wbr", "area", "col", "embed"}


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.links: list[str] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if attrs.get("id"):
            self.ids.add(attrs["id"])
        if tag == "a" and attrs.get("name"):
            self.ids.add(attrs["name"])
        for key in ("href", "src"):
            if attrs.get(key) and not (tag == "link" and attrs.get("rel") == "preconnect"):
                self.links.append(attrs[key])


def _parse(path: Path) -> _Links:
    parser = _Links()
    parser.feed(path.read_text(encoding="utf-8"))
    return parser


@pytest.mark.integration
@pytest.mark.xdist_group("docs")
def test_no_internal_link_of_the_built_site_is_broken(html):
    pages = sorted(html.rglob("*.html"))
    assert len(pages) >= 20, [p.name for p in pages]
    parsed = {p.resolve(): _parse(p) for p in pages}
    broken, checked = [], 0
    for page, links in parsed.items():
        for link in links.links:
            url = urlsplit(link)
            if url.scheme or link.startswith("//"):
                continue  # external (the build needs no network; none is followed)
            target = (page.parent / unquote(url.path)).resolve() if url.path else page
            checked += 1
            if not target.exists():
                broken.append(f"{page.relative_to(html)}: {link}")
            elif url.fragment and target.suffix == ".html":
                ids = parsed[target].ids if target in parsed else _parse(target).ids
                if unquote(url.fragment) not in ids:
                    broken.append(f"{page.relative_to(html)}: {link} (no such anchor)")
    assert checked > 500, checked
    assert not broken, f"{len(broken)} broken internal links:\n" + "\n".join(broken[:50])


def _chromium() -> str:
    for name in ("chromium", "chromium-browser"):
        if shutil.which(name):
            return shutil.which(name)
    raise AssertionError("headless Chromium is needed: apt-get install -y chromium (.ci/run does)")


def _render(page: Path, tmp_path: Path) -> tuple[str, Path]:
    """The DOM after Chromium ran the page's scripts, and a screenshot of it."""
    chromium = _chromium()
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"]
    flags.append(f"--user-data-dir={tmp_path / 'profile'}")
    dom = subprocess.run(
        [chromium, *flags, "--dump-dom", page.as_uri()],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert dom.returncode == 0, dom.stderr[-2000:]
    shot = tmp_path / f"{page.stem}.png"
    proc = subprocess.run(
        [chromium, *flags, "--window-size=1280,2000", f"--screenshot={shot}", page.as_uri()],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0 and shot.is_file(), proc.stderr[-2000:]
    return dom.stdout, shot


def _distinct_colours(png: Path) -> int:
    """How many distinct pixel values the screenshot has (a blank page has one)."""
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    flat = (img[..., :3] * 255).astype(int).reshape(-1, 3)
    return len({tuple(p) for p in flat[:: max(1, len(flat) // 200_000)]})


@pytest.mark.integration
@pytest.mark.xdist_group("docs")
@pytest.mark.parametrize(
    ("page", "expected"),
    [
        ("index.html", ("columna-gym", "Getting started", "Tutorial", "API reference")),
        (
            "env.html",
            (
                "The env manual",
                "Action Space",
                "<table",
                "y_D setpoint (distillate)",
                "Version History",
            ),
        ),
    ],
)
def test_pages_render_in_headless_chromium(html, tmp_path, page, expected):
    dom, shot = _render(html / page, tmp_path)
    for text in expected:
        assert text in dom, f"{page}: {text!r} not in the rendered DOM"
    # furo's page: its script sets the theme on the body
    assert "data-theme" in dom
    assert shot.stat().st_size > 20_000, shot.stat().st_size
    assert _distinct_colours(shot) > 20
