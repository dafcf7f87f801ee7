"""Matterport3D-shaped procedural houses (`--shape mp3d`): one to three storeys joined by straight stairs.

Today's houses (layout.py) are one floor of 3 to 8 rooms; a Matterport3D scan has a hundred-odd viewpoints, about 23
regions and, in two scans of three, more than one storey (the graphs' shape, a row of docs/results/simulator.md).
A house of this module:

- **Storeys.** One to three, with the real scans' shares (one storey in a third of them, three in a third:
  `STOREYS_P`, drawn once a house); floor to floor is the ceiling height plus a 0.2 m slab. Each storey is its own
  guillotine split (layout.py) of the same footprint into 6 to 16 rooms (`ROOMS_MEDIAN` times a house's lognormal
  size, for the real counts' long tail; 8 to 40 a house); a corner room of the ground floor is dropped in most
  houses (the footprint is then not one rectangle) and an upper room stands only over ground-floor rooms.
- **Stairs.** A flight joins storey k to k + 1 inside a stairs room (region label `s`) of 2.4 m by 1.5 m + the run +
  1.5 m at the south end of a strip along the west or east side; the same room on storey k + 1 has a floor over its
  top landing only (the stairwell is open above the run and the bottom landing). The treads (mpcat40 `stairs`) are
  solid boxes of rise at most 0.19 m and going 0.26 m. Its door on storey k faces the bottom landing; on k + 1 the top
  landing. Flight 0-1 is in the west strip, 1-2 in the east one; a two-storey house has a second flight in the east
  strip in `SECOND_FLIGHT_P` of houses.
- **Viewpoints.** Each storey's graph is made as a one-floor house's (procedural.storey_graph, the Poisson radius
  `SPACING`, edges up to `LONGEST`); `ON_RUN` viewpoints on the run, offset to either side of its centre line, each
  join the next `JOIN` along it, and the landings' viewpoints the nearest `JOIN - 1` of them.

Everything is written in the release's formats (procedural.to_formats): one `L` line a storey, regions with their
level and floor height, the treads as an object with segments. The statistics this gives beside the real graphs'
are a row of docs/results/simulator.md (`make_scenes.py --shape mp3d`, then `diagnostics/graph_stats.py --compare`).
"""
from __future__ import annotations

import string
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .layout import WALL_T, Opening, Plan, Room, _add_doors, _add_windows, _labels, _split, _walls, shift, structure
from .primitives import Part
from .procedural import PlacedObject, ProceduralHouse, _furnish, storey_graph
from .viewpoints import MAP_RES, Maps, _connected, _Retry, pass_through

STOREYS_P = (0.33, 0.35, 0.32)      # 1, 2, 3 storeys: 67% of the real scans span > 2.5 m of height, 32% > 5 m
SECOND_FLIGHT_P = 0.7               # a two-storey house with a second stair
ROOMS_PER_STOREY = (6, 16)          # the range a storey, with 8 at least and MAX_ROOMS at most in a house
ROOMS_MEDIAN, SIZE_SIGMA = 9.5, 0.35  # a storey's rooms: ROOMS_MEDIAN times a house's lognormal size, +-1.5
MAX_ROOMS = 40
ROOM_AREA = (18.0, 28.0)            # m2 a room, for the footprint
STRIP = 2.4                         # the stairs strip's width (wall centre to wall centre)
LANDING = 1.5
GOING, MAX_RISE = 0.26, 0.19
SLAB = 0.2
SPACING = (1.7,)                    # the Poisson radius of every storey's viewpoints
LONGEST = 4.0                       # the longest edge (Matterport3D: 15% of edges are longer than 3.5 m, 1% than 4.9 m)
ON_RUN = 4                          # viewpoints on a flight's run
JOIN = 3                            # each joined to the next JOIN along it; the landings' to the nearest JOIN - 1
UPPER_LABELS = {"l": "f", "k": "b", "d": "o"}   # an upper storey's largest rooms: a family room, bedrooms, an office


@dataclass
class Flight:
    """A straight flight from storey `level` up to `level` + 1, rising towards +y in the stairs room (x0, y0)-(x1, y1)."""

    level: int
    x0: float
    y0: float
    x1: float
    y1: float
    z0: float
    pitch: float                    # floor to floor
    treads: int

    @property
    def run(self) -> tuple[float, float]:
        return self.y0 + LANDING, self.y0 + LANDING + self.treads * GOING

    def tread_top(self, y: float) -> float:
        """The height of the stair's surface at `y` (the floor below the run, the upper floor after it)."""
        a, _ = self.run
        k = np.clip(np.floor((y - a) / GOING) + 1, 0, self.treads)
        return self.z0 + k * self.pitch / self.treads


