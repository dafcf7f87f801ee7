"""Output folders that protect what they hold, and one run per folder: the one mechanism every command uses.

A command claims the folder it writes (`claim(folder, kind, overwrite)`) before it writes there, and names each
single file it replaces (`check_file(path, kind, overwrite)`). A claim creates the folder where it is missing and
writes the marker `.ver-output.json` ({"format", "kind", "command"}; atomically, once: a folder already of that
kind is left as it is). A folder that holds another kind of output is refused with an `OutputError` (one line:
the folder, the kind it holds and how that is known, the kind wanted, the fix: another --out, or --overwrite),
before anything is written; so is a single file of another kind.

Kinds of folder (the command that writes each): scenes (make_scenes), benchmark (make_benchmark), dataset
(render_dataset), features (eval_perception --export-features), perception evaluation (eval_perception),
perception run (train_perception), navigation run (train_nav), evaluation (evaluate), demo (demo). Kinds of
single file: fused mesh (fuse --out), viewer page (viewer --export-html), perception checkpoint (fit_threshold
--save-best), threshold sweep (fit_threshold --out), dataset file (a render's <scan>.h5).

A folder made before markers existed is known by what it holds (`sniff`), by these rules in this order; each reads
a name, a few bytes or the attributes of an HDF5 file, never a whole file, and none needs torch:
  - benchmark/ beside dataset/ or runs/: a demo;
  - checkpoint.pt: a perception or navigation run, by the `kind` its pickle records (read from the zip's
    data.pkl opcodes: ver_model.train.checkpoint writes {"format", "kind", ...} first); pretrain/checkpoint.pt:
    a navigation run; log.jsonl alone (a run killed before its first checkpoint): a navigation run where its
    first row has a "stage", else a perception run;
  - splits.json, R2R/, REVERIE/, R4R/ or cache/: a benchmark (make_benchmark writes splits.json last, the rest
    first); v1/scans/ or connectivity/ alone: scenes;
  - export.json: features; perception_metrics.json: a perception evaluation; metrics.md or <agent>_metrics.json:
    an evaluation;
  - <name>.h5 files: a dataset where one holds the attribute `config` (ver_sim.dataset writes it first, so an
    incomplete file has it too), features where one holds `level` (and no `config`); .cache/ alone (a first
    render killed before its first file): a dataset.
Anything else, an empty folder included, holds no output of this project: it is claimed (each command writes
only its own names). So a run resumed in its own folder, a render re-run to complete a dataset and a re-evaluation
into an evaluation folder go on as before. A single file is known by its first bytes (`sniff_file`): HDF5
(dataset file: attribute config; feature file: level), a zip with a checkpoint's pickle, a PLY (a scene mesh has
segment_id), an HTML page (viser's title: a viewer page), JSON (a sweep has "sweep"). An empty file holds nothing
and is replaced; a file of unknown content is another kind.

One run per folder: a claim with `lock=True` (training, rendering, feature export) holds an advisory lock,
`fcntl.flock` on `.ver-output.lock` in the folder, with its pid and host written in; it dies with the process,
so a killed run leaves nothing to clean, and a second run into the folder is refused with the holder's pid. Shards
of one render (`shard=(i, n)`) share the folder: each takes the folder's lock shared and `.ver-output.shard-i-of-
n.lock` exclusively, so shards run side by side while an unsharded run, or the same shard twice, is refused.
Under torchrun one process claims (rank 0, `writer=True`); the others only check the kind (`writer=False`).

`command` decorates a command's main(argv): the claims made inside are released when it returns or raises; where
it raises, each claim puts the marker back as it found it (the folder's content still tells its kind) and removes
the lock files and the folders it made, where they hold nothing else.
"""
from __future__ import annotations

import errno
import fcntl
import functools
import inspect
import json
import os
import pickletools
import socket
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

from .io import _alive, atomic_write_bytes, atomic_write_json
from .scene.errors import InputError

MARKER = ".ver-output.json"
LOCK = ".ver-output.lock"
FORMAT = "ver-output-1"
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
# a dataset file that HDF5 cannot read (an interrupted copy) is rendered again, as before the markers
REPLACES = {"dataset file": ("damaged HDF5 file",)}
CHECKPOINT_RUNS = {"perception": "perception run", "navigation": "navigation run"}


