"""How far do the procedural R2R instructions determine their goal? The success ceiling of an ideal follower
(diagnostics/instruction_ceiling.py prints it).

The instruction generator (ver_sim/episodes/instructions.py) says the first turn, the rooms entered,
the turns that are not straight, some objects passed, and the goal's nearest object and room. It does
not say how far to walk, and a turn names a 90-degree sector in which two or three edges can lie. For
every instruction `parse` reads those mentions back from the text and `ceiling` lists the goals an
ideal follower could not tell apart from the true one: every viewpoint v of the house whose shortest
path from the start fits the generator's rule for R2R paths (4-7 viewpoints, 5-20 m) and whose facts,
computed exactly as the generator computes them (the same rooms, turns, landmarks and goal object, from
the same start heading), could have produced the same text (`consistent`). An agent that knows every room and
object perfectly and picks among those goals at random succeeds (ends within 3 m of the goal) with probability
(consistent goals within 3 m) / (consistent goals): the mean of that is the ceiling, an
upper bound for an agent without a better prior than the path rule. The reference path is always
consistent (`ceiling` checks it: a parser that misreads the text stops with the instruction).
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .. import geometry
from ..categories import CLASS_NAMES
from ..labels import LabelMaker
from ..scene.scan import Scan
from . import load_split
from .instructions import (_ENTER, _EXIT, _PASS, _START, _STOP, _STOP_NO_OBJECT, _TURN, OBJECT_WORDS, _turn, room_word,
                           visible_objects)

SUCCESS_M = 3.0


def _pattern(template: str) -> re.Pattern:
    body = re.escape(template.lower().rstrip(".")).replace(r"\{r\}", "(?P<r>.+)").replace(r"\{o\}", "(?P<o>.+)")
    return re.compile("^" + body + "$")


STARTS = [(k, _pattern(t)) for k, ts in _START.items() for t in ts]
EVENTS = ([("enter", _pattern(t)) for t in _ENTER] + [("exit", _pattern(t)) for t in _EXIT]
          + [("pass", _pattern(t)) for t in _PASS] + [("turn:" + k, _pattern(t)) for k, ts in _TURN.items() for t in ts])
STOPS = [_pattern(t) for t in _STOP + _STOP_NO_OBJECT]


def parse(text: str) -> tuple[str, list[tuple[str, str]], str | None, str]:
    """An instruction -> (first turn, events [(kind, word)] in order without the exits, goal object or
    None, goal room). Raises ValueError on a sentence the templates cannot make."""
    s = text.lower().strip()
    m = re.search(r"(?:^|,? )(?:and|then) ((?:stop|wait) .*)$", s)
    if not m:
        raise ValueError(f"no stop clause in {text!r}")
    head, stop = s[: m.start()], m.group(1).rstrip(".")
    clauses = head.split(", ") if head else []
    if not clauses:
        raise ValueError(f"no start clause in {text!r}")
    first = clauses[0]
    first = re.sub(r" in the .+$", "", first)
    start = next((k for k, p in STARTS if p.match(first)), None)
    if start is None:
        raise ValueError(f"start clause {clauses[0]!r} of {text!r}")
    events = []
    for c in clauses[1:]:
        kind, mm = next(((k, m) for k, p in EVENTS if (m := p.match(c))), (None, None))
        if mm is None:
            raise ValueError(f"clause {c!r} of {text!r}")
        if kind == "exit":
            continue
        word = mm.groupdict().get("r") or mm.groupdict().get("o") or kind.split(":")[1]
        events.append((kind.split(":")[0], word))
    for p in STOPS:
        mm = p.match(stop)
        if mm:
            return start, events, mm.groupdict().get("o"), mm.group("r")
    raise ValueError(f"stop clause {stop!r} of {text!r}")


def first_turn(text: str) -> str:
    """The first turn an instruction names (straight, left, right or around), from its first clause alone
    (so a shortened instruction, as diagnostics/probe_first_step.py --first-clause-only makes, reads too)."""
    try:
        return parse(text)[0]
    except ValueError:
        first = re.sub(r" in the .+$", "", text.lower().strip().split(", ")[0].rstrip("."))
        start = next((k for k, p in STARTS if p.match(first)), None)
        if start is None:
            raise ValueError(f"no start clause in {text!r}") from None
        return start


class House:
    """One scan's viewpoints with the generator's per-viewpoint facts cached."""

    def __init__(self, data: Path, scan_id: str):
        self.scan = Scan.load(data, scan_id)
        grid = LabelMaker(self.scan, cache_dir=data / "cache").grid
        self.g = self.scan.graph
        self.pos, self.room, self.near, self.goal_obj = {}, {}, {}, {}
        for v in self.g.viewpoints:
            p = self.scan.viewpoint_position(v)
            self.pos[v] = p
            r = self.scan.region_of(p)
            self.room[v] = room_word(self.scan.regions[r].label) if r >= 0 else "hallway"
            dist = lambda i: np.linalg.norm(self.scan.objects[i].box[:3] - p)   # noqa: E731
            self.near[v] = sorted(visible_objects(self.scan, grid, p, 2.5), key=dist)
            seen = sorted(visible_objects(self.scan, grid, p, 3.0), key=dist)
            self.goal_obj[v] = self.word(seen[0]) if seen else None

    def word(self, i: int) -> str:
        return OBJECT_WORDS[CLASS_NAMES[self.scan.objects[i].class_id]]

    def facts(self, path: list[str], heading: float):
        """The generator's path_facts from the cached visibility (same rules, same order)."""
        pos = [self.pos[v] for v in path]
        heads = [float(geometry.direction_to_heading(b - a)) for a, b in zip(pos[:-1], pos[1:])]
        turns = [_turn(h1 - h0) for h0, h1 in zip(heads[:-1], heads[1:])]
        used, marks = set(), []
        for v in path[1:]:
            seen = [i for i in self.near[v] if i not in used]
            if seen:
                used.add(seen[0])
                marks.append(self.word(seen[0]))
            else:
                marks.append(None)
        return [self.room[v] for v in path], turns, _turn(heads[0] - heading), marks, self.goal_obj[path[-1]]

    def candidates(self, start: str) -> list[list[str]]:
        """Shortest paths from start that the R2R sampler could have drawn (episodes/generate.py)."""
        out = []
        for v in self.g.viewpoints:
            if v == start:
                continue
            sp = self.g.shortest_path(start, v)
            if 4 <= len(sp) <= 7 and 5.0 <= self.g.distance(start, v) <= 20.0:
                out.append(sp)
        return out


