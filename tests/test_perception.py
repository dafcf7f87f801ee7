"""The VER perception model: shapes, heads, a training step, checkpoints, metrics (the CVA: test_cva.py)."""
import numpy as np
import pytest
import torch

from ver_model.config import load_config
from ver_model.cva import volume_frame_extrinsics
from ver_model.encoder import VEREncoder, VolumeContext, cell_centres, level_shapes
from ver_model.perception import VERPerception
from ver_model.perception_metrics import DetectionMetric, LayoutMetric, OccupancyMetric, voc_ap
from ver_model.train import checkpoint
from ver_sim import geometry


def _rig(position, n=4, w=32, h=24):
    heads, elevs = geometry.view_angles(n, (0.0,))
    k = geometry.intrinsic_from_vfov(w, h, np.deg2rad(60))
    m = geometry.camera_matrices(position, heads, elevs, k)
    t = lambda a: torch.tensor(a, dtype=torch.float32)[None]      # noqa: E731
    return t(m["intrinsic_cv"]), t(m["extrinsic_cv"]), (h, w)


def test_memory_decoder_layer_is_the_stock_decoder_layer():
    """The detection and layout heads' decoder layer moves the queries into the memory's space instead of
    projecting every memory token: the same outputs and gradients as nn.TransformerDecoderLayer with the same
    state dict (which loads into either)."""
    from torch import nn

    from ver_model.layers import MemoryDecoderLayer
    torch.manual_seed(4)
    stock = nn.TransformerDecoderLayer(16, 4, 32, 0.0, batch_first=True)
    with torch.no_grad():
        stock.multihead_attn.in_proj_bias.normal_()          # the key and value biases are not zero
    ours = MemoryDecoderLayer(16, 4, 32, 0.0, batch_first=True)
    ours.load_state_dict(stock.state_dict(), strict=True)
    x = torch.randn(2, 5, 16, requires_grad=True)
    mem = torch.randn(2, 16, 40).transpose(1, 2).requires_grad_()   # (B, N, C) as the heads get it: a transposed view
    probe = torch.randn(2, 5, 16)
    outs = [layer(x, mem) for layer in (stock, ours)]
    grads = [torch.autograd.grad((o * probe).sum(), [x, mem, *layer.parameters()]) for o, layer in zip(outs, (stock, ours))]
    assert torch.allclose(outs[0], outs[1], atol=1e-5)
    assert all(torch.allclose(a, b, atol=1e-5) for a, b in zip(*grads))


def test_volume_deformable_attention_samples_where_its_reference_point_is():
    """With zero offsets and identity projections the 3D deformable attention returns the volume at its
    reference point: a volume whose channels are its cells' x, y and z (normalised) gives back the point."""
    from ver_model.heads.query import VolumeDeformableAttention

    shape = (4, 6, 8)                                                   # (Z, Y, X)
    att = VolumeDeformableAttention(3, 1, 2, shape)
    with torch.no_grad():
        att.offsets.bias.zero_()
        for lin in (att.value, att.out):
            lin.weight.copy_(torch.eye(3))
    c = cell_centres(shape, (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))[:, 0]      # (Z*Y*X, 3) x, y, z in [0, 1]
    volume = c.T.reshape(1, 3, *shape)
    ref = torch.tensor([[[0.30, 0.55, 0.40], [c[17, 0], c[17, 1], c[17, 2]]]])   # between centres, and on one
    out = att(torch.randn(1, 2, 3), ref, volume)
    assert torch.allclose(out, ref, atol=1e-5)                          # trilinear is exact for a linear field
    with torch.no_grad():                                               # an offset of one cell along +x, in cells
        att.offsets.bias.copy_(torch.tensor([1.0, 0, 0, 1.0, 0, 0]))
    out = att(torch.randn(1, 2, 3), ref, volume)
    assert torch.allclose(out[..., 0], ref[..., 0] + 1 / shape[2], atol=1e-5)
    assert torch.allclose(out[..., 1:], ref[..., 1:], atol=1e-5)


