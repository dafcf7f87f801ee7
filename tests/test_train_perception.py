"""Perception training end to end on a tiny rendered dataset: train, resume, evaluate, export, env."""
import json
import subprocess
import sys

import gymnasium
import numpy as np
import pytest

import ver_sim  # noqa: F401
from ver_sim.categories import NUM_CLASSES


def _run(*args):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=600)


def test_train_resume_evaluate_export(tiny_dataset, benchmark_dir, tmp_path):
    run = tmp_path / "run"
    r = _run("scripts/train_perception.py", "--config", "tiny", "--data", str(tiny_dataset), "--out", str(run),
             "train.steps=2", "train.ckpt_every=1")
    assert r.returncode == 0, r.stderr
    assert '"name": "tiny"' in r.stdout                                    # the run prints its config
    r = _run("scripts/train_perception.py", "--config", "tiny", "--data", str(tiny_dataset), "--out", str(run), "train.steps=4")
    assert "resumed from" in r.stdout and "at step 2" in r.stdout
    log = [json.loads(l) for l in (run / "log.jsonl").read_text().splitlines()]
    assert log[-1]["step"] == 4 and (run / "loss_curve.png").stat().st_size > 0
    # a checkpoint of another config is refused with a clear message
    r = _run("scripts/train_perception.py", "--config", "tiny", "--data", str(tiny_dataset), "--out", str(run),
             "train.steps=5", "model.dim=32")
    assert r.returncode == 2 and "another model config" in r.stderr and "Traceback" not in r.stderr
    r = _run("scripts/eval_perception.py", "--ckpt", str(run / "checkpoint.pt"), "--data", str(tiny_dataset), "--out", str(tmp_path / "ev"),
             "--zero-images", "--device", "cpu")
    assert r.returncode == 0, r.stderr
    both = json.loads((tmp_path / "ev" / "perception_metrics.json").read_text())
    m, z = both["tiny"], both["tiny, images zeroed"]
    assert set(m["levels"]) == {"4x15x15", "8x30x30"} and {"map@0.25", "map@0.5", "mar@0.5", "layout_iou"} <= set(m)
    assert 0 <= m["det_localised@0.25"] <= 100 and 0 <= m["det_seeded"] <= 100 and m["det_gt_per_viewpoint"] >= 0 and m["det_kept_per_viewpoint"] >= 0
    assert z["zero_images"] and not m["zero_images"] and len(m["levels"]["4x15x15"]["per_class_iou"]) == 16
    assert set(m["levels_observed"]) == {"4x15x15", "8x30x30"}             # the observed-cell metrics too
    for key, amodal in m["levels"].items():                                 # and the cells no view reaches: the two
        seen, unseen = (np.asarray(m[part][key]["confusion"]) for part in ("levels_observed", "levels_unobserved"))
        np.testing.assert_array_equal(seen + unseen, np.asarray(amodal["confusion"]))    # split every labelled cell
        assert seen.sum() > 0 and unseen.sum() > 0
    md = (tmp_path / "ev" / "perception_metrics.md").read_text()
    assert "tiny, images zeroed" in md and "Per-class IoU" in md and "| wall |" in md and "Observed cells only" in md and "| not observed |" in md
    assert "some query localises" in md and "boxes a query starts in" in md
    # every detection protocol in the same pass; the first is the headline; a threshold never raises AP
    top, every, per_class = (m["det_protocols"][k] for k in ("top class, score >= 0.05", "top class, every query",
                                                             "every class, every query"))
    assert (m["map@0.25"], m["mar@0.5"]) == (top["map@0.25"], top["mar@0.5"]) and "Detection under each protocol" in md
    assert every["kept_per_viewpoint"] == 8 and per_class["kept_per_viewpoint"] == 8 * 11    # tiny: 8 queries, 11 classes
    assert every["map@0.25"] >= top["map@0.25"] and every["mar@0.25"] >= top["mar@0.25"]
    feats = tmp_path / "feats"
    r = _run("scripts/eval_perception.py", "--ckpt", str(run / "checkpoint.pt"), "--data", str(tiny_dataset), "--out", str(feats),
             "--export-features")
    assert r.returncode == 0, r.stderr
    assert 0.0 <= json.loads((feats / "export.json").read_text())["viewpoint_variance_share"] <= 1.0
    env = gymnasium.make("VER/VLN-v0", data=benchmark_dir, split="val_unseen", obs_mode="features", features=feats).unwrapped
    assert env.observation_space["features"].shape == (16, 4, 15, 15)


