"""The package installs: a wheel built from the repository carries the configs and the console commands, and a
fresh virtual environment's `pip install .` (not editable) runs every command and loads every config away from the
repository. The environment borrows this one's dependencies (a .pth file) so that nothing is downloaded."""
from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import tomllib
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
COMMANDS = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]["scripts"]


def _pip(*args, python: str | None = None, cwd: Path = REPO) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "pip", *(["--python", python] if python else []), *args]
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """Built from a copy of the tracked sources: a build in the repository would leave build/ there, whose stale
    files a later build packs."""
    src, out = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("wheel")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(REPO / name, src / name)
    for pkg in ("ver_sim", "ver_model", "ver_cli"):
        shutil.copytree(REPO / pkg, src / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    _pip("wheel", ".", "--no-deps", "--no-build-isolation", "-q", "-w", str(out), cwd=src)
    (built,) = out.glob("*.whl")
    return built


def test_the_wheel_carries_the_configs_and_the_commands(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        entry = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
        text = z.read(entry).decode()
    configs = {f"ver_model/configs/{p.name}" for p in (REPO / "ver_model" / "configs").glob("*.yaml")}
    assert len(configs) == 3 and configs <= names
    assert {f"ver_cli/{p.name}" for p in (REPO / "ver_cli").glob("*.py")} <= names
    lines = text.split("[console_scripts]")[1].split("[")[0].split("\n")
    assert {k.strip(): v.strip() for k, _, v in (ln.partition("=") for ln in lines if "=" in ln)} == COMMANDS
    assert not [n for n in names if n.split("/")[0] in ("tests", "scripts", "benchmarks", "diagnostics", "experiments")]


def test_a_fresh_install_runs_every_command_and_loads_every_config(wheel, tmp_path):
    env = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(env)], check=True, timeout=120)
    py = str(env / "bin" / "python")
    site = subprocess.run([py, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], capture_output=True,
                          text=True, check=True).stdout.strip()
    # the dependencies of this environment, as a plain path entry: its editable install of the project is a
    # .pth file there, and a path entry's own .pth files are not read, so only the fresh install is importable
    Path(site, "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _pip("install", "-q", "--no-deps", str(wheel), python=py)
    where = subprocess.run([py, "-c", "import ver_cli, ver_model, ver_sim; print(ver_cli.__file__, ver_model.__file__, "
                            "ver_sim.__file__)"], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert where.returncode == 0, where.stderr[-2000:]
    assert all(Path(f).is_relative_to(site) for f in where.stdout.split()), where.stdout
    for name in COMMANDS:
        r = subprocess.run([str(env / "bin" / name), "--help"], cwd=tmp_path, capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0 and r.stdout.startswith(f"usage: {name} "), (name, r.stderr[-2000:])
    load = ("from ver_model.config import CONFIG_DIR, load_config; "
            "print(CONFIG_DIR, *(load_config(n).model.dim for n in ('tiny', 'small', 'paper')))")
    r = subprocess.run([py, "-c", load], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    folder, *dims = r.stdout.split()
    assert Path(folder).is_relative_to(site) and all(int(d) > 0 for d in dims)
