"""The pipeline's commands, one module each with `main(argv)` and `cli()`: the layer above ver_model and ver_sim.

Installed, each is a console command (pyproject.toml's [project.scripts]); from a clone, `python scripts/NAME.py`
runs the same `cli()`. Nothing in ver_model or ver_sim imports this package."""