def test_deformable_head_refines_its_boxes_and_reads_the_volume():
    """Every decoder layer gives boxes inside the volume; each layer's centre starts from the previous
    layer's; different volumes give different boxes; the loss reaches the volume."""
    from ver_model.heads.query import DeformableQueryHead

    torch.manual_seed(0)
    head = DeformableQueryHead(16, 5, 11, 3, 2, 2, 32, (-6.0, -6.0, -1.5), (6.0, 6.0, 2.0), (4, 15, 15))
    vol = torch.randn(2, 16, 4, 15, 15, requires_grad=True)
    outs = head(vol)
    assert len(outs) == 3 and all(lg.shape == (2, 5, 11) and bx.shape == (2, 5, 7) for lg, bx in outs)
    for _, bx in outs:
        assert (bx[..., 0].abs() <= 6).all() and (bx[..., 2] >= -1.5).all() and (bx[..., 2] <= 2).all()
        assert (bx[..., 3:6] > 0).all()
    assert not torch.allclose(outs[-1][1][0], outs[-1][1][1], atol=1e-3)   # two volumes, two sets of boxes
    sum(bx.sum() + lg.sum() for lg, bx in outs).backward()
    assert vol.grad.abs().sum() > 0


def test_fixed_batch_per_class_iou_by_hand():
    from ver_model.diagnostics import per_class_iou

    target = torch.tensor([[[0, 1, 1, 2, 255]]])                  # (B, Z, N): empty, wall x2, floor, ignored
    pred = torch.tensor([[[1, 1, 0, 2, 1]]])                      # one wall right, one missed, one false (ignored cell)
    logits = torch.nn.functional.one_hot(pred, 17).permute(0, 3, 1, 2).float()
    iou = per_class_iou(logits, target)
    assert iou == {"wall": pytest.approx(100 / 3), "floor": 100.0}   # wall: 1 / (2 true + 1 false)


def test_checkpoints_from_before_the_box_head_option_load_with_the_dense_head(tmp_path):
    from ver_model.perception import load_perception

    cfg = load_config("tiny", ["model.box_head=dense"])
    model = VERPerception(cfg)
    d = cfg.to_dict()
    del d["model"]["box_head"]
    checkpoint.save(tmp_path / "old.pt", kind="perception", config=d, model=model.state_dict(), step=1)
    assert load_perception(tmp_path / "old.pt").cfg.model.box_head == "dense"
    from ver_cli.demo import stale_perception           # make demo retrains such a model instead of failing

    assert "another model config (box_head" in stale_perception(tmp_path / "old.pt")
    now = load_config("tiny")
    checkpoint.save(tmp_path / "now.pt", kind="perception", config=now.to_dict(), model=VERPerception(now).state_dict(),
                    step=1)
    assert stale_perception(tmp_path / "now.pt") is None and stale_perception(tmp_path / "none.pt") is None
    with pytest.raises(ValueError, match="model.box_head must be deformable or dense"):
        VERPerception(load_config("tiny", ["model.box_head=detr"]))


@pytest.mark.parametrize("upsample,context", [("deconv", 0), ("trilinear", 0), ("none", 0), ("deconv", 3),
                                               ("none", 3)])
def test_every_level_has_its_shape(upsample, context):
    cfg = load_config("tiny", [f"model.upsample={upsample}", "model.levels=2", f"model.volume_context={context}"])
    enc = VEREncoder(cfg.model)
    # upsample=none computes the finest level alone, so only that level can have the convolution
    assert sorted(enc.context) == ([] if not context else ["2"] if upsample == "none" else ["0", "1", "2"])
    K, E, hw = _rig(np.zeros(3))
    feats = torch.randn(1, 4, cfg.model.dim, 3, 4)
    outs = enc(feats, K, volume_frame_extrinsics(E, torch.zeros(1, 3)), hw)
    assert [tuple(o.shape[2:]) for o in outs] == [(4, 15, 15), (8, 30, 30), (16, 60, 60)] == level_shapes(cfg.model)
    assert all(o.shape[:2] == (1, cfg.model.dim) for o in outs)


