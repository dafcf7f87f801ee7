"""ver_sim.results (diagnostics/paired_sr.py): the exact sign test against scipy's binomial test, the pairing by
instruction, and the errors for results that cannot be paired."""
import json

import pytest

from ver_sim import results


def _write(path, srs):
    path.write_text(json.dumps({"summary": {}, "per_episode": {k: {"sr": v, "spl": v} for k, v in srs.items()}}))
    return path


@pytest.mark.parametrize("only_a,only_b", [(358, 313), (10, 0), (3, 4), (0, 1), (423, 283)])
def test_the_sign_test_is_scipys_exact_binomial_test(only_a, only_b):
    stats = pytest.importorskip("scipy.stats")
    want = stats.binomtest(min(only_a, only_b), only_a + only_b, 0.5).pvalue
    assert results.sign_test(only_a, only_b) == pytest.approx(want, rel=1e-9)
    assert results.sign_test(0, 0) == 1.0


def test_pairs_by_instruction_and_refuses_what_cannot_be_paired(tmp_path, capsys):
    a = _write(tmp_path / "a_metrics.json", {"1_0": 100.0, "2_0": 100.0, "3_0": 0.0, "4_0": 100.0})
    b = _write(tmp_path / "b_metrics.json", {"4_0": 0.0, "3_0": 100.0, "2_0": 0.0, "1_0": 100.0})
    r = results.paired(str(a), str(b))
    assert (r["only_a"], r["only_b"], r["sr_a"], r["sr_b"]) == (2, 1, 75.0, 50.0)
    assert r["p"] == pytest.approx(1.0) and "only A 2, only B 1" in capsys.readouterr().out
    c = _write(tmp_path / "c_metrics.json", {"1_0": 100.0, "2_0": 0.0, "3_0": 0.0, "9_0": 0.0})
    with pytest.raises(SystemExit, match="different instructions.*9_0"):
        results.paired(str(a), str(c))
    with pytest.raises(SystemExit, match="episode 1_0 has no 'rgs'"):
        results.paired(str(a), str(b), "rgs")
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(SystemExit, match="bad.json: not an evaluate.py metrics file"):
        results.paired(str(tmp_path / "bad.json"), str(b))
    with pytest.raises(SystemExit, match="none.json: no such file"):
        results.paired(str(tmp_path / "none.json"), str(b))


def _run(root, folder, name, srs, zeroed=None):
    """An evaluate.py result of compare_views.sh's layout: ROOT/<folder>/eval/<name>_metrics.json."""
    ev = root / folder / "eval"
    ev.mkdir(parents=True)
    for suffix, values in (("", srs), ("_zero_visual", zeroed)):
        if values is None:
            continue
        per = {f"{k}_0": {"sr": v, "spl": v / 2, "ndtw": 50.0} for k, v in enumerate(values)}
        summary = {m: sum(e[m] for e in per.values()) / len(per) for m in ("sr", "spl", "ndtw")}
        (ev / f"{name}{suffix}_metrics.json").write_text(json.dumps({"summary": summary, "per_episode": per}))


def test_the_views_table_reads_each_arm_by_seed_and_pairs_the_tests_by_seed(tmp_path):
    win, lose = [100.0] * 6 + [0.0] * 4, [100.0] * 2 + [0.0] * 8
    _run(tmp_path, "ver_s0", "ver", win, zeroed=lose)
    _run(tmp_path, "ver_s1", "ver", lose, zeroed=lose)
    _run(tmp_path, "views_s0", "views", lose)
    _run(tmp_path, "views_s2", "views", win)            # no seed 2 of the VER: no test of it
    _run(tmp_path, "oracle_ver_nostate_s0", "ver_oracle", win)     # nav_oracle_ver.sh's folder and name on R2R
    _run(tmp_path, "blind_reverie_s0", "ver_blind", lose)          # REVERIE's: not read for R2R
    rows, tests = results.views_table(tmp_path, "r2r")
    assert rows[2] == "| learned VER, no volume state | 0 / 1 | 60.00 / 20.00 | 40.00 | 20.00 | 50.00 | 20.00 |"
    assert rows[3] == "| learned views, the views agent | 0 / 2 | 20.00 / 60.00 | 40.00 | 20.00 | 50.00 |  |"
    assert rows[4].startswith("| oracle VER, no volume state | 0 | 60.00 |") and len(rows) == 5
    p = results.sign_test(4, 0)
    assert tests == [f"ver against views, seed 0, sr: 60.00 against 20.00, 4/0 instructions only one succeeds, "
                     f"p = {p:.2g}"]