def _random_id(rng, n: int, alphabet: str) -> str:
    return "".join(alphabet[k] for k in rng.integers(len(alphabet), size=n))


def _supported(r: tuple, below: list[tuple]) -> bool:
    """Whether the rectangle `r` lies within the union of the rectangles `below` (tested on a 0.1 m grid)."""
    xs = np.arange(r[0] + 0.05, r[2], 0.1)
    ys = np.arange(r[1] + 0.05, r[3], 0.1)
    px, py = np.meshgrid(xs, ys, indexing="ij")
    inside = np.zeros(px.shape, bool)
    for b in below:
        inside |= (px > b[0] - 1e-6) & (px < b[2] + 1e-6) & (py > b[1] - 1e-6) & (py < b[3] + 1e-6)
    return bool(inside.all())


def _storey_rooms(rng, w: float, d: float, strips: dict[str, int | None], n: int, k: int,
                  ground: list[tuple] | None, length: float) -> tuple[list[tuple], list[str], dict[str, int]]:
    """The room rectangles and labels of storey k (footprint origin at 0), and the index of each strip's stairs room
    where a flight of this storey lands or starts in it."""
    rects, labels, stairs = [], [], {}
    lo, hi = 0.0, w
    for side, flight_level in strips.items():
        x0 = 0.0 if side == "west" else w - STRIP
        if side == "west":
            lo = STRIP
        else:
            hi = w - STRIP
        if flight_level is not None and k in (flight_level, flight_level + 1):
            stairs[side] = len(rects)
            labels.append("s")
        else:
            labels.append("h")
        rects.append((x0, 0.0, x0 + STRIP, length))
        rects.append((x0, length, x0 + STRIP, d))
        labels.append("h")
    rest = _split(rng, [(lo, 0.0, hi, d)], n - len(rects))
    rest_labels = _labels(rng, rest)
    if k > 0:
        rest_labels = [UPPER_LABELS.get(c, c) for c in rest_labels]
    rest_labels = [c if c != "z" else "bcot"[int(rng.integers(4))] for c in rest_labels]
    if ground is None and len(rest) > 3 and rng.random() < 0.75:       # a corner room dropped: an L or a U footprint
        def corner(r, c) -> bool:
            south, north, west, east = r[1] <= 1e-6, r[3] >= d - 1e-6, r[0] <= lo + 1e-6, r[2] >= hi - 1e-6
            beside_stairs = south and (west and "west" in strips or east and "east" in strips)
            return (south or north) and (west or east) and c not in "lk" and not beside_stairs
        corners = [i for i, (r, c) in enumerate(zip(rest, rest_labels)) if corner(r, c)]
        if corners:
            drop = corners[int(rng.integers(len(corners)))]
            rest, rest_labels = rest[:drop] + rest[drop + 1:], rest_labels[:drop] + rest_labels[drop + 1:]
    if ground is not None:
        keep = [i for i, r in enumerate(rest) if _supported(r, ground)]
        rest, rest_labels = [rest[i] for i in keep], [rest_labels[i] for i in keep]
    return rects + rest, labels + rest_labels, stairs


def _stairs_door(walls, room: int, flight: Flight, upper: bool, inner: float) -> None:
    """The stairs room's one door: on the strip's inner wall beside the bottom landing (storey k), on the wall to the
    hallway beyond the top landing (storey k + 1)."""
    if upper:
        wall = next(w for w in walls if w.axis == "x" and abs(w.coord - flight.y1) < 1e-6 and room in (w.room, w.other))
        mid = (flight.x0 + flight.x1) / 2
    else:
        wall = next(w for w in walls if w.axis == "y" and abs(w.coord - inner) < 1e-6 and room in (w.room, w.other)
                    and w.a <= flight.y0 + 0.2 and w.b >= flight.y0 + LANDING - 0.2)
        mid = flight.y0 + LANDING / 2
    wall.openings.append(Opening(round(mid - 0.45, 2), round(mid + 0.45, 2), 0.0, 2.1, "door"))


def _lifted(parts: list[Part], z: float) -> list[Part]:
    return [Part(p.kind, (p.centre[0], p.centre[1], p.centre[2] + z), p.size, p.color, p.yaw) for p in parts]


