"""What every script does with a user's mistake: one line on stderr naming the file, field and fix, exit
code 2 — never a traceback. Ctrl-C: a line and exit code 130. A fault of the disk or of a path (full, read-only,
not permitted, a file or a dangling link where a folder should be, a folder gone while the command ran) is such
a line too (`disk_fault`). Other exceptions are bugs and keep theirs.

The argparse types below (positive_int, non_negative_int, positive_float, seed, limit, image_size, elevations,
...) are the one set of number checks every command's flags use: a bad value ends at parsing, before any work,
with argparse's one line that names the flag, the value and the rule."""
from __future__ import annotations

import argparse
import errno
import math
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


# ---- argparse types: every number a command takes is checked where it is parsed --------------------------
# Each gives argparse's one-line error, which names the flag (`argument --limit: ...`), the value and the
# rule; a hint says what to give instead where the rule alone does not.
MAX_IMAGE_SIZE = 4096          # pixels: a view's width or height (36 views of 4096^2 RGB-D are already 3 GB)
MAX_HEADINGS = 360             # views per elevation (one a degree)
MAX_SEED = 2 ** 32 - 1         # numpy's legacy seeding (np.random.seed) takes 0 .. 2^32 - 1


def _num(v) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


def _span(lo, hi, lo_open=False, hi_open=False) -> str:
    """The rule in words: "1 or more", "in 1 .. 4096", "above 0", "between 0 and 1 (from 0, below 1)"."""
    if lo is not None and hi is not None:
        if not (lo_open or hi_open):
            return f"in {_num(lo)} .. {_num(hi)}"
        return f"between {_num(lo)} and {_num(hi)} ({'above' if lo_open else 'from'} {_num(lo)}, " \
               f"{'below' if hi_open else 'up to'} {_num(hi)})"
    if lo is not None:
        return f"above {_num(lo)}" if lo_open else f"{_num(lo)} or more"
    return f"below {_num(hi)}" if hi_open else f"{_num(hi)} or less"


def int_range(lo: int | None = None, hi: int | None = None, hint: str = ""):
    """An argparse type: a whole number in lo .. hi (an end None: open)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be {_span(lo, hi)}, got {v}" + (f" ({hint})" if hint else ""))
        return v

    parse.__name__ = "integer"
    return parse


def float_range(lo: float | None = None, hi: float | None = None, lo_open: bool = False, hi_open: bool = False,
                hint: str = ""):
    """An argparse type: a finite number in lo .. hi (lo_open / hi_open: that end excluded; None: open)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        ok = (lo is None or (v > lo if lo_open else v >= lo)) and \
            (hi is None or (v < hi if hi_open else v <= hi))
        if not ok:
            raise argparse.ArgumentTypeError(f"must be {_span(lo, hi, lo_open, hi_open)}, got {text}"
                                             + (f" ({hint})" if hint else ""))
        return v

    parse.__name__ = "number"
    return parse


positive_int = int_range(1)
non_negative_int = int_range(0)
positive_float = float_range(0, lo_open=True)
non_negative_float = float_range(0)
seed = int_range(0, MAX_SEED)
limit = int_range(1, hint="leave the flag out for all")
image_size = int_range(1, MAX_IMAGE_SIZE)    # pixels; larger views would need gigabytes
headings = int_range(1, MAX_HEADINGS)
vfov = float_range(0, 180, lo_open=True, hi_open=True)
port = int_range(0, 65535, hint="0: any free port")


def perfect_square(text: str) -> int:
    """An argparse type: a square number of cells, 1 or more (4 = 2x2, 9 = 3x3, 16, 25, ...)."""
    v = positive_int(text)
    if math.isqrt(v) ** 2 != v:
        raise argparse.ArgumentTypeError(f"must be a square number of cells (4, 9, 16 or 25), got {v}")
    return v


def elevations(text: str) -> tuple[float, ...]:
    """An argparse type: camera elevations in degrees, comma-separated, ascending, each strictly between
    -90 and 90 (at or past vertical a view's up vector is undefined)."""
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"give degrees separated by commas, e.g. -30,0,30, got {text!r}") from None
    bad = [v for v in vals if not abs(v) < 90]
    if bad:
        raise argparse.ArgumentTypeError(f"{bad[0]:g} degrees: every elevation must lie strictly between -90 and 90 "
                                         f"(got {text})")
    if any(b <= a for a, b in zip(vals, vals[1:])):
        raise argparse.ArgumentTypeError(f"give the elevations in ascending order, each once, e.g. -30,0,30 (got {text})")
    return vals