class OutputError(InputError):
    """An output folder or file that holds something else, or that another run is writing."""


@dataclass
class Claim:
    folder: Path
    kind: str
    found: str | None = None           # the kind the folder held before (None: nothing of this project)
    replaced: bool = False             # it held another kind and --overwrite wrote over it
    created: list[Path] = field(default_factory=list)    # the folders the claim made, deepest first
    marker: bytes | None = None        # the marker it replaced (b"": there was none), None: left as it was
    locks: list[Path] = field(default_factory=list)      # the lock files it made
    fds: list[int] = field(default_factory=list)

    def release(self) -> None:
        for fd in self.fds:
            os.close(fd)                                  # the lock goes with the descriptor
        self.fds.clear()

    def abandon(self) -> None:
        """After a failed run: put the marker back as it was (the folder's content still tells its kind), remove
        the lock files the claim made and the folders it made where they hold nothing else. Never raises."""
        try:
            if self.marker == b"":
                (self.folder / MARKER).unlink(missing_ok=True)
            elif self.marker is not None:
                atomic_write_bytes(self.folder / MARKER, self.marker)
            for p in self.locks:                          # while still held: no run can take a lock on them
                p.unlink(missing_ok=True)
            self.release()
            for d in self.created:
                d.rmdir()
        except OSError:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.release()


_COMMANDS: list[tuple[str, list[Claim]]] = []    # the decorated mains running, innermost last
_CLAIMED: list[Path] = []                        # every folder claimed in this process (ver_sim.cli names the last)


def command(main):
    """Decorate a command's main(argv): its claims are released when it ends (see the module docstring)."""
    name = Path(inspect.getfile(main)).stem          # its module's name, also when run as __main__ (python -m)

    @functools.wraps(main)
    def wrapper(argv=None):
        claims: list[Claim] = []
        _COMMANDS.append((name, claims))
        try:
            return main(argv)
        except BaseException:
            for c in claims:
                c.abandon()
            raise
        finally:
            for c in claims:
                c.release()
            _COMMANDS.pop()
    return wrapper


def claimed() -> list[Path]:
    return list(_CLAIMED)


def add_overwrite_flag(ap, what: str = "--out") -> None:
    ap.add_argument("--overwrite", action="store_true",
                    help=f"write to {what} although it holds another kind of output (files of the same names are "
                         "replaced; default: refuse)")


def claim(folder: str | Path, kind: str, overwrite: bool = False, lock: bool = False,
          shard: tuple[int, int] | None = None, writer: bool = True, command: str | None = None) -> Claim:
    """Claim `folder` for output of `kind` (see the module docstring); -> the Claim, released by `command`'s
    wrapper, or by its own `release()` / `with`."""
    folder = Path(folder)
    command = command or (_COMMANDS[-1][0] if _COMMANDS else "this command")
    _refuse_non_folder(folder)
    found, how = sniff(folder) if folder.is_dir() else (None, "")
    c = Claim(folder, kind, found)
    if found is not None and found != kind:
        if not overwrite:
            raise OutputError(f"{folder}: holds {_a(found)} ({how}), not {_a(kind)}: {command} would write over it; "
                              "give another --out, or pass --overwrite to write there anyway")
        c.replaced = True
    if not writer:
        return c
    p = folder
    while not p.exists():
        c.created.append(p)
        p = p.parent
    folder.mkdir(parents=True, exist_ok=True)
    if _COMMANDS:
        _COMMANDS[-1][1].append(c)
    _CLAIMED.append(folder)
    if lock:
        _take_locks(c, shard)
    marker = folder / MARKER
    if found != kind or not marker.is_file():
        c.marker = marker.read_bytes() if marker.is_file() else b""
        atomic_write_json(marker, {"format": FORMAT, "kind": kind, "command": command}, indent=1)
    return c


def check_file(path: str | Path, kind: str, overwrite: bool = False, command: str | None = None) -> None:
    """Refuse to replace `path` where it holds another kind of file than `kind` (an empty file holds nothing)."""
    path = Path(path)
    command = command or (_COMMANDS[-1][0] if _COMMANDS else "this command")
    if path.is_dir():
        raise OutputError(f"{path}: a folder, where {command} writes {_a(kind)}: name a file")
    _refuse_non_folder(path.parent)
    found = sniff_file(path) if path.is_file() else None
    if found is None or found == kind or found in REPLACES.get(kind, ()) or overwrite:
        return
    raise OutputError(f"{path}: {_a(found)}, not {_a(kind)}: {command} would replace it; move it away or name "
                      "another path, or pass --overwrite to replace it anyway")


