"""Nothing lost, nothing silently wrong: output folders that protect what they hold, one run per folder, and faults
of the disk in one line (ver_sim.outputs, ver_sim.cli). The tables are the specification: each row is a command
line on prepared folders, the one-line error it must end with (exit code 2, no traceback) or its right result, and
the folders and files that must be left as they were, compared by digest (a lock file's pid aside: it names the
run holding it). The commands run in this process, through ver_sim.cli.run as their console scripts do."""
from __future__ import annotations

import errno
import hashlib
import importlib
import json
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Callable

import h5py
import numpy as np
import pytest

from ver_sim.cli import disk_fault, run
from ver_sim.dataset import is_complete
from ver_sim.outputs import MARKER

REPO = Path(__file__).resolve().parents[1]
RENDER = ["--limit", "3", "--width", "32", "--height", "32", "--headings", "4", "--elevations=0"]    # tiny_dataset's
NAV = ["--split", "val_unseen", "--features", "oracle", "--steps", "0", "--pretrain-steps", "1", "--pretrain-batch",
       "2", "--tasks", "sap", "--dim", "16", "--device", "cpu"]


def call(command: str, argv: list[str], capsys) -> tuple[int, str, str]:
    """(exit code, stdout, stderr) of ver_cli.<command> run as its console script runs it."""
    main = importlib.import_module(f"ver_cli.{command}").main
    capsys.readouterr()
    try:
        run(main, [str(a) for a in argv])
        code = 0
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else 1
    out, err = capsys.readouterr()
    return code, out, err


def digests(*roots: Path) -> dict[str, str]:
    """Every file under `roots` (or the file itself) -> its sha256; a lock file -> 'lock' (its content is a pid)."""
    got = {}
    for root in map(Path, roots):
        for p in ([root] if root.is_file() else sorted(root.rglob("*")) if root.is_dir() else []):
            if p.is_file():
                got[str(p)] = "lock" if p.name.endswith(".lock") else hashlib.sha256(p.read_bytes()).hexdigest()
    return got


def steps(run_dir: Path) -> list[int]:
    return [json.loads(line)["step"] for line in (run_dir / "log.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def made(benchmark_dir, tiny_dataset, tmp_path_factory):
    """One output of each kind, made by the commands themselves: a dataset, a perception run, a navigation run,
    features, an evaluation."""
    root = tmp_path_factory.mktemp("made")
    m = SimpleNamespace(bench=benchmark_dir, ds=tiny_dataset, prun=root / "prun", nrun=root / "nrun",
                        feats=root / "feats", ev=root / "ev")
    for command, argv in (
            ("train_perception", ["--config", "tiny", "--data", m.ds, "--out", m.prun, "--device", "cpu", "train.steps=2"]),
            ("train_nav", ["--data", m.bench, "--out", m.nrun, *NAV]),
            ("eval_perception", ["--ckpt", m.prun / "checkpoint.pt", "--data", m.ds, "--out", m.feats,
                                 "--export-features", "--device", "cpu"]),
            ("evaluate", ["--data", m.bench, "--split", "val_unseen", "--agent", "shortest", "--limit", "2",
                          "--out", m.ev])):
        main = importlib.import_module(f"ver_cli.{command}").main
        main([str(a) for a in argv])
    return m


@pytest.fixture
def w(made, tmp_path, request):
    """Copies of `made` for one row to change (the benchmark is shared: rows only read it), the scan of the
    dataset, a way to hold a folder from another process, and a small tmpfs on request."""
    x = SimpleNamespace(bench=made.bench, tmp=tmp_path)
    for name in ("ds", "prun", "nrun", "feats", "ev"):
        setattr(x, name, tmp_path / name)
        shutil.copytree(getattr(made, name), getattr(x, name))
    x.scan = next(x.ds.glob("*.h5")).stem
    x.h5 = x.ds / f"{x.scan}.h5"
    holders = []

    def hold(folder, kind, shard=None):
        """Another process claims `folder` with its lock (as one shard i/n of a render) and holds it."""
        code = ("import sys, time\nfrom ver_sim.outputs import claim\n"
                f"claim({str(folder)!r}, {kind!r}, lock=True, shard={shard!r})\nprint('held', flush=True)\n"
                "time.sleep(300)\n")
        p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, cwd=REPO)
        holders.append(p)
        assert p.stdout.readline().strip() == "held"
        return p.pid

    x.hold = hold
    x.disk = lambda: request.getfixturevalue("disk")
    yield x
    for p in holders:
        p.kill()
        p.wait()


@pytest.fixture
def disk(tmp_path):
    """A 2 MB tmpfs (as root): the full disk of the rows that need one."""
    d = tmp_path / "disk"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=2m", "tmpfs", str(d)], capture_output=True, text=True)
    if r.returncode:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.strip() or r.returncode}): the full-disk rows need one")
    yield d
    subprocess.run(["umount", "-l", str(d)], check=False)


