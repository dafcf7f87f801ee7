"""ver_sim.results.departure (diagnostics/nav_errors.py): the class of an episode's first departure from its
reference path."""
import numpy as np
import pytest

from ver_sim.results import CLASSES, departure


class _Graph:
    """Positions only (departure reads nothing else). Heading 0 faces +y, positive headings turn to +x (right)."""
    P = {"A": (0, 0), "B": (0, 1.5), "C": (0, 3), "D": (1.5, 3),          # the reference: straight, straight, right
         "B2": (0.3, 1.5), "L": (-1.5, 0),                               # from A: straight (B's sector), left
         "C2": (0.4, 3), "W": (-1.5, 1.5),                               # from B: straight (C's sector), left
         "D2": (1.5, 2.6), "N": (0, 4.5), "E": (3, 3)}                   # from C: right (D's sector), straight

    def position(self, v):
        return np.array([*self.P[v], 0.0])

    def distance(self, a, b):                      # every pair joined: the straight line
        return float(np.linalg.norm(self.position(a) - self.position(b)))


PATH = ["A", "B", "C", "D"]


@pytest.mark.parametrize("walk, cls", [
    (["A", "B", "C", "D"], 0),
    (["A", "B"], 1),
    (["A"], 1),
    (["A", "B", "C", "D", "E"], 2),
    (["A", "B2", "B"], 3),
    (["A", "L"], 4),
    (["A", "B", "C2", "C"], 5),
    (["A", "B", "W"], 6),
    (["A", "B", "C", "D2", "D"], 7),
    (["A", "B", "C", "N"], 8),
])
def test_each_departure_falls_in_its_class(walk, cls):
    assert departure(_Graph(), PATH, 0.0, walk)[0] == CLASSES[cls]


def test_the_start_heading_sets_the_first_sector():
    # facing +x (heading pi/2), B lies to the left: a pick of L (behind) is another sector, B2 the same as B
    assert departure(_Graph(), PATH, np.pi / 2, ["A", "B2"])[0] == CLASSES[3]
    assert departure(_Graph(), PATH, np.pi / 2, ["A", "L"])[0] == CLASSES[4]


def test_the_detour_of_a_pick_is_its_extra_walk_to_the_goal():
    g = _Graph()
    assert departure(g, PATH, 0.0, ["A", "B"])[1] is None                      # a stop: no pick
    # C2 lies off the line from B to D: its detour is |BC2| + |C2D| - |BD|
    want = g.distance("B", "C2") + g.distance("C2", "D") - g.distance("B", "D")
    assert departure(g, PATH, 0.0, ["A", "B", "C2"])[1] == pytest.approx(want)
    # L, left of the start: 1.5 m out, then 4.24 m to D, against the 3.35 m from A
    assert departure(g, PATH, 0.0, ["A", "L"])[1] == pytest.approx(1.5 + np.hypot(3, 3) - np.hypot(1.5, 3))



def test_a_walk_from_elsewhere_is_an_error():
    with pytest.raises(ValueError, match="starts at"):
        departure(_Graph(), PATH, 0.0, ["B", "C"])
