"""`python scripts/train_nav.py ARGS` is the console command `ver-train-nav ARGS`; the code is ver_cli/train_nav.py."""
import sys

from ver_cli.train_nav import cli

if __name__ == "__main__":
    sys.exit(cli())
