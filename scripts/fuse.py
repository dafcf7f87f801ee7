"""`python scripts/fuse.py ARGS` is the console command `ver-fuse ARGS`; the code is ver_cli/fuse.py."""
import sys

from ver_cli.fuse import cli

if __name__ == "__main__":
    sys.exit(cli())