def fill(disk: Path, leave: int) -> None:
    """Fill the tmpfs up to `leave` free bytes."""
    free = shutil.disk_usage(disk).free
    (disk / "ballast").write_bytes(bytes(max(free - leave, 0)))


def onto_disk(x, name: str) -> Path:
    """A copy of x.<name> on the tmpfs, which then stands for it."""
    dst = x.disk() / name
    shutil.copytree(getattr(x, name), dst)
    setattr(x, name, dst)
    x.h5 = x.ds / x.h5.name
    return dst


def read_only(x, name: str) -> None:
    onto_disk(x, name)
    subprocess.run(["mount", "-o", "remount,ro", str(x.disk())], check=True)


def drop_marker(folder: Path) -> None:
    """A folder made before the markers: what it holds tells its kind."""
    (folder / MARKER).unlink()


@dataclass
class Row:
    name: str
    command: str
    argv: Callable                       # x -> the command line
    error: str | Callable | None         # what its one line of error says (x -> str), None: it succeeds
    unchanged: Callable = lambda x: []   # x -> the folders and files it must leave as they were
    prepare: Callable = lambda x: None
    then: Callable = lambda x, out: None  # more checks, last (False: one fails)
    said: str = ""                       # in its stdout (a success)


def _render(x, out, *extra):
    return ["--data", x.bench, "--split", "val_unseen", "--out", out, *RENDER, *extra]


def _train_p(x, out, *extra):
    return ["--config", "tiny", "--data", x.ds, "--out", out, "--device", "cpu", *extra]


def _random_bytes(x):
    x.h5.write_bytes(np.random.default_rng(0).bytes(4096))


def _feature_file_named_like_a_scan(x):
    (x.tmp / "other").mkdir()
    shutil.copy(next(x.feats.glob("*.h5")), x.tmp / "other" / f"{x.scan}.h5")


def _incomplete(x):
    with h5py.File(x.h5, "a") as f:
        del f.attrs["complete"]


def _killed_after_logging(x):
    """A run killed after logging steps past its checkpoint (step 2), the last line torn."""
    with open(x.prun / "log.jsonl", "a") as f:
        f.write('{"step": 3, "total": 1.0}\n{"step": 4, "total": 1.0}\n{"step": 5, "tot')


def _resume_freed(x):
    """After the full disk: the disk freed, the same command goes on from the checkpoint (step 2), and its log lists
    every step once (before, the steps logged past the checkpoint were listed twice)."""
    (x.disk() / "ballast").unlink()
    code, out, err = call("train_perception", _train_p(x, x.prun, "train.steps=4", "train.log_every=1"), x.capsys)
    return code == 0 and "at step 2" in out and steps(x.prun) == [2, 3, 4]


def _dangling(x):
    (x.tmp / "link").symlink_to(x.tmp / "nowhere")


