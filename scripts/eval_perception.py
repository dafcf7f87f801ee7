"""`python scripts/eval_perception.py ARGS` is the console command `ver-eval-perception ARGS`; the code is ver_cli/eval_perception.py."""
import sys

from ver_cli.eval_perception import cli

if __name__ == "__main__":
    sys.exit(cli())
