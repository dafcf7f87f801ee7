"""The graphs' shape (ver_sim.graph.shape_stats, printed by diagnostics/graph_stats.py --compare): the statistics of
known graphs, and the three real Matterport3D graphs beside the procedural ones."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from ver_sim.graph import shape_stats

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "data" / "mp3d" / "connectivity"


def _write(folder: Path, scan: str, xyz: list, edges: set, excluded=()) -> None:
    n = len(xyz)
    rows = []
    for i, (x, y, z) in enumerate(xyz):
        pose = [1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, z, 0, 0, 0, 1]
        unob = [(min(i, j), max(i, j)) in edges for j in range(n)]
        rows.append({"image_id": f"{scan}{i}", "pose": pose, "included": i not in excluded, "visible": unob,
                     "unobstructed": unob, "height": 1.5})
    (folder / f"{scan}_connectivity.json").write_text(json.dumps(rows))


def test_the_statistics_of_two_known_graphs(tmp_path):
    # a path of 3 on one floor (edges 2 m and 3 m), and a stair: 4 viewpoints climbing 3 m, one edge of 2.5 m up
    _write(tmp_path, "a", [(0, 0, 1.5), (2, 0, 1.5), (2, 3, 1.5)], {(0, 1), (1, 2)})
    _write(tmp_path, "b", [(0, 0, 1.5), (1.5, 0, 1.5), (1.5, 1.5, 4.0), (0, 1.5, 4.5), (9, 9, 9)],
           {(0, 1), (1, 2), (2, 3), (3, 4)}, excluded={4})
    s = shape_stats(tmp_path)
    assert s["scans"] == 2 and s["vp_mean"] == 3.5 and s["vp_median"] == 3.5 and s["vp_max"] == 4
    assert s["span_2.5"] == 50.0 and s["span_5"] == 0.0            # b spans 3 m; the excluded viewpoint is not counted
    assert s["climb"] == pytest.approx(100 * 1 / 5)                # 1 of the 5 edges climbs more than 0.5 m
    assert s["degree"] == pytest.approx(2 * 5 / 7)
    stair, landing = (1.5 ** 2 + 2.5 ** 2) ** 0.5, (1.5 ** 2 + 0.5 ** 2) ** 0.5   # edges are 3D distances
    assert s["edge_m"] == pytest.approx((2 + 3 + 1.5 + stair + landing) / 5)


def _compare(a, b):
    return subprocess.run([sys.executable, str(REPO / "diagnostics" / "graph_stats.py"), "--compare", str(a), str(b)],
                          capture_output=True, text=True, timeout=300, cwd=REPO)


def test_the_real_graphs_beside_the_procedural_ones(benchmark_dir):
    if not REAL.is_dir():
        pytest.skip(f"{REAL}: the real Matterport3D graphs are not beside the repository")
    real, gen = shape_stats(REAL), shape_stats(benchmark_dir / "connectivity")
    assert real["scans"] == 3 and real["degree"] > 2 and 1 < real["edge_m"] < 4
    assert gen["climb"] == 0.0 and gen["span_2.5"] == 0.0                  # one floor by construction
    r = _compare(REAL, benchmark_dir / "connectivity")
    assert r.returncode == 0, r.stderr
    assert "| statistic | real (3 scans) |" in r.stdout and f"| mean degree | {real['degree']:.2f} |" in r.stdout


def test_a_folder_without_graphs_is_named(tmp_path):
    r = _compare(tmp_path, tmp_path)
    assert r.returncode == 2 and str(tmp_path) in r.stderr and "Traceback" not in r.stderr


def test_one_folder_is_compared_with_houses_made_in_memory(tmp_path):
    _write(tmp_path, "a", [(0, 0, 1.5), (2, 0, 1.5), (2, 3, 1.5)], {(0, 1), (1, 2)})
    r = subprocess.run([sys.executable, str(REPO / "diagnostics" / "graph_stats.py"), "--compare", str(tmp_path),
                        "--shape", "mp3d", "--houses", "2", "--seed", "0"],
                       capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert "| statistic | real (1 scans) | generated (2 scans) |" in r.stdout
    vp = float(r.stdout.split("| viewpoints per scan, mean | 3.00 | ")[1].split(" |")[0])
    assert vp > 20                                       # Matterport3D-shaped houses, not the 3-viewpoint folder


def test_the_bootstrap_spread_of_a_set_of_scans(tmp_path):
    """shape_spread: a set of identical scans has no spread; a set of one stair scan among flat ones has an interval
    around its climbing share that reaches both no climbing (the stair scan never drawn) and more than the set's."""
    from ver_sim.graph import scan_shapes, shape_spread, stats_of_shapes

    for k in range(4):
        _write(tmp_path, f"f{k}", [(0, 0, 1.5), (2, 0, 1.5), (2, 3, 1.5)], {(0, 1), (1, 2)})
    rows = shape_stats(tmp_path, rows=True)
    assert rows.shape == (4, 5) and all(lo == hi for lo, hi in shape_spread(rows, draws=50).values())
    _write(tmp_path, "stair", [(0, 0, 1.5), (1.5, 0, 1.5), (1.5, 1.5, 4.0), (0, 1.5, 4.5)], {(0, 1), (1, 2), (2, 3)})
    rows = shape_stats(tmp_path, rows=True)
    s, spread = stats_of_shapes(rows), shape_spread(rows, draws=400)
    assert s == shape_stats(tmp_path) and s["climb"] == pytest.approx(100 / 11)
    lo, hi = spread["climb"]
    assert lo == 0.0 and hi > s["climb"]
    assert scan_shapes([]).shape == (0, 5)
    r = subprocess.run([sys.executable, str(REPO / "diagnostics" / "graph_stats.py"), "--compare", str(tmp_path),
                        str(tmp_path), "--spread"], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert r.returncode == 0, r.stderr
    assert "real, 90% over its scans' draw" in r.stdout and f"| 0.00-{hi:.2f} |" in r.stdout
