"""model.depth_cue: each cell's place against the depth the views see (ver_model.cva.depth_cue)."""
import numpy as np
import pytest
import torch

from ver_model.config import load_config
from ver_model.cva import depth_cue, project, volume_frame_extrinsics
from ver_model.data import to_device
from ver_model.perception import VERPerception
from tests.test_perception import _batch, _rig


def test_depth_cue_of_points_before_on_and_behind_a_wall():
    """A wall 3 m ahead of view 0 (heading 0 looks along +y; its z-depth is 3 at every pixel), nothing in the
    other views: a point 1 m ahead is free, one at 3 m on the surface, one at 5 m behind it, one behind the rig
    (in a view that saw nothing) unseen."""
    pos = np.array([2.0, -1.0, 1.45])
    K, E, hw = _rig(pos)
    ev = volume_frame_extrinsics(E, torch.tensor(pos, dtype=torch.float32)[None])
    depth = torch.zeros(1, 4, *hw)
    depth[0, 0] = 3.0
    pts = torch.tensor([[[0.0, 1.0, 0.0]], [[0.0, 3.1, 0.0]], [[0.0, 5.0, 0.0]], [[0.0, -2.0, 0.0]]])
    uv, mask, z = project(pts, K, ev, hw, with_depth=True)
    cue = depth_cue(z, uv, mask, depth, cell=0.5)[0]
    clamp, surface, free, behind, seen = cue.T
    assert seen.tolist() == [1, 1, 1, 0]
    assert free.tolist() == [1, 0, 0, 0] and behind.tolist() == [0, 0, 1, 0]
    assert surface[1] == pytest.approx(np.exp(-0.5 * 0.2 ** 2), rel=1e-4)     # 0.1 m behind = 0.2 cells
    assert surface[0] < 1e-3 and surface[2] < 1e-3
    assert clamp.tolist() == pytest.approx([1.0, -0.2 / 3, -1.0, 0.0], abs=1e-4)
    # a point seen by no view at all (below the rig's 60-degree field of view) is unseen too
    low = torch.tensor([[[0.0, 0.2, -3.0]]])
    uv, mask, z = project(low, K, ev, hw, with_depth=True)
    assert not mask.any() and depth_cue(z, uv, mask, depth, 0.5).abs().sum() == 0


def test_a_model_with_the_depth_cue_reads_depth_and_learns_through_it():
    cfg = load_config("tiny", ["model.depth_cue=true"])
    torch.manual_seed(0)
    model = VERPerception(cfg)
    batch = _batch(cfg)
    batch["depth"] = torch.rand(1, 4, 24, 32) * 4
    with pytest.raises(ValueError, match="depth_cue"):
        model({k: v for k, v in batch.items() if k != "depth"})
    with torch.device("meta"):                      # nothing of the cue is made off the model's device
        out = model(batch)
    assert all(v.device.type == "cpu" for v in out["occupancy"])
    loss, _ = model.loss(out, batch)
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.encoder.cue.parameters())
    model.eval()
    with torch.no_grad():
        vols = model(batch)["volumes"]
        blind = model(to_device(batch, "cpu", zero_images=True))["volumes"]
    # with the RGB and depth zeroed every cell is unseen: every level changes
    assert all((a - b).abs().amax() > 1e-3 for a, b in zip(vols, blind))
    assert VERPerception(load_config("tiny")).encoder.cue is None        # off by default (the paper reads RGB)


def test_checkpoints_from_before_the_cue_resume_without_it(tmp_path):
    from ver_model.perception import load_perception
    from ver_model.train import checkpoint

    cfg = load_config("tiny")
    d = cfg.to_dict()
    del d["model"]["depth_cue"]
    checkpoint.save(tmp_path / "old.pt", kind="perception", config=d, model=VERPerception(cfg).state_dict(), step=1)
    checkpoint.load(tmp_path / "old.pt", "perception", cfg.to_dict()["model"])          # resumes: no error
    assert load_perception(tmp_path / "old.pt").encoder.cue is None
    with pytest.raises(checkpoint.CheckpointError, match="depth_cue: checkpoint False vs config True"):
        checkpoint.load(tmp_path / "old.pt", "perception", load_config("tiny", ["model.depth_cue=true"]).to_dict()["model"])