def _treads(rng, f: Flight, region: int):
    from .furniture import color

    col = color(rng, "wood")
    a, _ = f.run
    rise = f.pitch / f.treads
    cx, w = (f.x0 + f.x1) / 2, f.x1 - f.x0 - WALL_T
    parts = [Part("box", (cx, a + (i + 0.5) * GOING, (i + 1) * rise / 2), (w, GOING, (i + 1) * rise), col)
             for i in range(f.treads)]
    return "stairs", region, _lifted(parts, f.z0)


def _stairwell(parts_of, f: Flight, lower: int, upper: int, height: float):
    """Storey k's stairs room open above (its ceiling over the top landing only, its walls carried up through the
    slab), storey k + 1's floored over the top landing only."""
    _, b = f.run
    cx, ln = (f.x0 + f.x1) / 2, f.y1 - b
    out = []
    for cat, region, parts in parts_of:
        if cat == "ceiling" and region == lower:
            parts = [Part("box", (cx, (b + f.y1) / 2, height + 0.05), (f.x1 - f.x0, ln, 0.1), parts[0].color)]
        elif cat == "floor" and region == upper:
            parts = [Part("box", (cx, (b + f.y1) / 2, -0.05), (f.x1 - f.x0, ln, 0.1), parts[0].color)]
        out.append((cat, region, parts))
    return out


def generate_storeyed_house(seed: int, index: int = 0, max_tries: int = 40, storeys: int | None = None,
                            rooms: tuple[int, int] = ROOMS_PER_STOREY):
    """The `index`-th Matterport3D-shaped house of `seed`: deterministic (a ProceduralHouse, procedural.py).
    `storeys` (1-3) fixes the number of storeys (drawn with STOREYS_P otherwise) and `rooms` the range of rooms a
    storey (with 8 at least in a house where it is the default): the tests' small three-storey house."""
    rng = np.random.default_rng([seed, index, 3])
    scan = _random_id(rng, 11, string.ascii_letters + string.digits)
    last = ""
    n_storeys = int(rng.choice(3, p=STOREYS_P)) + 1      # once: retries do not bias the shares
    if storeys is not None:
        if storeys not in (1, 2, 3):
            raise ValueError(f"storeys: 1, 2 or 3, not {storeys}")
        n_storeys = storeys
    size = float(rng.lognormal(0.0, SIZE_SIGMA))       # a house's size, once: the real counts' long right tail
    for _ in range(max_tries):
        counts = [int(np.clip(np.round(ROOMS_MEDIAN * size + rng.uniform(-1.5, 1.5)), *rooms)) for _ in range(n_storeys)]
        while sum(counts) > MAX_ROOMS:
            counts[int(np.argmax(counts))] -= 1
        if rooms == ROOMS_PER_STOREY:
            counts[0] = max(counts[0], 8 - sum(counts[1:]))
        height = float(np.round(rng.uniform(2.6, 3.0), 2))
        pitch = height + SLAB
        treads = int(np.ceil(pitch / MAX_RISE))
        length = 2 * LANDING + treads * GOING
        strips: dict[str, int | None] = {}
        if n_storeys > 1:
            strips["west"] = 0
        if n_storeys == 3:
            strips["east"] = 1
        elif n_storeys == 2 and rng.random() < SECOND_FLIGHT_P:
            strips["east"] = 0
        area = max(counts) * rng.uniform(*ROOM_AREA) * np.sqrt(size)      # larger houses, larger rooms
        aspect = rng.uniform(1.0, 1.6)
        w = float(np.round(max(np.sqrt(area * aspect), 2 * STRIP + 2 * 2.4 + 1), 1))
        d = float(np.round(max(area / w, length + 2.4), 1))
        origin = np.round(rng.uniform(-8, 8, size=2), 2)
        try:
            house = _build(rng, n_storeys, counts, height, pitch, treads, length, strips, w, d, origin)
        except _Retry as e:
            last = str(e)
            continue
        rooms, walls, objects, xy, z, floor_z, vrooms, unob, vis = house
        n = len(xy)
        positions = np.concatenate([xy, z[:, None]], axis=1)
        ids = [_random_id(rng, 32, "0123456789abcdef") for _ in range(n)]
        yaws = rng.uniform(-np.pi, np.pi, size=n)
        plan = Plan(rooms, walls, height, origin)
        objs = [PlacedObject(c, r, parts, yaw) for c, r, parts, yaw in objects]
        return ProceduralHouse(scan, plan, objs, ids, positions, vrooms, unob, vis, yaws, floor_z)
    raise RuntimeError(f"Matterport3D-shaped house (seed {seed}, index {index}): no valid house in {max_tries} tries ({last})")


