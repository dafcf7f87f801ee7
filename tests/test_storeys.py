"""Matterport3D-shaped houses (ver_sim/scene/storeys.py) through the readers, the graph, the labels and the renderer:
a small three-storey house generated here, with a flight from the ground floor to the first and one from the first
to the second."""
from __future__ import annotations

import numpy as np
import pytest

from ver_sim.categories import CLASS_ID, IGNORE
from ver_sim.scene.storeys import ON_RUN


@pytest.fixture(scope="module")
def tower(tmp_path_factory):
    from ver_sim.scene.procedural import update_scans_txt, write_house_files
    from ver_sim.scene.scan import Scan
    from ver_sim.scene.storeys import generate_storeyed_house

    h = generate_storeyed_house(0, 1, storeys=3, rooms=(6, 7))
    root = tmp_path_factory.mktemp("tower")
    write_house_files(h, root)
    update_scans_txt(root, [h.scan])
    return h, Scan.load(root, h.scan)


@pytest.fixture(scope="module")
def label_maker(tower):
    from ver_sim.labels import LabelMaker

    return LabelMaker(tower[1])


def _levels(scan) -> np.ndarray:
    """The storey of each viewpoint, from the .house file's levels."""
    z = np.array([scan.graph.position(v)[2] for v in scan.graph.viewpoints])
    floors = np.array([lv.bbox[2] + 0.1 for lv in scan.house.levels])
    return np.searchsorted(floors, z - 0.5) - 1


def test_the_house_file_has_a_level_a_storey_and_the_stairs_as_regions_and_objects(tower):
    h, scan = tower
    levels = scan.house.levels
    assert len(levels) == 3
    floors = [lv.position[2] for lv in levels]
    pitch = h.plan.height + 0.2
    np.testing.assert_allclose(floors, [0.0, pitch, 2 * pitch], atol=1e-6)
    for r in scan.house.regions:                     # each region on its level, from its floor
        assert r.bbox[2] == pytest.approx(floors[r.level])
    assert sum(lv.n_regions for lv in levels) == len(scan.house.regions)
    stairs = [r for r in scan.house.regions if r.label == "s"]
    assert sorted({r.level for r in stairs}) == [0, 1, 2] and len(stairs) == 4     # two flights, two storeys each
    cats = {c.index: c.mapping_name for c in scan.house.categories}
    flights = [o for o in scan.house.objects if cats[o.category] == "stairs"]
    assert len(flights) == 2
    for o in flights:                                 # a flight rises one storey
        assert 2 * o.radii[2] == pytest.approx(pitch, abs=1e-3)


def test_the_graph_climbs_the_stairs_and_only_the_stairs(tower):
    h, scan = tower
    g = scan.graph
    assert g.is_connected()
    lv = _levels(scan)
    assert sorted(set(lv)) == [0, 1, 2]
    ids = list(g.viewpoints)
    ground, top = ids[int(np.flatnonzero(lv == 0)[0])], ids[int(np.flatnonzero(lv == 2)[0])]
    import networkx as nx

    path = nx.shortest_path(g.graph, ground, top, weight="weight")
    z = [g.position(v)[2] for v in path]
    assert z[-1] - z[0] > 2 * h.plan.height
    stairs_regions = {r.index for r in scan.house.regions if r.label == "s"}
    climbs = [(a, b) for a, b in g.graph.edges if abs(g.position(a)[2] - g.position(b)[2]) > 0.5]
    assert len(climbs) >= 2 * (2 * ON_RUN - 1)        # each flight's run and landings, joined to the next along it
    region = {p.name: p.region for p in scan.house.panoramas}
    for a, b in climbs:                               # a climbing edge joins viewpoints of the stairs rooms (P lines)
        assert {region[a], region[b]} <= stairs_regions
    # the connectivity's height is above the viewpoint's own floor or tread: a camera height everywhere
    from ver_sim.scene.connectivity import read_connectivity

    conn = read_connectivity(scan.root / "connectivity" / f"{scan.id}_connectivity.json")
    assert np.all((conn.heights > 1.38) & (conn.heights < 1.53))


def test_a_landing_has_candidates_up_and_down_with_their_elevation(tower):
    _, scan = tower
    g = scan.graph
    up = down = 0
    for v in g.viewpoints:
        z = g.position(v)[2]
        for nb in g.neighbours(v):
            dz = nb.position[2] - z
            if abs(dz) > 0.5:
                assert np.sign(nb.rel_elevation) == np.sign(dz)                   # up the stairs: looking up
                assert nb.distance == pytest.approx(np.linalg.norm(nb.position - g.position(v)))
                up, down = up + (dz > 0), down + (dz < 0)
    assert up == down > 0