def test_volume_context_lets_a_cell_see_its_neighbours():
    """model.volume_context: a change in one cell reaches its 5x5x5 neighbourhood (two 3^3 convolutions) and,
    beyond it, only through GroupNorm's statistics; without it the deconvolution keeps each cell to its children."""
    torch.manual_seed(0)
    ctx = VolumeContext(16).eval()
    vol = torch.randn(1, 16, 9, 9, 9)
    moved = vol.clone()
    moved[0, :, 4, 4, 4] += 5.0
    with torch.no_grad():
        change = (ctx(moved) - ctx(vol)).abs().amax(1)[0]           # (Z, Y, X)
    assert change[4, 4, 6] > 20 * change[4, 4, 7:].amax() and change[4, 6, 4] > 20 * change[4, 7:, 4].amax()
    assert change[4, 4, 6] > 1e-2
    cfg = load_config("tiny", ["model.levels=2", "model.volume_context=2"]).model
    enc = VEREncoder(cfg)
    assert sorted(enc.context) == ["0", "1"]                        # the two coarsest levels, not the finest
    coarse = torch.randn(1, cfg.dim, 4, 15, 15)
    bumped = coarse.clone()
    bumped[0, :, 2, 7, 7] += 5.0
    with torch.no_grad():
        fine = (enc.ups[0](bumped) - enc.ups[0](coarse)).abs().amax(1)[0]
    near = fine[4:6, 14:16, 14:16].amin()                            # the bumped cell's own 8 children
    assert fine[4:6, 14:16, 16:].amax() < near / 20              # its neighbour's: GroupNorm's coupling alone
    with pytest.raises(ValueError, match="model.volume_context must be 0..3"):
        VEREncoder(load_config("tiny", ["model.levels=2", "model.volume_context=4"]).model)


def test_cell_centres_follow_the_grid_convention():
    pts = cell_centres((4, 15, 15), (-6, -6, -1.5), (6, 6, 2.0))
    centres = geometry.GridSpec(shape=(4, 15, 15)).cell_centres().reshape(-1, 3)
    assert np.allclose(pts[:, 0].numpy(), centres, atol=1e-5)