def test_the_2d_semantic_head_trains_and_is_evaluated_per_pixel(tiny_dataset, tmp_path):
    run = tmp_path / "run"
    r = _run("scripts/train_perception.py", "--config", "tiny", "--data", str(tiny_dataset), "--out", str(run),
             "train.steps=2", "model.image_semantic=true", "model.depth_input=true")
    assert r.returncode == 0, r.stderr
    log = [json.loads(l) for l in (run / "log.jsonl").read_text().splitlines()]
    assert log[-1]["image_semantic"] > 0
    r = _run("scripts/eval_perception.py", "--ckpt", str(run / "checkpoint.pt"), "--data", str(tiny_dataset),
             "--out", str(tmp_path / "ev"), "--zero-images", "--device", "cpu")
    assert r.returncode == 0, r.stderr
    both = json.loads((tmp_path / "ev" / "perception_metrics.json").read_text())
    for res in both.values():
        m = res["image_semantic"]
        assert len(m["per_class_iou"]) == 16 and 0 <= m["miou"] <= 100 and 0 <= m["pixel_acc"] <= 100
    normal, zeroed = both.values()
    # the 2D head's classes lifted by depth: every level, surfaces only (the depth is right, so some cells are
    # occupied); not with the images (and depth) zeroed
    assert set(normal["lifted_2d"]) == set(normal["levels"]) == set(normal["lifted_2d_fused"]) and "lifted_2d" not in zeroed
    assert all(0 < m["iou"] <= 100 for m in normal["lifted_2d"].values())
    md = (tmp_path / "ev" / "perception_metrics.md").read_text()
    assert "The 2D semantic head" in md and "voxelised by the views' depth" in md
    # each level's confusion: [label][prediction] counts of the labelled cells, read into "where the cells go"
    for m in normal["levels"].values():
        conf = np.asarray(m["confusion"])
        assert conf.shape == (NUM_CLASSES, NUM_CLASSES) and conf.sum() > 0
        assert m["iou"] == pytest.approx(100 * conf[1:, 1:].sum() / (conf.sum() - conf[0, 0]))
    assert "Where each class's labelled cells go" in md


def test_a_dataset_without_the_needed_grid_is_named(tiny_dataset, tmp_path):
    r = _run("scripts/train_perception.py", "--config", "tiny", "--data", str(tiny_dataset), "--out", str(tmp_path / "r"),
             "model.queries=[5,15,15]")
    assert r.returncode == 2 and "no occupancy grid 5x15x15" in r.stderr