def _a(kind: str) -> str:
    """The kind with its article: 'a dataset', 'an evaluation', 'features'."""
    return kind if kind in ("scenes", "features") else f"{'an' if kind[0] in 'aeiou' else 'a'} {kind}"


def _refuse_non_folder(folder: Path) -> None:
    """A file, or a symbolic link to nothing, where `folder` or a folder above it should be."""
    p = folder
    while not p.exists():
        if p.is_symlink():
            raise OutputError(f"{p}: a symbolic link to {os.readlink(p)}, which does not exist: create that folder, "
                              "or give another --out")
        if p == p.parent:
            return
        p = p.parent
    if not p.is_dir():
        raise OutputError(f"{p}: a file, where a folder is needed{'' if p == folder else f' for {folder}'}: give "
                          "another --out, or move the file away")


# ---- what a folder or a file holds ---------------------------------------------------------------------------
def sniff(folder: str | Path) -> tuple[str | None, str]:
    """(kind, how it is known) of what `folder` holds; (None, "") where it holds no output of this project."""
    folder = Path(folder)
    marker = folder / MARKER
    if marker.is_file():
        try:
            kind = json.loads(marker.read_text()).get("kind")
        except (json.JSONDecodeError, UnicodeDecodeError, AttributeError):
            kind = None
        if not isinstance(kind, str):
            raise OutputError(f"{marker}: not an output marker of this project (JSON with a 'kind'): delete it if "
                              "the folder is yours to write into")
        return kind, f"its {MARKER} says so"
    has = lambda *names: next((n for n in names if (folder / n).exists()), None)    # noqa: E731
    if (folder / "benchmark").is_dir() and has("dataset", "runs"):
        return "demo", "benchmark/ and dataset/ or runs/"
    if has("checkpoint.pt"):
        ck = checkpoint_kind(folder / "checkpoint.pt")
        if ck in CHECKPOINT_RUNS:
            return CHECKPOINT_RUNS[ck], f"checkpoint.pt of a {ck} model"
    if (folder / "pretrain" / "checkpoint.pt").is_file():
        return "navigation run", "pretrain/checkpoint.pt"
    if (folder / "log.jsonl").is_file():
        first = _first_row(folder / "log.jsonl")
        if first is not None:
            return ("navigation run" if "stage" in first else "perception run"), "a training log.jsonl"
    name = has("splits.json", "R2R", "REVERIE", "R4R", "cache")
    if name:
        return "benchmark", name
    name = has("v1/scans", "connectivity")
    if name:
        return "scenes", name
    for name, kind in (("export.json", "features"), ("perception_metrics.json", "perception evaluation"),
                       ("metrics.md", "evaluation")):
        if (folder / name).is_file():
            return kind, name
    metrics = next(folder.glob("*_metrics.json"), None)
    if metrics is not None:
        return "evaluation", metrics.name
    for h5 in sorted(folder.glob("*.h5"))[:8]:
        found = sniff_file(h5)
        kind = {"dataset file": "dataset", "feature file": "features"}.get(found)
        if kind:
            return kind, f"{h5.name} is {_a(found)}"
    if (folder / ".cache").is_dir():
        return "dataset", ".cache/ of a render"
    return None, ""


def sniff_file(path: str | Path) -> str | None:
    """The kind of file `path` is (see the module docstring); None for an empty file."""
    path = Path(path)
    with open(path, "rb") as f:
        head = f.read(8192)
    if not head:
        return None
    if head.startswith(HDF5_SIGNATURE):
        return _hdf5_kind(path)
    if head.startswith(b"PK\x03\x04"):
        ck = checkpoint_kind(path)
        return f"{ck} checkpoint" if ck else "zip file"
    if head.startswith(b"ply"):
        return "scene mesh" if b"segment_id" in head.split(b"end_header")[0] else "fused mesh"
    if head.lstrip()[:15].lower().startswith((b"<!doctype html", b"<html")):
        return "viewer page" if b"<title>Viser</title>" in head else "HTML page"
    if head.lstrip().startswith(b"{"):
        try:
            obj = json.loads(path.read_bytes()) if path.stat().st_size < (64 << 20) else None
        except (json.JSONDecodeError, UnicodeDecodeError):
            obj = None
        return "threshold sweep" if isinstance(obj, dict) and "sweep" in obj else "JSON file"
    return "file of unknown content"


