"""Instructions for procedural houses, as a person would give them, and a word tokenizer.

An R2R-style instruction walks the reference path: the room it starts in, the turns (from the
simulator headings of consecutive edges), the doors and rooms it passes, the landmarks seen on the
way (objects within 2.5 m in the line of sight, named by class), and the goal by its room and the
nearest object there. Wording varies by template; every noun names a room or an object the views
show, so the instruction can only be grounded by looking.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .. import geometry
from ..categories import CLASS_NAMES, EMPTY, OBJECT_CLASSES
from ..labels import SceneGrid
from ..scene.scan import Scan

ROOM_WORDS = {
    "a": "bathroom", "b": "bedroom", "c": "closet", "d": "dining room", "e": "entryway", "f": "family room",
    "h": "hallway", "k": "kitchen", "l": "living room", "o": "office", "s": "staircase", "t": "toilet", "z": "room",
}
CLIMB = 0.5            # an edge rising or falling more than this (metres) is on the stairs (ver_sim/graph.py: shape_stats)
OBJECT_WORDS = {n: n.replace("_", " ") for n in CLASS_NAMES}
OBJECT_WORDS.update({"tv_monitor": "tv", "counter": "kitchen counter", "cabinet": "cabinet"})


def room_word(label: str) -> str:
    return ROOM_WORDS.get(label, "room")


# --------------------------------------------------------------------------------------------
# What a viewpoint sees


def line_of_sight(grid: SceneGrid, a: np.ndarray, b: np.ndarray, box: np.ndarray | None = None) -> bool:
    """True if the segment a -> b crosses no occupied voxel before entering `box` (grown by 10 cm)."""
    n = max(2, int(np.linalg.norm(b - a) / (grid.res / 2)))
    pts = a[None] + np.linspace(0, 1, n)[1:, None] * (b - a)[None]
    if box is not None:
        inside = geometry.points_in_boxes(pts, box[None], margin=0.1)[:, 0]
        if inside.any():
            pts = pts[: int(np.argmax(inside))]
    return bool((grid.lookup(pts) == EMPTY).all())


def visible_objects(scan: Scan, grid: SceneGrid, position: np.ndarray, max_dist: float = 3.0) -> list[int]:
    """Object indices (of the 11 object classes) whose box comes within `max_dist` of the camera
    and whose nearest box point or centre is in its line of sight."""
    out = []
    for o in scan.objects:
        if o.class_id not in OBJECT_CLASSES:
            continue
        c = o.box[:3]
        corners = geometry.box_corners(o.box[None])[0]
        near = np.clip(position, corners.min(0), corners.max(0))
        if np.linalg.norm(near - position) > max_dist:
            continue
        if line_of_sight(grid, position, c, o.box) or line_of_sight(grid, position, near, o.box):
            out.append(o.index)
    return out


# --------------------------------------------------------------------------------------------
# Composition


@dataclass
class PathFacts:
    rooms: list[str]                       # room word at each viewpoint
    turns: list[str]                       # at each inner viewpoint: straight | left | right | around
    first_turn: str                        # from the start heading to the first edge
    landmarks: list[str | None]            # an object seen near each viewpoint (after the start)
    goal_object: str | None
    climbs: list[int] | None = None        # each edge: +1 up a flight of stairs, -1 down, 0 level (None: all level)


def _turn(delta: float) -> str:
    d = float(geometry.wrap_angle(delta))
    if abs(d) < np.deg2rad(35):
        return "straight"
    if abs(d) > np.deg2rad(135):
        return "around"
    return "right" if d > 0 else "left"


def path_facts(scan: Scan, grid: SceneGrid, path: list[str], heading: float) -> PathFacts:
    pos = [scan.viewpoint_position(v) for v in path]
    rooms = []
    for p in pos:
        r = scan.region_of(p)
        rooms.append(room_word(scan.regions[r].label) if r >= 0 else "hallway")
    heads = [float(geometry.direction_to_heading(b - a)) for a, b in zip(pos[:-1], pos[1:])]
    turns = [_turn(h1 - h0) for h0, h1 in zip(heads[:-1], heads[1:])]
    first = _turn(heads[0] - heading) if heads else "straight"
    used: set[int] = set()
    landmarks = []
    for p in pos[1:]:
        seen = [i for i in visible_objects(scan, grid, p, 2.5) if i not in used]
        seen.sort(key=lambda i: np.linalg.norm(scan.objects[i].box[:3] - p))
        if seen:
            used.add(seen[0])
            landmarks.append(OBJECT_WORDS[CLASS_NAMES[scan.objects[seen[0]].class_id]])
        else:
            landmarks.append(None)
    goal_seen = visible_objects(scan, grid, pos[-1], 3.0)
    goal_seen.sort(key=lambda i: np.linalg.norm(scan.objects[i].box[:3] - pos[-1]))
    goal_obj = OBJECT_WORDS[CLASS_NAMES[scan.objects[goal_seen[0]].class_id]] if goal_seen else None
    dz = [float(b[2] - a[2]) for a, b in zip(pos[:-1], pos[1:])]
    climbs = [int(np.sign(d)) if abs(d) > CLIMB else 0 for d in dz]
    return PathFacts(rooms, turns, first, landmarks, goal_obj, climbs if any(climbs) else None)


_START = {
    "straight": ["Walk forward", "Go straight ahead", "Head forward", "Move ahead"],
    "left": ["Turn left", "Make a left", "Go left", "Turn to your left"],
    "right": ["Turn right", "Make a right", "Go right", "Turn to your right"],
    "around": ["Turn around", "Turn around behind you", "Face the other way"],
}
_TURN = {
    "left": ["turn left", "make a left turn", "go left", "bear left"],
    "right": ["turn right", "make a right turn", "go right", "bear right"],
    "around": ["turn around", "double back"],
}
_ENTER = ["walk into the {r}", "enter the {r}", "go into the {r}", "continue into the {r}", "step into the {r}"]
_EXIT = ["leave the {r}", "exit the {r}", "walk out of the {r}", "go out of the {r}"]
_UP = ["go up the stairs", "walk up the stairs", "climb the stairs", "take the stairs up"]
_DOWN = ["go down the stairs", "walk down the stairs", "take the stairs down", "head downstairs"]
_PASS = ["pass the {o}", "walk past the {o}", "go by the {o}", "continue past the {o}"]
_STOP = ["stop next to the {o} in the {r}.", "wait by the {o} in the {r}.", "stop near the {o} in the {r}.",
         "stop in the {r} beside the {o}."]
_STOP_NO_OBJECT = ["stop in the {r}.", "wait in the {r}.", "stop once you are inside the {r}."]


def compose(facts: PathFacts, rng: np.random.Generator) -> str:
    pick = lambda xs: xs[int(rng.integers(len(xs)))]          # noqa: E731
    start_room = facts.rooms[0]
    clauses = [pick(_START[facts.first_turn]) + (f" in the {start_room}" if rng.random() < 0.5 else "")]
    prev_room = start_room
    for k in range(1, len(facts.rooms)):
        room = facts.rooms[k]
        climb = facts.climbs[k - 1] if facts.climbs else 0
        if climb:                              # on the stairs: one clause a flight, up or down
            if k == 1 or facts.climbs[k - 2] != climb:
                clauses.append(pick(_UP if climb > 0 else _DOWN))
            prev_room = room
            continue
        if room != prev_room:
            if rng.random() < 0.5:
                clauses.append(pick(_EXIT).format(r=prev_room))
            clauses.append(pick(_ENTER).format(r=room))
            prev_room = room
        elif facts.landmarks[k - 1] and rng.random() < 0.7 and k < len(facts.rooms) - 1:
            clauses.append(pick(_PASS).format(o=facts.landmarks[k - 1]))
        if k - 1 < len(facts.turns) and facts.turns[k - 1] != "straight":
            clauses.append(pick(_TURN[facts.turns[k - 1]]))
    if facts.goal_object:
        end = pick(_STOP).format(o=facts.goal_object, r=facts.rooms[-1])
    else:
        end = pick(_STOP_NO_OBJECT).format(r=facts.rooms[-1])
    clauses.append(("and " if rng.random() < 0.6 else "then ") + end)
    text = ", ".join(clauses[:-1]) + " " + clauses[-1] if len(clauses) > 1 else clauses[0]
    sentences = re.sub(r"\s+", " ", text).strip()
    return sentences[0].upper() + sentences[1:]


_VERBS = ["Go to the {r} and touch the {o}", "Find the {o} in the {r}", "Walk to the {r} and look at the {o}",
          "Go to the {o} in the {r}", "Bring me to the {o} in the {r}", "In the {r}, go to the {o}"]
_RELATION = [" next to the {l}", " near the {l}", " by the {l}", ""]


def compose_reverie(room: str, obj: str, landmark: str | None, rng: np.random.Generator) -> str:
    pick = lambda xs: xs[int(rng.integers(len(xs)))]          # noqa: E731
    s = pick(_VERBS).format(r=room, o=obj)
    if landmark and landmark != obj:
        s += pick(_RELATION).format(l=landmark)
    return s + "."


# --------------------------------------------------------------------------------------------
# Tokens

_TOKEN = re.compile(r"[a-z]+|[0-9]+|[^\sa-z0-9]")
PAD, UNK = "<pad>", "<unk>"


def tokenize(text: str) -> list[str]:
    """Lower-case words, numbers and single punctuation marks."""
    return _TOKEN.findall(text.lower())


class Vocab:
    """A word vocabulary: index 0 = <pad>, 1 = <unk>; words a vocabulary lacks map to <unk>."""

    def __init__(self, words: list[str]):
        self.words = [PAD, UNK] + [w for w in words if w not in (PAD, UNK)]
        self.index = {w: i for i, w in enumerate(self.words)}

    @classmethod
    def build(cls, texts, min_count: int = 1) -> "Vocab":
        from collections import Counter

        c = Counter(t for s in texts for t in tokenize(s))
        return cls(sorted(w for w, n in c.items() if n >= min_count))

    @classmethod
    def load(cls, path) -> "Vocab":
        from pathlib import Path

        words = Path(path).read_text().split("\n")
        return cls([w for w in words if w])

    def save(self, path) -> None:
        from ..io import atomic_write_text

        atomic_write_text(path, "\n".join(self.words) + "\n")

    def encode(self, text: str, max_len: int) -> np.ndarray:
        if not text.strip():
            raise ValueError("an instruction must not be empty")
        ids = [self.index.get(t, 1) for t in tokenize(text)][:max_len]
        out = np.zeros(max_len, dtype=np.int64)
        out[: len(ids)] = ids
        return out

    def __len__(self) -> int:
        return len(self.words)
