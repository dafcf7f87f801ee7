"""What every script does with a user's mistake: one line on stderr naming the file, field and fix, exit
code 2 — never a traceback. Ctrl-C: a line and exit code 130. Other exceptions are bugs and keep theirs.

The argparse types below (positive_int, non_negative_int, positive_float, seed, limit, image_size, elevations,
...) are the one set of number checks every command's flags use: a bad value ends at parsing, before any work,
with argparse's one line that names the flag, the value and the rule."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .scene.errors import InputError


def run(main, argv=None):
    """Call `main(argv)` as a script's entry point; return its result (scripts that compute a value, like
    evaluate.py, are also called from Python)."""
    name = Path(sys.argv[0]).name or "ver_sim"
    try:
        return main(argv)
    except InputError as e:
        print(f"{name}: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    except FileNotFoundError as e:         # a path named on the command line that is not there
        print(f"{name}: error: {e}", file=sys.stderr)
        raise SystemExit(2) from None
    except KeyboardInterrupt:
        print(f"{name}: interrupted", file=sys.stderr)
        raise SystemExit(130) from None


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
