"""Every class of malformed input, one table per format: each row breaks one field of a valid file (or
record) and asserts the project's error type, with a message that names the file and the field.

The `.house` and `.ply` tables live in test_formats.py, the HDF5 dataset faults (truncation, a flipped
byte in a compressed chunk, a missing array, a stale temporary) in test_dataset.py.
"""
from __future__ import annotations

import copy
import json
import math

import pytest

from ver_sim.scene.errors import SceneFormatError


def _json_case(tmp_path, src, mutate, reader):
    """`src` copied with one field broken by `mutate` (in place, or returning a new object), then read."""
    data = copy.deepcopy(json.loads(src.read_text()))
    out = mutate(data)
    path = tmp_path / src.name
    path.write_text(json.dumps(data if out is None else out))      # NaN written as NaN (Python's JSON reads it)
    with pytest.raises(SceneFormatError) as e:
        reader(path)
    return path, str(e.value)


def _drop(rec: dict, key: str) -> None:
    del rec[key]


def _edge(d):
    """(i, j) of the first unobstructed pair of a connectivity list."""
    return next((i, j) for i, r in enumerate(d) for j, u in enumerate(r["unobstructed"]) if u)


def _asymmetric(d):
    i, j = _edge(d)
    d[j]["unobstructed"][i] = False


CONNECTIVITY = [
    ("not a list", lambda d: {}, "", "array"),
    ("entry not an object", lambda d: d.__setitem__(0, 5), "viewpoint 0", "not an object"),
    ("no unobstructed", lambda d: _drop(d[0], "unobstructed"), "viewpoint 0", "unobstructed"),
    ("pose of 15", lambda d: d[0].__setitem__("pose", d[0]["pose"][:15]), "viewpoint 0", "expected 16"),
    ("pose not numbers", lambda d: d[0].__setitem__("pose", ["x"] * 16), "viewpoint 0", "not a number"),
    ("pose NaN", lambda d: d[0]["pose"].__setitem__(3, math.nan), "viewpoint 0", "NaN"),
    ("included a string", lambda d: d[0].__setitem__("included", "false"), "viewpoint 0", "'included'"),
    ("unobstructed a string", lambda d: d[0]["unobstructed"].__setitem__(1, "no"), "viewpoint 0", "unobstructed[1]"),
    ("visible too short", lambda d: d[1].__setitem__("visible", d[1]["visible"][:-1]), "viewpoint 1", "'visible'"),
    ("duplicate image_id", lambda d: d[1].__setitem__("image_id", d[0]["image_id"]), "", "appears twice"),
    ("asymmetric edge", _asymmetric, "viewpoint", "undirected"),
]


@pytest.mark.parametrize("name,mutate,where,needle", CONNECTIVITY, ids=[c[0] for c in CONNECTIVITY])
def test_connectivity(benchmark_dir, tmp_path, name, mutate, where, needle):
    from ver_sim.scene.connectivity import read_connectivity

    src = next((benchmark_dir / "connectivity").glob("*_connectivity.json"))
    path, msg = _json_case(tmp_path, src, mutate, read_connectivity)
    assert msg.startswith(str(path)) and where in msg and needle in msg, msg


def _first(d):
    return d[0]


R2R = [
    ("not a list", lambda d: {"records": d}, "", "list"),
    ("record not an object", lambda d: d.__setitem__(0, "x"), "record 0", "expected an object"),
    ("no path", lambda d: _drop(d[0], "path"), "record 0", "'path'"),
    ("empty path", lambda d: _first(d).__setitem__("path", []), "record 0", "'path'"),
    ("path id not a string", lambda d: _first(d)["path"].__setitem__(1, 7), "record 0 path[1]", "viewpoint id"),
    ("scan not a string", lambda d: _first(d).__setitem__("scan", 3), "record 0", "'scan'"),
    ("heading a word", lambda d: _first(d).__setitem__("heading", "north"), "record 0", "'heading'"),
    ("heading NaN", lambda d: _first(d).__setitem__("heading", math.nan), "record 0", "'heading'"),
    ("instructions a string", lambda d: _first(d).__setitem__("instructions", "go left"), "record 0", "'instructions'"),
    ("no instructions", lambda d: _first(d).__setitem__("instructions", []), "record 0", "'instructions'"),
    ("distance negative", lambda d: _first(d).__setitem__("distance", -1.0), "record 0", "'distance'"),
    ("path_id a list", lambda d: _first(d).__setitem__("path_id", [1]), "record 0", "'path_id'"),
    ("duplicate path_id", lambda d: d[1].__setitem__("path_id", d[0]["path_id"]), "record 1", "also that of record 0"),
]


