"""Sphinx configuration of the columna-gym documentation site.

Sphinx + furo + MyST-NB, the Farama projects' convention: the pages are MyST Markdown, the
tutorial is a MyST notebook executed during the build, and the API reference is generated
from the docstrings of every name in the ``__all__`` of ``columna_gym``, ``gate``,
``supervisors`` and ``benchmarks`` (``docs/api/*.rst`` are written here at every build).

Built with warnings as errors (``make docs``): a broken cross-reference (``nitpicky``) or a
public name without a docstring fails the build.
"""

from __future__ import annotations

import importlib
import inspect
import re
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
sys.path.insert(0, str(DOCS.parent / "src"))

import columna_gym  # noqa: E402

project = "columna-gym"
author = "columna-gym contributors"
copyright = "columna-gym contributors"
release = version = columna_gym.__version__

extensions = [
    "myst_nb",
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
]
html_theme = "furo"
html_title = f"columna-gym {release}"
exclude_patterns = ["_build", "_docstrings", "jupyter_execute", ".jupyter_cache"]
myst_enable_extensions = ["colon_fence", "dollarmath"]
myst_heading_anchors = 3
default_role = "code"
# every cross-reference must resolve: a broken one is a warning, and -W makes it an error
nitpicky = True
# types of other projects (no intersphinx: the build needs no network)
nitpick_ignore_regex = [
    (r"py:.*", r"(np|numpy|gym|gymnasium|casadi|ca|scipy|httpx|collections|concurrent)\..*"),
    (r"py:.*", r"(typing|types|pathlib|os|io|enum|dataclasses|datetime|threading)\..*"),
    (r"py:.*", r"(stable_baselines3|torch|ray|pandas|minari|rich|tenacity|filelock)\..*"),
    (r"py:class", r"(ndarray|NDArray|Path|Callable|Iterable|Iterator|Mapping|Sequence|Any)"),
    (r"py:class", r"(ModuleType|Env|Wrapper|VectorEnv|Space|Box|ActType|ObsType|Literal)"),
    (r"py:class", r"(np\.float64|np\.ndarray|Generator|TextIO|Self|Enum|Exception)"),
    # what docstrings inherited from gymnasium.Env / Wrapper refer to
    (r"py:(attr|meth)", r"(observation_space|action_space|np_random_seed|np_random)"),
    (r"py:(attr|meth)", r"(render_mode|metadata|env|step|reset|spec)"),
]
autodoc_member_order = "bysource"
autodoc_typehints = "description"
autodoc_typehints_format = "short"
autodoc_preserve_defaults = True
autodoc_default_options = {"show-inheritance": True}

# -- the tutorial: executed at every build (no LLM), a failing cell fails the build ------------
nb_execution_mode = "force"
nb_execution_timeout = 600
nb_execution_raise_on_error = True
nb_execution_show_tb = True
nb_merge_streams = True
nb_render_markdown_format = "myst"  # a Markdown output's tables (the report's) render as tables

# -- the API reference, generated from __all__ -------------------------------------------------
#: each package's page: its own ``__all__``, then the modules its docstrings refer to (the
#: names of theirs not already documented above them)
PACKAGES = {
    "columna_gym": [
        "columna_gym.env",
        "columna_gym.vector",
        "columna_gym.columns",
        "columna_gym.wrappers",
        "columna_gym.scenarios",
        "columna_gym.uncertainty",
        "columna_gym.conditions",
        "columna_gym.operating_points",
        "columna_gym.regulatory",
        "columna_gym.extras",
    ],
    "gate": ["gate.filters"],
    "supervisors": [
        "supervisors.fixed",
        "supervisors.archetypes",
        "supervisors.adversary",
        "supervisors._seeded",
        "supervisors.oracle",
        "supervisors.hybrid",
        "supervisors.llm",
        "supervisors.llm.client",
        "supervisors.llm.endpoints",
        "supervisors.llm.families",
        "supervisors.llm.limits",
        "supervisors.rl",
        "supervisors.sb3_vec",
    ],
    "benchmarks": [
        "benchmarks.names",
        "benchmarks.executors",
        "benchmarks.llm",
        "benchmarks.doe",
        "benchmarks.report",
    ],
}


