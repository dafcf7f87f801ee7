"""VER-Sim: Matterport3D-format scenes, SAPIEN rendering, labels, episodes, environment, metrics.

numpy-only: nothing under ver_sim imports torch.
"""


def _register_envs() -> None:
    """Make `gymnasium.make("VER/VLN-v0", ...)` work after `import ver_sim` (the env module loads lazily)."""
    try:
        import gymnasium
    except ImportError:          # gymnasium is a dependency; a partial install still imports the rest
        return
    if "VER/VLN-v0" not in gymnasium.registry:
        gymnasium.register(id="VER/VLN-v0", entry_point="ver_sim.env:VLNEnv")


_register_envs()
