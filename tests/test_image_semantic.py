"""model.image_semantic: a 2D semantic head on the backbone's maps, trained on the rendered per-pixel classes."""
import math

import numpy as np
import pytest
import torch

from ver_model.config import load_config
from ver_model.heads.image_semantic import image_semantic_loss, pixel_confusion, pixel_targets
from ver_model.perception import VERPerception
from ver_model.train.perception import pixel_iou
from ver_sim.categories import IGNORE, NUM_CLASSES
from tests.test_perception import _batch


def _labels(b=1, v=2, h=8, w=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, NUM_CLASSES, (b, v, h, w), generator=g).to(torch.uint8)


def test_surfaces_of_no_class_and_ignored_pixels_carry_no_label():
    sem = torch.tensor([[[[0, 1], [255, 16]]]], dtype=torch.uint8)
    assert pixel_targets(sem).tolist() == [[[IGNORE, 1], [IGNORE, 16]]]


def test_the_loss_is_zero_for_the_labels_and_log_k_for_a_uniform_guess():
    sem = _labels()
    t = pixel_targets(sem)                                   # (2, 8, 8): logits at the labels' own size
    sure = torch.nn.functional.one_hot(t.clamp(max=NUM_CLASSES - 1), NUM_CLASSES).permute(0, 3, 1, 2).float() * 50
    assert image_semantic_loss(sure, sem).item() < 1e-6
    assert image_semantic_loss(torch.zeros(2, NUM_CLASSES, 8, 8), sem).item() == pytest.approx(math.log(NUM_CLASSES), rel=1e-5)
    # what a pixel of class 0 (no class of ours) holds does not change the loss
    logits = torch.randn(2, NUM_CLASSES, 8, 8)
    assert (t == IGNORE).any()
    mixed = torch.where((t == IGNORE)[:, None], torch.randn(2, NUM_CLASSES, 8, 8) * 10, logits)
    assert image_semantic_loss(mixed, sem).item() == pytest.approx(image_semantic_loss(logits, sem).item(), rel=1e-6)


def test_coarse_logits_are_upsampled_to_the_labels():
    """Logits at a quarter of the labels' size: a map constant per 4x4 block scores its blocks exactly."""
    coarse = torch.zeros(1, NUM_CLASSES, 2, 2)
    coarse[0, 1, 0, :] = 20.0                                # top half: wall
    coarse[0, 2, 1, :] = 20.0                                # bottom half: floor
    sem = torch.ones(1, 1, 8, 8, dtype=torch.uint8)
    sem[..., 4:, :] = 2
    conf = pixel_confusion(coarse, sem)
    assert conf[1, 1] == 32 and conf[2, 2] == 32 and conf.sum() == 64
    res = pixel_iou(conf.numpy())
    assert res["miou"] == 100.0 and res["pixel_acc"] == 100.0
    assert res["per_class_iou"][0] == 100.0 and res["per_class_iou"][1] == 100.0 and res["per_class_iou"][2] is None


def test_pixel_iou_of_a_known_confusion():
    conf = np.zeros((NUM_CLASSES, NUM_CLASSES), np.int64)
    conf[1, 1], conf[1, 2], conf[2, 2], conf[6, 1] = 6, 2, 2, 2     # wall 6 right, 2 as floor; floor 2; chair 2 as wall
    res = pixel_iou(conf)
    assert res["per_class_iou"][0] == pytest.approx(100 * 6 / 10)    # wall: 6 / (8 labelled + 8 predicted - 6)
    assert res["per_class_iou"][1] == pytest.approx(100 * 2 / 4)     # floor: 2 / (2 + 4 - 2)
    assert res["per_class_iou"][5] == 0.0                            # chair: labelled, never predicted
    assert res["miou"] == pytest.approx((60 + 50 + 0) / 3)
    assert res["pixel_acc"] == pytest.approx(100 * 8 / 12)


