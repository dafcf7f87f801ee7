"""Metrics and scoring, on the real R2R paths of shared/data/mp3d and on hand-made graphs."""
import json
import subprocess
import sys

import numpy as np
import pytest

from ver_sim import metrics
from ver_sim.episodes import load_r2r
from ver_sim.evaluation import score_results, trajectory_entries
from ver_sim.graph import NavGraph
from ver_sim.scene.errors import SceneFormatError


@pytest.fixture(scope="module")
def real(mp3d_sample):
    eps = load_r2r(mp3d_sample / "r2r" / "R2R_train_subset.json")
    graphs = {s: NavGraph.from_file(mp3d_sample / "connectivity" / f"{s}_connectivity.json", s) for s in {e.scan for e in eps}}
    return eps, graphs


def _line():
    # a path graph a - b - c - d with 2 m edges: distances are exact
    D = {}
    names = "abcd"
    for i, u in enumerate(names):
        D[u] = {v: 2.0 * abs(i - j) for j, v in enumerate(names)}
    return D


def test_metrics_on_a_line():
    D = _line()
    m = metrics.score_r2r(D, ["a", "b", "c", "d"], ["a", "b", "c", "d"])
    assert m["sr"] == 100 and m["spl"] == 100 and m["ne"] == 0 and m["tl"] == 6 and np.isclose(m["ndtw"], 100)
    m = metrics.score_r2r(D, ["a", "b"], ["a", "b", "c", "d"])     # stops 4 m short
    assert m["ne"] == 4 and m["sr"] == 0 and m["osr"] == 0 and m["spl"] == 0
    m = metrics.score_r2r(D, ["a", "b", "c"], ["a", "b", "c", "d"])  # 2 m short: success (NE < 3)
    assert m["sr"] == 100 and np.isclose(m["spl"], 100 * 6 / 6)
    # DTW: pred a,b,c vs ref a,b,c,d: the last ref point matches c at 2 m: DTW = 2, nDTW = exp(-2 / 12)
    assert np.isclose(metrics.ndtw(D, ["a", "b", "c"], ["a", "b", "c", "d"]), np.exp(-2 / 12))
    # overshoot and back: TL 10 against a 6 m reference: SPL = 60
    m = metrics.score_r2r(D, ["a", "b", "c", "d", "c", "d"], ["a", "b", "c", "d"])
    assert np.isclose(m["spl"], 60) and np.isclose(m["tl"], 10)


def test_cls_of_the_reference_is_one_and_drops_off_it():
    D = _line()
    assert np.isclose(metrics.cls(D, list("abcd"), list("abcd")), 1.0)
    assert metrics.cls(D, list("ab"), list("abcd")) < 0.8


def test_reverie_success_is_seeing_the_object():
    D = _line()
    m = metrics.score_reverie(D, ["a", "b", "c"], ["a", "b", "c"], {"c", "d"}, pred_objid=7, gt_objid="7")
    assert m["sr"] == 100 and m["rgs"] == 100 and m["rgspl"] == 100
    m = metrics.score_reverie(D, ["a", "b"], ["a", "b", "c"], {"c", "d"}, pred_objid=None, gt_objid="7")
    assert m["sr"] == 0 and m["osr"] == 0 and m["rgs"] == 0


def test_reference_paths_of_real_r2r_score_perfectly(real):
    eps, graphs = real
    results = [{"instr_id": e.instr_id, "trajectory": trajectory_entries(graphs[e.scan], e.path)} for e in eps]
    s = score_results(results, eps, graphs)["summary"]
    assert s["episodes"] == 279
    assert s["sr"] == 100 and s["spl"] == 100 and s["ne"] == 0
    assert np.isclose(s["ndtw"], 100) and np.isclose(s["cls"], 100)


@pytest.mark.parametrize("edit, needle", [
    (lambda r, g: r[0].__setitem__("instr_id", "99999_0"), "unknown instr_id"),
    (lambda r, g: r[1]["trajectory"].append(["not_a_viewpoint", 0, 0]), "is not in scan"),
    (lambda r, g: r[2]["trajectory"].__delitem__(1), "along no edge"),
])
def test_wrong_results_files_get_clear_errors(real, edit, needle):
    eps, graphs = real
    results = [{"instr_id": e.instr_id, "trajectory": trajectory_entries(graphs[e.scan], e.path)} for e in eps[:6]]
    edit(results, graphs)
    with pytest.raises(SceneFormatError, match=needle):
        score_results(results, eps, graphs, partial=True)


