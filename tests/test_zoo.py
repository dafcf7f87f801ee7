"""The model zoo: cards, the check that an evaluation's houses are new to a model, and the committed entries."""
from __future__ import annotations

import json
import shutil

import pytest

from ver_model import zoo


def _entry(tmp_path, benchmark_dir, train):
    entry = tmp_path / "entry"
    entry.mkdir()
    (entry / "checkpoint.pt").write_bytes(b"")
    zoo.write_card(entry, benchmark_dir, train, name="x", kind="navigation", features="oracle",
                   recipe="experiments/nav_oracle_ver.sh", command="bash experiments/nav_oracle_ver.sh",
                   commit="0000000", expected={"sr": 1.0})
    return entry


def test_a_card_names_the_houses_it_trained_on_by_name_and_by_geometry(tmp_path, benchmark_dir):
    splits = json.loads((benchmark_dir / "splits.json").read_text())
    card = zoo.load_card(_entry(tmp_path, benchmark_dir, splits["train"]))
    assert zoo.unseen(card, benchmark_dir, splits["val_unseen"]) == (splits["val_unseen"], [])
    assert zoo.unseen(card, benchmark_dir, splits["train"][:1]) == ([], splits["train"][:1])
    # the same geometry under another name is seen: a copy of a training house's PLY named as the val_unseen house
    other = tmp_path / "other"
    shutil.copytree(benchmark_dir, other)
    held, trained = splits["val_unseen"][0], splits["train"][0]
    seg = other / "v1" / "scans"
    shutil.copyfile(seg / trained / "house_segmentations" / f"{trained}.ply",
                    seg / held / "house_segmentations" / f"{held}.ply")
    assert zoo.unseen(card, other, [held]) == ([], [held])


def test_a_bad_card_is_refused_by_name(tmp_path, benchmark_dir):
    entry = _entry(tmp_path, benchmark_dir, [])
    card = json.loads((entry / "card.json").read_text())
    del card["commit"]
    (entry / "card.json").write_text(json.dumps(card))
    with pytest.raises(ValueError, match="card.json: missing commit"):
        zoo.load_card(entry)
    (entry / "card.json").write_text("{")
    with pytest.raises(ValueError, match="not a zoo card"):
        zoo.load_card(entry)


@pytest.mark.parametrize("card", zoo.entries(zoo.repo_zoo()), ids=lambda c: c["name"])
def test_every_committed_entry_loads_and_matches_its_card(card):
    assert card["kind"] in ("navigation", "perception")
    if card["kind"] == "navigation":
        from ver_model.train.closed_loop import load_agent

        agent, words, ck = load_agent(card["checkpoint"], "cpu")
        assert words
        assert ck["config"]["features"] == card["features"], "the card's features are not the checkpoint's"
        assert ck["step"] >= 0
    else:                                     # a perception model: it loads, and reads the views of its card
        import torch

        from ver_model.perception import load_perception

        model = load_perception(card["checkpoint"])
        assert sum(p.numel() for p in model.parameters()) > 0
        ck = torch.load(card["checkpoint"], map_location="cpu", weights_only=False)
        assert "optimizer" not in ck, "a zoo entry keeps the weights, not the optimizer's state"
        assert card["features"] == "rgbd"            # it reads rendered RGB-D views
    assert card["expected"]
    assert len(card["train_scans"]) == len(card["train_ply_sha256"]) > 0
    assert (zoo.repo_zoo().parent / card["recipe"]).is_file()


def test_the_demo_names_a_perception_entry_and_scores_none(tmp_path, capsys, benchmark_dir):
    import argparse

    from ver_cli.demo import score_zoo

    folder = tmp_path / "zoo"
    shutil.copytree(zoo.repo_zoo() / "learned_ver_perception", folder / "learned_ver_perception")
    rows = score_zoo(argparse.Namespace(zoo=str(folder)), benchmark_dir, {"val_unseen": []}, [], tmp_path)
    assert rows == [] and "a perception model, not an agent: not scored" in capsys.readouterr().out
