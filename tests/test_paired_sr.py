"""benchmarks/paired_sr.py: the exact sign test against scipy's binomial test, the pairing by instruction, and the
errors for results that cannot be paired."""
import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import paired_sr  # noqa: E402


def _write(path, srs):
    path.write_text(json.dumps({"summary": {}, "per_episode": {k: {"sr": v, "spl": v} for k, v in srs.items()}}))
    return path


@pytest.mark.parametrize("only_a,only_b", [(358, 313), (10, 0), (3, 4), (0, 1), (423, 283)])
def test_the_sign_test_is_scipys_exact_binomial_test(only_a, only_b):
    stats = pytest.importorskip("scipy.stats")
    want = stats.binomtest(min(only_a, only_b), only_a + only_b, 0.5).pvalue
    assert paired_sr.sign_test(only_a, only_b) == pytest.approx(want, rel=1e-9)
    assert paired_sr.sign_test(0, 0) == 1.0


def test_pairs_by_instruction_and_refuses_what_cannot_be_paired(tmp_path, capsys):
    a = _write(tmp_path / "a_metrics.json", {"1_0": 100.0, "2_0": 100.0, "3_0": 0.0, "4_0": 100.0})
    b = _write(tmp_path / "b_metrics.json", {"4_0": 0.0, "3_0": 100.0, "2_0": 0.0, "1_0": 100.0})
    r = paired_sr.main([str(a), str(b)])
    assert (r["only_a"], r["only_b"], r["sr_a"], r["sr_b"]) == (2, 1, 75.0, 50.0)
    assert r["p"] == pytest.approx(1.0) and "only A 2, only B 1" in capsys.readouterr().out
    c = _write(tmp_path / "c_metrics.json", {"1_0": 100.0, "2_0": 0.0, "3_0": 0.0, "9_0": 0.0})
    with pytest.raises(SystemExit, match="different instructions.*9_0"):
        paired_sr.main([str(a), str(c)])
    with pytest.raises(SystemExit, match="episode 1_0 has no 'rgs'"):
        paired_sr.main([str(a), str(b), "--metric", "rgs"])
    (tmp_path / "bad.json").write_text("[1, 2]")
    with pytest.raises(SystemExit, match="bad.json: not an evaluate.py metrics file"):
        paired_sr.main([str(tmp_path / "bad.json"), str(b)])
    with pytest.raises(SystemExit, match="none.json: no such file"):
        paired_sr.main([str(tmp_path / "none.json"), str(b)])
