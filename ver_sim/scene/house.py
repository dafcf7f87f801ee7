"""The Matterport3D `.house` file (ASCII 1.1): read and write.

Field order per niessner/Matterport `data_organization.md` and `mpview/mp.cpp` (see
`reference/sim_render.md` §3.3). Sections come in the order H, L, R, P (portal), S, V, P (panorama),
I, C, O, E. Indices are 0-based, -1 = none; category names use '#' for spaces. Image (I) lines are
kept verbatim (we neither use nor synthesise camera images). Any other command is an error.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import SceneFormatError

HEADER = "ASCII 1.1"


@dataclass
class Level:
    index: int
    n_regions: int
    label: str
    position: np.ndarray
    bbox: np.ndarray  # [6] xlo ylo zlo xhi yhi zhi


@dataclass
class Region:
    index: int
    level: int
    label: str            # one character, see categories.REGION_LABELS
    position: np.ndarray  # [3]
    bbox: np.ndarray      # [6]
    height: float


@dataclass
class Portal:
    index: int
    region0: int
    region1: int
    label: str
    bbox: np.ndarray      # [6]


@dataclass
class Surface:
    index: int
    region: int
    label: str
    position: np.ndarray
    normal: np.ndarray
    bbox: np.ndarray


@dataclass
class Vertex:
    index: int
    surface: int
    label: str
    position: np.ndarray
    normal: np.ndarray


@dataclass
class Panorama:
    name: str
    index: int
    region: int
    position: np.ndarray


@dataclass
class Category:
    index: int
    mapping_index: int    # the `index` column of category_mapping.tsv (= PLY face category_id)
    mapping_name: str     # '#' already replaced by ' '
    mpcat40_index: int
    mpcat40_name: str


@dataclass
class HouseObject:
    index: int
    region: int
    category: int         # index of a C line, not mpcat40
    centre: np.ndarray    # [3]
    axis0: np.ndarray     # [3]
    axis1: np.ndarray     # [3]
    radii: np.ndarray     # [3] half-extents along axis0, axis1, axis0 x axis1

    @property
    def axes(self) -> np.ndarray:
        """Box axes as rows [3,3]: axis0, axis1, axis0 x axis1."""
        return np.stack([self.axis0, self.axis1, np.cross(self.axis0, self.axis1)])


@dataclass
class Segment:
    index: int
    object: int
    id: int               # the PLY face material_id
    area: float
    position: np.ndarray
    bbox: np.ndarray


@dataclass
class House:
    name: str
    label: str
    bbox: np.ndarray
    levels: list[Level] = field(default_factory=list)
    regions: list[Region] = field(default_factory=list)
    portals: list[Portal] = field(default_factory=list)
    surfaces: list[Surface] = field(default_factory=list)
    vertices: list[Vertex] = field(default_factory=list)
    panoramas: list[Panorama] = field(default_factory=list)
    image_lines: list[str] = field(default_factory=list)
    categories: list[Category] = field(default_factory=list)
    objects: list[HouseObject] = field(default_factory=list)
    segments: list[Segment] = field(default_factory=list)

    def region_polygon(self, region: int) -> np.ndarray:
        """Floor polygon [K, 2] of a region: the V vertices of its surfaces, in file order."""
        sids = {s.index for s in self.surfaces if s.region == region}
        pts = [v.position[:2] for v in self.vertices if v.surface in sids]
        return np.array(pts, dtype=np.float64).reshape(-1, 2)


# --------------------------------------------------------------------------------------------
# Reading

# command -> fields after the command that we read (the trailing zeros may be absent)
_MIN_TOKENS = {"H": 23, "L": 12, "R": 15, "S": 16, "V": 9, "C": 5, "O": 15, "E": 13}


def _name(tok: str) -> str:
    return tok.replace("#", " ")


class _Line:
    def __init__(self, path: Path, lineno: int, tokens: list[str]):
        self.path, self.lineno, self.t = path, lineno, tokens

    def fail(self, what: str, fix: str = "") -> SceneFormatError:
        return SceneFormatError(self.path, f"line {self.lineno} ({self.t[0]})", what, fix)

    def int(self, i: int, name: str) -> int:
        try:
            return int(self.t[i])
        except (ValueError, IndexError):
            raise self.fail(f"field {name} (token {i}) is {self.t[i] if i < len(self.t) else 'missing'!r}, not an integer") from None

    def float(self, i: int, name: str) -> float:
        try:
            v = float(self.t[i])
        except (ValueError, IndexError):
            raise self.fail(f"field {name} (token {i}) is {self.t[i] if i < len(self.t) else 'missing'!r}, not a number") from None
        if not math.isfinite(v):
            raise self.fail(f"field {name} (token {i}) is {self.t[i]!r}: coordinates must be finite")
        return v

    def vec(self, i: int, n: int, name: str) -> np.ndarray:
        return np.array([self.float(i + k, f"{name}[{k}]") for k in range(n)], dtype=np.float64)


def read_house(path: str | Path) -> House:
    """Read a `.house` file; a malformed one raises SceneFormatError naming the line and field."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise SceneFormatError(path, "", "file not found", "point --data at a folder with v1/scans/<scan>/house_segmentations/") from None
    except UnicodeDecodeError as e:
        raise SceneFormatError(path, f"byte {e.start}", "not a text file", "a .house file is ASCII") from None
    lines = text.splitlines()
    if not lines or lines[0].strip() != HEADER:
        first = lines[0].strip()[:40] if lines else ""
        raise SceneFormatError(path, "line 1", f"header is {first!r}, expected {HEADER!r}",
                               "only the Matterport3D ASCII 1.1 format is read")
    house: House | None = None
    for lineno, raw in enumerate(lines[1:], start=2):
        tokens = raw.split()
        if not tokens:
            continue
        cmd = tokens[0]
        ln = _Line(path, lineno, tokens)
        if cmd in _MIN_TOKENS and len(tokens) - 1 < _MIN_TOKENS[cmd]:
            raise ln.fail(f"has {len(tokens) - 1} fields, a {cmd} line has at least {_MIN_TOKENS[cmd]}",
                          "the file may be truncated")
        if cmd != "H" and house is None:
            raise ln.fail("comes before the H line", "the H line must follow the header")
        if cmd == "H":
            house = House(name=_name(tokens[1]), label=_name(tokens[2]), bbox=ln.vec(18, 6, "bbox"))
            counts = [ln.int(i, n) for i, n in zip(range(3, 13), (
                "#images", "#panoramas", "#vertices", "#surfaces", "#segments", "#objects",
                "#categories", "#regions", "#portals", "#levels"))]
            house._counts = counts  # checked at the end
        elif cmd == "L":
            house.levels.append(Level(ln.int(1, "level_index"), ln.int(2, "#regions"), _name(tokens[3]),
                                      ln.vec(4, 3, "position"), ln.vec(7, 6, "bbox")))
        elif cmd == "R":
            house.regions.append(Region(ln.int(1, "region_index"), ln.int(2, "level_index"), tokens[5],
                                        ln.vec(6, 3, "position"), ln.vec(9, 6, "bbox"), ln.float(15, "height")))
        elif cmd == "P" and _is_portal(tokens):
            if len(tokens) < 11:
                raise ln.fail(f"has {len(tokens) - 1} fields, a portal P line has at least 10", "the file may be truncated")
            house.portals.append(Portal(ln.int(1, "portal_index"), ln.int(2, "region0_index"),
                                        ln.int(3, "region1_index"), _name(tokens[4]), ln.vec(5, 6, "bbox")))
        elif cmd == "P":
            if len(tokens) < 8:
                raise ln.fail(f"has {len(tokens) - 1} fields, a panorama P line has at least 7", "the file may be truncated")
            house.panoramas.append(Panorama(tokens[1], ln.int(2, "panorama_index"), ln.int(3, "region_index"),
                                            ln.vec(5, 3, "position")))
        elif cmd == "S":
            house.surfaces.append(Surface(ln.int(1, "surface_index"), ln.int(2, "region_index"), _name(tokens[4]),
                                          ln.vec(5, 3, "position"), ln.vec(8, 3, "normal"), ln.vec(11, 6, "bbox")))
        elif cmd == "V":
            house.vertices.append(Vertex(ln.int(1, "vertex_index"), ln.int(2, "surface_index"), _name(tokens[3]),
                                         ln.vec(4, 3, "position"), ln.vec(7, 3, "normal")))
        elif cmd == "I":
            house.image_lines.append(raw.strip())
        elif cmd == "C":
            house.categories.append(Category(ln.int(1, "category_index"), ln.int(2, "category_mapping_index"),
                                             _name(tokens[3]), ln.int(4, "mpcat40_index"), _name(tokens[5])))
        elif cmd == "O":
            house.objects.append(HouseObject(ln.int(1, "object_index"), ln.int(2, "region_index"),
                                             ln.int(3, "category_index"), ln.vec(4, 3, "position"),
                                             ln.vec(7, 3, "axis0"), ln.vec(10, 3, "axis1"), ln.vec(13, 3, "radius")))
        elif cmd == "E":
            house.segments.append(Segment(ln.int(1, "segment_index"), ln.int(2, "object_index"), ln.int(3, "id"),
                                          ln.float(4, "area"), ln.vec(5, 3, "position"), ln.vec(8, 6, "bbox")))
        else:
            raise ln.fail(f"unknown command {cmd!r}", "a .house 1.1 file has only H L R P S V I C O E lines")
    if house is None:
        raise SceneFormatError(path, "", "no H line", "the file is empty or truncated after its header")
    _check_house(path, house)
    return house