def _directive(obj) -> str:
    if inspect.isclass(obj):
        return "autoexception" if issubclass(obj, BaseException) else "autoclass"
    if inspect.isfunction(obj) or inspect.isbuiltin(obj):
        return "autofunction"
    return "data"


def _data_doc(modname: str, name: str) -> list[str]:
    """The ``#:`` comment of a module constant: where ``modname`` binds it, or in the
    submodule it is imported from."""
    from sphinx.pycode import ModuleAnalyzer

    mod = importlib.import_module(modname)
    obj = getattr(mod, name)
    root = modname.split(".")[0] + "."
    imported_from = sorted(
        m
        for m, sub in list(sys.modules.items())
        if m.startswith(root) and getattr(sub, name, None) is obj
    )
    candidates = [modname, *imported_from]
    for candidate in candidates:
        try:
            docs = ModuleAnalyzer.for_module(candidate).find_attr_docs()
        except Exception:  # a compiled or source-less module has none
            continue
        if ("", name) in docs:
            return list(docs[("", name)])
    return []


def _entries(modname: str, names, seen: set) -> list[str]:
    mod = importlib.import_module(modname)
    lines: list[str] = []
    for name in names:
        obj = getattr(mod, name)
        key = (id(obj), name) if _directive(obj) == "data" else id(obj)
        if key in seen:
            continue
        seen.add(key)
        directive = _directive(obj)
        if directive == "data":
            doc = _data_doc(modname, name)
            lines += [f".. py:data:: {name}", f"   :module: {modname}", ""]
            if doc:
                lines += [f"   {line}" for line in _myst_include("data", f"{modname}.{name}", doc)]
            elif modname in PACKAGES:  # the packages' __all__: every name has a docstring
                lines.append(f"   .. missing-docstring:: {modname}.{name}")
        else:
            lines.append(f".. {directive}:: {modname}.{name}")
            if directive == "autoclass":
                lines.append("   :members:")
        lines.append("")
    return lines


def write_api_pages() -> None:
    """One page per package: an entry for every name of its ``__all__``, in that order, then
    the modules its docstrings refer to."""
    out = DOCS / "api"
    out.mkdir(exist_ok=True)
    for pkg, submodules in PACKAGES.items():
        seen: set = set()
        lines = [f"``{pkg}``", "=" * (len(pkg) + 4), ""]
        lines += [f".. automodule:: {pkg}", ""]
        lines += _entries(pkg, importlib.import_module(pkg).__all__, seen)
        for sub in submodules:
            body = _entries(sub, importlib.import_module(sub).__all__, seen)
            if not body:
                continue
            lines += [f"``{sub}``", "-" * (len(sub) + 4), "", f".. automodule:: {sub}", ""]
            lines += body
        (out / f"{pkg}.rst").write_text("\n".join(lines), encoding="utf-8")


# -- docstrings are Markdown (the Gymnasium env convention) with Sphinx roles ------------------
# Each docstring is written to a file and parsed by MyST (headings become rubrics), so pipe
# tables, "## Action Space" and prose wrapped at any indent render as written, and the roles
# (:class:`~x.Y`) become MyST roles ({class}`~x.Y`) that must resolve.
_HEADING = re.compile(r"^(\s*)#{2,4} (.+)$")
_ROLE = re.compile(r":(py:)?(class|func|meth|mod|attr|data|exc|obj|const|ref|doc):`")
_DOCUMENTED = {"class", "exception", "function", "method", "data", "property", "attribute"}


def docstring_to_myst(lines: list[str]) -> list[str]:
    """A docstring's lines as MyST Markdown: headings as rubrics, rst roles as MyST roles."""
    out = []
    for line in lines:
        m = _HEADING.match(line)
        if m:
            line = f"{m.group(1)}```{{rubric}} {m.group(2)}\n{m.group(1)}```"
        out.append(_ROLE.sub(lambda r: "{" + (r.group(1) or "py:") + r.group(2) + "}`", line))
    return out