@pytest.mark.parametrize("name,mutate,where,needle", R2R, ids=[c[0] for c in R2R])
@pytest.mark.parametrize("dataset", ["R2R", "R4R"])
def test_r2r_and_r4r(benchmark_dir, tmp_path, dataset, name, mutate, where, needle):
    from ver_sim.episodes import load_r2r

    src = benchmark_dir / dataset / f"{dataset}_train.json"
    if len(json.loads(src.read_text())) < 2:        # the tiny benchmark may join no R4R pair: R2R's records do
        src = benchmark_dir / "R2R" / "R2R_train.json"
    path, msg = _json_case(tmp_path, src, mutate, load_r2r)
    assert msg.startswith(str(path)) and where in msg and needle in msg, msg


REVERIE = [
    ("not a list", lambda d: {"items": d}, "", "list"),
    ("no id", lambda d: _drop(d[0], "id"), "record 0", "'id'"),
    ("objId a list", lambda d: _first(d).__setitem__("objId", [3]), "record 0", "'objId'"),
    ("instructions a string", lambda d: _first(d).__setitem__("instructions", "find it"), "record 0", "'instructions'"),
    ("duplicate id", lambda d: d[1].__setitem__("id", d[0]["id"]), "record 1", "also that of record 0"),
]


@pytest.mark.parametrize("name,mutate,where,needle", REVERIE, ids=[c[0] for c in REVERIE])
def test_reverie(benchmark_dir, tmp_path, name, mutate, where, needle):
    from ver_sim.episodes import load_reverie

    path, msg = _json_case(tmp_path, benchmark_dir / "REVERIE" / "REVERIE_train.json", mutate, load_reverie)
    assert msg.startswith(str(path)) and where in msg and needle in msg, msg


def _some_object(d):
    key = next(k for k, v in d.items() if v)
    return key, next(iter(d[key]))


def _visible_words(d):
    k, o = _some_object(d)
    d[k][o]["visible_pos"] = ["left"]


def _objects_a_list(d):
    k, _ = _some_object(d)
    d[k] = list(d[k])


BBOXES = [
    ("not an object", lambda d: list(d), "", "expected a JSON object"),
    ("key without scan", lambda d: d.__setitem__("nokey", {}), "key 'nokey'", "<scan>_<viewpoint>"),
    ("objects a list", _objects_a_list, "key", "objIds"),
    ("visible_pos words", _visible_words, "object", "'visible_pos'"),
]


@pytest.mark.parametrize("name,mutate,where,needle", BBOXES, ids=[c[0] for c in BBOXES])
def test_bboxes(benchmark_dir, tmp_path, name, mutate, where, needle):
    from ver_sim.episodes import load_bboxes

    path, msg = _json_case(tmp_path, benchmark_dir / "REVERIE" / "BBoxes.json", mutate, load_bboxes)
    assert msg.startswith(str(path)) and where in msg and needle in msg, msg


# ---- results files and episodes against their graphs ------------------------------------------------
@pytest.fixture(scope="module")
def scored(benchmark_dir):
    """val_unseen R2R episodes, their graphs and a valid results list (every reference path)."""
    from ver_sim.episodes import load_split
    from ver_sim.evaluation import trajectory_entries
    from ver_sim.graph import NavGraph
    from ver_sim.scene.connectivity import connectivity_path

    eps = load_split(benchmark_dir, "r2r", "val_unseen")
    graphs = {s: NavGraph.from_file(connectivity_path(benchmark_dir, s), s) for s in {e.scan for e in eps}}
    results = [{"instr_id": e.instr_id, "trajectory": trajectory_entries(graphs[e.scan], e.path)} for e in eps]
    return eps, graphs, results