def _hdf5_kind(path: Path) -> str:
    import h5py

    try:
        with h5py.File(path, "r") as f:
            attrs = set(f.attrs)
    except OSError:
        return "damaged HDF5 file"
    return "dataset file" if "config" in attrs else "feature file" if "level" in attrs else "HDF5 file"


def checkpoint_kind(path: str | Path) -> str | None:
    """The `kind` a torch checkpoint of ver_model.train.checkpoint records, read from its pickle's opcodes
    without torch (None: not such a checkpoint)."""
    try:
        with zipfile.ZipFile(path) as z:
            name = next((n for n in z.namelist() if n.endswith("/data.pkl") or n == "data.pkl"), None)
            if name is None:
                return None
            with z.open(name) as f:
                data = f.read(1 << 16)
    except (OSError, zipfile.BadZipFile):
        return None
    strings = []
    try:
        for op, arg, _ in pickletools.genops(data):
            if isinstance(arg, str) and "UNICODE" in op.name:
                strings.append(arg)
                if len(strings) >= 4:
                    break
    except (ValueError, EOFError):
        pass            # the prefix read ends inside an opcode
    # {"format": FORMAT, "kind": KIND, ...}: the first four strings
    return strings[3] if len(strings) >= 4 and strings[0] == "format" and strings[2] == "kind" else None


def _first_row(log: Path) -> dict | None:
    with open(log, "rb") as f:
        line = f.readline(1 << 16)
    try:
        row = json.loads(line)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return None
    return row if isinstance(row, dict) else None


# ---- one run per folder ---------------------------------------------------------------------------------------
def _take_locks(c: Claim, shard: tuple[int, int] | None) -> None:
    folder_lock = c.folder / LOCK
    if shard is None or shard[1] <= 1:
        if not _flock(c, folder_lock, fcntl.LOCK_EX):
            raise _busy(c.folder, _holders(c.folder))
        _write_pid(c.fds[-1])
        return
    if not _flock(c, folder_lock, fcntl.LOCK_SH):       # an unsharded run holds it
        raise _busy(c.folder, _holders(c.folder))
    mine = c.folder / f".ver-output.shard-{shard[0]}-of-{shard[1]}.lock"
    if not _flock(c, mine, fcntl.LOCK_EX):
        c.release()
        raise _busy(c.folder, [f"{_read_pid(mine)} (shard {shard[0]}/{shard[1]})"])
    _write_pid(c.fds[-1])


def _flock(c: Claim, path: Path, mode: int) -> bool:
    """Take the lock on `path` (made where missing) for claim `c` without waiting; False where another holds it."""
    made = not path.exists()
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, mode | fcntl.LOCK_NB)
    except OSError as e:
        os.close(fd)
        if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN):
            return False
        raise
    c.fds.append(fd)
    if made:
        c.locks.append(path)
    return True


def _write_pid(fd: int) -> None:
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()} {socket.gethostname()}\n".encode(), 0)


def _read_pid(path: Path) -> str:
    try:
        pid, _, host = path.read_text().strip().partition(" ")
    except OSError:
        return "?"
    return f"pid {pid}" + (f" on {host}" if host and host != socket.gethostname() else "")


def _holders(folder: Path) -> list[str]:
    """Who holds the folder: the shards of a render (the live pids of their lock files), else its lock's pid."""
    shards = []
    for p in sorted(folder.glob(".ver-output.shard-*.lock")):
        pid = _read_pid(p)
        if pid.startswith("pid ") and pid[4:].isdigit() and _alive(int(pid[4:])):
            shards.append(f"{pid} (shard {p.name.split('shard-')[1][:-5].replace('-of-', '/')})")
    return shards or [_read_pid(folder / LOCK)]


def _busy(folder: Path, holders: list[str]) -> OutputError:
    return OutputError(f"{folder}: another run is writing into this folder ({', '.join(holders)}); wait for it to "
                       "end, or give another --out (one run per folder)")
