"""Atomic file writes: a temporary name in the same folder, then a rename, so nothing is left half-written.

Every temporary name carries `<host>-<pid>` of the process writing it (`.<name>.<host>-<pid>.<...>.tmp`), so a
later run can tell the leftovers of a killed process (same host, pid no longer alive) from a file that a live
process, or a process on another machine sharing the folder, is still writing: `temporaries`, `sweep_stale`.
"""
from __future__ import annotations

import errno
import json
import os
import re
import shutil
import socket
import tempfile
from contextlib import contextmanager
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_HOST = re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname().split(".")[0]) or "host"


def tmp_tag() -> str:
    """`<host>-<pid>`: who writes a temporary file."""
    return f"{_HOST}-{os.getpid()}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def temporaries(folder: str | Path) -> list[tuple[Path, str]]:
    """The temporary files in `folder`, each with its state: 'stale' (left by a dead process of this host),
    'live' (a process of this host is writing it) or 'foreign' (another host's, or a name without a tag)."""
    out = []
    tag = re.compile(rf"\.{re.escape(_HOST)}-(\d+)\.")
    for p in sorted(Path(folder).glob(".*.tmp")):
        m = tag.search(p.name)
        state = "foreign" if m is None else ("live" if _alive(int(m.group(1))) else "stale")
        out.append((p, state))
    return out


def target_of(path: str | Path) -> Path:
    """The file a temporary of this module (or of ver_sim.dataset) stands for; any other path as it is."""
    path = Path(path)
    m = re.fullmatch(r"\.(.+)\.[A-Za-z0-9_]+-\d+(\.[^.]+)?\.tmp", path.name)
    return path.with_name(m.group(1)) if m else path


SPACE_MARGIN = 256 << 10     # bytes kept free beyond a write's own: what closing an HDF5 file may still write


def ensure_space(path: str | Path, nbytes: int) -> None:
    """An OSError ENOSPC naming `path` where its file system has less than `nbytes` (plus SPACE_MARGIN) free.
    Called before each part of an HDF5 file is written: HDF5 must never meet a full disk, for h5py then swallows
    the write errors (in its objects' deallocation), prints pages of them and may crash when the file closes."""
    path = Path(path)
    free = shutil.disk_usage(path.parent).free
    if free < nbytes + SPACE_MARGIN:
        raise OSError(errno.ENOSPC, f"{os.strerror(errno.ENOSPC)} ({free / 1e6:.1f} MB free, the next part of this "
                                    f"file needs up to {(nbytes + SPACE_MARGIN) / 1e6:.1f} MB)", str(target_of(path)))


def sweep_stale(folder: str | Path) -> list[Path]:
    """Delete the temporaries that dead processes of this host left in `folder`; return them."""
    gone = []
    for p, state in temporaries(folder):
        if state == "stale":
            p.unlink(missing_ok=True)
            gone.append(p)
    return gone


@contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path beside `path`; on success rename it onto `path`, on error remove it. The file
    gets the mode an ordinary open() would give (0666 less the umask), not mkstemp's private 0600, so a
    shared dataset or checkpoint stays readable to colleagues."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{tmp_tag()}.", suffix=".tmp", dir=path.parent)
    os.fchmod(fd, 0o666 & ~_umask())
    os.close(fd)
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT) and e.filename is None:
            e.filename = str(path)          # a write that found the disk full: name the file it was for
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | Path, obj, indent: int | None = None) -> None:
    atomic_write_text(path, json.dumps(obj, indent=indent))
