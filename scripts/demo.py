"""`python scripts/demo.py ARGS` is the console command `ver-demo ARGS`; the code is ver_cli/demo.py."""
import sys

from ver_cli.demo import cli

if __name__ == "__main__":
    sys.exit(cli())
