"""`python scripts/export_views.py ARGS` is the console command `ver-export-views ARGS`; the code is ver_cli/export_views.py."""
import sys

from ver_cli.export_views import cli

if __name__ == "__main__":
    sys.exit(cli())
