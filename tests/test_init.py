"""train_nav.py --init: an agent starts from another navigation checkpoint's weights (an R2R agent fine-tuned on
R4R), with its text positions grown for the longer instructions; a checkpoint that does not fit is a clear error."""
import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from ver_model.agent import AgentConfig, VERAgent
from ver_model.train import checkpoint
from ver_sim.scene.errors import InputError

REPO = Path(__file__).resolve().parents[1]
from ver_model.nav_setup import init_weights

VOCAB = ["<pad>", "<unk>", "walk", "left", "stop"]


def _agent(seed, **kw):
    torch.manual_seed(seed)
    cfg = dict(dim=16, feat_dim=8, vocab_size=len(VOCAB), state_layers=1, global_layers=1, text_layers=1, heads=2,
               dropout=0.0, max_text_len=32)
    return VERAgent(AgentConfig(**{**cfg, **kw}))


def _save(tmp_path, agent, vocab=VOCAB, features="oracle"):
    path = tmp_path / "src.pt"
    checkpoint.save(path, kind="navigation", model=agent.state_dict(), step=0,
                    config={"agent": dataclasses.asdict(agent.cfg), "vocab": vocab, "features": features})
    return checkpoint.load(path, "navigation"), str(path)


def test_init_loads_every_weight_and_grows_the_text_positions(tmp_path):
    src = _agent(0)
    ck, path = _save(tmp_path, src)
    dst = _agent(1, max_text_len=48)
    fresh = dst.text.pos.weight.detach().clone()
    init_weights(dst, ck, path, VOCAB, "oracle")
    a, b = src.state_dict(), dst.state_dict()
    assert set(a) == set(b)
    for k in a:
        if k == "text.pos.weight":
            assert torch.equal(b[k][:32], a[k]) and torch.equal(b[k][32:], fresh[32:])
        else:
            assert torch.equal(a[k], b[k]), k


@pytest.mark.parametrize("change, word", [(dict(dim=8), "dim"), (dict(use_volume_state=False), "use_volume_state")])
def test_init_refuses_another_agent_config(tmp_path, change, word):
    ck, path = _save(tmp_path, _agent(0))
    dst = _agent(1, **change)
    with pytest.raises(InputError, match=word):
        init_weights(dst, ck, path, VOCAB, "oracle")


def test_init_reads_a_field_the_checkpoint_predates_as_its_default(tmp_path):
    """A checkpoint written before an AgentConfig field existed (view_cone, say) has no entry for it: it was
    trained with the field's default, so it starts an agent at the default and is refused by one that sets it."""
    src = _agent(0)
    ck, path = _save(tmp_path, src)
    del ck["config"]["agent"]["view_cone"]
    dst = _agent(1)
    init_weights(dst, ck, path, VOCAB, "oracle")
    assert all(torch.equal(v, dst.state_dict()[k]) for k, v in src.state_dict().items())
    with pytest.raises(InputError, match="view_cone: checkpoint 0.0, here 20.0"):
        init_weights(_agent(1, view_cone=20.0), ck, path, VOCAB, "oracle")


def test_init_may_add_the_progress_cue_at_zero(tmp_path):
    """An agent with the progress cue starts from a checkpoint without it: every weight loaded, the cue's
    embedding at zero (the agent decides as the checkpoint's). The other way round, or at another pace, it is
    another agent: refused."""
    src = _agent(0)
    ck, path = _save(tmp_path, src)
    dst = _agent(1, progress_cue=4.0)
    init_weights(dst, ck, path, VOCAB, "oracle")
    have = dst.state_dict()
    assert all(torch.equal(v, have[k]) for k, v in src.state_dict().items())
    assert set(have) - set(src.state_dict()) == {"progress_emb.weight"} and not have["progress_emb.weight"].any()
    ck2, path2 = _save(tmp_path, dst)
    with pytest.raises(InputError, match="progress_cue: checkpoint 4.0, here 0.0"):
        init_weights(_agent(1), ck2, path2, VOCAB, "oracle")
    with pytest.raises(InputError, match="progress_cue: checkpoint 4.0, here 3.0"):
        init_weights(_agent(1, progress_cue=3.0), ck2, path2, VOCAB, "oracle")


def test_init_refuses_another_vocabulary_or_features(tmp_path):
    ck, path = _save(tmp_path, _agent(0))
    with pytest.raises(InputError, match="vocabulary"):
        init_weights(_agent(1), ck, path, VOCAB[:-1] + ["right"], "oracle")
    with pytest.raises(InputError, match="features"):
        init_weights(_agent(1), ck, path, VOCAB, "out/feat/train")


def test_an_r2r_agent_fine_tunes_on_r4r(benchmark_dir, tmp_path):
    """The script: an R2R checkpoint starts an R4R run (R4R's joined instructions are longer than R2R's); the same
    run with another width exits 2 and names the field."""
    common = ["--data", str(benchmark_dir), "--features", "oracle", "--dim", "16", "--device", "cpu",
              "--steps", "0", "--pretrain-batch", "2", "--tasks", "sap"]
    run = lambda *a: subprocess.run([sys.executable, "scripts/train_nav.py", *common, *a], capture_output=True,
                                    text=True, timeout=600, cwd=REPO)
    r = run("--out", str(tmp_path / "r2r"), "--pretrain-steps", "1")
    assert r.returncode == 0, r.stderr[-2000:]
    src = tmp_path / "r2r" / "checkpoint.pt"
    r = run("--out", str(tmp_path / "r4r"), "--pretrain-steps", "1", "--dataset", "r4r", "--init", str(src))
    assert r.returncode == 0, r.stderr[-2000:]
    a = checkpoint.load(src, "navigation")
    b = checkpoint.load(tmp_path / "r4r" / "checkpoint.pt", "navigation")
    assert b["config"]["args"]["init"] == str(src)
    assert b["config"]["agent"]["max_text_len"] >= a["config"]["agent"]["max_text_len"]
    r = run("--out", str(tmp_path / "bad"), "--pretrain-steps", "1", "--dataset", "r4r", "--init", str(src),
            "--dim", "8")
    assert r.returncode == 2 and "dim" in r.stderr and "Traceback" not in r.stderr
