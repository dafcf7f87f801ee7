"""VER-Sim: Matterport3D-format scenes, SAPIEN rendering, labels, episodes, environment, metrics.

numpy-only: nothing under ver_sim imports torch.
"""