def _far(eps, graphs):
    """A viewpoint of the first episode's scan that is no neighbour of its start."""
    g, start = graphs[eps[0].scan], eps[0].start
    return next(v for v in g.viewpoints if v != start and v not in g.graph[start])


RESULTS = [
    ("entry without trajectory", lambda r, e, g: r[0].pop("trajectory"), "entry 0", "'trajectory'"),
    ("unknown instr_id", lambda r, e, g: r[0].__setitem__("instr_id", "nope_0"), "entry 0", "unknown instr_id"),
    ("an episode twice", lambda r, e, g: r.append(copy.deepcopy(r[0])), f"entry", "listed twice"),
    ("empty trajectory", lambda r, e, g: r[0].__setitem__("trajectory", []), "entry 0", "empty trajectory"),
    ("viewpoint of no scan", lambda r, e, g: r[0]["trajectory"].append(["zzz", 0, 0]), "entry 0", "not in scan"),
    ("wrong start", lambda r, e, g: r[0]["trajectory"].__setitem__(0, [_far(e, g), 0, 0]), "entry 0", "starts at"),
    ("a jump", lambda r, e, g: r[0]["trajectory"].insert(1, [_far(e, g), 0, 0]), "entry 0", "step 1"),
    ("episodes missing", lambda r, e, g: r.pop(), "", "missing"),
]


@pytest.mark.parametrize("name,mutate,where,needle", RESULTS, ids=[c[0] for c in RESULTS])
def test_results(scored, name, mutate, where, needle):
    from ver_sim.evaluation import score_results

    eps, graphs, results = scored
    score_results(results, eps, graphs)                          # the valid file scores
    bad = copy.deepcopy(results)
    mutate(bad, eps, graphs)
    with pytest.raises(SceneFormatError) as e:
        score_results(bad, eps, graphs, source="results.json")
    msg = str(e.value)
    assert msg.startswith("results.json") and where in msg and needle in msg, msg


def _hop(eps, graphs):
    e = copy.deepcopy(eps[0])
    e.path = [e.path[0], _far(eps, graphs)]
    return e, graphs


def _unreachable(eps, graphs):
    """The goal cut off: every edge of the goal removed from a copy of its graph."""
    e = eps[0]
    g = copy.deepcopy(graphs[e.scan])
    g.graph.remove_edges_from(list(g.graph.edges(e.goal)))
    g.__dict__.pop("distances", None)
    g.__dict__.pop("paths", None)
    e2 = copy.deepcopy(e)
    e2.path = [e.start, e.goal] if e.start != e.goal else e.path
    return e2, {**graphs, e.scan: g}


def _no_graph(eps, graphs):
    return eps[0], {}


def _not_in_graph(eps, graphs):
    e = copy.deepcopy(eps[0])
    e.path = [e.start, "zzz"]
    return e, graphs


EPISODES = [
    ("a hop along no edge", _hop, "path[1]", "along no edge"),
    ("goal cut off", _unreachable, "episode 0", "along no edge"),
    ("scan without a graph", _no_graph, "episode 0", "no connectivity graph"),
    ("viewpoint not in the graph", _not_in_graph, "path[1]", "not in scan"),
]


@pytest.mark.parametrize("name,make,where,needle", EPISODES, ids=[c[0] for c in EPISODES])
def test_episodes_against_their_graphs(scored, name, make, where, needle):
    from ver_sim.evaluation import check_episodes

    eps, graphs, _ = scored
    check_episodes(eps, graphs, "R2R_val_unseen.json")          # the valid episodes pass
    ep, gs = make(eps, graphs)
    if name == "goal cut off" and ep.start == ep.goal:
        pytest.skip("the first episode starts at its goal")
    with pytest.raises(SceneFormatError) as e:
        check_episodes([ep], gs, "R2R_val_unseen.json")
    msg = str(e.value)
    assert msg.startswith("R2R_val_unseen.json") and where in msg and needle in msg, msg


