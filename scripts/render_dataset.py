"""`python scripts/render_dataset.py ARGS` is the console command `ver-render ARGS`; the code is ver_cli/render_dataset.py."""
import sys

from ver_cli.render_dataset import cli

if __name__ == "__main__":
    sys.exit(cli())