ROWS = [
    # ---- an output of one kind is never written over by another ------------------------------------------------
    Row("export features onto a dataset", "eval_perception",
        lambda x: ["--ckpt", x.prun / "checkpoint.pt", "--data", x.ds, "--out", x.ds, "--export-features"],
        "holds a dataset", lambda x: [x.ds]),
    Row("export features onto a dataset made before markers", "eval_perception",
        lambda x: ["--ckpt", x.prun / "checkpoint.pt", "--data", x.ds, "--out", x.ds, "--export-features"],
        "is a dataset file), not features", lambda x: [x.ds], lambda x: drop_marker(x.ds)),
    Row("a perception evaluation into a dataset", "eval_perception",
        lambda x: ["--ckpt", x.prun / "checkpoint.pt", "--data", x.ds, "--out", x.ds], "holds a dataset",
        lambda x: [x.ds]),
    Row("navigation training onto a perception run (made before markers)", "train_nav",
        lambda x: ["--data", x.bench, "--out", x.prun, *NAV],
        "holds a perception run (checkpoint.pt of a perception model), not a navigation run", lambda x: [x.prun],
        lambda x: drop_marker(x.prun)),
    Row("perception training onto a navigation run", "train_perception", lambda x: _train_p(x, x.nrun),
        "holds a navigation run", lambda x: [x.nrun]),
    Row("a render onto a perception run", "render_dataset", lambda x: _render(x, x.prun), "holds a perception run",
        lambda x: [x.prun]),
    Row("a render over a scan's file of random bytes", "render_dataset", lambda x: _render(x, x.ds),
        "a file of unknown content, not a dataset file", lambda x: [x.ds], _random_bytes),
    Row("a render over a feature file named like a scan's", "render_dataset", lambda x: _render(x, x.tmp / "other"),
        "holds features", lambda x: [x.tmp / "other"], _feature_file_named_like_a_scan),
    Row("an evaluation into a perception run", "evaluate",
        lambda x: ["--data", x.bench, "--split", "val_unseen", "--agent", "random", "--limit", "2", "--out", x.prun],
        "holds a perception run", lambda x: [x.prun]),
    Row("scenes into a benchmark", "make_scenes", lambda x: ["--out", x.bench, "--houses", "1"], "holds a benchmark",
        lambda x: [x.bench]),
    Row("a benchmark into a dataset", "make_benchmark", lambda x: ["--out", x.ds], "holds a dataset", lambda x: [x.ds]),
    Row("a demo into a navigation run", "demo", lambda x: ["--out", x.nrun], "holds a navigation run",
        lambda x: [x.nrun]),
    Row("--save-best onto a dataset file", "fit_threshold",
        lambda x: ["--ckpt", x.prun / "checkpoint.pt", "--data", x.ds, "--save-best", x.h5],
        "a dataset file, not a perception checkpoint", lambda x: [x.ds]),
    Row("--save-best onto a navigation checkpoint", "fit_threshold",
        lambda x: ["--ckpt", x.prun / "checkpoint.pt", "--data", x.ds, "--save-best", x.nrun / "checkpoint.pt"],
        "a navigation checkpoint, not a perception checkpoint", lambda x: [x.nrun]),
    Row("a fused mesh onto the scene's own mesh", "fuse",
        lambda x: ["--data", x.bench, "--scan", x.scan, "--out",
                   x.bench / "v1" / "scans" / x.scan / "house_segmentations" / f"{x.scan}.ply"],
        "a scene mesh, not a fused mesh", lambda x: [x.bench / "v1" / "scans" / x.scan]),
    Row("a viewer page onto a dataset file", "viewer",
        lambda x: ["--data", x.bench, "--scan", x.scan, "--export-html", x.h5], "a dataset file, not a viewer page",
        lambda x: [x.ds]),
    # ---- the valid re-runs go on as before ----------------------------------------------------------------------
    Row("a perception run resumed in its own folder (made before markers)", "train_perception",
        lambda x: _train_p(x, x.prun, "train.steps=3"), None, prepare=lambda x: drop_marker(x.prun), said="at step 2",
        then=lambda x, out: steps(x.prun) == [2, 3] and (x.prun / MARKER).is_file()),
    Row("a killed run's log is cut back to its checkpoint on resume", "train_perception",
        lambda x: _train_p(x, x.prun, "train.steps=3", "train.log_every=1"), None, prepare=_killed_after_logging,
        said="at step 2", then=lambda x, out: steps(x.prun) == [2, 3]),
    Row("a render re-run skips its complete files", "render_dataset", lambda x: _render(x, x.ds), None,
        lambda x: [x.ds], said="1 already complete, 0 to render"),
    Row("a render re-run renders an incomplete file again", "render_dataset", lambda x: _render(x, x.ds), None,
        prepare=_incomplete, said="0 already complete, 1 to render", then=lambda x, out: is_complete(x.h5)),
    Row("a re-evaluation into an evaluation folder keeps the other agents' files", "evaluate",
        lambda x: ["--data", x.bench, "--split", "val_unseen", "--agent", "random", "--limit", "2", "--out", x.ev],
        None, lambda x: list(x.ev.glob("shortest_*")), lambda x: drop_marker(x.ev),
        then=lambda x, out: (x.ev / "random_metrics.json").is_file()),
    Row("features exported again into their folder (made before markers)", "eval_perception",
        lambda x: ["--ckpt", x.prun / "checkpoint.pt", "--data", x.ds, "--out", x.feats, "--export-features"], None,
        prepare=lambda x: drop_marker(x.feats), said="exported 3 VER features"),
    Row("--overwrite: navigation training starts afresh in a perception run's folder", "train_nav",
        lambda x: ["--data", x.bench, "--out", x.prun, *NAV, "--overwrite"], None,
        then=lambda x, out: json.loads((x.prun / MARKER).read_text())["kind"] == "navigation run"),
    # ---- one run per folder -------------------------------------------------------------------------------------
    Row("a second training into a folder in training", "train_perception", lambda x: _train_p(x, x.prun),
        lambda x: f"another run is writing into this folder (pid {x.holder})", lambda x: [x.prun],
        lambda x: setattr(x, "holder", x.hold(x.prun, "perception run"))),
    Row("an unsharded render into a folder a shard renders", "render_dataset", lambda x: _render(x, x.ds),
        lambda x: f"pid {x.holder} (shard 0/2)", lambda x: [x.ds],
        lambda x: setattr(x, "holder", x.hold(x.ds, "dataset", (0, 2)))),
    Row("the same shard twice", "render_dataset", lambda x: _render(x, x.ds, "--shard", "1/2"),
        lambda x: f"pid {x.holder} (shard 1/2)", lambda x: [x.ds],
        lambda x: setattr(x, "holder", x.hold(x.ds, "dataset", (1, 2)))),
    Row("shards of one render run side by side", "render_dataset", lambda x: _render(x, x.ds, "--shard", "1/2"), None,
        lambda x: [x.ds / f"{x.scan}.h5"], lambda x: x.hold(x.ds, "dataset", (0, 2)), said="in shard 1/2"),
    # ---- faults of the disk and of the path ---------------------------------------------------------------------
    Row("--out names a file", "train_perception", lambda x: _train_p(x, x.h5), "a file, where a folder is needed",
        lambda x: [x.ds]),
    Row("--out lies under a file", "evaluate",
        lambda x: ["--data", x.bench, "--split", "val_unseen", "--agent", "random", "--out", x.h5 / "ev"],
        "a file, where a folder is needed for", lambda x: [x.ds]),
    Row("--out is a dangling symbolic link", "make_scenes", lambda x: ["--out", x.tmp / "link"],
        "a symbolic link to", lambda x: [x.tmp / "nowhere"], _dangling),
    Row("a read-only folder", "evaluate",
        lambda x: ["--data", x.bench, "--split", "val_unseen", "--agent", "random", "--limit", "2", "--out", x.ev],
        "random_trajectories.json: Read-only file system: write to a writable disk", lambda x: [x.ev],
        lambda x: read_only(x, "ev")),
    Row("a full disk under a render completing a dataset", "render_dataset", lambda x: _render(x, x.ds),
        ".h5: No space left on device", lambda x: [x.ds],
        lambda x: (onto_disk(x, "ds"), _incomplete(x), fill(x.disk(), 1 << 20))),
    Row("a full disk under a resumed training; freed, it goes on and logs each step once", "train_perception",
        lambda x: _train_p(x, x.prun, "train.steps=4", "train.log_every=1"),
        "checkpoint.pt: No space left on device: free space there", lambda x: [x.prun / "checkpoint.pt"],
        lambda x: (onto_disk(x, "prun"), fill(x.disk(), 300 << 10)), then=lambda x, out: _resume_freed(x)),
    Row("a full disk under new scenes", "make_scenes", lambda x: ["--out", x.disk() / "scenes", "--houses", "2"],
        "No space left on device", prepare=lambda x: fill(x.disk(), 200 << 10)),
]