def test_the_volume_on_a_flight_holds_the_treads_and_both_storeys(tower, label_maker):
    h, scan = tower
    pitch = h.plan.height + 0.2
    # a viewpoint on a run (its floor a tread, between two storeys): its volume holds treads, floor and ceiling
    on_run = [v for v, f in zip(h.viewpoint_ids, h.floor_z) if 0.01 < f % pitch < pitch - 0.01]
    assert len(on_run) == 2 * ON_RUN
    labels = label_maker.viewpoint(on_run[0])
    occ = next(iter(labels.occupancy.values()))
    assert (occ == IGNORE).any()              # mpcat40 `stairs` is not one of the 16 classes: ignored, as in real scans
    floor_layers = np.flatnonzero((occ == CLASS_ID["floor"]).any(axis=(1, 2)))
    ceiling_layers = np.flatnonzero((occ == CLASS_ID["ceiling"]).any(axis=(1, 2)))
    assert len(floor_layers) and len(ceiling_layers)


def test_an_instruction_up_the_stairs_says_so_and_a_level_one_draws_as_before(tower, label_maker):
    import networkx as nx

    from ver_sim.episodes.instructions import compose, path_facts

    h, scan = tower
    g = scan.graph
    lv = _levels(scan)
    ids = list(g.viewpoints)
    on_floor = {v for v, f in zip(h.viewpoint_ids, h.floor_z) if f % (h.plan.height + 0.2) == 0.0}
    ground = next(v for v, k in zip(ids, lv) if k == 0 and v in on_floor)
    first = next(v for v, k in zip(ids, lv) if k == 1 and v in on_floor)
    facts = path_facts(scan, label_maker.grid, nx.shortest_path(g.graph, ground, first, weight="weight"), 0.0)
    assert facts.climbs and set(facts.climbs) <= {0, 1} and 1 in facts.climbs
    texts = [compose(facts, np.random.default_rng(k)) for k in range(8)]
    assert all(any(w in t for w in ("up the stairs", "climb the stairs", "stairs up")) for t in texts)
    down = path_facts(scan, label_maker.grid, nx.shortest_path(g.graph, first, ground, weight="weight"), 0.0)
    assert -1 in down.climbs and "down" in compose(down, np.random.default_rng(0))
    # a path on one floor has no climbs: its wording draws the generator as the one-floor houses' always did
    floor = g.graph.subgraph([v for v, f in zip(h.viewpoint_ids, h.floor_z) if f == 0.0])
    far = max(nx.node_connected_component(floor, ground), key=lambda v: nx.shortest_path_length(floor, ground, v))
    level = nx.shortest_path(floor, ground, far)
    assert len(level) >= 3 and path_facts(scan, label_maker.grid, level, 0.0).climbs is None


def test_a_view_up_the_stairwell_is_closed(tower):
    from ver_sim.render import CameraRig, Renderer

    _, scan = tower
    g = scan.graph
    stairs_regions = {r.index for r in scan.house.regions if r.label == "s"}
    region = {p.name: p.region for p in scan.house.panoramas}
    vid = next(v for v in g.viewpoints if region[v] in stairs_regions)
    r = Renderer(scan, CameraRig(width=48, height=36, vfov=60.0))
    try:
        o = r.render(vid)
    finally:
        r.close()
    assert (o["depth"] > 0).all() and (o["instance"] >= 0).all()    # no ray leaves the house through the stairwell
    assert (o["semantic"] == IGNORE).any()            # the treads


def test_the_shares_of_storeys_follow_the_real_scans():
    """STOREYS_P is drawn once a house, before any retry: the shares hold over the houses made."""
    from ver_sim.scene.storeys import STOREYS_P, generate_storeyed_house

    n = [len({r.level for r in generate_storeyed_house(5, i, rooms=(6, 6)).plan.rooms}) for i in range(12)]
    assert set(n) <= {1, 2, 3} and len(set(n)) >= 2
    assert STOREYS_P[1] + STOREYS_P[2] == pytest.approx(0.67, abs=0.01)


def test_a_bad_storey_count_is_refused():
    from ver_sim.scene.storeys import generate_storeyed_house

    with pytest.raises(ValueError, match="storeys: 1, 2 or 3"):
        generate_storeyed_house(0, 0, storeys=4)


def test_a_top_down_map_a_storey(tower, label_maker):
    from ver_sim.viz import storey_ranges, topdown_map

    _, scan = tower
    ranges = storey_ranges(scan)
    assert len(ranges) == 3 and all(a < b for a, b in ranges)
    maps = [np.asarray(topdown_map(scan, label_maker.grid, scale=1, storey=k)) for k in range(3)]
    assert all(m.shape == maps[0].shape for m in maps)
    # each storey is its own plan: their maps differ
    assert (maps[0] != maps[1]).any() and (maps[1] != maps[2]).any()
    with pytest.raises(ValueError, match="storey 3 of 3"):
        topdown_map(scan, label_maker.grid, storey=3)


