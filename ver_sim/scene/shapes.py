"""The shapes of procedural house (`--shape` of make_scenes.py and make_benchmark.py), by name.

`small`: one floor of 3 to 8 rooms and 20 to 60 viewpoints (scene/procedural.py), every benchmark of the results;
`mp3d`: one to three storeys joined by stairs, 8 to 40 rooms, a hundred-odd viewpoints (scene/storeys.py).
"""
from __future__ import annotations

from .procedural import ProceduralHouse, generate_house
from .storeys import generate_storeyed_house

SHAPES = ("small", "mp3d")


def generate(seed: int, index: int = 0, shape: str = "small") -> ProceduralHouse:
    """The `index`-th house of `seed` and `shape`: deterministic."""
    if shape == "small":
        return generate_house(seed, index)
    if shape == "mp3d":
        return generate_storeyed_house(seed, index)
    raise ValueError(f"house shape {shape!r}: one of {', '.join(SHAPES)}")
