"""model.depth_cue: each cell's place against the depth the views see (ver_model.cva.depth_cue)."""
import numpy as np
import pytest
import torch

from ver_model.config import load_config
from ver_model.cva import depth_cue, project, surface_lift, surface_offsets, volume_frame_extrinsics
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
    cue = depth_cue(*surface_offsets(z, uv, mask, depth, cell=0.5))[0]
    clamp, surface, free, behind, seen = cue.T
    assert seen.tolist() == [1, 1, 1, 0]
    assert free.tolist() == [1, 0, 0, 0] and behind.tolist() == [0, 0, 1, 0]
    assert surface[1] == pytest.approx(np.exp(-0.5 * 0.2 ** 2), rel=1e-4)     # 0.1 m behind = 0.2 cells
    assert surface[0] < 1e-3 and surface[2] < 1e-3
    assert clamp.tolist() == pytest.approx([1.0, -0.2 / 3, -1.0, 0.0], abs=1e-4)
    # a point seen by no view at all (below the rig's 60-degree field of view) is unseen too
    low = torch.tensor([[[0.0, 0.2, -3.0]]])
    uv, mask, z = project(low, K, ev, hw, with_depth=True)
    assert not mask.any() and depth_cue(*surface_offsets(z, uv, mask, depth, 0.5)).abs().sum() == 0


@pytest.mark.parametrize("key, module", [("depth_cue", "cue"), ("surface_lift", "lift")])
def test_a_model_with_the_cue_or_the_lift_reads_depth_and_learns_through_it(key, module):
    cfg = load_config("tiny", [f"model.{key}=true"])
    torch.manual_seed(0)
    model = VERPerception(cfg)
    batch = _batch(cfg)
    batch["depth"] = torch.rand(1, 4, 24, 32) * 4
    with pytest.raises(ValueError, match=key):
        model({k: v for k, v in batch.items() if k != "depth"})
    with torch.device("meta"):                      # nothing of the cue or the lift is made off the model's device
        out = model(batch)
    assert all(v.device.type == "cpu" for v in out["occupancy"])
    loss, _ = model.loss(out, batch)
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in getattr(model.encoder, module).parameters())
    model.eval()
    with torch.no_grad():
        vols = model(batch)["volumes"]
        blind = model(to_device(batch, "cpu", zero_images=True))["volumes"]
    # with the RGB and depth zeroed every cell is unseen: every level changes
    assert all((a - b).abs().amax() > 1e-3 for a, b in zip(vols, blind))
    assert getattr(VERPerception(load_config("tiny")).encoder, module) is None   # off by default (the paper reads RGB)


def test_checkpoints_from_before_the_cue_resume_without_it(tmp_path):
    from ver_model.perception import load_perception
    from ver_model.train import checkpoint

    cfg = load_config("tiny")
    d = cfg.to_dict()
    del d["model"]["depth_cue"], d["model"]["surface_lift"]
    checkpoint.save(tmp_path / "old.pt", kind="perception", config=d, model=VERPerception(cfg).state_dict(), step=1)
    checkpoint.load(tmp_path / "old.pt", "perception", cfg.to_dict()["model"])          # resumes: no error
    old = load_perception(tmp_path / "old.pt").encoder
    assert old.cue is None and old.lift is None
    with pytest.raises(checkpoint.CheckpointError, match="depth_cue: checkpoint False vs config True"):
        checkpoint.load(tmp_path / "old.pt", "perception", load_config("tiny", ["model.depth_cue=true"]).to_dict()["model"])


