"""Episode readers on real data and the generators of the procedural benchmark."""
import json

import numpy as np
import pytest

from ver_sim.episodes import goal_viewpoints, load_bboxes, load_r2r, load_reverie, load_split
from ver_sim.episodes.instructions import Vocab, tokenize
from ver_sim.graph import NavGraph
from ver_sim.scene.errors import SceneFormatError
from ver_sim.scene.scan import Scan


def test_real_r2r_loads_with_instruction_ids(mp3d_sample):
    eps = load_r2r(mp3d_sample / "r2r" / "R2R_train_subset.json")
    assert len(eps) == 279 and eps[0].instr_id == "3399_0" and eps[2].instr_id == "3399_2"
    assert eps[0].scan == "17DRP5sb8fy" and len(eps[0].path) == 6 and eps[0].distance == 6.06


def test_a_record_without_path_is_named(tmp_path):
    p = tmp_path / "R2R_x.json"
    p.write_text(json.dumps([{"scan": "s", "path_id": 1, "heading": 0, "instructions": ["go"]}]))
    with pytest.raises(SceneFormatError, match=r"record 0: has no 'path'"):
        load_r2r(p)


def test_r2r_paths_follow_the_spec(benchmark_dir):
    for split in ("train", "val_seen", "val_unseen", "test"):
        recs = json.loads((benchmark_dir / "R2R" / f"R2R_{split}.json").read_text())
        assert recs, split
        for r in recs:
            g = NavGraph.from_file(benchmark_dir / "connectivity" / f"{r['scan']}_connectivity.json")
            assert 4 <= len(r["path"]) <= 7 and 5 <= r["distance"] <= 20
            assert abs(g.path_length(r["path"]) - r["distance"]) < 0.01
            assert len(r["instructions"]) == 3 and len(set(r["instructions"])) >= 2
            assert all(s.endswith(".") and len(s.split()) >= 6 for s in r["instructions"])


def test_splits_keep_unseen_houses_apart(benchmark_dir):
    splits = json.loads((benchmark_dir / "splits.json").read_text())
    assert set(splits["val_seen"]) == set(splits["train"])
    assert not set(splits["val_unseen"]) & set(splits["train"]) and not set(splits["test"]) & set(splits["train"])
    train = {(tuple(r["path"])) for r in json.loads((benchmark_dir / "R2R" / "R2R_train.json").read_text())}
    seen = {(tuple(r["path"])) for r in json.loads((benchmark_dir / "R2R" / "R2R_val_seen.json").read_text())}
    assert not train & seen


def test_instructions_name_the_rooms_the_path_passes(benchmark_dir):
    from ver_sim.episodes.instructions import OBJECT_WORDS, ROOM_WORDS, room_word

    rooms_only = set(ROOM_WORDS.values()) - set(OBJECT_WORDS.values())     # 'toilet' names an object too

    scans = {}
    for r in json.loads((benchmark_dir / "R2R" / "R2R_train.json").read_text()):
        scan = scans.setdefault(r["scan"], Scan.load(benchmark_dir, r["scan"]))
        regions = [scan.region_of(scan.viewpoint_position(v)) for v in r["path"]]
        room_names = {room_word(scan.regions[i].label) for i in regions if i >= 0} | {"hallway"}
        for s in r["instructions"]:
            named = {w for w in rooms_only if f"the {w}" in s}
            assert named and named <= room_names, (s, room_names)


def test_reverie_items_and_bboxes_agree(benchmark_dir):
    eps = load_reverie(benchmark_dir / "REVERIE" / "REVERIE_train.json")
    bboxes = load_bboxes(benchmark_dir / "REVERIE" / "BBoxes.json")
    assert eps
    for e in eps:
        goals = goal_viewpoints(bboxes, e.scan, e.obj_id)
        assert e.goal in goals and e.instr_id.startswith(f"{e.path_id}_{e.obj_id}_")
        rec = bboxes[f"{e.scan}_{e.goal}"][e.obj_id]
        assert len(rec["visible_pos"]) == len(rec["bbox2d"]) and all(0 <= v < 36 for v in rec["visible_pos"])
        for x, y, w, h in rec["bbox2d"]:
            assert 0 <= x and 0 <= y and x + w <= 641 and y + h <= 481
        scan = Scan.load(benchmark_dir, e.scan)
        o = scan.objects[int(e.obj_id)]
        d = np.linalg.norm(o.box[:3] - scan.viewpoint_position(e.goal))
        assert d <= 3.0 + np.linalg.norm(o.box[3:6]) / 2           # within 3 m of its box


def test_r4r_joins_follow_the_definition(benchmark_dir):
    r2r = {r["path_id"]: r for r in json.loads((benchmark_dir / "R2R" / "R2R_train.json").read_text())}
    r4r = json.loads((benchmark_dir / "R4R" / "R4R_train.json").read_text())
    assert r4r
    for r in r4r:
        a, b = r2r[r["first_path_id"]], r2r[r["second_path_id"]]
        g = NavGraph.from_file(benchmark_dir / "connectivity" / f"{r['scan']}_connectivity.json")
        assert g.distance(a["path"][-1], b["path"][0]) <= 3.0
        assert r["path"][: len(a["path"]) - 1] == a["path"][:-1] and r["path"][-(len(b["path"]) - 1):] == b["path"][1:]
        assert len(r["instructions"]) == 9 and r["instructions"][0] == a["instructions"][0] + b["instructions"][0]
        g.path_length(r["path"])                                   # every step along an edge
    assert len(load_split(benchmark_dir, "r4r", "train")) == 9 * len(r4r)


def test_vocab_maps_unknown_words_and_refuses_empty_text():
    v = Vocab.build(["Walk past the sofa.", "Turn left."])
    ids = v.encode("walk past the piano", 8)
    assert ids[3] == 1 and ids[4:].tolist() == [0, 0, 0, 0] and tokenize("Turn left.") == ["turn", "left", "."]
    with pytest.raises(ValueError, match="empty"):
        v.encode("   ", 8)


def test_the_instruction_ceiling_parses_every_instruction_back_to_its_path(benchmark_dir):
    """ver_sim.episodes.ceiling (diagnostics/instruction_ceiling.py) reads the mentions of every generated
    instruction back (it stops if the reference path does not fit its own text), and a wrong first turn or goal
    object rules the reference path out."""
    from ver_sim.episodes import ceiling as ic

    out = ic.ceiling(benchmark_dir, "train")
    assert out["instructions"] > 0 and 0 < out["ceiling_sr"] <= 100 and out["consistent_goals_mean"] >= 1
    e = load_split(benchmark_dir, "r2r", "train")[0]
    house = ic.House(benchmark_dir, e.scan)
    first, events, obj, room = ic.parse(e.instruction)
    facts = house.facts(e.path, e.heading)
    assert ic.consistent(facts, first, events, obj, room)
    other = next(t for t in ("left", "right", "straight", "around") if t != first)
    assert not ic.consistent(facts, other, events, obj, room)
    assert not ic.consistent(facts, first, events, "no such object", room)
    with pytest.raises(ValueError, match="clause"):
        ic.parse("Turn left, fly over the sofa and stop in the kitchen.")
