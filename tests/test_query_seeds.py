"""The box head's reference points seeded from the occupancy (model.det_seeds): where the seeds go, that the
head starts from them, and that the options are checked."""
import pytest
import torch

from ver_model.config import load_config
from ver_model.heads.query import DeformableQueryHead, objectness_seeds
from ver_model.perception import VERPerception
from ver_sim.categories import NUM_CLASSES, OBJECT_CLASSES

LO, HI = (-6.0, -6.0, -1.5), (6.0, 6.0, 2.0)


def _labels_to_logits(labels: torch.Tensor) -> torch.Tensor:
    return 10.0 * torch.nn.functional.one_hot(labels, NUM_CLASSES).permute(0, 4, 1, 2, 3).float()


def test_seeds_go_to_the_middle_of_each_object_one_a_blob_best_first():
    lab = torch.zeros(1, 8, 30, 30, dtype=torch.long)
    lab[:, :, :3] = 1                                    # a wall along y = 0..2: not an object class
    lab[0, 1:6, 10:15, 20:25] = OBJECT_CLASSES[0]        # a 5x5x5 object, middle (z 3, y 12, x 22)
    lab[0, 6, 25, 5] = OBJECT_CLASSES[4]                 # a one-cell object
    seeds = objectness_seeds(_labels_to_logits(lab), 3, OBJECT_CLASSES)
    assert seeds.shape == (1, 3, 3)
    cell = (seeds[0] * torch.tensor([30.0, 30.0, 8.0]) - 0.5).round().long()      # back to (x, y, z) indices
    assert cell[0].tolist() == [21, 11, 2]               # the big blob first; the lowest of its flat middle cells
    assert cell[1].tolist() == [5, 25, 6]                # then the small object, at its one cell
    inside = lambda c: 20 <= c[0] < 25 and 10 <= c[1] < 15 and 1 <= c[2] < 6      # noqa: E731
    assert not inside(cell[2].tolist()) and cell[2].tolist() != [5, 25, 6]   # one seed a blob, then the rest
    # a soft peak: the blob's middle outranks its rim
    logits = torch.zeros(1, NUM_CLASSES, 4, 15, 15)
    logits[0, OBJECT_CLASSES[2], 1:4, 4:9, 4:9] = 3.0
    logits[0, OBJECT_CLASSES[2], 2, 6, 6] = 6.0
    s = objectness_seeds(logits, 1, OBJECT_CLASSES)
    assert torch.allclose(s[0, 0], torch.tensor([6.5 / 15, 6.5 / 15, 2.5 / 4]))
    with pytest.raises(ValueError, match="seeds asked"):
        objectness_seeds(logits, 4 * 15 * 15 + 1, OBJECT_CLASSES)


def test_a_seeded_head_starts_from_its_seeds_and_needs_them():
    torch.manual_seed(0)
    head = DeformableQueryHead(16, 5, 11, 2, 2, 2, 32, LO, HI, (4, 15, 15), seeded=True)
    vol = torch.randn(2, 16, 4, 15, 15)
    a = torch.rand(2, 5, 3) * 0.8 + 0.1
    b = a.clone()
    b[:, :, 0] = 1 - b[:, :, 0]                          # the same seeds mirrored in x
    out_a, out_b = head(vol, a), head(vol, b)
    assert len(out_a) == 2 and out_a[-1][1].shape == (2, 5, 7)
    # the first layer's centres start at the seeds: a small refinement, not a jump across the room
    centre = torch.tensor(LO) + a * (torch.tensor(HI) - torch.tensor(LO))
    moved = (out_a[0][1][..., :3] - centre).norm(dim=-1)
    far = (out_b[0][1][..., :3] - centre).norm(dim=-1)
    assert moved.median() < 1.5 < far.median()
    with pytest.raises(ValueError, match="needs seeds"):
        head(vol)
    with pytest.raises(ValueError, match="takes none"):
        DeformableQueryHead(16, 5, 11, 2, 2, 2, 32, LO, HI, (4, 15, 15))(vol, a)


def test_the_model_seeds_from_its_occupancy_or_the_labels_and_checks_the_option():
    from tests.test_perception import _batch

    cfg = load_config("tiny", ["model.det_seeds=oracle"])
    torch.manual_seed(0)
    model = VERPerception(cfg)
    batch = _batch(cfg)
    batch["occupancy"][-1][0, 3, 20:23, 10:13] = OBJECT_CLASSES[1]      # an object in the finest labels
    out = model(batch)
    ref = out["det_refs"][0, 0] * torch.tensor([30.0, 30.0, 8.0]) - 0.5
    assert ref.round().long().tolist() == [11, 21, 3]                  # the first seed in the object's middle
    loss, _ = model.loss(out, batch)
    loss.backward()
    assert model.det.seed_pos[0].weight.grad.abs().sum() > 0            # the seed positions are embedded and trained
    learned = VERPerception(load_config("tiny", ["model.det_seeds=occupancy"]))(batch)
    assert learned["det_refs"].shape == (1, cfg.model.det_queries, 3)
    with pytest.raises(ValueError, match="det_seeds must be"):
        VERPerception(load_config("tiny", ["model.det_seeds=labels"]))
    with pytest.raises(ValueError, match="box_head=deformable"):
        VERPerception(load_config("tiny", ["model.det_seeds=occupancy", "model.box_head=dense"]))
    with pytest.raises(ValueError, match="occupancy labels"):
        model({k: v for k, v in batch.items() if k != "occupancy"})


@pytest.mark.parametrize("seeds", ["occupancy", "oracle", "heatmap"])
def test_seeding_makes_no_tensor_off_the_model_device(seeds):
    """As tests/test_perception.py's check: under the 'meta' default device, a tensor the seeding made without
    device= would meet the CPU model and fail."""
    from tests.test_perception import _batch

    cfg = load_config("tiny", [f"model.det_seeds={seeds}"])
    model = VERPerception(cfg)
    batch = _batch(cfg)
    with torch.device("meta"):
        out = model(batch)
        loss, _ = model.loss(out, batch)
    assert loss.device.type == "cpu" and out["det_refs"].device.type == "cpu"