def test_surface_lift_of_points_before_on_and_behind_a_wall():
    """model.surface_lift: the wall 3 m ahead of view 0 again, with a feature map that is each pixel's column: the
    point on the wall gets the feature at its pixel times exp(-s^2 / 2), the points 1 m before it and 2 m behind it
    (|s| >= 3 cells) and the point no view sees get nothing; the gradient reaches the feature map at that pixel."""

    pos = np.array([2.0, -1.0, 1.45])
    K, E, hw = _rig(pos)
    ev = volume_frame_extrinsics(E, torch.tensor(pos, dtype=torch.float32)[None])
    depth = torch.zeros(1, 4, *hw)
    depth[0, 0] = 3.0
    fh, fw = hw[0] // 4, hw[1] // 4
    col = torch.arange(fw, dtype=torch.float32).expand(fh, fw)
    feats = torch.stack([col, 2 * col + 1]).expand(1, 4, 2, fh, fw).clone().requires_grad_(True)
    pts = torch.tensor([[[0.0, 1.0, 0.0]], [[0.0, 3.1, 0.0]], [[0.0, 5.0, 0.0]], [[0.0, -2.0, 0.0]]])
    uv, mask, z = project(pts, K, ev, hw, with_depth=True)
    lift = surface_lift(feats, uv, *surface_offsets(z, uv, mask, depth, cell=0.5))[0]
    on_wall = float(np.exp(-0.5 * 0.2 ** 2))
    u = float(uv[0, 0, 1, 0, 0]) * fw - 0.5                       # the wall point's column in feature pixels
    assert lift[1].tolist() == pytest.approx([u * on_wall, (2 * u + 1) * on_wall], rel=1e-4)
    assert lift[[0, 2, 3]].abs().sum() == 0
    lift[1, 0].backward()
    grad = feats.grad[0]
    assert grad[1:].abs().sum() == 0 and grad[0, 1].abs().sum() == 0             # view 0, channel 0 only
    assert float(grad[0, 0].sum()) == pytest.approx(on_wall, rel=1e-4)           # the bilinear weights sum to 1


def test_surface_lift_equals_a_dense_grid_sample_of_every_view_and_cell():
    """The sparse gather against the dense formula it stands for (B = 2, float64, every pair kept): the mean over the
    views and anchors that see a cell of grid_sample(feature) * exp(-s^2 / 2), values and gradients."""
    import torch.nn.functional as F

    g = torch.Generator().manual_seed(0)
    b, v, c, fh, fw, n, a, h, w, cell = 2, 3, 5, 6, 7, 50, 2, 12, 14, 0.5
    feats = torch.randn(b, v, c, fh, fw, dtype=torch.float64, generator=g, requires_grad=True)
    uv = torch.rand(b, v, n, a, 2, dtype=torch.float64, generator=g) * 1.2 - 0.1        # some outside the image
    mask = (uv > 0).all(-1) & (uv < 1).all(-1)
    z = torch.rand(b, v, n, a, dtype=torch.float64, generator=g) * 4
    depth = torch.rand(b, v, h, w, dtype=torch.float64, generator=g) * 4
    depth[0, 1] = 0                                                                      # a view that sees nothing
    offsets = surface_offsets(z, uv, mask, depth, cell)
    lift = surface_lift(feats, uv, *offsets, band=1e9)
    grid = (2 * uv - 1).reshape(b * v, n * a, 1, 2)
    d = F.grid_sample(depth.reshape(b * v, 1, h, w), grid, mode="nearest", align_corners=False).view(b, v, n, a)
    seen = mask & (d > 0)
    weight = torch.exp(-0.5 * ((d - z) / cell) ** 2) * seen
    sample = F.grid_sample(feats.reshape(b * v, c, fh, fw), grid, align_corners=False).view(b, v, c, n, a)
    dense = (sample * weight[:, :, None]).sum((1, 4)).transpose(1, 2) / seen.sum((1, 3)).clamp(min=1)[..., None]
    assert lift.abs().amax() > 0.1
    assert torch.allclose(lift, dense, atol=1e-12)
    up = torch.randn(lift.shape, dtype=torch.float64, generator=g)
    g1, = torch.autograd.grad((lift * up).sum(), feats)
    g2, = torch.autograd.grad((dense * up).sum(), feats)
    assert torch.allclose(g1, g2, atol=1e-12)
    # the default band drops only pairs more than 3 cells from the surface, which weigh under exp(-4.5)
    assert (surface_lift(feats, uv, *offsets) - dense).abs().amax() < 0.05 * dense.abs().amax()
    # one gather plan serves maps of the same size with other channels (the semantic lift shares the features')
    from ver_model.cva import lift_weights

    plan = lift_weights(uv, *offsets, (fh, fw))
    other = torch.randn(b, v, 3, fh, fw, dtype=torch.float64, generator=g)
    assert torch.equal(surface_lift(feats, uv, *offsets, weights=plan), surface_lift(feats, uv, *offsets))
    assert torch.equal(surface_lift(other, uv, *offsets, weights=plan), surface_lift(other, uv, *offsets))