def test_the_env_refuses_an_episode_with_an_unreachable_goal(benchmark_dir, tmp_path):
    """Not a KeyError from deep in the reward: the episode and the fault by name, at reset."""
    import shutil

    from ver_sim.env import VLNEnv
    from ver_sim.episodes import load_split
    from ver_sim.scene.connectivity import connectivity_path, read_connectivity, write_connectivity

    data = tmp_path / "b"
    shutil.copytree(benchmark_dir, data)
    ep = next(e for e in load_split(data, "r2r", "val_unseen") if e.start != e.goal)
    c = read_connectivity(connectivity_path(data, ep.scan))
    k = c.image_ids.index(ep.goal)
    c.unobstructed[k, :] = False
    c.unobstructed[:, k] = False
    write_connectivity(c, connectivity_path(data, ep.scan))
    env = VLNEnv(data, "r2r", "val_unseen", obs_mode="graph")
    with pytest.raises(SceneFormatError) as e:
        env.reset(options={"episode": ep.instr_id})
    msg = str(e.value)
    assert msg.startswith(str(data / "R2R" / "R2R_val_unseen.json")) and ep.instr_id in msg and "along no edge" in msg, msg


# ---- checkpoints and configs ----------------------------------------------------------------------
def _ck(tmp_path, **state):
    import torch

    from ver_model.train import checkpoint

    path = tmp_path / "ck.pt"
    if "raw" in state:
        torch.save(state["raw"], path)
    else:
        checkpoint.save(path, **state)
    return path


class _Code:            # a pickled class: weights_only loading refuses it
    pass


CHECKPOINTS = [
    ("not a checkpoint", dict(raw=[1, 2]), "navigation", "not a VER-Sim checkpoint"),
    ("another kind", dict(kind="perception", config={}, model={}, step=0), "navigation", "a perception checkpoint"),
    ("no config", dict(kind="navigation", model={}, step=0), "navigation", "'config'"),
    ("step not an integer", dict(kind="navigation", config={}, model={}, step="3"), "navigation", "'step'"),
    ("pickled code", dict(raw={"format": "ver-sim-checkpoint-1", "x": _Code()}), None, "cannot be read"),
    ("truncated", dict(kind="navigation", config={}, model={}, step=0, truncate=True), "navigation", "truncated"),
]


@pytest.mark.parametrize("name,state,kind,needle", CHECKPOINTS, ids=[c[0] for c in CHECKPOINTS])
def test_checkpoints(tmp_path, name, state, kind, needle):
    from ver_model.train import checkpoint

    state = dict(state)
    truncate = state.pop("truncate", False)
    path = _ck(tmp_path, **state)
    if truncate:
        path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(checkpoint.CheckpointError) as e:
        checkpoint.load(path, kind)
    assert str(e.value).startswith(str(path)) and needle in str(e.value), str(e.value)


CONFIGS = [
    ("unknown key", "model:\n  dimm: 64\n", "model", "unknown key 'dimm'"),
    ("an integer as a word", "model:\n  dim: big\n", "model.dim", "not an integer"),
    ("a switch as a number", "train:\n  amp: 3\n", "train.amp", "true or false"),
    ("a triple of two", "model:\n  queries: [4, 15]\n", "model.queries", "a list of 3 numbers"),
    ("a section as a number", "model: 5\n", "model", "mapping"),
    ("not YAML", "model: [1, 2\n", "", "not valid YAML"),
]


@pytest.mark.parametrize("name,text,where,needle", CONFIGS, ids=[c[0] for c in CONFIGS])
def test_configs(tmp_path, name, text, where, needle):
    from ver_model.config import load_config

    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as e:
        load_config(str(path))
    msg = str(e.value)
    assert msg.startswith(str(path)) and where in msg and needle in msg, msg


@pytest.mark.parametrize("override,needle", [("model.dim=big", "model.dim=big"), ("train.amp=3", "true/false"),
                                             ("model.nope=1", "no key 'nope'"), ("dim", "key=value")])
def test_config_overrides(override, needle):
    from ver_model.config import load_config

    with pytest.raises(ValueError) as e:
        load_config("small", [override])
    assert needle in str(e.value) and override in str(e.value)


