"""The layout is the architecture (docs: README "Layout"): the import graph runs one way, ver_cli above ver_model above
ver_sim, with no cycle; the folders of scripts hold scripts that import the packages and never each other; nothing
edits sys.path; benchmarks/ holds speed benchmarks only; the YAML configs are package data."""
from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("ver_sim", "ver_model", "ver_cli")
LAYER = {"ver_sim": 0, "ver_model": 1, "ver_cli": 2}          # a module imports only its own layer and those below
SCRIPT_DIRS = ("scripts", "benchmarks", "diagnostics", "experiments")


def _python_files() -> list[Path]:
    folders = (*PACKAGES, *SCRIPT_DIRS, "tests")
    return sorted(p for d in folders if (REPO / d).is_dir() for p in (REPO / d).rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(REPO).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _resolve(name: str) -> str:
    """The module a dotted name is: itself, or the package above it where `from pkg import name` names a
    function or class."""
    while name and not ((REPO / name.replace(".", "/")).with_suffix(".py").exists()
                        or (REPO / name.replace(".", "/") / "__init__.py").exists()):
        name = name.rpartition(".")[0]
    return name


def imports(path: Path) -> set[str]:
    """Every module `path` imports, at the top or inside a function (lazily), relative imports made absolute;
    names of other distributions as they are written."""
    me = _module_name(path)
    package = me if path.name == "__init__.py" else me.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            for a in node.names:
                full = f"{base}.{a.name}" if base else a.name
                found.add(_resolve(full) if base.split(".")[0] in PACKAGES else base)
    return found


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return {_module_name(p): imports(p) for p in _python_files()}


def test_the_packages_import_one_way(graph):
    """ver_sim imports nothing of ver_model or ver_cli; ver_model nothing of ver_cli (the viewer, say, is handed its
    model overlay by ver_cli/viewer.py)."""
    up = [(m, i) for m, deps in graph.items() if m.split(".")[0] in LAYER for i in deps
          if i.split(".")[0] in LAYER and LAYER[i.split(".")[0]] > LAYER[m.split(".")[0]]]
    assert up == []


def test_no_module_imports_a_script(graph):
    """No module imports a file of scripts/, benchmarks/, diagnostics/ or experiments/: what two of them share lives
    in a package. (A script's own name would be its top-level import name when its folder is on sys.path.)"""
    scripts = {p.stem for d in SCRIPT_DIRS if (REPO / d).is_dir() for p in (REPO / d).glob("*.py")}
    scripts |= {f"{d}.{s}" for d in SCRIPT_DIRS for s in scripts}
    bad = [(m, i) for m, deps in graph.items() for i in deps if i in scripts or i.split(".")[0] in SCRIPT_DIRS]
    assert bad == []


def test_the_import_graph_has_no_cycle(graph):
    """No cycle among the packages' modules, lazy imports included (ver_sim.fusion and ver_sim.labels once imported
    each other through a private helper)."""
    g = nx.DiGraph()
    for m, deps in graph.items():
        if m.split(".")[0] in PACKAGES:
            g.add_edges_from((m, d) for d in deps if d.split(".")[0] in PACKAGES and d != m)
    assert list(nx.simple_cycles(g)) == []


def test_the_import_reader_sees_lazy_and_relative_imports(graph):
    """The checks above read the imports they claim to: a relative import, a lazy one inside a function, and a
    name imported from a module (not a module itself)."""
    assert "ver_sim.geometry" in graph["ver_sim.fusion"]                     # from . import geometry
    assert "ver_sim.categories" in graph["ver_sim.fusion"]                   # from .categories import EMPTY
    assert "ver_sim.fusion" in graph["ver_sim.labels"]                       # lazy, inside a function
    assert "ver_model.nav_setup" in graph["ver_cli.train_nav"]
    assert "ver_cli.make_benchmark" in graph["tests.conftest"]               # from ver_cli import make_benchmark


def test_nothing_edits_sys_path():
    needle = "sys." + "path"
    hits = [f"{p.relative_to(REPO)}:{i}" for p in _python_files() if p != Path(__file__).resolve()
            for i, line in enumerate(p.read_text().splitlines(), 1) if needle in line]
    assert hits == []


def test_every_script_is_a_thin_wrapper_of_its_command():
    """scripts/NAME.py calls ver_cli/NAME.py's cli() and holds nothing else (pyproject names the same function).
    A module of ver_cli is a command (it has cli()), except the library modules named here: ver_cli.parsers
    reads the commands' parsers for docs/pipeline.md and tests/test_docs.py, and is no command itself."""
    import tomllib

    entry = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]
    commands = {v.split(":")[0].split(".")[1] for v in entry.values()}
    assert all(v.endswith(":cli") and v.startswith("ver_cli.") for v in entry.values())
    wrappers = {p.stem for p in (REPO / "scripts").glob("*.py")}
    modules = {p.stem: p.read_text() for p in (REPO / "ver_cli").glob("*.py") if p.stem != "__init__"}
    library = {m for m, text in modules.items() if "\ndef cli(" not in text}
    assert library == {"parsers"}
    assert wrappers == commands == set(modules) - library
    for name in wrappers:
        path = REPO / "scripts" / f"{name}.py"
        assert imports(path) == {"sys", f"ver_cli.{name}"}, path
        assert len(path.read_text().splitlines()) <= 10, path


def test_benchmarks_holds_speed_benchmarks_only():
    """bench_*.py and the GPU checks; the experiment notebook lives in docs/notebook/."""
    kept = {p.name for p in (REPO / "benchmarks").iterdir() if p.name != "__pycache__"}
    assert {n for n in kept if not (n.startswith("bench_") and n.endswith(".py"))} <= {"gpu_checks.sh"}


def test_every_packaged_config_loads():
    """The named configs are package data (ver_model/configs), found wherever the package is installed."""
    from ver_model.config import CONFIG_DIR, load_config

    names = sorted(p.stem for p in CONFIG_DIR.glob("*.yaml"))
    assert names == ["paper", "small", "tiny"]
    assert CONFIG_DIR == REPO / "ver_model" / "configs"
    for name in names:
        assert load_config(name).model.dim > 0
