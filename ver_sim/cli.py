"""What every script does with a user's mistake: one line on stderr naming the file, field and fix, exit
code 2 — never a traceback. Ctrl-C: a line and exit code 130. Other exceptions are bugs and keep theirs."""
from __future__ import annotations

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