def _build(rng, n_storeys, counts, height, pitch, treads, length, strips, w, d, origin):
    rooms: list[Room] = []
    walls = []
    objects = []                                   # (category, region, parts, yaw), world frame
    xy, z, floor_z, vrooms, blocks = [], [], [], [], []   # viewpoints; blocks: (unobstructed, visible) of each storey
    flights: dict[tuple[str, int], Flight] = {}
    stairs_rooms: dict[tuple[str, int], int] = {}   # (strip, storey) -> global room index
    ground = None
    cam_z = float(np.round(rng.uniform(1.42, 1.5), 3))
    for k in range(n_storeys):
        z0 = k * pitch
        rects, labels, stairs = _storey_rooms(rng, w, d, strips, counts[k], k, ground, length)
        if k == 0:
            ground = rects
        local = [Room(i, lab, *r) for i, (lab, r) in enumerate(zip(labels, rects))]
        lw = _walls(local, w, d)
        _add_doors(rng, local, lw, exclude=frozenset(stairs.values()), start=int(np.argmax([r.area if r.label not in "sh" else 0 for r in local])))
        for side, i in stairs.items():
            lvl = strips[side]
            x0 = 0.0 if side == "west" else w - STRIP
            f = Flight(lvl, x0, 0.0, x0 + STRIP, length, lvl * pitch, pitch, treads)
            _stairs_door(lw, i, f, upper=k == lvl + 1, inner=f.x1 if side == "west" else f.x0)
        reached = _door_tree(local, lw)
        if len(reached) < len(local):
            raise _Retry(f"storey {k}: rooms not all joined by doors")
        _add_windows(rng, local, lw)
        shift(local, lw, origin)
        plan = Plan(local, lw, height, origin)
        parts_of = structure(rng, plan)
        local_flights = {}
        for side, i in stairs.items():
            lvl = strips[side]
            x0 = origin[0] + (0.0 if side == "west" else w - STRIP)
            f = Flight(lvl, x0, origin[1], x0 + STRIP, origin[1] + length, lvl * pitch, pitch, treads)
            local_flights[side] = (f, i)
            if k == lvl:
                flights[(side, lvl)] = f
                parts_of.append(_treads(rng, Flight(lvl, f.x0, f.y0, f.x1, f.y1, 0.0, pitch, treads), i))
                parts_of = _stairwell(parts_of, f, i, -1, height)
                parts_of += _shaft(lw, i, height, pitch)
            else:
                parts_of = _stairwell(parts_of, f, -1, i, height)
        placed = [PlacedObject(c, r, parts) for c, r, parts in parts_of]
        placed += _furnish(rng, plan)
        maps = Maps(plan, placed, cam_z)
        for side, (f, i) in local_flights.items():
            if k == f.level + 1:                    # the stairwell: no floor above the bottom landing and the run
                _carve(maps, f.x0, f.y0, f.x1, f.run[1])
        sxy, srooms, su, sv = storey_graph(rng, plan, maps, SPACING, (1, 10_000), LONGEST)
        base = len(rooms)
        for r in local:
            r.index += base
            r.level, r.z0 = k, z0
        for wl in lw:
            wl.room += base
            wl.other = wl.other + base if wl.other >= 0 else -1
        for side, i in stairs.items():
            stairs_rooms[(side, k)] = i + base
        rooms += local
        walls += lw
        for o in placed:
            objects.append((o.category, o.region + base, _lifted(o.parts, z0), o.yaw))
        srooms = [r + base if r >= 0 else _nearest_room(local, p) for r, p in zip(srooms, sxy)]
        xy += list(sxy)
        z += list(z0 + cam_z + np.round(rng.uniform(-0.01, 0.01, size=len(sxy)), 3))
        floor_z += [z0] * len(sxy)
        vrooms += srooms
        blocks.append((su, sv))
    n = len(xy)
    unob, vis = np.zeros((n, n), bool), np.zeros((n, n), bool)
    at = 0
    for su, sv in blocks:
        m = len(su)
        unob[at:at + m, at:at + m], vis[at:at + m, at:at + m] = su, sv
        at += m
    xy, z = list(xy), list(z)
    for (side, lvl), f in flights.items():          # the flights' viewpoints, joined to the landings'
        lo_room, hi_room = stairs_rooms[(side, lvl)], stairs_rooms[(side, lvl + 1)]
        a, b = f.run
        cx = (f.x0 + f.x1) / 2
        below = [i for i, r in enumerate(vrooms) if r == lo_room]           # the landings' viewpoints
        above = [i for i, r in enumerate(vrooms) if r == hi_room]
        if not below or not above:
            raise _Retry("a stair landing has no viewpoint")
        chain = []
        for j in range(ON_RUN):
            y = a + (j + 0.5) * (b - a) / ON_RUN
            x = cx + (0.35 if j % 2 else -0.35) + float(rng.uniform(-0.05, 0.05))
            xy.append(np.array([x, y]))
            z.append(f.tread_top(y) + cam_z)
            floor_z.append(f.tread_top(y))
            vrooms.append(lo_room)
            chain.append(len(xy) - 1)
        unob, vis = _grow(unob, len(xy)), _grow(vis, len(xy))
        pos = np.concatenate([np.array(xy), np.array(z)[:, None]], axis=1)
        pairs = [(p, q) for i, p in enumerate(chain) for q in chain[i + 1:i + 1 + JOIN]]
        pairs += [(p, q) for p in below for q in chain[:JOIN - 1]] + [(p, q) for p in above for q in chain[1 - JOIN:]]
        for p, q in pairs:
            if np.linalg.norm(pos[p] - pos[q]) <= LONGEST:
                unob[p, q] = unob[q, p] = vis[p, q] = vis[q, p] = True
    xy, z = np.array(xy), np.array(z)
    pos = np.concatenate([xy, z[:, None]], axis=1)
    unob = unob & ~pass_through(pos, unob)
    if not _connected(unob):
        raise _Retry("the storeys' graphs are not joined")
    return rooms, walls, objects, xy, z, np.array(floor_z), vrooms, unob, vis


