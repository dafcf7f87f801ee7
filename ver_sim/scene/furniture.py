"""Furniture of the procedural houses, composed of primitives (a bed has a frame, a mattress and
pillows; a chair has legs, a seat and a back), for each of the 11 object classes.

Each builder takes a numpy Generator and returns a `Model` in its local frame: footprint centred at
the origin, x = width, y = depth, front facing +y, z from the floor (or from the top of whatever it
stands on). Sizes are drawn from plausible ranges; colours from a palette per category with jitter.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .primitives import Part


@dataclass
class Model:
    category: str                  # mpcat40 name
    width: float                   # x extent
    depth: float                   # y extent
    height: float                  # z extent
    parts: list[Part] = field(default_factory=list)
    placement: str = "free"        # "wall" (back against a wall), "free", "on" (stands on a support)


_PALETTES = {
    "wood": [(150, 111, 51), (120, 81, 45), (193, 154, 107), (101, 67, 33), (210, 180, 140)],
    "fabric": [(70, 90, 140), (140, 60, 60), (90, 120, 90), (160, 150, 130), (60, 60, 70), (180, 120, 60)],
    "white": [(235, 235, 230), (245, 245, 245), (225, 228, 232)],
    "metal": [(160, 160, 165), (120, 120, 125), (190, 190, 195)],
    "dark": [(25, 25, 28), (40, 40, 45)],
    "leaf": [(40, 120, 40), (60, 140, 50), (30, 100, 60)],
    "pot": [(170, 90, 60), (200, 200, 200), (90, 70, 60)],
    "bedding": [(230, 230, 240), (200, 210, 230), (240, 220, 200)],
    "stone": [(200, 195, 185), (90, 90, 95), (230, 225, 215)],
}


def color(rng: np.random.Generator, palette: str) -> tuple[int, int, int]:
    base = np.array(_PALETTES[palette][rng.integers(len(_PALETTES[palette]))], dtype=np.int64)
    return tuple(int(v) for v in np.clip(base + rng.integers(-12, 13, size=3), 0, 255))


def _u(rng, lo, hi) -> float:
    return float(np.round(rng.uniform(lo, hi), 3))


def _box(c, s, col) -> Part:
    return Part("box", tuple(float(x) for x in c), tuple(float(x) for x in s), col)


def _legs(w, d, h, t, col, inset=0.03) -> list[Part]:
    out = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            out.append(_box((sx * (w / 2 - inset - t / 2), sy * (d / 2 - inset - t / 2), h / 2), (t, t, h), col))
    return out


def chair(rng) -> Model:
    w, d = _u(rng, 0.42, 0.55), _u(rng, 0.42, 0.55)
    seat_h, back_h = _u(rng, 0.42, 0.48), _u(rng, 0.82, 1.0)
    frame, cushion = color(rng, "wood"), color(rng, "fabric")
    parts = _legs(w, d, seat_h - 0.05, 0.04, frame, inset=0.0)
    parts.append(_box((0, 0, seat_h - 0.025), (w, d, 0.05), cushion))
    parts.append(_box((0, -d / 2 + 0.025, (seat_h + back_h) / 2), (w, 0.05, back_h - seat_h), frame))
    return Model("chair", w, d, back_h, parts)


def table(rng, kind: str = "dining") -> Model:
    if kind == "coffee":
        w, d, h = _u(rng, 0.8, 1.2), _u(rng, 0.45, 0.65), _u(rng, 0.38, 0.48)
    elif kind == "desk":
        w, d, h = _u(rng, 1.0, 1.5), _u(rng, 0.55, 0.75), _u(rng, 0.72, 0.76)
    elif kind == "console":
        w, d, h = _u(rng, 0.8, 1.2), _u(rng, 0.3, 0.4), _u(rng, 0.75, 0.85)
    else:
        w, d, h = _u(rng, 1.1, 1.8), _u(rng, 0.75, 1.0), _u(rng, 0.72, 0.78)
    top, leg = color(rng, "wood"), color(rng, "wood" if rng.random() < 0.7 else "metal")
    parts = _legs(w, d, h - 0.04, 0.05, leg)
    parts.append(_box((0, 0, h - 0.02), (w, d, 0.04), top))
    return Model("table", w, d, h, parts, placement="wall" if kind in ("desk", "console") else "free")


def sofa(rng) -> Model:
    w, d, h = _u(rng, 1.6, 2.3), _u(rng, 0.8, 0.95), _u(rng, 0.78, 0.9)
    seat_h, arm_w, back_d = 0.42, 0.16, 0.2
    fab = color(rng, "fabric")
    cush = tuple(int(min(255, c + 18)) for c in fab)
    parts = [
        _box((0, 0, 0.15), (w, d, 0.3), fab),                                             # base
        _box((0, -d / 2 + back_d / 2, (0.3 + h) / 2), (w, back_d, h - 0.3), fab),        # back
    ]
    for sx in (-1, 1):
        parts.append(_box((sx * (w / 2 - arm_w / 2), back_d / 2, 0.3 + 0.15), (arm_w, d - back_d, 0.3), fab))
    n = 2 if w < 1.9 else 3
    inner = w - 2 * arm_w
    for k in range(n):
        cx = -inner / 2 + inner * (k + 0.5) / n
        parts.append(_box((cx, back_d / 2, 0.3 + (seat_h - 0.3) / 2), (inner / n - 0.01, d - back_d, seat_h - 0.3), cush))
    return Model("sofa", w, d, h, parts, placement="wall")


def bed(rng) -> Model:
    w, d = _u(rng, 1.0, 1.8), _u(rng, 2.0, 2.2)
    head_h = _u(rng, 0.9, 1.2)
    frame, sheet, pillow = color(rng, "wood"), color(rng, "bedding"), color(rng, "white")
    parts = [
        _box((0, 0.025, 0.15), (w, d - 0.05, 0.3), frame),                        # frame
        _box((0, 0.05, 0.3 + 0.12), (w - 0.06, d - 0.12, 0.24), sheet),           # mattress
        _box((0, -d / 2 + 0.025, head_h / 2), (w, 0.05, head_h), frame),          # headboard
    ]
    n = 1 if w < 1.3 else 2
    for k in range(n):
        cx = -w / 2 + w * (k + 0.5) / n
        parts.append(_box((cx, -d / 2 + 0.3, 0.54 + 0.06), (w / n - 0.15, 0.35, 0.12), pillow))   # pillows
    return Model("bed", w, d, head_h, parts, placement="wall")


def cabinet(rng, kind: str = "any") -> Model:
    if kind == "low":
        w, d, h = _u(rng, 1.0, 1.6), _u(rng, 0.4, 0.5), _u(rng, 0.45, 0.6)
    elif kind == "night":
        w, d, h = _u(rng, 0.4, 0.55), _u(rng, 0.35, 0.45), _u(rng, 0.45, 0.6)
    elif kind == "tall":
        w, d, h = _u(rng, 0.8, 1.4), _u(rng, 0.5, 0.6), _u(rng, 1.8, 2.1)
    else:
        w, d, h = _u(rng, 0.5, 1.4), _u(rng, 0.4, 0.6), _u(rng, 0.7, 2.0)
    body, knob = color(rng, "wood" if rng.random() < 0.7 else "white"), color(rng, "metal")
    parts = [_box((0, -0.01, h / 2), (w, d - 0.02, h), body)]
    n = max(1, int(round(w / 0.5)))
    for k in range(n):
        cx = -w / 2 + w * (k + 0.5) / n
        door = tuple(int(max(0, c - 20)) for c in body)
        parts.append(_box((cx, d / 2 - 0.01, h / 2), (w / n - 0.02, 0.02, h - 0.04), door))           # doors
        parts.append(_box((cx + (w / n) * 0.3, d / 2 - 0.005, h * 0.55), (0.02, 0.01, 0.08), knob))  # handles
    return Model("cabinet", w, d, h, parts, placement="wall")


def plant(rng) -> Model:
    r_pot, h_pot = _u(rng, 0.12, 0.2), _u(rng, 0.25, 0.45)
    r_leaf = _u(rng, 0.25, 0.4)
    parts = [Part("cylinder", (0.0, 0.0, h_pot / 2), (2 * r_pot, 2 * r_pot, h_pot), color(rng, "pot"))]
    parts.append(Part("cylinder", (0.0, 0.0, h_pot + 0.1), (0.04, 0.04, 0.2), color(rng, "wood")))       # stem
    parts.append(Part("sphere", (0.0, 0.0, h_pot + 0.2 + r_leaf * 0.9), (2 * r_leaf, 2 * r_leaf, 1.8 * r_leaf),
                      color(rng, "leaf")))
    size = 2 * max(r_pot, r_leaf)
    return Model("plant", size, size, h_pot + 0.2 + 1.8 * r_leaf, parts, placement="free")


def sink(rng, kind: str = "pedestal") -> Model:
    ceramic, metal = color(rng, "white"), color(rng, "metal")
    if kind == "counter":     # a basin and tap standing on a counter top
        w, d = _u(rng, 0.45, 0.6), _u(rng, 0.38, 0.45)
        parts = [
            _box((0, 0, 0.06), (w, d, 0.12), ceramic),
            _box((0, 0.03, 0.121), (w - 0.08, d - 0.14, 0.002), color(rng, "stone")),            # basin
            Part("cylinder", (0.0, -d / 2 + 0.05, 0.2), (0.03, 0.03, 0.16), metal),              # tap
        ]
        return Model("sink", w, d, 0.28, parts, placement="on")
    w, d = _u(rng, 0.45, 0.6), _u(rng, 0.4, 0.5)
    parts = [
        Part("cylinder", (0.0, -0.05, 0.4), (0.16, 0.16, 0.8), ceramic),                          # pedestal
        _box((0, 0, 0.88), (w, d, 0.16), ceramic),
        _box((0, 0.03, 0.961), (w - 0.08, d - 0.14, 0.002), color(rng, "stone")),
        Part("cylinder", (0.0, -d / 2 + 0.05, 1.04), (0.03, 0.03, 0.16), metal),
    ]
    return Model("sink", w, d, 1.12, parts, placement="wall")


def toilet(rng) -> Model:
    w, d = _u(rng, 0.38, 0.45), _u(rng, 0.65, 0.75)
    c = color(rng, "white")
    parts = [
        Part("cylinder", (0.0, 0.08, 0.2), (0.3, 0.3, 0.4), c),                     # base and bowl
        _box((0, 0.08, 0.42), (w - 0.02, 0.42, 0.04), c),                            # seat
        _box((0, -d / 2 + 0.1, 0.6), (w, 0.2, 0.4), c),                              # tank
        _box((0, -d / 2 + 0.15, 0.2), (0.2, 0.3, 0.4), c),                           # trap
    ]
    return Model("toilet", w, d, 0.8, parts, placement="wall")


def tv_monitor(rng, kind: str = "stand") -> Model:
    if kind == "monitor":
        w, h = _u(rng, 0.5, 0.7), _u(rng, 0.3, 0.42)
    else:
        w, h = _u(rng, 0.8, 1.3), _u(rng, 0.48, 0.75)
    frame, screen = color(rng, "dark"), (10, 10, 12)
    foot = 0.08
    parts = [
        _box((0, 0, 0.01), (0.3 * w, 0.2, 0.02), frame),                              # foot
        _box((0, -0.03, foot / 2 + 0.01), (0.05, 0.04, foot), frame),                 # neck
        _box((0, -0.03, foot + h / 2), (w, 0.05, h), frame),                          # body
        _box((0, -0.004, foot + h / 2), (w - 0.04, 0.002, h - 0.04), screen),         # screen (front)
    ]
    return Model("tv_monitor", w, 0.2, foot + h, parts, placement="on")


def bathtub(rng) -> Model:
    w, d, h = _u(rng, 1.5, 1.7), _u(rng, 0.7, 0.8), _u(rng, 0.5, 0.6)
    c, t = color(rng, "white"), 0.08
    parts = [
        _box((0, 0, 0.05), (w, d, 0.1), c),                                           # bottom
        _box((0, -d / 2 + t / 2, h / 2), (w, t, h), c),
        _box((0, d / 2 - t / 2, h / 2), (w, t, h), c),
        _box((-w / 2 + t / 2, 0, h / 2), (t, d - 2 * t, h), c),
        _box((w / 2 - t / 2, 0, h / 2), (t, d - 2 * t, h), c),
    ]
    return Model("bathtub", w, d, h, parts, placement="wall")


def counter(rng, width: float | None = None) -> Model:
    w = width if width is not None else _u(rng, 1.2, 2.6)
    d, h = 0.6, _u(rng, 0.88, 0.92)
    base, top = color(rng, "white" if rng.random() < 0.5 else "wood"), color(rng, "stone")
    parts = [_box((0, -0.02, (h - 0.04) / 2), (w, d - 0.04, h - 0.04), base), _box((0, 0, h - 0.02), (w, d, 0.04), top)]
    n = max(1, int(w / 0.6))
    for k in range(n):
        cx = -w / 2 + w * (k + 0.5) / n
        parts.append(_box((cx, d / 2 - 0.03, (h - 0.04) / 2), (w / n - 0.02, 0.02, h - 0.12), tuple(int(max(0, x - 25)) for x in base)))
    return Model("counter", w, d, h, parts, placement="wall")


BUILDERS = {
    "chair": chair, "table": table, "sofa": sofa, "bed": bed, "cabinet": cabinet, "plant": plant,
    "sink": sink, "toilet": toilet, "tv_monitor": tv_monitor, "bathtub": bathtub, "counter": counter,
}

# What each Matterport3D region kind holds: (builder, kind, min count, max count, probability).
# Supported items ("on") name what they stand on after a '@'.
ROOM_CONTENTS = {
    "l": [("sofa", None, 1, 2, 1.0), ("cabinet", "low", 1, 1, 1.0), ("tv_monitor", "stand@cabinet", 1, 1, 0.9),
          ("table", "coffee", 1, 1, 0.9), ("chair", None, 0, 2, 0.7), ("plant", None, 1, 2, 0.9)],
    "f": [("sofa", None, 1, 1, 1.0), ("cabinet", "low", 1, 1, 1.0), ("tv_monitor", "stand@cabinet", 1, 1, 1.0),
          ("chair", None, 0, 2, 0.6), ("plant", None, 0, 1, 0.6), ("table", "coffee", 0, 1, 0.5)],
    "k": [("counter", None, 1, 2, 1.0), ("sink", "counter@counter", 1, 1, 1.0), ("cabinet", "tall", 0, 1, 0.7),
          ("table", "dining", 0, 1, 0.5), ("chair", "around", 0, 2, 0.5), ("plant", None, 0, 1, 0.4)],
    "d": [("table", "dining", 1, 1, 1.0), ("chair", "around", 2, 6, 1.0), ("cabinet", "low", 0, 1, 0.6),
          ("plant", None, 0, 1, 0.6)],
    "b": [("bed", None, 1, 1, 1.0), ("cabinet", "night", 1, 2, 0.9), ("cabinet", "tall", 0, 1, 0.6),
          ("tv_monitor", "stand@cabinet", 0, 1, 0.3), ("chair", None, 0, 1, 0.4), ("plant", None, 0, 1, 0.4)],
    "a": [("toilet", None, 1, 1, 1.0), ("sink", "pedestal", 1, 1, 1.0), ("bathtub", None, 1, 1, 0.7),
          ("cabinet", "night", 0, 1, 0.4), ("plant", None, 0, 1, 0.3)],
    "o": [("table", "desk", 1, 1, 1.0), ("tv_monitor", "monitor@table", 1, 1, 1.0), ("chair", None, 1, 2, 1.0),
          ("cabinet", "any", 1, 2, 0.9), ("sofa", None, 0, 1, 0.3), ("plant", None, 0, 1, 0.6)],
    "h": [("cabinet", "night", 0, 1, 0.4), ("plant", None, 0, 2, 0.6), ("table", "console", 0, 1, 0.4)],
}
