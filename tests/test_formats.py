"""Readers and writers of .house, .ply and connectivity.json: round trips and bad input."""
import json

import numpy as np
import pytest

from ver_sim.scene.connectivity import connectivity_json, read_connectivity, write_connectivity
from ver_sim.scene.errors import SceneFormatError
from ver_sim.scene.house import format_house, read_house, write_house
from ver_sim.scene.ply import ply_bytes, read_ply, write_ply
from ver_sim.scene.scan import Scan


def _paths(root, scan):
    seg = root / "v1" / "scans" / scan / "house_segmentations"
    return seg / f"{scan}.house", seg / f"{scan}.ply", root / "connectivity" / f"{scan}_connectivity.json"


def test_house_round_trip_is_byte_identical(scenes_dir, houses, tmp_path):
    house_path, _, _ = _paths(scenes_dir, houses[0].scan)
    h = read_house(house_path)
    write_house(h, tmp_path / "x.house")
    assert (tmp_path / "x.house").read_bytes() == house_path.read_bytes()
    assert h.objects and h.segments and h.regions and h.portals and h.panoramas and h.vertices
    assert h.objects[0].axes.shape == (3, 3)


def test_house_reads_every_section_with_its_fields(tmp_path):
    text = "\n".join([
        "ASCII 1.1",
        "H scan house 0 1 4 1 1 1 1 1 1 1  0 0 0 0 0  0 0 0 4 3 3  0 0 0 0 0",
        "L 0 1 -  2 1.5 0  0 0 0 4 3 3  0 0 0 0 0",
        "R 0 0 0 0 b  2 1.5 0  0 0 0 4 3 3  2.8 0 0 0 0",
        "P 0 0 -1 door  1 0 0 2 0.1 2.1  0 0 0 0",
        "S 0 0 0 floor  2 1.5 0  0 0 1  0 0 0 4 3 0  0 0 0 0 0",
        "V 0 0 floor  0 0 0  0 0 1  0 0 0", "V 1 0 floor  4 0 0  0 0 1  0 0 0",
        "V 2 0 floor  4 3 0  0 0 1  0 0 0", "V 3 0 floor  0 3 0  0 0 1  0 0 0",
        "P 0123abcd 0 0 0  2 1.5 1.5  0 0 0 0 0",
        "C 0 11 double#bed 11 bed  0 0 0 0 0",
        "O 0 0 0  2 1.5 0.3  1 0 0  0 1 0  1 0.8 0.3  0 0 0 0 0 0 0 0",
        "E 0 0 7 3.5  2 1.5 0.3  1 0.7 0 3 2.3 0.6  0 0 0 0 0",
    ]) + "\n"
    p = tmp_path / "scan.house"
    p.write_text(text)
    h = read_house(p)
    assert h.regions[0].label == "b" and h.regions[0].height == 2.8
    assert h.portals[0].region1 == -1 and h.portals[0].label == "door"
    assert h.panoramas[0].name == "0123abcd" and np.allclose(h.panoramas[0].position, [2, 1.5, 1.5])
    assert h.categories[0].mapping_name == "double bed" and h.categories[0].mpcat40_index == 11
    assert np.allclose(h.objects[0].radii, [1, 0.8, 0.3]) and h.segments[0].id == 7
    assert h.region_polygon(0).shape == (4, 2)
    again = tmp_path / "again.house"
    again.write_text(format_house(h))
    assert format_house(read_house(again)) == format_house(h)