def _shaft(walls, room: int, height: float, pitch: float):
    """The stairs room's walls carried up through the slab (from the ceiling to the next floor)."""
    out = []
    for wl in walls:
        if room in (wl.room, wl.other):
            u0, u1 = wl.a - WALL_T / 2, wl.b + WALL_T / 2
            cu, lu, zc, hz = (u0 + u1) / 2, u1 - u0, (height + pitch) / 2, pitch - height
            box = (Part("box", (cu, wl.coord, zc), (lu, WALL_T, hz), (235, 235, 230)) if wl.axis == "x"
                   else Part("box", (wl.coord, cu, zc), (WALL_T, lu, hz), (235, 235, 230)))
            out.append(("wall", wl.room, [box]))
    return out


def _door_tree(rooms: list[Room], walls) -> set[int]:
    """The rooms reached through doors from room 0."""
    adj = {r.index: set() for r in rooms}
    for wl in walls:
        if wl.other >= 0 and any(o.kind == "door" for o in wl.openings):
            adj[wl.room].add(wl.other)
            adj[wl.other].add(wl.room)
    seen, stack = {0}, [0]
    while stack:
        for j in adj[stack.pop()] - seen:
            seen.add(j)
            stack.append(j)
    return seen


def _carve(maps: Maps, x0, y0, x1, y1) -> None:
    """No floor over the rectangle: the agent's free space loses it."""
    i0, j0 = np.floor((np.array([x0, y0]) - maps.lo) / MAP_RES).astype(int)
    i1, j1 = np.ceil((np.array([x1, y1]) - maps.lo) / MAP_RES).astype(int)
    maps.free[max(i0, 0):i1, max(j0, 0):j1] = False
    maps.clearance = ndimage.distance_transform_edt(maps.free) * MAP_RES


def _nearest_room(rooms: list[Room], p) -> int:
    return min(rooms, key=lambda r: np.hypot(*(np.clip(p, [r.x0, r.y0], [r.x1, r.y1]) - p))).index


def _nearest(xy, vrooms, room: int, at) -> int | None:
    cand = [i for i, r in enumerate(vrooms) if r == room]
    if not cand:
        return None
    return min(cand, key=lambda i: float(np.hypot(*(np.asarray(xy[i]) - at))))


def _grow(m: np.ndarray, n: int) -> np.ndarray:
    out = np.zeros((n, n), bool)
    out[:len(m), :len(m)] = m
    return out
