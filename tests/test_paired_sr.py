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
