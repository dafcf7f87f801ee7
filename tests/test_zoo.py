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
        if card["features"] == "learned":      # the VER of the zoo's perception entry that the card names
            from ver_model.perception import load_perception
            from ver_model.provenance import perception_digest

            model = load_perception(zoo.perception_of(card, zoo.repo_zoo())["checkpoint"])
            assert ck["config"]["feature_source"]["perception_digest"] == perception_digest(model)
        else:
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


TINY_NAV = ["--dim", "16", "--layers", "1", "--text-layers", "1", "--heads", "2", "--device", "cpu"]


@pytest.fixture(scope="module")
def learned_zoo(benchmark_dir, tmp_path_factory):
    """A zoo made here of a tiny perception model (2 steps on the tiny benchmark's val_unseen views, 4 headings at
    32 x 32) and a one-update agent on its VER, for the demo's learned-VER path end to end. The agent trains on the
    val_unseen VER (the only views rendered); both cards name the training houses, which is what the demo checks."""
    import subprocess
    import sys

    from tests.nav_helpers import call

    root = tmp_path_factory.mktemp("lzoo")
    r = subprocess.run([sys.executable, "scripts/render_dataset.py", "--data", str(benchmark_dir), "--split",
                        "val_unseen", "--out", str(root / "views"), "--width", "32", "--height", "32", "--headings", "4",
                        "--elevations=0"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    rc, _, err = call("train_perception", ["--config", "tiny", "--data", root / "views", "--out", root / "p",
                                           "train.steps=2"])
    assert rc == 0, err[-2000:]
    rc, _, err = call("eval_perception", ["--ckpt", root / "p" / "checkpoint.pt", "--data", root / "views", "--out",
                                          root / "ver", "--export-features", "--device", "cpu"])
    assert rc == 0, err[-2000:]
    rc, _, err = call("train_nav", ["--data", benchmark_dir, "--split", "val_unseen", "--features", root / "ver",
                                    "--out", root / "nav", "--steps", "1", "--batch", "2", *TINY_NAV])
    assert rc == 0, err[-2000:]
    splits = json.loads((benchmark_dir / "splits.json").read_text())
    folder = root / "zoo"
    for name, src, kw in (("p", root / "p", dict(kind="perception", features="rgbd")),
                          ("agent", root / "nav", dict(kind="navigation", features="learned", perception="p"))):
        (folder / name).mkdir(parents=True)
        shutil.copyfile(src / "checkpoint.pt", folder / name / "checkpoint.pt")
        zoo.write_card(folder / name, benchmark_dir, splits["train"], name=name, recipe="experiments/x.sh",
                       command="bash experiments/x.sh", commit="0000000", expected={"sr": 1.0}, **kw)
    return dict(root=root, zoo=folder, views=root / "views", splits=splits)


def _score(lz, benchmark_dir, tmp_path, views=None):
    import argparse

    from ver_cli.demo import score_zoo

    common = ["--data", str(benchmark_dir), "--dataset", "r2r", "--split", "val_unseen", "--device", "cpu", "--out",
              str(tmp_path / "ev"), "--limit", "2"]
    return score_zoo(argparse.Namespace(zoo=str(lz["zoo"]), device="cpu"), benchmark_dir, lz["splits"], common,
                     tmp_path / "ev", views=views or lz["views"], work=tmp_path / "work")


def test_the_demo_scores_a_learned_ver_entry_on_its_perception_entrys_export(learned_zoo, benchmark_dir, tmp_path,
                                                                            capsys):
    from ver_model.perception import load_perception
    from ver_model.provenance import perception_digest

    rows = _score(learned_zoo, benchmark_dir, tmp_path)
    assert len(rows) == 1 and rows[0].startswith("| zoo_agent |"), rows
    export = json.loads((tmp_path / "work" / "p" / "val_unseen" / "export.json").read_text())
    assert export["perception_digest"] == perception_digest(load_perception(learned_zoo["zoo"] / "p" / "checkpoint.pt"))
    from ver_sim.env import VLNEnv

    env = VLNEnv(benchmark_dir, "r2r", "val_unseen", obs_mode="graph")
    assert export["exported"] == sum(len(env.graph(s).viewpoints) for s in learned_zoo["splits"]["val_unseen"])
    assert "a perception model, not an agent" in capsys.readouterr().out


def test_the_demo_skips_a_learned_entry_whose_perception_model_saw_its_houses(learned_zoo, benchmark_dir, tmp_path,
                                                                             capsys):
    card = learned_zoo["zoo"] / "p" / "card.json"
    keep = card.read_text()
    try:
        zoo.write_card(card.parent, benchmark_dir, learned_zoo["splits"]["val_unseen"], **{
            k: v for k, v in json.loads(keep).items() if k not in ("train_scans", "train_ply_sha256")})
        assert _score(learned_zoo, benchmark_dir, tmp_path) == []
    finally:
        card.write_text(keep)
    out = capsys.readouterr().out
    assert "zoo/agent: its perception model zoo/p trained on the demo's val_unseen houses" in out
    assert not (tmp_path / "work").exists()


def test_the_demo_skips_a_learned_entry_on_views_of_another_rig(learned_zoo, benchmark_dir, tmp_path, capsys):
    import h5py

    views = tmp_path / "views48"
    shutil.copytree(learned_zoo["views"], views)
    for p in views.glob("*.h5"):
        with h5py.File(p, "a") as f:
            c = json.loads(f.attrs["config"])
            c["rig"].update(width=48, height=48)
            f.attrs["config"] = json.dumps(c)
    assert _score(learned_zoo, benchmark_dir, tmp_path, views=views) == []
    out = capsys.readouterr().out
    assert "trained on views of another rig" in out and "width: trained on 32, given 48" in out and "not scored" in out


def test_a_learned_entry_names_its_perception_entry(tmp_path, benchmark_dir):
    entry = _entry(tmp_path, benchmark_dir, [])
    card = json.loads((entry / "card.json").read_text())
    (entry / "card.json").write_text(json.dumps({**card, "features": "learned"}))
    with pytest.raises(ValueError, match="features 'learned' and no 'perception'"):
        zoo.load_card(entry)
    (entry / "card.json").write_text(json.dumps({**card, "features": "learned", "perception": "nowhere"}))
    with pytest.raises(ValueError, match="'nowhere' is not an entry of"):
        zoo.perception_of(zoo.load_card(entry), tmp_path)