def test_the_head_trains_the_backbone_and_needs_the_pixel_classes():
    cfg = load_config("tiny", ["model.image_semantic=true", "loss.tasks=[occupancy]"])
    torch.manual_seed(0)
    model = VERPerception(cfg)
    batch = _batch(cfg)
    batch["semantic"] = _labels(1, 4, 24, 32)
    out = model(batch)
    s = model.backbone.stride
    assert out["image_semantic"].shape == (4, NUM_CLASSES, 24 // s, 32 // s)
    with pytest.raises(ValueError, match="semantic"):
        model.loss(out, {k: v for k, v in batch.items() if k != "semantic"})
    loss, parts = model.loss(out, batch)
    assert "image_semantic" in parts and parts["total"] > parts["image_semantic"] > 0
    # the 2D loss alone reaches the backbone (and its head), not the volume's heads
    model.zero_grad()
    image_semantic_loss(out["image_semantic"], batch["semantic"]).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.image_semantic.parameters())
    assert model.backbone.proj.weight.grad.abs().sum() > 0
    assert all(p.grad is None for p in model.occ.parameters())
    # a few steps on the fixed batch lower the 2D loss
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3)
    first = None
    for _ in range(8):
        loss, parts = model.loss(model(batch), batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        first = parts["image_semantic"] if first is None else first
    assert parts["image_semantic"] < first
    # weight 0 leaves it out of the loss; off by default (the paper supervises the volume alone)
    model.cfg.loss.image_semantic = 0.0
    assert "image_semantic" not in model.loss(model(batch), batch)[1]
    assert VERPerception(load_config("tiny")).image_semantic is None


def test_checkpoints_from_before_the_head_load_without_it(tmp_path):
    from ver_model.perception import load_perception
    from ver_model.train import checkpoint

    cfg = load_config("tiny")
    d = cfg.to_dict()
    del d["model"]["image_semantic"], d["loss"]["image_semantic"]
    checkpoint.save(tmp_path / "old.pt", kind="perception", config=d, model=VERPerception(cfg).state_dict(), step=1)
    assert load_perception(tmp_path / "old.pt").image_semantic is None
    with pytest.raises(checkpoint.CheckpointError, match="image_semantic: checkpoint False vs config True"):
        checkpoint.load(tmp_path / "old.pt", "perception", load_config("tiny", ["model.image_semantic=true"]).to_dict()["model"])


def test_the_lifted_2d_classes_fill_the_cells_the_depth_reaches():
    """One camera at the viewpoint looking along +x at a wall 2 m away (every pixel at depth 2): the 2D head's class
    lands in the cells at x = 2 m within the view's 90 degree cone, and nowhere else; class 0 is never lifted."""
    from ver_model.heads.image_semantic import lift_image_classes
    from ver_sim.geometry import GridSpec

    h = w = 16
    logits = torch.zeros(1, NUM_CLASSES, 4, 4)
    logits[:, 0], logits[:, 7] = 9.0, 5.0                      # "empty" scores highest, but is never a pixel's class
    k = torch.tensor([[w / 2, 0, w / 2], [0, h / 2, h / 2], [0, 0, 1]], dtype=torch.float32)
    r = torch.tensor([[0, -1, 0], [0, 0, -1], [1, 0, 0]], dtype=torch.float32)    # OpenCV camera looking along +x
    centre = torch.tensor([1.0, 2.0, 0.5])
    ext = torch.eye(4)
    ext[:3, :3], ext[:3, 3] = r, -r @ centre
    batch = {"depth": torch.full((1, 1, h, w), 2.0), "intrinsic_cv": k[None, None], "extrinsic_cv": ext[None, None],
             "position": centre[None]}
    spec = GridSpec((-6.0, -6.0, -1.5), (6.0, 6.0, 2.0), (4, 15, 15))
    (grid,) = lift_image_classes(logits, batch, [spec])
    occupied = np.argwhere(grid)
    assert set(np.unique(grid)) == {0, 7}
    assert (occupied[:, 2] == 10).all()                      # x = 2 m: floor((2 + 6) / 0.8)
    ys, zs = spec.axis_centres()[1], spec.axis_centres()[2]
    assert np.abs(ys[occupied[:, 1]]).max() <= 2 + 0.4 and np.abs(zs[occupied[:, 0]]).max() <= 2 + 0.45
    assert len(occupied) >= 4 * 4                              # |y| < 2 m spans 5-6 cells, all 4 z cells reach


def test_the_semantic_lift_puts_the_2d_classes_in_the_volume_and_leaves_the_2d_head_to_its_labels():
    """model.semantic_lift: the 2D head's class probabilities lifted into the cells; the 3D losses do not reach the
    2D head (its probabilities are detached), the 2D loss does; the lift reads depth; it needs the 2D head."""
    with pytest.raises(ValueError, match="needs model.image_semantic=true"):
        VERPerception(load_config("tiny", ["model.semantic_lift=true"]))
    cfg = load_config("tiny", ["model.image_semantic=true", "model.semantic_lift=true", "loss.image_semantic=0"])
    torch.manual_seed(0)
    model = VERPerception(cfg)
    batch = _batch(cfg)
    batch["semantic"] = _labels(1, 4, 24, 32)
    batch["depth"] = torch.rand(1, 4, 24, 32) * 4 + 0.5
    with pytest.raises(ValueError, match="semantic_lift"):
        model({k: v for k, v in batch.items() if k != "depth"})
    with torch.device("meta"):                      # nothing of the lift is made off the model's device
        out = model(batch)
    assert all(v.device.type == "cpu" for v in out["occupancy"])
    loss, parts = model.loss(out, batch)
    assert "image_semantic" not in parts
    loss.backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in model.encoder.sem_lift.parameters())
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in model.image_semantic.parameters())
    # what the 2D head names reaches the volume: another class favoured everywhere changes every level
    model.eval()
    with torch.no_grad():
        before = model(batch)["volumes"]
        model.image_semantic.net[-1].bias[7] += 10.0
        after = model(batch)["volumes"]
    assert all((a - b).abs().amax() > 1e-4 for a, b in zip(before, after))
    assert VERPerception(load_config("tiny", ["model.image_semantic=true"])).encoder.sem_lift is None