def test_the_viewer_shows_a_storey_and_those_below(tower):
    viser = pytest.importorskip("viser")
    import socket

    from ver_sim.viewer import SceneViewer

    h, scan = tower
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    try:
        v = SceneViewer(server, scan.root, scan.id)
        nodes = set(server.scene._handle_from_node_name)
        assert {f"/mesh/colour/storey{k}" for k in range(3)} <= nodes
        assert sorted(set(v.viewpoint_storey.values())) == [0, 1, 2]
        v.g_storey.value = "1"
        v._update_mesh()
        assert [m.visible for m in v.mesh_colour] == [True, True, False]
        shown = {vid for vid, n in v.viewpoint_nodes.items() if n.visible}
        assert shown == {vid for vid, k in v.viewpoint_storey.items() if k == 1}
        v.g_storey.value = "all"
        v._update_mesh()
        assert all(m.visible for m in v.mesh_colour) and all(n.visible for n in v.viewpoint_nodes.values())
        v.close()
    finally:
        server.stop()


def test_a_house_of_many_rooms_lights_the_nearest_ones(tower, scan, tmp_path):
    """SAPIEN's shader draws MAX_POINT_LIGHTS point lights: a viewpoint of a bigger house turns on its nearest
    rooms' lights (not the first rooms'), a small house keeps every light on, and a dataset file of a big house
    rendered without the rule is not taken as done."""
    import h5py

    from ver_sim.dataset import request, request_mismatch
    from ver_sim.render import MAX_POINT_LIGHTS, CameraRig, Renderer

    _, big = tower
    assert len(big.regions) > MAX_POINT_LIGHTS
    rig = CameraRig(headings=2, elevations=(0.0,), width=16, height=12)
    r = Renderer(big, rig)
    lights, where = r._point_lights[0]
    for vid in (big.graph.viewpoints[0], big.graph.viewpoints[-1]):
        r.render(vid)
        on = np.array([light.is_enabled for light in lights])
        assert on.sum() == MAX_POINT_LIGHTS
        d = np.linalg.norm(where - big.viewpoint_position(vid), axis=1)
        assert d[on].max() <= d[~on].min()
    assert r.lights == f"nearest {MAX_POINT_LIGHTS}"
    r.close()
    small = Renderer(scan, rig)
    small.render(scan.graph.viewpoints[0])
    assert small.lights == "all" and all(light.is_enabled for light in small._point_lights[0][0])
    small.close()
    args = (big.id, "d" * 64, rig, (), ["a"])
    assert "lights" not in request(*args) and request(*args, lights="nearest 10")["lights"] == "nearest 10"
    with h5py.File(tmp_path / "old.h5", "w") as f:
        f.attrs["config"] = __import__("json").dumps(request(*args))
        f.attrs["complete"] = True
    diff = request_mismatch(tmp_path / "old.h5", request(*args, lights=r.lights))
    assert len(diff) == 1 and diff[0].startswith("lights")
    assert request_mismatch(tmp_path / "old.h5", request(*args)) == []



def test_the_nearest_rooms_are_lit_in_one_order_whatever_came_before(tower):
    """The shader sums the point lights in the order they were turned on, and a sum's last bit depends on its order
    (a scan of 376 viewpoints rendered in two parts differed from one worker's in one pixel by one level): where a
    viewpoint's set of nearest rooms changes, every light goes off and the chosen ones come on in the scene's
    order, so the order after any history is the order of a fresh renderer."""
    from ver_sim.render import MAX_POINT_LIGHTS, CameraRig, Renderer

    _, big = tower
    r = Renderer(big, CameraRig(headings=2, elevations=(0.0,), width=16, height=12))
    order = []

    class Recorded:                                    # a light that records the order of its enable calls
        def __init__(self, light, i):
            self.light, self.i = light, i

        @property
        def is_enabled(self):
            return self.light.is_enabled

        def enable(self):
            order.append(self.i)
            self.light.enable()

        def disable(self):
            self.light.disable()

    real, where = r._point_lights[0]
    lights = [Recorded(light, i) for i, light in enumerate(real)]
    r._point_lights[0] = (lights, where)
    vids = big.graph.viewpoints
    sets = []
    for v in (vids[0], vids[-1], vids[len(vids) // 2], vids[-1]):
        order.clear()
        r._light_near(big.viewpoint_position(v))
        on = [i for i, light in enumerate(lights) if light.is_enabled]
        assert len(on) == MAX_POINT_LIGHTS
        assert order in ([], on), (order, on)          # no change, or every chosen light again, in the scene's order
        sets.append((on, bool(order)))
    assert sets[1][0] != sets[2][0] and all(changed for _, changed in sets[1:])
    r.close()