def test_a_dataset_without_visibility_masks_is_named_before_training(tiny_dataset, tmp_path):
    """loss.unobserved_weight reads the masks: a file without them is named, with the fix, before any step."""
    import shutil

    import h5py
    import pytest

    from ver_model.config import load_config
    from ver_model.train.perception import train
    from ver_sim.dataset import DatasetError

    data = tmp_path / "data"
    data.mkdir()
    src = sorted(tiny_dataset.glob("*.h5"))[0]
    shutil.copy(src, data / src.name)
    with h5py.File(data / src.name, "a") as h:
        for vid in h:
            del h[vid]["visibility"]
    cfg = load_config("tiny", ["loss.unobserved_weight=0.25", "train.steps=1"])
    with pytest.raises(DatasetError, match=f"{src.name}: no visibility masks.*render_dataset"):
        train(cfg, data, tmp_path / "run", device="cpu", log=lambda *_: None)
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_the_split_occupancy_loss_trains_and_is_read_as_trained(tiny_dataset, tmp_path):
    """model.occupancy_split: the class weights are computed among the occupied cells (empty unweighted), the run
    trains, and evaluation reads its volume with the split decision (a model whose every cell has p_occ 0.76 but no
    class above p_empty is all empty under the joint argmax and all occupied under the split one)."""
    import torch

    from ver_model.config import load_config
    from ver_model.data import PerceptionDataset
    from ver_model.perception import VERPerception
    from ver_model.threshold import sweep
    from ver_model.train.perception import evaluate

    run = tmp_path / "run"
    r = _run("scripts/train_perception.py", "--config", "tiny", "--data", str(tiny_dataset), "--out", str(run),
             "train.steps=2", "model.occupancy_split=true", "loss.class_weights=enet")
    assert r.returncode == 0, r.stderr
    line = next(l for l in r.stdout.splitlines() if "class weights (enet)" in l)
    assert "empty 1.00" in line                                   # unused by the class term; counted as unseen
    ious = {}
    for split in (False, True):
        cfg = load_config("tiny", [f"model.occupancy_split={str(split).lower()}"])
        model = VERPerception(cfg)
        with torch.no_grad():
            for mlp in model.occ.mlps:
                mlp[-1].weight.zero_()
                mlp[-1].bias.copy_(torch.tensor([0.0] + [float(np.log(0.2))] * (NUM_CLASSES - 1)))
        dataset = PerceptionDataset(tiny_dataset, cfg.model)
        res = evaluate(model, dataset, limit=1, device="cpu")
        ious[split] = res["levels"]["4x15x15"]["iou"]
        # the threshold sweep reads the same volume: its own decision is evaluate's; P = 0.8 calls every cell empty
        sw = sweep(model, dataset, [0.5, 0.8], limit=1)
        assert sw["own"]["4x15x15"]["iou"] == ious[split] and sw["0.8"]["4x15x15"]["iou"] == 0
        assert sw["0.5"]["4x15x15"]["iou"] > 0
    assert ious[False] == 0 and ious[True] > 0
    # eval_perception reads any model at a threshold the user names, records it, and refuses one outside (0, 1)
    r = _run("scripts/eval_perception.py", "--ckpt", str(run / "checkpoint.pt"), "--data", str(tiny_dataset),
             "--out", str(tmp_path / "ev"), "--occupied-above", "0.3", "--limit", "1", "--device", "cpu")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "ev" / "perception_metrics.json").read_text())["occupied_above"] == 0.3
    r = _run("scripts/eval_perception.py", "--ckpt", str(run / "checkpoint.pt"), "--data", str(tiny_dataset),
             "--out", str(tmp_path / "ev2"), "--occupied-above", "1.5")
    assert r.returncode == 2 and "--occupied-above" in r.stderr and not (tmp_path / "ev2").exists()
    # the threshold chosen on held-out houses travels with a copy of the checkpoint: evaluation, the sweep's own
    # decision and the JSON read the model there; the checkpoint swept is not touched; a bad readout is named
    from ver_cli.fit_threshold import main as diag_main
    from ver_model.perception import load_perception
    from ver_model.threshold import save_readout
    from ver_model.train import checkpoint

    ck, best = run / "checkpoint.pt", tmp_path / "best.pt"
    res = diag_main(["--ckpt", str(ck), "--data", str(tiny_dataset), "--thresholds", "0.3,0.7", "--limit", "1",
                     "--save-best", str(best), "--level", "0"])
    want = max((0.3, 0.7), key=lambda t: res[f"{t:g}"]["4x15x15"]["miou"])
    chosen = load_perception(best)
    assert chosen.occupied_above == want and load_perception(ck).occupied_above == 0.5
    assert checkpoint.load(best, "perception")["readout"]["chosen_on"] == str(tiny_dataset)
    dataset = PerceptionDataset(tiny_dataset, chosen.cfg.model)
    own = evaluate(chosen, dataset, limit=1, device="cpu")["levels"]
    at = evaluate(load_perception(ck), dataset, limit=1, device="cpu", occupied_above=want)["levels"]
    assert own == at and sweep(chosen, dataset, [want], limit=1)["own"] == res[f"{want:g}"]
    r = _run("scripts/eval_perception.py", "--ckpt", str(best), "--data", str(tiny_dataset),
             "--out", str(tmp_path / "ev3"), "--limit", "1", "--device", "cpu")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "ev3" / "perception_metrics.json").read_text())["occupied_above"] == want
    save_readout(ck, tmp_path / "bad.pt", {"occupied_above": 1.5})
    with pytest.raises(checkpoint.CheckpointError, match="readout.occupied_above"):
        load_perception(tmp_path / "bad.pt")
    # per-class thresholds: the copy carries them, evaluate reads the model at them and scores the fit's own figure
    # (the same rule in the same arithmetic); a list of equal entries reads as that single P; a short list is named
    pc = tmp_path / "per_class.pt"
    res = diag_main(["--ckpt", str(ck), "--data", str(tiny_dataset), "--thresholds", "0.1,0.3,0.5,0.7,0.9",
                     "--limit", "2", "--save-best", str(pc), "--level", "0", "--per-class"])
    rep = res["per_class"]
    assert rep["miou_in_sample"] >= rep["miou_single"] and len(rep["thresholds"]) == NUM_CLASSES
    chosen = load_perception(pc)
    assert chosen.occupied_above == rep["thresholds"]
    got = evaluate(chosen, dataset, limit=2, device="cpu")["levels"]["4x15x15"]["miou"]
    assert got == pytest.approx(rep["miou_in_sample"], abs=1e-9)
    plain = load_perception(ck)
    assert (evaluate(plain, dataset, limit=2, device="cpu", occupied_above=[0.3] * NUM_CLASSES)["levels"]
            == evaluate(plain, dataset, limit=2, device="cpu", occupied_above=0.3)["levels"])
    # logit-adjusted readings: at tau 0 they are the plain reading; they need the training labels' shares
    res = diag_main(["--ckpt", str(ck), "--data", str(tiny_dataset), "--thresholds", "0.3", "--limit", "1",
                     "--class-adjust", "0,2", "--prior-data", str(tiny_dataset)])
    assert res["0.3, tau=0"] == res["0.3"] and "0.3, tau=2" in res
    with pytest.raises(SystemExit):
        diag_main(["--ckpt", str(ck), "--data", str(tiny_dataset), "--limit", "1", "--class-adjust", "0.5"])
    save_readout(ck, tmp_path / "short.pt", {"occupied_above": [0.5, 0.5, 0.5]})
    with pytest.raises(checkpoint.CheckpointError, match="one per class"):
        load_perception(tmp_path / "short.pt")
    with pytest.raises(SystemExit):                                # never over the checkpoint it reads
        diag_main(["--ckpt", str(ck), "--data", str(tiny_dataset), "--limit", "1", "--save-best", str(ck)])