# ---- every script: one line on stderr and exit code 2, never a traceback ---------------------------
def _scripts(bench, tmp):
    bad_results = tmp / "results.json"
    bad_results.write_text('[{"instr_id": "nope_0", "trajectory": [["x", 0, 0]]}]')
    bad_config = tmp / "c.yaml"
    bad_config.write_text("model:\n  dim: big\n")
    (tmp / "empty").mkdir()
    return [
        ("train_nav.py", ["--data", str(tmp / "nowhere"), "--out", str(tmp / "o"), "--features", "oracle"], "nowhere"),
        ("train_nav.py", ["--data", str(bench), "--out", str(tmp / "o"), "--features", str(tmp / "empty")], "empty"),
        ("evaluate.py", ["--out", str(tmp / "e"), "--trajectories", str(bad_results), "--episodes",
                         str(bench / "R2R" / "R2R_val_unseen.json"), "--connectivity", str(bench / "connectivity")],
         "unknown instr_id"),
        ("train_perception.py", ["--data", str(tmp / "nowhere"), "--out", str(tmp / "p")], "nowhere"),
        ("train_perception.py", ["--data", str(tmp), "--out", str(tmp / "p"), "--config", str(bad_config)], "model.dim"),
        ("eval_perception.py", ["--ckpt", str(tmp / "none.pt"), "--data", str(tmp), "--out", str(tmp / "q")], "none.pt"),
        ("fit_threshold.py", ["--ckpt", str(tmp / "none.pt"), "--data", str(tmp)], "none.pt"),
        ("render_dataset.py", ["--data", str(bench), "--out", str(tmp / "r"), "--elevations", "up,down"], "--elevations"),
        ("viewer.py", ["--data", str(tmp / "nowhere")], "nowhere"),
    ]


def test_every_script_reports_bad_input_in_one_line(benchmark_dir, tmp_path):
    import subprocess
    import sys

    for script, args, needle in _scripts(benchmark_dir, tmp_path):
        r = subprocess.run([sys.executable, f"scripts/{script}", *args], capture_output=True, text=True, timeout=300)
        err = r.stderr.strip().splitlines()
        assert r.returncode == 2 and "Traceback" not in r.stderr, f"{script} {args}: rc {r.returncode}\n{r.stderr}"
        assert err and needle in err[-1], f"{script}: {r.stderr}"


def test_reverie_scoring_refuses_boxes_that_never_show_the_target(benchmark_dir):
    from ver_sim.episodes import load_bboxes, load_split
    from ver_sim.evaluation import score_results, trajectory_entries
    from ver_sim.graph import NavGraph
    from ver_sim.scene.connectivity import connectivity_path

    eps = load_split(benchmark_dir, "reverie", "val_unseen")
    graphs = {s: NavGraph.from_file(connectivity_path(benchmark_dir, s), s) for s in {e.scan for e in eps}}
    results = [{"instr_id": e.instr_id, "trajectory": trajectory_entries(graphs[e.scan], e.path), "pred_objid": e.obj_id}
               for e in eps]
    boxes = load_bboxes(benchmark_dir / "REVERIE" / "BBoxes.json")
    s = score_results(results, eps, graphs, "reverie", boxes)["summary"]
    assert s["sr"] == 100 and s["rgs"] == 100
    target = eps[0]
    cut = {k: {o: v for o, v in objs.items() if not (k.startswith(target.scan) and o == target.obj_id)}
           for k, objs in boxes.items()}
    with pytest.raises(SceneFormatError) as e:
        score_results(results, eps, graphs, "reverie", cut, episodes_source="REVERIE_val_unseen.json")
    assert str(e.value).startswith("REVERIE_val_unseen.json") and target.instr_id in str(e.value)


def test_a_feature_of_another_shape_or_not_finite_is_refused(tmp_path):
    import h5py
    import numpy as np

    from ver_sim.dataset import DatasetError, FeatureCache

    with h5py.File(tmp_path / "s.h5", "w") as f:
        f["a"] = np.zeros((4, 2, 3, 3), np.float32)
        f["b"] = np.zeros((4, 2, 3, 2), np.float32)
        f["c"] = np.full((4, 2, 3, 3), np.nan, np.float32)
    cache = FeatureCache(tmp_path)
    assert cache.get("s", "a").shape == (4, 2, 3, 3)
    for vid, needle in (("b", "shape"), ("c", "non-finite")):
        with pytest.raises(DatasetError) as e:
            cache.get("s", vid)
        assert "s.h5" in str(e.value) and vid in str(e.value) and needle in str(e.value)
