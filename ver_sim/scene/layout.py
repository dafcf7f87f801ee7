"""Floor plans of the procedural houses: rooms, walls with door and window openings, floors, ceilings.

A single-floor rectangular footprint is split recursively (guillotine cuts) into 3 to 8 rectangular
rooms of Matterport3D region kinds. Adjacent rooms are joined by doors (a spanning tree from the
living room plus a few extra); exterior walls get windows. Walls are 0.1 m thick, centred on the
room boundaries, and carry their openings as gaps (a door frame or a window stands in each gap).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .furniture import color
from .primitives import Part

WALL_T = 0.1
DOOR_W, DOOR_H = 0.9, 2.1
MIN_ROOM = 2.4


@dataclass
class Room:
    index: int
    label: str                 # Matterport3D region label (one character)
    x0: float
    y0: float
    x1: float
    y1: float
    level: int = 0             # the storey (Matterport3D-shaped houses, scene/storeys.py)
    z0: float = 0.0            # its floor's height

    @property
    def size(self) -> tuple[float, float]:
        return self.x1 - self.x0, self.y1 - self.y0

    @property
    def area(self) -> float:
        return (self.x1 - self.x0) * (self.y1 - self.y0)

    @property
    def centre(self) -> np.ndarray:
        return np.array([(self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2])


@dataclass
class Opening:
    u0: float
    u1: float
    z0: float
    z1: float
    kind: str                  # "door" | "window"


@dataclass
class Wall:
    axis: str                  # "x": runs along x at y = coord; "y": runs along y at x = coord
    coord: float
    a: float
    b: float
    room: int                  # the room it belongs to
    other: int                 # the room on the other side, -1 = outside
    openings: list[Opening] = field(default_factory=list)

    def point(self, u: float, v: float = 0.0) -> np.ndarray:
        """World xy of the point at u along the wall and v across it."""
        return np.array([u, self.coord + v]) if self.axis == "x" else np.array([self.coord + v, u])


@dataclass
class Plan:
    rooms: list[Room]
    walls: list[Wall]
    height: float              # floor-to-ceiling
    origin: np.ndarray         # world xy of the footprint corner

    def doors(self) -> list[tuple[Wall, Opening]]:
        return [(w, o) for w in self.walls for o in w.openings if o.kind == "door"]


def _split(rng, rooms: list[tuple[float, float, float, float]], n: int):
    while len(rooms) < n:
        order = sorted(range(len(rooms)), key=lambda i: -(rooms[i][2] - rooms[i][0]) * (rooms[i][3] - rooms[i][1]))
        for i in order:
            x0, y0, x1, y1 = rooms[i]
            w, d = x1 - x0, y1 - y0
            along_x = w >= d if abs(w - d) > 0.5 else rng.random() < 0.5
            span = w if along_x else d
            if span < 2 * MIN_ROOM:
                along_x = not along_x
                span = w if along_x else d
                if span < 2 * MIN_ROOM:
                    continue
            lo, hi = max(MIN_ROOM, 0.35 * span), min(span - MIN_ROOM, 0.65 * span)
            cut = float(np.round(rng.uniform(lo, hi), 1))
            if along_x:
                rooms[i:i + 1] = [(x0, y0, x0 + cut, y1), (x0 + cut, y0, x1, y1)]
            else:
                rooms[i:i + 1] = [(x0, y0, x1, y0 + cut), (x0, y0 + cut, x1, y1)]
            break
        else:
            return rooms
    return rooms


def _labels(rng, rooms: list[tuple]) -> list[str]:
    areas = [(r[2] - r[0]) * (r[3] - r[1]) for r in rooms]
    order = list(np.argsort(areas)[::-1])
    labels = [""] * len(rooms)
    # narrow rooms become hallways
    for i, r in enumerate(rooms):
        w, d = r[2] - r[0], r[3] - r[1]
        if min(w, d) < 2.7 and max(w, d) / min(w, d) > 1.9 and len(rooms) >= 5:
            labels[i] = "h"
    wanted = ["l", "k", "a", "b", "d", "b", "o", "f"]
    free = [i for i in order if not labels[i]]
    # the bathroom takes the smallest room, the living room the largest
    if free:
        labels[free[0]] = "l"
        free = free[1:]
    if len(free) >= 2:
        labels[free[-1]] = "a"
        free = free[:-1]
        wanted.remove("a")
    for i, lab in zip(free, wanted[1:]):
        labels[i] = lab
    for i in range(len(labels)):
        if not labels[i]:
            labels[i] = "z"
    return labels


def _overlap(a0, a1, b0, b1) -> tuple[float, float]:
    return max(a0, b0), min(a1, b1)


def make_plan(rng: np.random.Generator) -> Plan:
    n = int(rng.integers(3, 9))
    area = max(n * rng.uniform(13.0, 19.0), rng.uniform(80.0, 95.0))  # >= 20 viewpoints at 1.5-1.8 m
    aspect = rng.uniform(1.0, 1.6)
    w = float(np.round(np.sqrt(area * aspect), 1))
    d = float(np.round(area / w, 1))
    if d < MIN_ROOM * 1.0:
        d = MIN_ROOM
    rects = _split(rng, [(0.0, 0.0, w, d)], n)
    labels = _labels(rng, rects)
    rooms = [Room(i, lab, *r) for i, (lab, r) in enumerate(zip(labels, rects))]
    walls = _walls(rooms, w, d)
    _add_doors(rng, rooms, walls)
    _add_windows(rng, rooms, walls)
    height = float(np.round(rng.uniform(2.6, 3.0), 2))
    origin = np.round(rng.uniform(-8, 8, size=2), 2)
    shift(rooms, walls, origin)
    return Plan(rooms, walls, height, origin)


def shift(rooms: list[Room], walls: list[Wall], origin: np.ndarray) -> None:
    """Move rooms and walls (with their openings) by `origin` (xy), in place."""
    for r in rooms:
        r.x0, r.x1, r.y0, r.y1 = r.x0 + origin[0], r.x1 + origin[0], r.y0 + origin[1], r.y1 + origin[1]
    for wl in walls:
        off_u, off_c = (origin[0], origin[1]) if wl.axis == "x" else (origin[1], origin[0])
        wl.coord += off_c
        wl.a += off_u
        wl.b += off_u
        for o in wl.openings:
            o.u0 += off_u
            o.u1 += off_u


def _walls(rooms: list[Room], w: float, d: float) -> list[Wall]:
    eps = 1e-6
    walls: list[Wall] = []
    for r in rooms:
        sides = [("x", r.y0, r.x0, r.x1), ("x", r.y1, r.x0, r.x1), ("y", r.x0, r.y0, r.y1), ("y", r.x1, r.y0, r.y1)]
        for axis, c, a, b in sides:
            shared = []
            for q in rooms:
                if q.index == r.index:
                    continue
                if axis == "x":
                    if abs(q.y0 - c) < eps or abs(q.y1 - c) < eps:
                        lo, hi = _overlap(a, b, q.x0, q.x1)
                        if hi - lo > eps and not (abs(q.y0 - r.y0) < eps and abs(q.y1 - r.y1) < eps):
                            shared.append((lo, hi, q.index))
                else:
                    if abs(q.x0 - c) < eps or abs(q.x1 - c) < eps:
                        lo, hi = _overlap(a, b, q.y0, q.y1)
                        if hi - lo > eps and not (abs(q.x0 - r.x0) < eps and abs(q.x1 - r.x1) < eps):
                            shared.append((lo, hi, q.index))
            shared.sort()
            u = a
            for lo, hi, qi in shared:
                if lo - u > eps:
                    walls.append(Wall(axis, c, u, lo, r.index, -1))
                if r.index < qi:           # a shared wall belongs to the room with the lower index
                    walls.append(Wall(axis, c, lo, hi, r.index, qi))
                u = hi
            if b - u > eps:
                walls.append(Wall(axis, c, u, b, r.index, -1))
    return walls


def _add_doors(rng, rooms: list[Room], walls: list[Wall], exclude: frozenset = frozenset(), start: int | None = None) -> None:
    """A random spanning tree of doors grown from the living room (a bathroom is a leaf where it
    can be), then a few extra doors between rooms that are not bathrooms. Rooms in `exclude` get none
    (the stairs rooms of scene/storeys.py, whose doors face their landings)."""
    cand = [w for w in walls if w.other >= 0 and w.b - w.a >= DOOR_W + 0.85 and not {w.room, w.other} & exclude]
    if start is None:
        start = next((r.index for r in rooms if r.label == "l"), 0)
    seen, chosen = {start}, []
    while True:
        cut = [w for w in cand if (w.room in seen) != (w.other in seen)]
        if not cut:
            break
        inner = lambda w: w.room if w.room in seen else w.other  # noqa: E731
        pref = [w for w in cut if rooms[inner(w)].label != "a"]
        pick = (pref or cut)[int(rng.integers(len(pref or cut)))]
        chosen.append(pick)
        seen.update((pick.room, pick.other))
    for w in cand:
        if w not in chosen and rooms[w.room].label != "a" and rooms[w.other].label != "a" and rng.random() < 0.3:
            chosen.append(w)
    for w in chosen:
        u0 = float(np.floor(rng.uniform(w.a + 0.4, w.b - 0.4 - DOOR_W) * 100) / 100)
        w.openings.append(Opening(u0, u0 + DOOR_W, 0.0, DOOR_H, "door"))


def _add_windows(rng, rooms: list[Room], walls: list[Wall]) -> None:
    for r in rooms:
        ext = [w for w in walls if w.room == r.index and w.other < 0 and w.b - w.a >= 1.6]
        if not ext or r.label == "h" and rng.random() < 0.5:
            continue
        rng.shuffle(ext)
        for w in ext[: 1 + int(rng.random() < 0.4)]:
            width = float(np.floor(rng.uniform(0.8, min(1.6, w.b - w.a - 0.8)) * 100) / 100)
            u0 = float(np.floor(rng.uniform(w.a + 0.4, w.b - 0.4 - width) * 100) / 100)
            z0 = 1.2 if r.label == "a" else 0.9
            w.openings.append(Opening(u0, u0 + width, z0, 2.1, "window"))


# --------------------------------------------------------------------------------------------
# Geometry of the structure: each entry is (category, region, parts in world coordinates)


def _wall_box(w: Wall, u0: float, u1: float, z0: float, z1: float, col) -> Part:
    cu, lu = (u0 + u1) / 2, u1 - u0
    if w.axis == "x":
        return Part("box", (cu, w.coord, (z0 + z1) / 2), (lu, WALL_T, z1 - z0), col)
    return Part("box", (w.coord, cu, (z0 + z1) / 2), (WALL_T, lu, z1 - z0), col)


def structure(rng, plan: Plan) -> list[tuple[str, int, list[Part]]]:
    out = []
    h = plan.height
    wall_cols = {r.index: color(rng, "white") for r in plan.rooms}
    floor_cols = {r.index: color(rng, "wood" if r.label not in "ak" else "stone") for r in plan.rooms}
    for r in plan.rooms:
        cx, cy = r.centre
        out.append(("floor", r.index, [Part("box", (cx, cy, -0.05), (r.x1 - r.x0, r.y1 - r.y0, 0.1), floor_cols[r.index])]))
        out.append(("ceiling", r.index, [Part("box", (cx, cy, h + 0.05), (r.x1 - r.x0, r.y1 - r.y0, 0.1), (245, 245, 245))]))
    for w in plan.walls:
        col = wall_cols[w.room]
        parts, u = [], w.a - WALL_T / 2
        for o in sorted(w.openings, key=lambda o: o.u0):
            if o.u0 > u:
                parts.append(_wall_box(w, u, o.u0, 0.0, h, col))
            if o.z0 > 0:
                parts.append(_wall_box(w, o.u0, o.u1, 0.0, o.z0, col))
            parts.append(_wall_box(w, o.u0, o.u1, o.z1, h, col))
            u = o.u1
        end = w.b + WALL_T / 2
        if end > u:
            parts.append(_wall_box(w, u, end, 0.0, h, col))
        out.append(("wall", w.room, parts))
        for o in w.openings:
            out.append((o.kind, w.room, _opening_parts(rng, w, o)))
    return out


def _opening_parts(rng, w: Wall, o: Opening) -> list[Part]:
    f = 0.05
    t = WALL_T + 0.02
    if o.kind == "door":
        col = color(rng, "wood")
        return [
            _wall_box_t(w, o.u0, o.u0 + f, 0.0, o.z1, col, t),
            _wall_box_t(w, o.u1 - f, o.u1, 0.0, o.z1, col, t),
            _wall_box_t(w, o.u0 + f, o.u1 - f, o.z1 - f, o.z1, col, t),
        ]
    col, glass = color(rng, "white"), (170, 200, 225)
    return [
        _wall_box_t(w, o.u0, o.u0 + f, o.z0, o.z1, col, t),
        _wall_box_t(w, o.u1 - f, o.u1, o.z0, o.z1, col, t),
        _wall_box_t(w, o.u0 + f, o.u1 - f, o.z0, o.z0 + f, col, t),
        _wall_box_t(w, o.u0 + f, o.u1 - f, o.z1 - f, o.z1, col, t),
        _wall_box_t(w, o.u0 + f, o.u1 - f, o.z0 + f, o.z1 - f, glass, 0.02),
    ]


def _wall_box_t(w: Wall, u0, u1, z0, z1, col, t) -> Part:
    cu, lu = (u0 + u1) / 2, u1 - u0
    if w.axis == "x":
        return Part("box", (cu, w.coord, (z0 + z1) / 2), (lu, t, z1 - z0), col)
    return Part("box", (w.coord, cu, (z0 + z1) / 2), (t, lu, z1 - z0), col)
