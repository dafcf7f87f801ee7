"""Provenance that is checked: a checkpoint records its inputs, feature files record the perception checkpoint that
made them, and every use compares what it is given with what was recorded. Each row is a run of a command (in
this process, through `ver_sim.cli.run` as the console command runs it; the viewer as a script), its exit code, the
words its one-line error must hold (both values and the fix) or the right result, and the files it must leave
unchanged (compared by digest).

The feature sets of the navigation rows carry the attributes of real exports of two tiny perception checkpoints
(ver_model.provenance.export_attrs) over random arrays of every val_unseen viewpoint: a real export covers only the
viewpoints rendered, and the checks read the attributes alone. The export rows run real exports."""
from __future__ import annotations

import hashlib
import json
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from tests.nav_helpers import call
from ver_model.train import checkpoint

REPO = Path(__file__).resolve().parents[1]
TINY = ["--dim", "16", "--layers", "1", "--text-layers", "1", "--heads", "2", "--device", "cpu"]


def digest(path: Path):
    """sha256 of a file, or of every file under a folder (None where nothing is there)."""
    path = Path(path)
    if path.is_file():
        return hashlib.sha256(path.read_bytes()).hexdigest()
    if path.is_dir():
        return {str(p.relative_to(path)): digest(p) for p in sorted(path.rglob("*")) if p.is_file()}
    return None


def last_line(err: str) -> str:
    return err.strip().splitlines()[-1] if err.strip() else ""


def write_export(out: Path, bench: Path, attrs: dict, seed: int) -> Path:
    """Random arrays of the shape `attrs` records for every val_unseen viewpoint, with `attrs` on every file."""
    from ver_sim.env import VLNEnv

    out.mkdir(parents=True)
    env = VLNEnv(bench, "r2r", "val_unseen", obs_mode="graph")
    rng = np.random.default_rng(seed)
    for scan in sorted({e.scan for e in env.episodes}):
        with h5py.File(out / f"{scan}.h5", "w") as f:
            for k, v in attrs.items():
                f.attrs[k] = v
            for v in env.graph(scan).viewpoints:
                f[v] = rng.normal(size=attrs["feature_shape"]).astype(np.float32)
    return out


