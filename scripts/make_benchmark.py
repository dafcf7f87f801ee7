"""`python scripts/make_benchmark.py ARGS` is the console command `ver-make-benchmark ARGS`; the code is ver_cli/make_benchmark.py."""
import sys

from ver_cli.make_benchmark import cli

if __name__ == "__main__":
    sys.exit(cli())
