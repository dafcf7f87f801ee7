"""Dataset rendering: files, resumption, verification, shards."""
import json
import subprocess
import sys

import h5py
import numpy as np
import pytest

from ver_sim.dataset import DatasetError, is_complete, read_viewpoint, verify_file

RIG = ["--width", "32", "--height", "24", "--headings", "4", "--elevations=-30,0"]


def _render(data, out, *extra):
    return subprocess.run([sys.executable, "scripts/render_dataset.py", "--data", str(data), "--out", str(out),
                           "--limit", "2", *RIG, *extra], capture_output=True, text=True, timeout=600)


def test_render_verify_resume_and_shards(benchmark_dir, tmp_path):
    out = tmp_path / "ds"
    r = _render(benchmark_dir, out, "--split", "train")
    assert r.returncode == 0, r.stderr
    scans = json.loads((benchmark_dir / "splits.json").read_text())["train"]
    files = sorted(out.glob("*.h5"))
    assert [f.stem for f in files] == sorted(scans) and all(is_complete(f) for f in files)
    with h5py.File(files[0], "r") as f:
        cfg = json.loads(f.attrs["config"])
        vid = next(iter(f.keys()))
        g = f[vid]
        assert g["rgb"].shape == (8, 24, 32, 3) and g["depth"].dtype == np.float32
        assert set(g["occupancy"].keys()) == {"4x15x15", "8x30x30", "16x60x60", "32x120x120", "35x120x120"}
        assert tuple(g["occupancy/32x120x120"].attrs["shape"]) == (32, 120, 120)
        assert set(g["visibility"].keys()) == {"4x15x15", "8x30x30", "16x60x60"}
        assert set(np.unique(g["visibility/16x60x60"][()])) <= {0, 1, 2} and cfg["format_version"] == 2
        assert g["boxes"].shape[1] == 7 and len(g["box_classes"]) == len(g["box_instances"]) == len(g["boxes"])
        assert cfg["rig"]["headings"] == 4 and cfg["viewpoints"] == 2
    assert verify_file(files[0]) == []
    # a rerun skips complete files
    r = _render(benchmark_dir, out, "--split", "train")
    assert "2 already complete, 0 to render" in r.stdout
    # a killed run: one file without its completion mark, and a stray temporary file
    with h5py.File(files[1], "a") as f:
        del f.attrs["complete"]
    stale = out / f".{files[0].stem}.h5.{_dead_tag()}.tmp"
    stale.write_bytes(b"partial")
    v = subprocess.run([sys.executable, "scripts/render_dataset.py", "--out", str(out), "--verify"], capture_output=True, text=True)
    assert v.returncode == 1 and files[1].name in v.stdout and "completion mark" in v.stdout
    assert f"{stale.name}: a stale temporary file" in v.stdout
    r = _render(benchmark_dir, out, "--split", "train")
    assert "1 already complete, 1 to render" in r.stdout and all(is_complete(f) for f in files)
    assert f"removed {stale.name}" in r.stdout and not stale.exists()
    # two shards render the same files as one run
    for i in (0, 1):
        assert _render(benchmark_dir, tmp_path / "sharded", "--split", "train", "--shard", f"{i}/2").returncode == 0
    sharded = sorted(p.name for p in (tmp_path / "sharded").glob("*.h5"))
    assert sharded == [f.name for f in files]
    a = read_viewpoint(files[0], vid)
    b = read_viewpoint(tmp_path / "sharded" / files[0].name, vid)
    assert np.array_equal(a["rgb"], b["rgb"]) and np.array_equal(a["occupancy"]["16x60x60"], b["occupancy"]["16x60x60"])
    # a damaged compressed chunk (one byte flipped) is found by its checksum; a missing folder is an error
    with h5py.File(files[0], "r") as f:
        info = f[f"{vid}/depth"].id.get_chunk_info(0)
    raw = bytearray(files[0].read_bytes())
    raw[info.byte_offset + info.size // 2] ^= 0xFF
    files[0].write_bytes(bytes(raw))
    v = subprocess.run([sys.executable, "scripts/render_dataset.py", "--out", str(out), "--verify"], capture_output=True, text=True)
    assert v.returncode == 1 and f"array {vid}/depth cannot be read" in v.stdout, v.stdout
    v = subprocess.run([sys.executable, "scripts/render_dataset.py", "--out", str(tmp_path / "nowhere"), "--verify"],
                       capture_output=True, text=True)
    assert v.returncode == 2 and "no such folder" in v.stderr
    r = _render(tmp_path / "no_benchmark", tmp_path / "x", "--split", "train")
    assert r.returncode == 2 and "Traceback" not in r.stderr and "no_benchmark" in r.stderr


def _dead_tag() -> str:
    """The `<host>-<pid>` tag of a process of this host that has ended."""
    p = subprocess.run([sys.executable, "-c", "from ver_sim.io import tmp_tag; print(tmp_tag())"],
                       capture_output=True, text=True, check=True)
    return p.stdout.strip()


def _one_file(benchmark_dir, tmp_path):
    """A rendered val_unseen file and its first viewpoint."""
    out = tmp_path / "ds"
    assert _render(benchmark_dir, out, "--split", "val_unseen").returncode == 0
    f = next(out.glob("*.h5"))
    with h5py.File(f, "r") as h:
        return f, next(iter(h.keys()))


def test_reading_a_missing_key_names_the_fix(benchmark_dir, tmp_path):
    f, vid = _one_file(benchmark_dir, tmp_path)
    try:
        read_viewpoint(f, vid, ("occupancy/9x9x9",))
    except DatasetError as e:
        assert "render_dataset" in str(e) and vid in str(e)
    else:
        raise AssertionError("no error")


def test_a_truncated_file_is_an_error_that_names_it(benchmark_dir, tmp_path):
    from ver_sim.dataset import FeatureCache

    f, vid = _one_file(benchmark_dir, tmp_path)
    f.write_bytes(f.read_bytes()[:2000])                                   # an interrupted copy
    for read in (lambda: read_viewpoint(f, vid), lambda: FeatureCache(f.parent)):
        try:
            read()
        except DatasetError as e:
            assert f.name in str(e) and "truncated" in str(e)
        else:
            raise AssertionError("no error")


def test_a_rerun_made_otherwise_is_refused_or_rendered_again(benchmark_dir, tmp_path):
    import shutil

    from ver_sim.scene.scan import scene_digest

    data = tmp_path / "b"
    shutil.copytree(benchmark_dir, data)
    out = tmp_path / "ds"
    assert _render(data, out, "--split", "val_unseen").returncode == 0
    f = next(out.glob("*.h5"))
    before = f.read_bytes()
    r = _render(data, out, "--split", "val_unseen", "--width", "40")          # other settings, same folder
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert f.name in r.stderr and "rig" in r.stderr and "--overwrite" in r.stderr, r.stderr
    assert f.read_bytes() == before                                           # nothing lost or touched
    r = _render(data, out, "--split", "val_unseen", "--width", "40", "--overwrite")
    assert r.returncode == 0, r.stderr
    with h5py.File(f, "r") as h:
        assert h[next(iter(h.keys()))]["rgb"].shape[2] == 40
    assert "1 already complete, 0 to render" in _render(data, out, "--split", "val_unseen", "--width", "40").stdout
    # a scene file changed (here the connectivity file rewritten): refused, then re-rendered, new label grid
    conn = data / "connectivity" / f"{f.stem}_connectivity.json"
    old_digest = scene_digest(data, f.stem)
    conn.write_text(json.dumps(json.loads(conn.read_text()), indent=1))
    r = _render(data, out, "--split", "val_unseen", "--width", "40")
    assert r.returncode == 2 and "scene files" in r.stderr, r.stderr
    assert _render(data, out, "--split", "val_unseen", "--width", "40", "--overwrite").returncode == 0
    grids = [p.name for p in (out / ".cache").glob(f"{f.stem}_grid_*.npz")]
    assert grids == [p for p in grids if scene_digest(data, f.stem)[:16] in p] and len(grids) == 1
    assert old_digest[:16] not in grids[0]
    with h5py.File(f, "r") as h:
        assert json.loads(h.attrs["config"])["scene_digest"] == scene_digest(data, f.stem)


def _descendants(pid: int) -> set[int]:
    from pathlib import Path

    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        for t in Path(f"/proc/{p}/task").glob("*/children"):
            kids = {int(c) for c in t.read_text().split()}
            todo += list(kids - out)
            out |= kids
    return out


def _cmdline(pid: int) -> str:
    from pathlib import Path

    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:200]
    except (FileNotFoundError, ProcessLookupError):
        return "(gone)"