def test_a_results_file_must_cover_every_episode_once(real):
    """No silent subset: missing or repeated episodes are errors; --partial scores a subset and says so;
    REVERIE scoring without the object boxes is an error, not a zero."""
    eps, graphs = real
    results = [{"instr_id": e.instr_id, "trajectory": trajectory_entries(graphs[e.scan], e.path)} for e in eps[:6]]
    with pytest.raises(SceneFormatError, match=f"scores 6 of the {len(eps)} episodes.*--partial"):
        score_results(results, eps, graphs)
    s = score_results(results, eps, graphs, partial=True)["summary"]
    assert s["episodes"] == 6 and s["of"] == len(eps)
    from ver_sim.evaluation import markdown_table

    assert f"| 6 of {len(eps)} |" in markdown_table({"x": s}, "r2r")
    with pytest.raises(SceneFormatError, match="listed twice"):
        score_results(results + results[:1], eps, graphs, partial=True)
    with pytest.raises(SceneFormatError, match="--bboxes"):
        score_results(results, eps, graphs, dataset="reverie", partial=True)


def test_evaluate_scores_a_real_results_file_without_meshes(mp3d_sample, real, tmp_path):
    eps, graphs = real
    results = [{"instr_id": e.instr_id, "trajectory": trajectory_entries(graphs[e.scan], e.path)} for e in eps]
    (tmp_path / "reference.json").write_text(json.dumps(results))
    out = subprocess.run([sys.executable, "scripts/evaluate.py", "--dataset", "r2r",
                          "--episodes", str(mp3d_sample / "r2r" / "R2R_train_subset.json"),
                          "--connectivity", str(mp3d_sample / "connectivity"),
                          "--trajectories", str(tmp_path / "reference.json"), "--out", str(tmp_path / "ev")],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    m = json.loads((tmp_path / "ev" / "reference_metrics.json").read_text())
    assert m["summary"]["sr"] == 100 and m["summary"]["spl"] == 100
    assert set(m["per_episode"]["3399_0"]) == {"tl", "ne", "osr", "sr", "spl", "ndtw", "sdtw", "cls"}
    results[0]["instr_id"] = "nope_0"
    (tmp_path / "bad.json").write_text(json.dumps(results))
    out = subprocess.run([sys.executable, "scripts/evaluate.py", "--episodes", str(mp3d_sample / "r2r" / "R2R_train_subset.json"),
                          "--connectivity", str(mp3d_sample / "connectivity"), "--trajectories", str(tmp_path / "bad.json"),
                          "--out", str(tmp_path / "ev2")], capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and "unknown instr_id" in out.stderr and "Traceback" not in out.stderr


def test_episodes_that_leave_the_graph_are_refused(real):
    """The real R2R episodes pass the check; one whose reference path hops along no edge, or whose scan has
    no graph, is an error naming the episode, not a wrong score."""
    import copy

    from ver_sim.evaluation import check_episodes

    eps, graphs = real
    check_episodes(eps, graphs, "R2R_val_unseen.json")                # real data: every path along edges
    hop = copy.deepcopy(eps[:3])
    long = next(i for i, e in enumerate(hop) if len(e.path) >= 3)
    del hop[long].path[1]
    with pytest.raises(SceneFormatError, match=rf"R2R_x.json: episode {long} .*hops from .* along no edge"):
        check_episodes(hop, graphs, "R2R_x.json")
    with pytest.raises(SceneFormatError, match="has no connectivity graph"):
        check_episodes(eps[:1], {}, "R2R_x.json")
    results = [{"instr_id": e.instr_id, "trajectory": trajectory_entries(graphs[e.scan], e.path[:1])} for e in hop]
    with pytest.raises(SceneFormatError, match="along no edge"):
        score_results(results, hop, graphs)