def _myst_include(what: str, name: str, lines: list[str]) -> list[str]:
    """rst lines that include the docstring ``lines`` parsed as MyST."""
    folder = DOCS / "_docstrings"  # excluded from the pages, ignored by git
    folder.mkdir(exist_ok=True)
    path = folder / f"{what}.{name}.md"
    text = "\n".join(docstring_to_myst(lines)) + "\n"
    # a role wrapped over two lines (rst allows it): one target
    text = re.sub(r"(\{py:\w+\}`[^`\n]*)\n\s*([^`\n]*`)", r"\1\2", text)
    if not path.exists() or path.read_text(encoding="utf-8") != text:
        path.write_text(text, encoding="utf-8")
    return [f".. include:: /_docstrings/{path.name}", "   :parser: myst_parser.sphinx_", ""]


def _process_docstring(app, what, name, obj, options, lines):
    if what in _DOCUMENTED and not any(line.strip() for line in lines):
        from sphinx.util import logging

        logging.getLogger(__name__).warning(
            "public name without a docstring: %s %s", what, name, type="columna", subtype="doc"
        )
        return
    if not lines:
        return
    lines[:] = _myst_include(what, name, lines)


_OUR_PACKAGES = ("columna_gym", "gate", "supervisors", "benchmarks")


def _exists(target: str, modname: str | None, classname: str | None) -> bool:
    """Whether ``target`` names a module or attribute of this project's code, read as the
    Python domain reads it (from the referring module and class, or fully qualified), or as
    any attribute of its loaded modules."""
    candidates = [target]
    if modname:
        candidates += [f"{modname}.{target}"]
        if classname:
            candidates += [f"{modname}.{classname}.{target}"]
    for full in candidates:
        parts = full.split(".")
        if parts[0] not in _OUR_PACKAGES:
            continue
        for cut in range(len(parts), 0, -1):
            try:
                obj = importlib.import_module(".".join(parts[:cut]))
            except ImportError:
                continue
            try:
                for attr in parts[cut:]:
                    obj = getattr(obj, attr)
            except AttributeError:
                break
            return True
    if "." not in target:
        return any(
            hasattr(mod, target)
            or any(hasattr(v, target) for v in vars(mod).values() if inspect.isclass(v))
            for name, mod in list(sys.modules.items())
            if name.split(".")[0] in _OUR_PACKAGES and mod is not None
        )
    return False


def _resolve(app, env, node, contnode):
    """A Python reference the domain could not resolve: written short (``MPCSettings``) or
    through the module that defines a re-exported name, it links when exactly one documented
    object ends with it; to a real but undocumented (internal) name of this project it renders
    as code; to a name that does not exist it stays broken (a warning, so an error)."""
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].lstrip("~.")
    domain = env.get_domain("py")
    tail = target.split(".")[-1]
    head = target.split(".")[0]
    matches = [
        name
        for name in domain.objects
        if name.endswith("." + target)
        or ("." in target and name.split(".")[-1] == tail and name.split(".")[0] == head)
    ]
    if len(matches) == 1:
        from sphinx.util.nodes import make_refnode

        obj = domain.objects[matches[0]]
        return make_refnode(
            app.builder, node["refdoc"], obj.docname, obj.node_id, contnode, matches[0]
        )
    if _exists(target, node.get("py:module"), node.get("py:class")):
        return contnode
    return None


def setup(app):
    from docutils.parsers.rst import Directive

    class _Missing(Directive):
        required_arguments = 1

        def run(self):
            from sphinx.util import logging

            logging.getLogger(__name__).warning(
                "public name without a docstring (a #: comment): data %s",
                self.arguments[0],
                location=self.state_machine.get_source_and_line(self.lineno),
                type="columna",
                subtype="doc",
            )
            return []

    app.add_directive("missing-docstring", _Missing)
    write_api_pages()
    app.connect("autodoc-process-docstring", _process_docstring)
    app.connect("missing-reference", _resolve)