def _running(pid: int) -> bool:
    from pathlib import Path

    try:
        return "\nState:\tZ" not in Path(f"/proc/{pid}/status").read_text()
    except (FileNotFoundError, ProcessLookupError):
        return False


def test_killed_workers_leave_nothing_and_a_resume_matches_an_uninterrupted_render(benchmark_dir, tmp_path):
    """SIGTERM, then SIGKILL, of the parent of a 2-worker render mid-write: the workers end with it, no
    temporary file is left (SIGTERM) or survives the next start (SIGKILL), and the resumed folder holds the
    same arrays as an uninterrupted render."""
    import os
    import signal
    import time
    from pathlib import Path

    if not Path("/proc/self/task").is_dir():
        import pytest

        pytest.skip("needs /proc to find the workers")
    out = tmp_path / "killed"
    cmd = [sys.executable, "scripts/render_dataset.py", "--data", str(benchmark_dir), "--out", str(out), "--split",
           "train", "--limit", "3", "--workers", "2", *RIG]
    for sig in (signal.SIGTERM, signal.SIGKILL):
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        t = time.time()
        while not list(out.glob(".*.h5.*.tmp")) and p.poll() is None and time.time() - t < 300:
            time.sleep(0.05)
        assert p.poll() is None, f"the render ended before it could be killed: {p.stderr.read()}"
        workers = _descendants(p.pid)
        assert len(workers) >= 2
        os.kill(p.pid, sig)
        p.wait(timeout=60)
        t = time.time()     # a worker ends by itself within 10 s (its hard exit); 60 s leaves room for a loaded machine
        while any(_running(w) for w in workers) and time.time() - t < 60:
            time.sleep(0.1)
        alive = {w: _cmdline(w) for w in workers if _running(w)}
        assert not alive, f"outlived their parent by {time.time() - t:.0f} s (signal {sig.name}): {alive}"
        assert not list(out.glob(".*.h5.*.tmp")), "the workers left temporary files"
        if sig == signal.SIGTERM:
            assert p.returncode == 128 + signal.SIGTERM and "Traceback" not in p.stderr.read()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    clean = tmp_path / "clean"
    assert subprocess.run([*cmd[:5], str(clean), *cmd[6:-len(RIG) - 2], "--workers", "1", *RIG],
                          capture_output=True, timeout=600).returncode == 0
    names = sorted(p.name for p in clean.glob("*.h5"))
    assert names == sorted(p.name for p in out.glob("*.h5")) and len(names) == 2
    for name in names:
        with h5py.File(out / name, "r") as a, h5py.File(clean / name, "r") as b:
            keys = []
            b.visititems(lambda k, o: keys.append(k) if isinstance(o, h5py.Dataset) else None)
            assert keys and sorted(keys) == sorted(k for k in keys if k in a)
            for k in keys:
                assert np.array_equal(a[k][()], b[k][()]), f"{name}:{k} differs after the resume"