def _is_portal(tokens: list[str]) -> bool:
    """Portal and panorama lines share the letter P. A portal reads `P index region0 region1 label ...`
    (a word in field 4); a panorama reads `P name index region 0 ...` (a number in field 4)."""
    if len(tokens) < 5:
        return False
    try:
        float(tokens[4])
        return False
    except ValueError:
        return True


def _check_house(path: Path, h: House) -> None:
    names = ("#images", "#panoramas", "#vertices", "#surfaces", "#segments", "#objects",
             "#categories", "#regions", "#portals", "#levels")
    have = (len(h.image_lines), len(h.panoramas), len(h.vertices), len(h.surfaces), len(h.segments),
            len(h.objects), len(h.categories), len(h.regions), len(h.portals), len(h.levels))
    for name, want, got in zip(names, h._counts, have):
        if want != got:
            raise SceneFormatError(path, "line 2 (H)", f"{name} says {want} but the file has {got}",
                                   "the file may be truncated")
    del h._counts
    for kind, items in (("region", h.regions), ("object", h.objects), ("category", h.categories),
                        ("segment", h.segments), ("surface", h.surfaces), ("level", h.levels)):
        for i, it in enumerate(items):
            if it.index != i:
                raise SceneFormatError(path, f"{kind} {i}", f"has index {it.index}, expected {i}",
                                       "indices are 0-based and in order")
    for o in h.objects:
        if not -1 <= o.category < len(h.categories):
            raise SceneFormatError(path, f"object {o.index} (O)", f"category_index {o.category} names no C line "
                                   f"(the file has {len(h.categories)})")
        if not -1 <= o.region < len(h.regions):
            raise SceneFormatError(path, f"object {o.index} (O)", f"region_index {o.region} names no R line")
    for s in h.segments:
        if not -1 <= s.object < len(h.objects):
            raise SceneFormatError(path, f"segment {s.index} (E)", f"object_index {s.object} names no O line "
                                   f"(the file has {len(h.objects)})")
    for r in h.regions:
        if not 0 <= r.level < max(1, len(h.levels)):
            raise SceneFormatError(path, f"region {r.index} (R)", f"level_index {r.level} names no L line")


