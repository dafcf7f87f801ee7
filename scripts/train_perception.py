"""`python scripts/train_perception.py ARGS` is the console command `ver-train-perception ARGS`; the code is ver_cli/train_perception.py."""
import sys

from ver_cli.train_perception import cli

if __name__ == "__main__":
    sys.exit(cli())