@pytest.fixture(scope="module")
def w(benchmark_dir, features, tmp_path_factory):
    """The world of the rows: a tiny rendered dataset, two perception checkpoints P1 and P2 (other seeds), feature
    sets FA and FA2 (P1 at level 0: two folders, as train and val_unseen exports are), FB (P2), FL1 (P1 at level 1),
    a navigation checkpoint NAV trained on FA, views that record another rig."""
    from ver_model.perception import load_perception
    from ver_model.provenance import export_attrs

    root = tmp_path_factory.mktemp("prov")
    render = ["scripts/render_dataset.py", "--data", benchmark_dir, "--split", "val_unseen", "--headings", "4",
              "--elevations=0"]
    r = subprocess.run([sys.executable, *map(str, render), "--out", str(root / "pds"), "--limit", "3", "--width", "32",
                        "--height", "32"], capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr[-2000:]
    (root / "views48").mkdir()                 # views that record a 48-pixel rig (the viewer reads the record alone)
    for p in (root / "pds").glob("*.h5"):
        shutil.copy(p, root / "views48" / p.name)
        with h5py.File(root / "views48" / p.name, "a") as f:
            c = json.loads(f.attrs["config"])
            c["rig"].update(width=48, height=48)
            f.attrs["config"] = json.dumps(c)
    for name, seed in (("P1", 0), ("P2", 1)):
        rc, _, err = call("train_perception", ["--config", "tiny", "--data", root / "pds", "--out", root / name,
                                                     "train.steps=2", f"train.seed={seed}"])
        assert rc == 0, err[-2000:]
    p = {k: root / k / "checkpoint.pt" for k in ("P1", "P2")}
    m1, m2 = load_perception(p["P1"]), load_perception(p["P2"])
    a1, a2, l1 = export_attrs(m1, p["P1"], 0), export_attrs(m2, p["P2"], 0), export_attrs(m1, p["P1"], 1)
    assert a1["perception_digest"] != a2["perception_digest"]
    w = dict(bench=benchmark_dir, random=features, root=root, pds=root / "pds", views48=root / "views48", **p,
             FA=write_export(root / "FA", benchmark_dir, a1, 0), FA2=write_export(root / "FA2", benchmark_dir, a1, 1),
             FB=write_export(root / "FB", benchmark_dir, a2, 2), FL1=write_export(root / "FL1", benchmark_dir, l1, 3),
             d1=a1["perception_digest"], d2=a2["perception_digest"])
    vocab = (benchmark_dir / "R2R" / "vocab.txt").read_text().split()
    (root / "vocab_other.txt").write_text("\n".join(vocab[:-1] + ["zzzz"]) + "\n")     # as many words, one other
    w["vocab_other"] = root / "vocab_other.txt"
    rc, _, err = call("train_nav", ["--data", benchmark_dir, "--split", "val_unseen", "--features", w["FA"],
                                         "--out", root / "nav", "--steps", "1", "--batch", "2", *TINY])
    assert rc == 0, err[-2000:]
    w["NAV"] = root / "nav" / "checkpoint.pt"
    ck = checkpoint.load(w["NAV"], "navigation")           # a checkpoint of before the record: no feature_source
    del ck["config"]["feature_source"]
    ck.pop("format")
    checkpoint.save(root / "old.pt", **ck)
    w["OLD"] = root / "old.pt"
    return w


@pytest.fixture(scope="module")
def world(w):
    """w, with a real export of P1 (EX) and a navigation checkpoint trained live on P1 (LIVE)."""
    root = w["root"]
    rc, _, err = call("eval_perception", ["--ckpt", w["P1"], "--data", w["pds"], "--out", root / "EX",
                                          "--export-features", "--device", "cpu"])
    assert rc == 0, err[-2000:]
    rc, _, err = call("train_nav", ["--data", w["bench"], "--split", "val_unseen", "--perception", w["P1"],
                                    "--view-size", "32", "--out", root / "live", "--steps", "0", "--pretrain-steps", "1",
                                    "--tasks", "sap", "--pretrain-batch", "1", *TINY])
    assert rc == 0, err[-2000:]
    return {**w, "EX": root / "EX", "LIVE": root / "live" / "checkpoint.pt", "scan": next(w["pds"].glob("*.h5")).stem,
            "s1": w["d1"][:12], "s2": w["d2"][:12]}


def _old_style(folder: Path) -> None:
    """Make an export folder look as exports were before the record: `level` alone, export.json without a digest."""
    for p in folder.glob("*.h5"):
        with h5py.File(p, "a") as f:
            for k in list(f.attrs):
                if k != "level":
                    del f.attrs[k]
    ex = json.loads((folder / "export.json").read_text())
    (folder / "export.json").write_text(json.dumps({k: ex[k] for k in ("exported", "viewpoint_variance_share",
                                                                         "ckpt", "level")}))


def _mixed(folder: Path, w) -> None:
    """One folder holding files of two checkpoints (as the old export let a second one add its own)."""
    folder.mkdir()
    shutil.copy(next(w["FA"].glob("*.h5")), folder / "a.h5")
    shutil.copy(next(w["FB"].glob("*.h5")), folder / "b.h5")


def _exported_by(digest_key):
    def check(w, paths, out, err):
        for p in Path(paths["EX"]).glob("*.h5"):
            with h5py.File(p) as f:
                assert f.attrs["perception_digest"] == w[digest_key] and f.attrs["level"] == 0
        assert json.loads((Path(paths["EX"]) / "export.json").read_text())["perception_digest"] == w[digest_key]
    return check


def _resumed(w, paths, out, err):
    ck = checkpoint.load(Path(paths["nav"]) / "checkpoint.pt", "navigation")
    assert "resumed dagger" in out and ck["step"] == 2
    assert ck["config"]["features"] == str(w["FA2"]) and ck["config"]["feature_source"]["perception_digest"] == w["d1"]


def _metrics(w, paths, out, err):
    assert (Path(paths["tmp"]) / "ev" / "ver_metrics.json").exists()


NAV = ["--data", "{bench}", "--split", "val_unseen", "--batch", "2", *TINY]
EV = ["--data", "{bench}", "--split", "val_unseen", "--agent", "ver", "--device", "cpu", "--batch", "2", "--out",
      "{tmp}/ev"]
EXPORT = ["--data", "{pds}", "--export-features", "--device", "cpu"]
VIEW = ["--data", "{bench}", "--scan", "{scan}", "--port", "{port}", "--export-html", "{tmp}/v.html"]

# id: (command, argv, exit code, words of the one-line error (or of the warning, rc 0), unchanged, copies, prepare,
#      check of the result)
ROWS = {
    # resuming train_nav (a copy of NAV's run folder): the same agent, vocabulary and VER source, or a clear error
    "resume: features of another perception checkpoint": (
        "train_nav", [*NAV, "--features", "{FB}", "--out", "{nav}", "--steps", "2"], 2,
        ["perception checkpoint {s1}", "perception checkpoint {s2}", "give the --features it was trained on"],
        ["{nav}", "{FB}"], ["nav"], None, None),
    "resume: the oracle instead of exported features": (
        "train_nav", [*NAV, "--features", "oracle", "--out", "{nav}", "--steps", "2"], 2,
        ["perception checkpoint {s1}", "oracle", "kind 'perception' vs 'oracle'"], ["{nav}"], ["nav"], None, None),
    "resume: features that record no source, in another folder": (
        "train_nav", [*NAV, "--features", "{random}", "--out", "{nav}", "--steps", "2"], 2,
        ["trained on features '{FA}'", "resumed with '{random}'"], ["{nav}", "{random}"], ["nav"], None, None),
    "resume: another --dim": (
        "train_nav", [*NAV, "--features", "{FA}", "--out", "{nav}", "--steps", "2", "--dim", "32"], 2,
        ["dim: checkpoint 16, here 32", "another --out"], ["{nav}"], ["nav"], None, None),
    "resume: another vocabulary": (
        "train_nav", [*NAV, "--features", "{FA}", "--out", "{nav}", "--steps", "2", "--vocab", "{vocab_other}"], 2,
        ["another vocabulary", "here 'zzzz'", "give the --vocab it was trained with"], ["{nav}"], ["nav"], None, None),
    "resume: the same checkpoint's features in another folder continue": (
        "train_nav", [*NAV, "--features", "{FA2}", "--out", "{nav}", "--steps", "2"], 0, [], ["{FA2}"], ["nav"],
        None, _resumed),
    # evaluate.py: by the perception checkpoint the features record, not by folder
    "evaluate: features of another perception checkpoint": (
        "evaluate", [*EV, "--ckpt", "{NAV}", "--features", "{FB}"], 2,
        ["trained on perception checkpoint {s1}", "evaluated on perception checkpoint {s2}", "those of {P1}"],
        ["{NAV}", "{FB}", "{tmp}/ev"], [], None, None),
    "evaluate: the oracle": (
        "evaluate", [*EV, "--ckpt", "{NAV}", "--features", "oracle"], 2,
        ["trained on perception checkpoint {s1}", "evaluated on oracle"], ["{NAV}", "{tmp}/ev"], [], None, None),
    "evaluate: the same checkpoint at another level": (
        "evaluate", [*EV, "--ckpt", "{NAV}", "--features", "{FL1}"], 2, ["level 0 vs 1"], ["{NAV}", "{tmp}/ev"], [],
        None, None),
    "evaluate: features of other channels (no recorded source)": (
        "evaluate", [*EV, "--ckpt", "{NAV}", "--features", "{random}"], 2,
        ["reads features of (C, Z, Y, X) (16, 4, 15, 15)", "features of (8, 4, 15, 15)"], ["{NAV}", "{tmp}/ev"], [],
        None, None),
    "evaluate: a folder mixing two checkpoints' files": (
        "evaluate", [*EV, "--ckpt", "{NAV}", "--features", "{tmp}/mix"], 2,
        ["different sources", "perception_digest {s1}", "perception_digest {s2}"], ["{tmp}/ev"], [], _mixed, None),
    "evaluate: val_unseen features of the same checkpoint (another folder) run": (
        "evaluate", [*EV, "--ckpt", "{NAV}", "--features", "{FA2}", "--limit", "2"], 0, [], ["{NAV}", "{FA2}"], [],
        None, _metrics),
    "evaluate: a checkpoint of before the record runs (one warning)": (
        "evaluate", [*EV, "--ckpt", "{OLD}", "--features", "{FB}", "--limit", "2"], 0,
        ["warning", "records no feature source"], ["{OLD}"], [], None, _metrics),
    # train_nav --init
    "--init: features of another perception checkpoint": (
        "train_nav", [*NAV, "--features", "{FB}", "--out", "{tmp}/init", "--steps", "1", "--init", "{NAV}"], 2,
        ["perception checkpoint {s1}", "--init with perception checkpoint {s2}"], ["{NAV}", "{tmp}/init"], [], None,
        None),
    "--init: features of other channels": (
        "train_nav", [*NAV, "--features", "{random}", "--out", "{tmp}/init", "--steps", "1", "--init", "{NAV}"], 2,
        ["(16, 4, 15, 15)", "(8, 4, 15, 15)"], ["{NAV}", "{tmp}/init"], [], None, None),
    # eval_perception.py --export-features (into a copy of P1's export EX)
    "export: another checkpoint into EX": (
        "eval_perception", ["--ckpt", "{P2}", *EXPORT, "--out", "{EX}"], 2,
        ["holds features of perception checkpoint {s1}", "this export's perception checkpoint {s2}",
         "export into another folder"], ["{EX}"], ["EX"], None, None),
    "export: the same checkpoint at another level into EX": (
        "eval_perception", ["--ckpt", "{P1}", *EXPORT, "--out", "{EX}", "--level", "1"], 2,
        ["level 0 vs 1", "export into another folder"], ["{EX}"], ["EX"], None, None),
    "export: into a folder of features that record no source": (
        "eval_perception", ["--ckpt", "{P1}", *EXPORT, "--out", "{random}"], 2, ["kind unknown"], ["{random}"],
        ["random"], None, None),
    "export: the same checkpoint and level again replaces": (
        "eval_perception", ["--ckpt", "{P1}", *EXPORT, "--out", "{EX}"], 0, [], [], ["EX"], None, _exported_by("d1")),
    "export: into an export of before the record (one warning)": (
        "eval_perception", ["--ckpt", "{P1}", *EXPORT, "--out", "{EX}"], 0, ["warning", "cannot tell"], [], ["EX"],
        lambda folder, w: _old_style(folder), _exported_by("d1")),
    # live perception
    "live: views of another size than the perception model's": (
        "train_nav", [*NAV, "--perception", "{P1}", "--out", "{tmp}/l", "--steps", "1"], 2,
        ["width: trained on 32, given 96", "give the --view-size it was trained on"], ["{tmp}/l"], [], None, None),
    "live: evaluated with another perception checkpoint": (
        "evaluate", [*EV, "--ckpt", "{LIVE}", "--perception", "{P2}", "--view-size", "32"], 2,
        ["trained on perception checkpoint {s1}", "evaluated on perception checkpoint {s2}", "--perception it"],
        ["{LIVE}", "{tmp}/ev"], [], None, None),
    "live: evaluated on features the same checkpoint exported": (
        "evaluate", [*EV, "--ckpt", "{LIVE}", "--features", "{FA2}", "--limit", "1"], 0, [], ["{LIVE}"], [], None,
        _metrics),
    # the viewer (the script)
    "viewer: a navigation checkpoint": (
        "viewer", [*VIEW, "--ckpt", "{NAV}", "--views", "{pds}"], 2, ["a navigation checkpoint, expected perception"],
        ["{NAV}"], [], None, None),
    "viewer: views of another rig": (
        "viewer", [*VIEW, "--ckpt", "{P1}", "--views", "{views48}"], 2,
        ["width: trained on 32, given 48", "height: trained on 32, given 48", "--views rendered with its rig"],
        ["{P1}"], [], None, None),
}


@pytest.mark.parametrize("row", list(ROWS), ids=list(ROWS))
def test_row(world, tmp_path, row):
    cmd, argv, want_rc, words, unchanged, copies, prepare, check = ROWS[row]
    paths = {k: str(v) for k, v in world.items()}
    paths["tmp"] = str(tmp_path)
    with socket.socket() as sock:                       # a free port for the viewer
        sock.bind(("127.0.0.1", 0))
        paths["port"] = str(sock.getsockname()[1])
    for name in copies:                                  # rows that may write work on copies
        src = world["root"] / name if (world["root"] / name).exists() else Path(world[name])
        shutil.copytree(src, tmp_path / name)
        paths[name] = str(tmp_path / name)
    if prepare is not None:
        target = tmp_path / "mix" if cmd == "evaluate" else Path(paths[copies[0]])
        prepare(target, world)
    fill = lambda s: s.format(**paths)                  # noqa: E731
    before = {p: digest(Path(fill(p))) for p in unchanged}
    if cmd == "viewer":
        r = subprocess.run([sys.executable, "scripts/viewer.py", *map(fill, argv)], capture_output=True, text=True,
                           timeout=600, cwd=REPO)
        rc, out, err = r.returncode, r.stdout, r.stderr
    else:
        rc, out, err = call(cmd, [fill(a) for a in argv])
    assert rc == want_rc, err[-3000:]
    assert "Traceback" not in err
    if want_rc == 2:
        line = last_line(err)
        assert "error:" in line, err[-3000:]
        for word in words:
            assert fill(word) in line, (fill(word), line)
    else:
        for word in words:
            assert fill(word) in err, (fill(word), err[-3000:])
    for p, d in before.items():
        assert digest(Path(fill(p))) == d, f"{fill(p)} changed"
    if check is not None:
        assert check(world, paths, out, err) is not False


def test_what_checkpoints_and_feature_files_record(world, oracle_train):
    """Every exported file: kind, the perception checkpoint's digest and path, level, channels and grid (export.json
    the same); a perception checkpoint: its data's rig; a navigation checkpoint: the source of its features (exported:
    the perception digest; live: the same, live; the oracle: its kind and shape) and the feature set's digest."""
    from ver_model.perception import load_perception
    from ver_model.provenance import perception_digest
    from ver_sim.dataset import feature_source

    assert perception_digest(load_perception(world["P1"])) == world["d1"]
    for p in world["EX"].glob("*.h5"):
        with h5py.File(p) as f:
            a = dict(f.attrs)
        assert a["kind"] == "perception" and a["perception_digest"] == world["d1"] and a["level"] == 0
        assert a["perception_ckpt"] == str(world["P1"]) and list(a["feature_shape"]) == [16, 4, 15, 15]
        assert list(a["grid_lo"]) == [-6.0, -6.0, -1.5] and list(a["grid_hi"]) == [6.0, 6.0, 2.0]
    ex = json.loads((world["EX"] / "export.json").read_text())
    assert ex["perception_digest"] == world["d1"] and ex["level"] == 0 and ex["ckpt"] == str(world["P1"])
    rig = checkpoint.load(world["P1"], "perception")["data"]["rig"]
    assert (rig["width"], rig["height"], rig["headings"], rig["elevations"]) == (32, 32, 4, [0.0])
    src = checkpoint.load(world["NAV"], "navigation")["config"]["feature_source"]
    assert (src["kind"], src["perception_digest"], src["level"], src["shape"]) == ("perception", world["d1"], 0,
                                                                                   [16, 4, 15, 15])
    # the feature set's digest covers its files' names, viewpoint counts, shapes and attributes, not the arrays: FA2
    # (the same scans exported by the same checkpoint) has FA's, FB (another checkpoint) another
    assert src["digest"] == feature_source(world["FA"])["digest"] == feature_source(world["FA2"])["digest"]
    assert src["digest"] != feature_source(world["FB"])["digest"]
    live = checkpoint.load(world["LIVE"], "navigation")["config"]["feature_source"]
    assert live["live"] and live["perception_digest"] == world["d1"] and live["shape"] == [16, 4, 15, 15]
    oracle = feature_source(oracle_train)
    assert oracle["kind"] == "oracle" and oracle["shape"] == [17, 4, 15, 15]


def test_what_was_measured_before_the_record_reproduces(world, tmp_path):
    """A checkpoint of before the record evaluates as the new one does, and features of before the record (their
    level alone) as the same arrays with the record."""
    old = tmp_path / "old_feats"
    shutil.copytree(world["FA2"], old)
    for p in old.glob("*.h5"):
        with h5py.File(p, "a") as f:
            for k in list(f.attrs):
                if k != "level":
                    del f.attrs[k]
    got = {}
    for name, ck, feats in (("new", world["NAV"], world["FA2"]), ("old_ckpt", world["OLD"], world["FA2"]),
                            ("old_feats", world["NAV"], old)):
        rc, _, err = call("evaluate", ["--data", world["bench"], "--split", "val_unseen", "--agent", "ver", "--ckpt",
                                       ck, "--features", feats, "--device", "cpu", "--limit", "3", "--batch", "2", "--out",
                                       tmp_path / f"ev_{name}"])
        assert rc == 0, err[-2000:]
        got[name] = json.loads((tmp_path / f"ev_{name}" / "ver_trajectories.json").read_text())
    assert got["new"] == got["old_ckpt"] == got["old_feats"]


def test_a_truncated_checkpoint_says_what_training_does_next(tmp_path):
    """Only the latest checkpoint is kept: deleting a damaged one means training from scratch, or (train_nav's
    DAgger checkpoint) from the pretraining checkpoint beside it."""
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "checkpoint.pt").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(checkpoint.CheckpointError, match="training starts again from scratch"):
        checkpoint.load(run_dir / "checkpoint.pt", "navigation")
    (run_dir / "pretrain").mkdir()
    checkpoint.save(run_dir / "pretrain" / "checkpoint.pt", kind="navigation", config={}, model={}, step=1)
    with pytest.raises(checkpoint.CheckpointError, match="starts DAgger again from the pretrained weights of "
                                                          + str(run_dir / "pretrain" / "checkpoint.pt")):
        checkpoint.load(run_dir / "checkpoint.pt", "navigation")


def test_the_overlay_checks_the_rig_where_the_checkpoint_records_it(world, tmp_path):
    """ver-viewer --ckpt --views: views of the rig the model was trained on load; of another, refused; a checkpoint
    of before the record is not checked."""
    from ver_model.overlay import PerceptionOverlay

    ck = checkpoint.load(world["P1"], "perception")
    ck.pop("format"), ck.pop("data")
    checkpoint.save(tmp_path / "old.pt", **ck)
    views = next(world["views48"].glob("*.h5"))
    assert PerceptionOverlay.load(tmp_path / "old.pt", views).model.train_data is None
    with pytest.raises(checkpoint.CheckpointError, match="width: trained on 32, given 48"):
        PerceptionOverlay.load(world["P1"], views)
    assert PerceptionOverlay.load(world["P1"], next(world["pds"].glob("*.h5"))).model.train_data["rig"]["width"] == 32