def _batch(cfg):
    torch.manual_seed(1)
    K, E, hw = _rig(np.array([0.0, 0.0, 1.5]), n=4, w=32, h=24)
    shapes = level_shapes(cfg.model)
    occ = []
    for z, y, x in shapes:
        t = torch.zeros(1, z, y, x, dtype=torch.long)
        t[:, 0] = 2                                     # a floor
        t[:, :, : y // 4] = 1                           # a wall
        occ.append(t)
    return {"rgb": torch.randint(0, 255, (1, 4, 24, 32, 3), dtype=torch.uint8), "intrinsic_cv": K, "extrinsic_cv": E,
            "position": torch.tensor([[0.0, 0.0, 1.5]]), "occupancy": occ,
            "targets": [(torch.tensor([1, 4]), torch.tensor([[1.0, 2.0, -1.0, 1.0, 0.8, 0.7, 0.2], [-2.0, 1.0, -1.2, 2.0, 1.5, 0.5, 0.0]]))],
            "layout": torch.tensor([[0.5, 0.3, 0.0, 4.0, 3.5, 2.8, 0.0]]), "layout_valid": torch.tensor([True]), "ids": ["x"]}


def test_one_training_step_lowers_the_loss_on_a_fixed_batch():
    cfg = load_config("tiny")
    torch.manual_seed(0)
    model = VERPerception(cfg)
    batch = _batch(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(6):
        loss, parts = model.loss(model(batch), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(parts["total"])
    assert losses[-1] < losses[0]
    assert set(parts) >= {"occupancy", "detection", "layout", "total"}


def test_tasks_can_be_switched_off():
    cfg = load_config("tiny", ["loss.tasks=[occupancy]"])
    model = VERPerception(cfg)
    batch = _batch(cfg)
    _, parts = model.loss(model(batch), batch)
    assert "detection" not in parts and "layout" not in parts and "occupancy" in parts


def test_checkpoints_refuse_another_config_and_a_truncated_file(tmp_path):
    cfg = load_config("tiny")
    model = VERPerception(cfg)
    checkpoint.save(tmp_path / "c.pt", kind="perception", config=cfg.to_dict(), model=model.state_dict(), step=1)
    ck = checkpoint.load(tmp_path / "c.pt", "perception", cfg.to_dict()["model"])
    assert ck["step"] == 1
    other = load_config("tiny", ["model.dim=32"])
    with pytest.raises(checkpoint.CheckpointError, match=r"another model config \(dim: checkpoint 16 vs config 32"):
        checkpoint.load(tmp_path / "c.pt", "perception", other.to_dict()["model"])
    data = (tmp_path / "c.pt").read_bytes()
    (tmp_path / "t.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(checkpoint.CheckpointError, match="truncated"):
        checkpoint.load(tmp_path / "t.pt", "perception")
    checkpoint.save(tmp_path / "n.pt", kind="perception", model=model.state_dict(), step=1)    # no config
    with pytest.raises(checkpoint.CheckpointError, match="n.pt: field 'config' is missing"):
        checkpoint.load(tmp_path / "n.pt", "perception")


def test_occupancy_metric_by_hand():
    m = OccupancyMetric()
    gt = np.array([0, 0, 1, 1, 2, 255])
    pred = np.array([0, 1, 1, 2, 2, 3])
    m.add(pred, gt)
    r = m.compute()
    # geometry: tp = 3 (gt 1,1,2 all predicted occupied), fp = 1, fn = 0 -> 75
    assert np.isclose(r["iou"], 75.0)
    # class 1: tp 1, pred 2, gt 2 -> 1/3 ; class 2: tp 1, pred 2, gt 1 -> 1/2
    assert np.isclose(r["miou"], 100 * (1 / 3 + 1 / 2) / 2)


def test_detection_metric_by_hand():
    gt = np.array([[0, 0, 0, 1, 1, 1, 0.0], [5, 5, 0, 1, 1, 1, 0.3]])
    m = DetectionMetric(0.5)
    m.add("a", gt, np.array([0, 0]), np.array([0.9, 0.8]), gt, np.array([0, 0]))
    assert np.isclose(m.compute()["map"], 100) and np.isclose(m.compute()["mar"], 100)
    m = DetectionMetric(0.5)
    far = gt + np.array([20, 0, 0, 0, 0, 0, 0])
    m.add("a", np.r_[far[:1], gt[1:]], np.array([0, 0]), np.array([0.9, 0.8]), gt, np.array([0, 0]))
    r = m.compute()           # a false positive ranked first, then a hit: AP = 0.5 * 0.5
    assert np.isclose(r["map"], 25) and np.isclose(r["mar"], 50)
    assert np.isclose(voc_ap(np.array([0.5, 1.0]), np.array([1.0, 1.0])), 1.0)


def test_layout_metric_and_box_iou_by_hand():
    m = LayoutMetric()
    box = np.array([0, 0, 1, 4, 3, 2.5, 0.1])
    m.add(box, box)
    shifted = box + np.array([2 * np.cos(0.1), 2 * np.sin(0.1), 0, 0, 0, 0, 0])   # half its length along its axis: IoU 1/3
    m.add(shifted, box)
    assert np.isclose(m.compute()["layout_iou"], 100 * (1 + 1 / 3) / 2)


def test_vit_backbone_loads_a_local_timm_file_and_refuses_others(tmp_path):
    from ver_model.backbone import _TIMM, ViTBackbone

    # a timm-named state dict of the right shapes, made by inverting our key map
    inverse = {}
    for timm_key, ours in _TIMM.items():
        if "{}" in ours:
            for i in range(12):
                inverse[ours.format(i)] = f"blocks.{i}.{timm_key}"
        else:
            inverse[ours] = timm_key
    shapes = {"patch.weight": (768, 3, 16, 16), "patch.bias": (768,), "pos": (1, 197, 768), "norm.weight": (768,), "norm.bias": (768,)}
    layer = torch.nn.TransformerEncoderLayer(768, 12, 3072, 0.0, activation="gelu", batch_first=True, norm_first=True)
    for k, v in layer.state_dict().items():
        for i in range(12):
            shapes[f"blocks.layers.{i}.{k}"] = tuple(v.shape)
    sd = {inverse[k]: torch.full(s, 0.01) for k, s in shapes.items()}
    sd["cls_token"] = torch.zeros(1, 1, 768)
    torch.save(sd, tmp_path / "vit.pth")
    vit = ViTBackbone(32, str(tmp_path / "vit.pth"))
    assert torch.allclose(vit.patch.weight, torch.full((768, 3, 16, 16), 0.01))
    assert vit(torch.zeros(2, 3, 64, 48)).shape == (2, 32, 4, 3)
    torch.save({"something": torch.zeros(3)}, tmp_path / "other.pth")
    with pytest.raises(ValueError, match="not a timm ViT-B/16 state dict"):
        ViTBackbone(32, str(tmp_path / "other.pth"))
    with pytest.raises(ValueError, match="nothing is downloaded"):
        ViTBackbone(32, None)


def _two_scenes(cfg):
    """Two viewpoints with the same rig whose labels differ only as their pictures do: a red scene with a
    wall on the -y side, a blue one with the wall on the +y side (no position can tell them apart)."""
    b = _batch(cfg)
    rgb = torch.zeros(2, 4, 24, 32, 3, dtype=torch.uint8)
    rgb[0, ..., 0] = 220
    rgb[1, ..., 2] = 220
    occ = []
    for t in b["occupancy"]:
        z, y = t.shape[1], t.shape[2]
        a, c = torch.zeros_like(t), torch.zeros_like(t)
        a[:, :, : y // 4], c[:, :, -(y // 4):] = 1, 1
        occ.append(torch.cat([a, c]))
    two = lambda x: torch.cat([x, x])                    # noqa: E731
    return {**b, "rgb": rgb, "intrinsic_cv": two(b["intrinsic_cv"]), "extrinsic_cv": two(b["extrinsic_cv"]),
            "position": two(b["position"]), "occupancy": occ, "targets": b["targets"] * 2,
            "layout": two(b["layout"]), "layout_valid": two(b["layout_valid"]), "ids": ["red", "blue"]}


def test_a_model_that_learns_from_its_images_loses_more_with_them_zeroed():
    from ver_model.data import to_device

    cfg = load_config("tiny", ["loss.tasks=[occupancy]"])
    torch.manual_seed(0)
    model = VERPerception(cfg)
    batch = _two_scenes(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    for _ in range(150):           # it first fits the per-cell prior, then separates the scenes by their pictures
        loss, _ = model.loss(model(batch), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        seen = model.loss(model(batch), batch)[0]
        blind = to_device(batch, "cpu", zero_images=True)
        zeroed = model.loss(model(blind), blind)[0]
    assert not blind["rgb"].any() and batch["rgb"].any()
    assert zeroed > 1.5 * seen, (float(seen), float(zeroed))


def test_detection_and_layout_are_supervised_at_every_level_and_the_weights_apply_once():
    from ver_model.losses import detection_loss, layout_loss

    cfg = load_config("tiny", ["model.levels=2"])
    torch.manual_seed(0)
    model = VERPerception(cfg)
    batch = _batch(cfg)
    out = model(batch)
    assert model.box_levels == [0, 1, 2] and len(out["det_layers"]) == 3
    assert all(len(level) == cfg.model.decoder_layers for level in out["det_layers"])
    assert out["det_boxes"] is out["det_layers"][-1][-1][1]                    # the finest level's last layer is evaluated
    _, parts = model.loss(out, batch)
    lc = cfg.loss
    dets = [d for level in out["det_layers"] for d in level]
    want = sum(detection_loss(lg, bx, batch["targets"], lc, (1.0, 1.0, 1.0))[0] for lg, bx in dets) / len(dets)
    assert parts["detection"] == pytest.approx(float(want), rel=1e-5)
    lays = [x for level in out["layout_layers"] for x in level]
    lay = sum(layout_loss(x, batch["layout"], batch["layout_valid"], lc)[0] for x in lays) / len(lays)
    occ = parts["occupancy"]
    assert parts["total"] == pytest.approx(2.0 * occ + 0.25 * float(want) + 0.25 * float(lay), rel=1e-5)
    assert cfg.loss.effective() == ((2.0, 0.25, 0.25), (1.0, 1.0, 1.0))
    released = load_config("tiny", ["loss.released_weights=true"]).loss.effective()
    assert released == ((1.0, 1.0, 0.25), (2.0, 0.25, 0.0))
    one = VERPerception(load_config("tiny", ["model.levels=2", "model.det_all_levels=false", "model.det_level=1"]))
    assert one.box_levels == [1] and len(one(batch)["det_layers"]) == 1


def test_no_tensor_of_a_perception_forward_is_made_off_the_model_device():
    """With the default device set to 'meta', a tensor created in the forward without device= would
    land there and meet the CPU model: an error."""
    cfg = load_config("tiny", ["model.depth_input=true"])
    model = VERPerception(cfg)
    batch = _batch(cfg)
    batch["depth"] = torch.rand(1, 4, 24, 32) * 4
    with torch.device("meta"):
        out = model(batch)
        loss, _ = model.loss(out, batch)
    assert loss.device.type == "cpu" and all(v.device.type == "cpu" for v in out["occupancy"])
    with pytest.raises(ValueError, match="depth"):
        model({k: v for k, v in batch.items() if k != "depth"})


def test_viewpoint_variance_share():
    from ver_model.perception_metrics import viewpoint_variance_share

    rng = np.random.default_rng(0)
    const = np.broadcast_to(rng.normal(size=(1, 4, 2, 3, 3)), (10, 4, 2, 3, 3))
    assert viewpoint_variance_share(const) == pytest.approx(0.0, abs=1e-12)      # a per-cell constant
    noise = rng.normal(size=(2000, 4, 2, 3, 3))
    assert viewpoint_variance_share(noise) == pytest.approx(1.0, abs=0.02)        # nothing per cell


def test_a_heading_stride_reads_the_same_views_in_the_dataset_the_viewer_and_live_mode():
    """model.heading_stride = 2: the dataset and the viewer's overlay read views e * 12 + 0, 2, ..., 10 of a 36-view
    rendering (heading_views); live mode renders 6 headings, which are those views' angles, heading and elevation."""
    import numpy as np

    from ver_model.config import load_config
    from ver_model.data import heading_views
    from ver_model.nav_setup import live_rig
    from ver_model.perception import VERPerception
    from ver_sim.render import CameraRig

    assert heading_views(12, 3, 2) == [0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30, 32, 34]
    assert heading_views(12, 3, 1) == list(range(36))
    model = VERPerception(load_config("tiny", ["model.heading_stride=2"]))
    rig = live_rig(model, 48)
    assert (rig.headings, rig.n_views, rig.width, rig.height) == (6, 18, 48, 48)
    full_h, full_e = CameraRig().angles()
    live_h, live_e = rig.angles()
    pick = heading_views(12, 3, 2)
    np.testing.assert_allclose(np.asarray(live_h), np.asarray(full_h)[pick], atol=1e-9)
    np.testing.assert_allclose(np.asarray(live_e), np.asarray(full_e)[pick], atol=1e-9)
    assert live_rig(None, 96).n_views == 36 and live_rig(VERPerception(load_config("tiny")), 96).n_views == 36
