"""`python scripts/make_scenes.py ARGS` is the console command `ver-make-scenes ARGS`; the code is ver_cli/make_scenes.py."""
import sys

from ver_cli.make_scenes import cli

if __name__ == "__main__":
    sys.exit(cli())