def test_per_class_thresholds_call_each_class_where_its_cells_are():
    """ver_model.threshold.fit_per_class on made-up cells: class 1's labelled cells sit at p_occ 0.4 and class 2's
    predicted cells at p_occ 0.4 are empty, so the best reading calls class 1 below 0.4 and class 2 above it; the
    cross-fit reads each half of the houses at the other half's fit."""
    from ver_model.threshold import _miou, fit_per_class, per_class_report

    n = 40
    cls = np.tile(np.r_[np.ones(n // 2), np.full(n // 2, 2)].astype(np.uint8), (4, 1))
    gt = np.tile(np.r_[np.ones(n // 2), np.zeros(n // 2)].astype(np.uint8), (4, 1))
    gt[:, :5] = 2                                            # a few cells of class 2 at higher confidence
    p_empty = np.full(cls.shape, 0.6, np.float32)
    p_empty[:, :5] = 0.1
    cls[:, :5] = 2
    kept = {"p_empty": p_empty, "cls": cls, "gt": gt, "file": np.array(["a", "a", "b", "b"])}
    grid = [0.2, 0.3, 0.5, 0.7, 0.8]
    p = fit_per_class(kept, np.arange(4), grid, 0.5)
    assert p[1] < 0.4 and p[2] >= 0.4
    assert _miou(kept, np.arange(4), p) == 100.0
    assert _miou(kept, np.arange(4), np.full(NUM_CLASSES, 0.5)) < 100.0
    rep = per_class_report(kept, grid, 0.5)
    assert rep["miou_cross_fitted"] == 100.0 and rep["miou_in_sample"] == 100.0 and rep["miou_single"] < 100.0


def test_logit_adjustment_moves_the_class_not_the_occupancy():
    """ver_model.threshold.adjusted_classes: a bias of -tau log pi turns a near tie towards the rarer class; which
    cells are occupied is the unbiased model's."""
    import torch

    from ver_model.threshold import adjusted_classes

    logits = torch.tensor([[0.0, 1.1, 1.0], [3.0, 1.1, 1.0]]).T[None, :, :, None]     # (1, K=3, 2 cells, 1)
    prior = torch.tensor([0.9, 0.1])                                                  # class 1 common, 2 rare
    plain = adjusted_classes(logits, 0.5, torch.zeros(2))
    moved = adjusted_classes(logits, 0.5, -1.0 * prior.log())
    assert plain[0, :, 0].tolist() == [1, 0] and moved[0, :, 0].tolist() == [2, 0]


def test_the_visibility_readout_finds_the_signal_under_the_single_threshold():
    """ver_model.threshold.auroc is the share of (positive, negative) pairs ranked right (ties count half), and
    visibility_report on made-up cells: the unobserved occupied cells sit at p_occ 0.3, their empty ones at 0.1,
    the observed ones at 0.8 and 0.35, so one P of 0.5 misses the unobserved walls and P_unobs 0.2 finds them, in
    sample and cross-fitted (P 0.2 on the observed cells would call their empty ones occupied); the AUROC is 1 in
    each state and below 1 over every cell, where the states' scales mix."""
    from ver_model.threshold import auroc, visibility_report
    from ver_sim.fusion import OBSERVED, OCCLUDED, OUTSIDE

    rng = np.random.default_rng(0)
    s, pos = rng.integers(0, 5, 60).astype(float), rng.random(60) < 0.4
    pairs = [(a > b) + 0.5 * (a == b) for a in s[pos] for b in s[~pos]]
    assert auroc(s, pos) == pytest.approx(np.mean(pairs)) and auroc(s, np.zeros(60, bool)) is None
    n = 40
    gt = np.tile(np.r_[np.ones(n // 2), np.zeros(n // 2)].astype(np.uint8), (4, 1))     # class 1 or empty
    vis = np.tile(np.r_[np.full(n // 4, OBSERVED), np.full(n // 4, OCCLUDED)], (4, 2)).astype(np.uint8)
    vis[:, -3:] = OUTSIDE
    p_occ = np.where(vis == OBSERVED, np.where(gt > 0, 0.8, 0.35), np.where(gt > 0, 0.3, 0.1)).astype(np.float32)
    kept = {"p_empty": 1 - p_occ, "cls": np.ones_like(gt), "gt": gt, "vis": vis,
            "file": np.array(["a", "a", "b", "b"])}
    rep = visibility_report(kept, [0.2, 0.5], 0.5)
    assert rep["thresholds"] == {"observed": 0.5, "unobserved": 0.2} and rep["cross_fits"] == [(0.5, 0.2)] * 2
    assert rep["miou_single"] == pytest.approx(50.0) and rep["miou_in_sample"] == rep["miou_cross_fitted"] == 100.0
    assert all(rep["auroc"][k] == 1.0 for k in ("observed", "occluded", "unobserved")) and rep["auroc"]["every cell"] < 1
    assert rep["auroc"]["outside"] is None                     # its cells are all empty: no positive to rank
    assert rep["miou_unobserved_perfect"] == rep["miou_observed_alone"] == 100.0 and rep["miou_unobserved_alone"] == 0
    assert rep["miou_observed_perfect"] == pytest.approx(50.0)  # the observed cells were already right
    # part_needed: one class, 10 cells right and 10 called empty (IoU 50); alone, it reaches 75 at f = 0.5
    from ver_model.threshold import part_needed
    part, none = np.zeros((NUM_CLASSES, NUM_CLASSES)), np.zeros((NUM_CLASSES, NUM_CLASSES))
    part[1, 1] = part[1, 0] = 10
    assert part_needed(part, none, 75.0) == pytest.approx(75.0, abs=1e-6) and part_needed(part, none, 101.0) is None
    other = np.zeros_like(part)
    other[2, 0] = 10                                          # a second class the part cannot help: mIoU halves
    assert part_needed(part, other, 40.0) == pytest.approx(80.0, abs=1e-6) and part_needed(part, other, 60.0) is None


def test_the_visibility_masks_reach_the_loss_from_a_rendered_dataset(tiny_dataset):
    """The dataset's visibility masks travel with the batch (collate, to_device) at every level, match
    PerceptionDataset.visibility, and loss.unobserved_weight weighs them in the loss: a weight of 0 changes the loss
    and gives every parameter of the occupancy head a finite gradient."""
    import torch

    from ver_model.config import load_config
    from ver_model.data import PerceptionDataset, collate, to_device
    from ver_model.perception import VERPerception

    cfg = load_config("tiny", ["model.occupancy_split=true"])
    assert collate([PerceptionDataset(tiny_dataset, cfg.model)[0]])["visibility"] is None     # read only when asked
    dataset = PerceptionDataset(tiny_dataset, cfg.model, visibility=True)
    b = to_device(collate([dataset[0], dataset[1]]), "cpu")
    assert len(b["visibility"]) == len(b["occupancy"])
    for lvl, key in enumerate(dataset.keys):
        assert b["visibility"][lvl].shape == b["occupancy"][lvl].shape
        assert np.array_equal(b["visibility"][lvl][1].numpy(), dataset.visibility(1, key))
    torch.manual_seed(0)
    model = VERPerception(cfg)
    out = model(b)
    plain = model.loss(out, b)[1]["occupancy"]
    model.cfg.loss.unobserved_weight = 0.0
    total, parts = model.loss(out, b)
    assert parts["occupancy"] != plain
    total.backward()
    grads = [p.grad for p in model.occ.parameters()]
    assert all(g is not None and bool(torch.isfinite(g).all()) for g in grads)
