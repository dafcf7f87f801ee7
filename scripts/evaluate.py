"""`python scripts/evaluate.py ARGS` is the console command `ver-evaluate ARGS`; the code is ver_cli/evaluate.py."""
import sys

from ver_cli.evaluate import cli

if __name__ == "__main__":
    sys.exit(cli())