# --------------------------------------------------------------------------------------------
# Writing


def _f(x: float) -> str:
    """Number formatting: %.6g, as C's printf would, with -0 written as 0."""
    s = f"{float(x):.6g}"
    return "0" if s == "-0" else s


def _v(a) -> str:
    return " ".join(_f(x) for x in a)


def _n(s: str) -> str:
    return s.replace(" ", "#") if s else "-"


def format_house(h: House) -> str:
    out = [HEADER]
    out.append(
        f"H {_n(h.name)} {_n(h.label)} {len(h.image_lines)} {len(h.panoramas)} {len(h.vertices)} "
        f"{len(h.surfaces)} {len(h.segments)} {len(h.objects)} {len(h.categories)} {len(h.regions)} "
        f"{len(h.portals)} {len(h.levels)}  0 0 0 0 0  {_v(h.bbox)}  0 0 0 0 0"
    )
    for l in h.levels:
        out.append(f"L {l.index} {l.n_regions} {_n(l.label)}  {_v(l.position)}  {_v(l.bbox)}  0 0 0 0 0")
    for r in h.regions:
        out.append(f"R {r.index} {r.level} 0 0 {r.label}  {_v(r.position)}  {_v(r.bbox)}  {_f(r.height)} 0 0 0 0")
    for p in h.portals:
        out.append(f"P {p.index} {p.region0} {p.region1} {_n(p.label)}  {_v(p.bbox)}  0 0 0 0")
    for s in h.surfaces:
        out.append(f"S {s.index} {s.region} 0 {_n(s.label)}  {_v(s.position)}  {_v(s.normal)}  {_v(s.bbox)}  0 0 0 0 0")
    for v in h.vertices:
        out.append(f"V {v.index} {v.surface} {_n(v.label)}  {_v(v.position)}  {_v(v.normal)}  0 0 0")
    for p in h.panoramas:
        out.append(f"P {p.name} {p.index} {p.region} 0  {_v(p.position)}  0 0 0 0 0")
    out.extend(h.image_lines)
    for c in h.categories:
        out.append(f"C {c.index} {c.mapping_index} {_n(c.mapping_name)} {c.mpcat40_index} {_n(c.mpcat40_name)}  0 0 0 0 0")
    for o in h.objects:
        out.append(f"O {o.index} {o.region} {o.category}  {_v(o.centre)}  {_v(o.axis0)}  {_v(o.axis1)}  "
                   f"{_v(o.radii)}  0 0 0 0 0 0 0 0")
    for s in h.segments:
        out.append(f"E {s.index} {s.object} {s.id} {_f(s.area)}  {_v(s.position)}  {_v(s.bbox)}  0 0 0 0 0")
    return "\n".join(out) + "\n"


def write_house(h: House, path: str | Path) -> None:
    """Write atomically (temporary name, then rename)."""
    from ..io import atomic_write_text

    atomic_write_text(path, format_house(h))