def test_label_method_and_picture_source_are_recorded_and_compared(benchmark_dir, tmp_path):
    """--labels accumulate --mesh textured: recorded in the file; a rerun with the defaults is refused by
    naming both fields, and the two methods' labels differ where they should (the accumulated ones see less)."""
    out = tmp_path / "acc"
    r = _render(benchmark_dir, out, "--split", "val_unseen", "--labels", "accumulate", "--mesh", "textured")
    assert r.returncode == 0, r.stderr
    f = sorted(out.glob("*.h5"))[0]
    with h5py.File(f, "r") as h:
        cfg = json.loads(h.attrs["config"])
        vid = next(iter(h.keys()))
    assert cfg["labels"] == "accumulate" and cfg["mesh"] == "textured" and verify_file(f) == []
    r = _render(benchmark_dir, out, "--split", "val_unseen")
    assert r.returncode == 2 and "labels: \"accumulate\" -> \"mesh\"" in r.stderr and "mesh: \"textured\"" in r.stderr
    assert _render(benchmark_dir, tmp_path / "mesh", "--split", "val_unseen").returncode == 0
    acc = read_viewpoint(f, vid)["occupancy"]["16x60x60"]
    mesh = read_viewpoint(tmp_path / "mesh" / f.name, vid)["occupancy"]["16x60x60"]
    assert 0 < (acc > 0).sum() < (mesh > 0).sum()


