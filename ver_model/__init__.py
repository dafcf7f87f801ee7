"""The VER model (torch). Consumes plain arrays from ver_sim; never touches SAPIEN."""
