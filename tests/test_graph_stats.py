"""diagnostics/graph_stats.py --compare: the statistics of known graphs, and the three real Matterport3D graphs beside the
procedural ones."""
import json
from pathlib import Path

import pytest

from diagnostics.graph_stats import main, shape_stats

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "mp3d" / "connectivity"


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


def test_the_real_graphs_beside_the_procedural_ones(benchmark_dir, capsys):
    if not REAL.is_dir():
        pytest.skip(f"{REAL}: the real Matterport3D graphs are not beside the repository")
    res = main(["--compare", str(REAL), str(benchmark_dir / "connectivity")])
    out = capsys.readouterr().out
    assert res["real"]["scans"] == 3 and "| mean degree |" in out and "generated / real" in out
    assert res["generated"]["climb"] == 0.0 and res["generated"]["span_2.5"] == 0.0     # one floor by construction
    assert res["real"]["degree"] > 2 and 1 < res["real"]["edge_m"] < 4


def test_a_folder_without_graphs_is_named(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--compare", str(tmp_path), str(tmp_path)])
    assert e.value.code == 2 and str(tmp_path) in capsys.readouterr().err