def _same_files(a_path, b_path):
    """Two dataset files hold the same request, viewpoints, arrays and attributes."""
    with h5py.File(a_path, "r") as a, h5py.File(b_path, "r") as b:
        assert json.loads(a.attrs["config"]) == json.loads(b.attrs["config"]) and a.attrs["complete"]
        names = []
        b.visititems(lambda k, o: names.append(k))
        got = []
        a.visititems(lambda k, o: got.append(k))
        assert sorted(got) == sorted(names) and names
        for k in names:
            assert dict(a[k].attrs).keys() == dict(b[k].attrs).keys(), k
            for at, v in b[k].attrs.items():
                assert np.array_equal(a[k].attrs[at], v), f"{k}.{at}"
            if isinstance(b[k], h5py.Dataset):
                assert np.array_equal(a[k][()], b[k][()]), k
                assert (a[k].compression, a[k].chunks, a[k].fletcher32) == (b[k].compression, b[k].chunks,
                                                                             b[k].fletcher32), k


def test_one_scan_is_cut_across_the_workers_and_merged_into_the_file_one_worker_writes(benchmark_dir, tmp_path):
    """--workers 2 on one scan of 5 viewpoints: two parts of 3 and 2, rendered at once and merged; the file is one
    worker's, array for array, verified, and no part is left."""
    one, two = tmp_path / "one", tmp_path / "two"
    assert _render(benchmark_dir, one, "--split", "val_unseen", "--limit", "5").returncode == 0
    r = _render(benchmark_dir, two, "--split", "val_unseen", "--limit", "5", "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert "5 viewpoints in 2 parts" in r.stdout
    (name,) = [p.name for p in one.glob("*.h5")]
    assert [p.name for p in two.glob("*.h5")] == [name] and not list(two.glob(".*.tmp"))
    _same_files(two / name, one / name)
    assert verify_file(two / name) == []
    again = _render(benchmark_dir, two, "--split", "val_unseen", "--limit", "5", "--workers", "2")
    assert again.returncode == 0 and "1 already complete, 0 to render" in again.stdout


def test_the_cut_gives_a_big_scan_parts_and_leaves_many_alike_whole():
    from ver_cli.render_dataset import split_jobs

    assert split_jobs([("a", list("abcde"))], 2) == {"a": 2}
    assert split_jobs([("a", list("abcde"))], 1) == {"a": 1}
    alike = [(f"s{i}", [str(k) for k in range(30)]) for i in range(40)]
    assert set(split_jobs(alike, 2).values()) == {1}
    big = alike[:4] + [("big", [str(k) for k in range(376)])]        # 496 viewpoints: a share of 248
    assert split_jobs(big, 2) == {**{f"s{i}": 1 for i in range(4)}, "big": 2}
    assert split_jobs([("a", ["x"])], 4) == {"a": 1}                   # never more parts than viewpoints


def test_parts_of_two_requests_are_not_merged(benchmark_dir, tmp_path):
    from ver_sim.dataset import merge_parts

    a, b = tmp_path / "a", tmp_path / "b"
    assert _render(benchmark_dir, a, "--split", "val_unseen", "--limit", "1").returncode == 0
    assert _render(benchmark_dir, b, "--split", "val_unseen", "--limit", "1", "--headings", "6").returncode == 0
    (fa,), (fb,) = list(a.glob("*.h5")), list(b.glob("*.h5"))
    with h5py.File(fa, "r") as f:
        vids = list(f.keys())
    with pytest.raises(DatasetError, match="not complete files of one request"):
        merge_parts([fa, fb], tmp_path / "m.h5", vids)
    with pytest.raises(DatasetError, match="no part holds viewpoints"):
        merge_parts([fa], tmp_path / "m.h5", vids + ["nowhere"])
    assert fa.exists() and fb.exists() and not list(tmp_path.glob("*m.h5*"))
