"""The navigation graph, on the real Matterport3D graphs and R2R paths of shared/data/mp3d."""
import json

import numpy as np
import pytest

from ver_sim.graph import NavGraph


@pytest.fixture(scope="module")
def real(mp3d_sample):
    episodes = json.loads((mp3d_sample / "r2r" / "R2R_train_subset.json").read_text())
    graphs = {s: NavGraph.from_file(mp3d_sample / "connectivity" / f"{s}_connectivity.json", s)
              for s in {e["scan"] for e in episodes}}
    return episodes, graphs


def test_every_real_r2r_distance_is_the_sum_of_its_edges(real):
    episodes, graphs = real
    assert len(episodes) == 93
    for e in episodes:
        assert abs(graphs[e["scan"]].path_length(e["path"]) - e["distance"]) < 0.01, e["path_id"]


def test_real_paths_are_at_least_as_long_as_the_shortest(real):
    episodes, graphs = real
    for e in episodes:
        g = graphs[e["scan"]]
        assert g.distance(e["path"][0], e["path"][-1]) <= e["distance"] + 0.01


def test_real_graphs_are_connected_with_degree_near_4(real):
    _, graphs = real
    for g in graphs.values():
        assert g.is_connected()
        assert 3.0 < g.mean_degree() < 5.0


def test_neighbours_carry_simulator_relative_heading(real):
    _, graphs = real
    g = graphs["GdvgFV5R1Z5"]
    v = g.viewpoints[0]
    for nb in g.neighbours(v, heading=0.0):
        d = nb.position - g.position(v)
        # heading 0 faces +y and turns right: the neighbour's direction is (sin h, cos h)
        assert np.allclose([np.sin(nb.rel_heading), np.cos(nb.rel_heading)], d[:2] / np.linalg.norm(d[:2]), atol=1e-9)
        assert np.isclose(nb.distance, g.graph.edges[v, nb.viewpoint]["weight"])


def test_excluded_viewpoints_are_not_nodes(mp3d_sample, tmp_path):
    d = json.loads((mp3d_sample / "connectivity" / "GdvgFV5R1Z5_connectivity.json").read_text())
    d[0]["included"] = False
    p = tmp_path / "x_connectivity.json"
    p.write_text(json.dumps(d))
    g = NavGraph.from_file(p)
    assert d[0]["image_id"] not in g and len(g.viewpoints) == len(d) - 1


def test_path_along_no_edge_is_an_error(real):
    _, graphs = real
    g = graphs["GdvgFV5R1Z5"]
    a = g.viewpoints[0]
    far = next(v for v in g.viewpoints if v != a and not g.graph.has_edge(a, v))
    with pytest.raises(ValueError, match="not joined by an edge"):
        g.path_length([a, far])