def consistent(facts, first: str, events: list, goal_obj: str | None, goal_room: str, rooms_known: bool = True) -> bool:
    """Could the generator's `compose` have written these mentions for a path with these facts? With
    rooms_known=False a follower sees where rooms change but not their names (any room fits a name)."""
    rooms, turns, first_turn, marks, gobj = facts
    if first_turn != first or gobj != goal_obj or (rooms_known and rooms[-1] != goal_room):
        return False
    i, prev = 0, rooms[0]
    for k in range(1, len(rooms)):
        if rooms[k] != prev:                                        # a room change is always said
            if i >= len(events) or events[i][0] != "enter" or (rooms_known and events[i][1] != rooms[k]):
                return False
            i, prev = i + 1, rooms[k]
        elif marks[k - 1] and k < len(rooms) - 1 and i < len(events) and events[i] == ("pass", marks[k - 1]):
            i += 1                                                  # a landmark is said 70% of the time
        if k - 1 < len(turns) and turns[k - 1] != "straight":      # a turn that is not straight is always said
            if i >= len(events) or events[i] != ("turn", turns[k - 1]):
                return False
            i += 1
    return i == len(events)


def ceiling(data, split: str = "val_unseen", scans: str | None = None) -> dict:
    """The ceiling of the R2R episodes of `split` (of the comma-separated `scans` only, if given) of the benchmark
    `data`, with the share of goals determined, the consistent goals per instruction, and how far the first turn
    alone names the first edge."""
    data = Path(data)
    eps = load_split(data, "r2r", split)
    if scans:
        keep = set(scans.split(","))
        eps = [e for e in eps if e.scan in keep]
    if not eps:
        raise SystemExit(f"no R2R episodes in {data} split {split!r}" + (f" for scans {scans}" if scans else ""))
    houses: dict[str, House] = {}
    ceil, ceil_nr, n_goals, unique, first_unique, sector_alone = [], [], [], 0, 0, 0
    for e in eps:
        h = houses.get(e.scan) or houses.setdefault(e.scan, House(data, e.scan))
        first, events, gobj, groom = parse(e.instruction)
        cands = h.candidates(e.path[0])
        facts = [h.facts(p, e.heading) for p in cands]
        ok = [p for p, f in zip(cands, facts) if consistent(f, first, events, gobj, groom)]
        if e.path not in ok:
            raise SystemExit(f"{e.scan} {e.instr_id}: the reference path does not fit its own instruction "
                             f"{e.instruction!r} (parsed: {first}, {events}, {gobj}, {groom}): the parser is wrong")
        near = [p for p in ok if h.g.distance(p[-1], e.goal) <= SUCCESS_M]
        ceil.append(len(near) / len(ok))
        ok_nr = [p for p, f in zip(cands, facts) if consistent(f, first, events, gobj, groom, rooms_known=False)]
        ceil_nr.append(sum(h.g.distance(p[-1], e.goal) <= SUCCESS_M for p in ok_nr) / len(ok_nr))
        n_goals.append(len(ok))
        unique += len(near) == len(ok)
        # the first step alone: do the paths of the rule whose first turn is the instruction's share their first edge
        firsts = {p[1] for p, f in zip(cands, facts) if f[2] == first}
        first_unique += len(firsts) == 1
        # and among all of the start's edges, without the rule: is the reference's edge alone in that sector
        start = h.pos[e.path[0]]
        in_sector = [nb for nb in h.g.graph.neighbors(e.path[0])
                     if _turn(float(geometry.direction_to_heading(h.pos[nb] - start)) - e.heading) == first]
        sector_alone += in_sector == [e.path[1]]
    out = {"data": str(data), "split": split, "instructions": len(eps), "scans": len(houses),
           "ceiling_sr": 100 * float(np.mean(ceil)), "ceiling_sr_room_names_unknown": 100 * float(np.mean(ceil_nr)),
           "determined": 100 * unique / len(eps),
           "consistent_goals_mean": float(np.mean(n_goals)), "consistent_goals_median": float(np.median(n_goals)),
           "first_step_determined_by_turn": 100 * first_unique / len(eps),
           "first_edge_alone_in_its_sector": 100 * sector_alone / len(eps)}
    return out