@pytest.mark.parametrize("row", ROWS, ids=[r.name for r in ROWS])
def test_outputs(row, w, capsys):
    w.capsys = capsys
    row.prepare(w)
    keep = row.unchanged(w)
    before = digests(*keep)
    code, out, err = call(row.command, row.argv(w), capsys)
    if row.error is None:
        assert code == 0, err[-3000:]
        assert row.said in out, out[-3000:]
    else:
        want = row.error(w) if callable(row.error) else row.error
        lines = err.strip().splitlines()
        assert code == 2 and "Traceback" not in err, err[-3000:]
        assert want in lines[-1], err[-3000:]
    assert digests(*keep) == before
    left = [p for root in (w.tmp, w.bench) for p in root.rglob(".*.tmp")]
    assert left == []                                                  # no temporary left behind
    assert row.then(w, out) is not False


FAULTS = [      # (the error, the line it gives; None: a bug, its traceback kept)
    (PermissionError(errno.EACCES, "Permission denied", "/x/out"),
     "/x/out: Permission denied: give a path you may use"),
    (OSError(errno.EROFS, "Read-only file system", "/x/.a.json.host-12.k3j_x.tmp"), "/x/a.json: Read-only file system"),
    (OSError(errno.EDQUOT, "Disk quota exceeded", "/x/f"), "/x/f: Disk quota exceeded: free space there"),
    (OSError(errno.ENOSPC, "Can't write data (file write failed: time = Thu Dec 24 22:12:46 2026\n, filename = "
                           "'/x/.s.h5.vm-7.tmp', errno = 28, error message = 'No space left on device')"),
     "/x/s.h5: No space left on device: free space there"),
    (NotADirectoryError(errno.ENOTDIR, "Not a directory", "/x/f/sub"), "/x/f/sub: Not a directory: a file stands"),
    (FileNotFoundError(errno.ENOENT, "No such file or directory", "/x/.s.h5.vm-7.tmp", "/x/s.h5"),
     "/x/s.h5: No such file or directory"),
    (OSError(errno.EIO, "Input/output error", "/x/f"), None),
]


@pytest.mark.parametrize("error, line", FAULTS, ids=[errno.errorcode[e.errno] for e, _ in FAULTS])
def test_disk_faults_are_one_line(error, line):
    got = disk_fault(error)
    assert got == line if line is None else got.startswith(line), got
