"""`python scripts/viewer.py ARGS` is the console command `ver-viewer ARGS`; the code is ver_cli/viewer.py."""
import sys

from ver_cli.viewer import cli

if __name__ == "__main__":
    sys.exit(cli())
