"""`python scripts/fit_threshold.py ARGS` is the console command `ver-fit-threshold ARGS`; the code is ver_cli/fit_threshold.py."""
import sys

from ver_cli.fit_threshold import cli

if __name__ == "__main__":
    sys.exit(cli())
