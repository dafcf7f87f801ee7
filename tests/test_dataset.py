"""Dataset rendering: files, resumption, verification, shards."""
import json
import subprocess
import sys

import h5py
import numpy as np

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
        assert g["boxes"].shape[1] == 7 and len(g["box_classes"]) == len(g["box_instances"]) == len(g["boxes"])
        assert cfg["rig"]["headings"] == 4 and cfg["viewpoints"] == 2
    assert verify_file(files[0]) == []
    # a rerun skips complete files
    r = _render(benchmark_dir, out, "--split", "train")
    assert "2 already complete, 0 to render" in r.stdout
    # a killed run: one file without its completion mark, and a stray temporary file
    with h5py.File(files[1], "a") as f:
        del f.attrs["complete"]
    (out / f".{files[0].stem}.h5.123.tmp").write_bytes(b"partial")
    v = subprocess.run([sys.executable, "scripts/render_dataset.py", "--out", str(out), "--verify"], capture_output=True, text=True)
    assert v.returncode == 1 and files[1].name in v.stdout and "completion mark" in v.stdout
    assert ".123.tmp: a stale temporary file" in v.stdout
    (out / f".{files[0].stem}.h5.123.tmp").unlink()
    r = _render(benchmark_dir, out, "--split", "train")
    assert "1 already complete, 1 to render" in r.stdout and all(is_complete(f) for f in files)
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
