"""What every script does with a user's mistake: one line on stderr naming the file, field and fix, exit
code 2 — never a traceback. Ctrl-C: a line and exit code 130. A fault of the disk or of a path (full, read-only,
not permitted, a file or a dangling link where a folder should be, a folder gone while the command ran) is such
a line too (`disk_fault`). Other exceptions are bugs and keep theirs."""
from __future__ import annotations

import errno
import os
import re
import sys
from pathlib import Path

from .scene.errors import InputError

_FULL = "free space there (or give another --out) and run the same command again: it goes on from what is complete"
FIXES = {
    errno.ENOSPC: _FULL,
    errno.EDQUOT: _FULL,
    errno.EROFS: "write to a writable disk: give another --out",
    errno.EACCES: "give a path you may use (another --out), or change its permissions",
    errno.EPERM: "give a path you may use (another --out), or change its permissions",
    errno.ENOTDIR: "a file stands where a folder is needed: give another --out, or move the file away",
    errno.EEXIST: "a file stands where a folder is needed: give another --out, or move the file away",
    errno.EISDIR: "a folder stands where a file is needed: name a file",
    errno.ENOENT: "the path does not exist: give an existing one (an output folder removed while the command wrote "
                  "into it: run the command again)",
}


def disk_fault(e: OSError) -> str | None:
    """The one line for an OSError that a user can fix (`<path>: <what>: <fix>`), None for any other (a bug).
    The path is the error's (a temporary's target, see ver_sim.io.target_of), or the one h5py writes into its
    message, else the output folder last claimed (ver_sim.outputs)."""
    from .io import target_of
    from .outputs import claimed

    if e.errno not in FIXES:
        return None
    path = e.filename
    if path is None:
        m = re.search(r"filename = '([^']+)'", str(e))
        path = m.group(1) if m else (claimed()[-1] if claimed() else None)
    path = target_of(os.fsdecode(path)) if path is not None else None
    what = e.strerror or os.strerror(e.errno)
    what = os.strerror(e.errno) if "\n" in what else what            # h5py's message runs over several lines
    fix = FIXES[e.errno]
    if e.errno == errno.EEXIST and path is not None and path.is_symlink() and not path.exists():
        what, fix = f"a symbolic link to {os.readlink(path)}, which does not exist", "create that folder, or give another --out"
    return f"{path}: {what}: {fix}" if path is not None else f"{what}: {fix}"


def run(main, argv=None):
    """Call `main(argv)` as a script's entry point; return its result (scripts that compute a value, like
    evaluate.py, are also called from Python)."""
    name = Path(sys.argv[0]).name or "ver_sim"
    try:
        return main(argv)
    except InputError as e:
        _say(f"{name}: error: {e}")
        raise SystemExit(2) from None
    except OSError as e:
        # a path named on the command line that is not there (the message as raised), or a fault of the disk
        line = str(e) if isinstance(e, FileNotFoundError) and e.errno is None else disk_fault(e)
        if line is None:
            raise
        _say(f"{name}: error: {line}")
        raise SystemExit(2) from None
    except KeyboardInterrupt:
        _say(f"{name}: interrupted")
        raise SystemExit(130) from None


def _say(line: str) -> None:
    """The last line on stderr: the progress bars the command left open are closed first (else one redraws
    itself after it when the interpreter ends)."""
    from tqdm import tqdm

    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()
    print(line, file=sys.stderr)