@pytest.mark.parametrize("mutate, needle", [
    (lambda t: "ASCII 1.0\n" + t.split("\n", 1)[1], "header"),
    (lambda t: t[: len(t) // 2].rsplit("\n", 1)[0] + "\n", "says"),               # truncated
    (lambda t: t.replace("\nO 0 ", "\nO 0 0 x ", 1), "not an integer"),
    (lambda t: t.replace("\nC ", "\nQ ", 1), "unknown command"),
])
def test_malformed_house_names_file_line_and_field(scenes_dir, houses, tmp_path, mutate, needle):
    house_path, _, _ = _paths(scenes_dir, houses[0].scan)
    bad = tmp_path / "bad.house"
    bad.write_text(mutate(house_path.read_text()))
    with pytest.raises(SceneFormatError) as e:
        read_house(bad)
    assert str(bad) in str(e.value) and needle in str(e.value)


def test_house_with_nan_coordinate_is_refused(scenes_dir, houses, tmp_path):
    house_path, _, _ = _paths(scenes_dir, houses[0].scan)
    lines = house_path.read_text().split("\n")
    i = next(k for k, l in enumerate(lines) if l.startswith("O "))
    tok = lines[i].split()
    tok[4] = "nan"
    lines[i] = " ".join(tok)
    bad = tmp_path / "nan.house"
    bad.write_text("\n".join(lines))
    with pytest.raises(SceneFormatError, match=rf"line {i + 1} \(O\).*position\[0\].*finite"):
        read_house(bad)


def test_ply_round_trip(scenes_dir, houses, tmp_path):
    _, ply_path, _ = _paths(scenes_dir, houses[0].scan)
    m = read_ply(ply_path)
    assert m.faces.shape[1] == 3 and len(m.material_id) == len(m.faces)
    write_ply(m, tmp_path / "x.ply")
    assert (tmp_path / "x.ply").read_bytes() == ply_path.read_bytes()


def test_ply_is_readable_by_trimesh_with_its_face_labels(scenes_dir, houses):
    import trimesh

    _, ply_path, _ = _paths(scenes_dir, houses[0].scan)
    ours = read_ply(ply_path)
    t = trimesh.load(ply_path, process=False)
    face = t.metadata["_ply_raw"]["face"]["data"]
    assert np.array_equal(face["segment_id"].ravel(), ours.segment_id)
    assert np.array_equal(face["material_id"].ravel(), ours.material_id)
    assert np.allclose(t.vertices, ours.vertices)


def test_malformed_ply(scenes_dir, houses, tmp_path):
    _, ply_path, _ = _paths(scenes_dir, houses[0].scan)
    data = ply_path.read_bytes()
    (tmp_path / "trunc.ply").write_bytes(data[: len(data) - 100])
    with pytest.raises(SceneFormatError, match="truncated"):
        read_ply(tmp_path / "trunc.ply")
    (tmp_path / "ascii.ply").write_bytes(data.replace(b"binary_little_endian", b"ascii", 1))
    with pytest.raises(SceneFormatError, match="format is 'ascii'"):
        read_ply(tmp_path / "ascii.ply")
    (tmp_path / "props.ply").write_bytes(data.replace(b"property int segment_id", b"property int object_id", 1))
    with pytest.raises(SceneFormatError, match="not a Matterport3D house_segmentations PLY"):
        read_ply(tmp_path / "props.ply")
    nf = read_ply(ply_path).faces.shape[0]
    (tmp_path / "fewer.ply").write_bytes(data.replace(f"element face {nf}\n".encode(), f"element face {nf - 2}\n".encode(), 1))
    with pytest.raises(SceneFormatError, match="more than the header's .* would drop the rest"):
        read_ply(tmp_path / "fewer.ply")
    m = read_ply(ply_path)
    m.faces = m.faces.copy()
    m.faces[5, 1] = len(m.vertices) + 3
    (tmp_path / "idx.ply").write_bytes(ply_bytes(m))
    with pytest.raises(SceneFormatError, match="face 5"):
        read_ply(tmp_path / "idx.ply")


def test_face_pointing_at_a_missing_object_is_refused(scenes_dir, houses, tmp_path):
    import shutil

    scan = houses[0].scan
    root = tmp_path / "root"
    shutil.copytree(scenes_dir, root)
    _, ply_path, _ = _paths(root, scan)
    m = read_ply(ply_path)
    m.segment_id = m.segment_id.copy()
    m.segment_id[7] = 10_000
    write_ply(m, ply_path)
    with pytest.raises(SceneFormatError, match=r"face 7.*segment_id 10000.*points at an object"):
        Scan.load(root, scan)


def test_connectivity_round_trip(scenes_dir, houses, tmp_path):
    _, _, conn_path = _paths(scenes_dir, houses[0].scan)
    c = read_connectivity(conn_path)
    write_connectivity(c, tmp_path / "c.json")
    assert (tmp_path / "c.json").read_text() == conn_path.read_text()
    assert connectivity_json(read_connectivity(tmp_path / "c.json")) == conn_path.read_text()


def test_real_connectivity_files_load(mp3d_sample):
    for f in sorted((mp3d_sample / "connectivity").glob("*_connectivity.json")):
        c = read_connectivity(f)
        assert c.poses.shape == (len(c), 16) and np.allclose(c.poses[:, 12:], [0, 0, 0, 1])
        assert np.array_equal(c.unobstructed, c.unobstructed.T)


@pytest.mark.parametrize("edit, needle", [
    (lambda d: d[3]["unobstructed"].pop(), "lists 11 entries in 'unobstructed' but the file has 12 viewpoints"),
    (lambda d: d[2]["pose"].__setitem__(7, float("nan")), "NaN"),
    (lambda d: d[1].pop("pose"), "has no 'pose'"),
    (lambda d: d[0]["pose"].pop(), "expected 16"),
])
def test_malformed_connectivity(mp3d_sample, tmp_path, edit, needle):
    d = json.loads((mp3d_sample / "connectivity" / "GdvgFV5R1Z5_connectivity.json").read_text())
    edit(d)
    p = tmp_path / "bad_connectivity.json"
    p.write_text(json.dumps(d))
    with pytest.raises(SceneFormatError) as e:
        read_connectivity(p)
    assert str(p) in str(e.value) and needle in str(e.value)


def test_truncated_connectivity(mp3d_sample, tmp_path):
    text = (mp3d_sample / "connectivity" / "GdvgFV5R1Z5_connectivity.json").read_text()
    p = tmp_path / "t.json"
    p.write_text(text[: len(text) // 2])
    with pytest.raises(SceneFormatError, match="not valid JSON"):
        read_connectivity(p)


def test_atomic_writes_keep_the_users_umask(tmp_path):
    import os

    from ver_model.train import checkpoint
    from ver_sim.io import atomic_write_text

    old = os.umask(0o022)
    try:
        atomic_write_text(tmp_path / "a.txt", "x")
        checkpoint.save(tmp_path / "c.pt", kind="test", step=0)
        os.umask(0o077)
        atomic_write_text(tmp_path / "private.txt", "x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o644          # not mkstemp's 0600
    assert (tmp_path / "c.pt").stat().st_mode & 0o777 == 0o644
    assert (tmp_path / "private.txt").stat().st_mode & 0o777 == 0o600
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
