"""Scan-sized meshes (`make_scenes.py --mesh-edge`, primitives.part_mesh with `edge`): the same surfaces in many more
triangles, closed, deterministic, and labelled as the few-triangle mesh is."""
from __future__ import annotations

import numpy as np
import pytest

from ver_sim.scene.primitives import Part, part_area, part_mesh


def _edge_uses(v, f) -> np.ndarray:
    _, idx = np.unique(np.round(v, 6), axis=0, return_inverse=True)      # coincident vertices merged
    F = idx.reshape(-1)[f]
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)[1]


@pytest.mark.parametrize("part", [Part("box", (1, 2, 0.5), (3.0, 0.1, 2.8), (1, 2, 3)),
                                  Part("cylinder", (0, 0, 0.4), (0.4, 0.4, 0.8), (1, 2, 3)),
                                  Part("sphere", (0, 0, 1), (0.3, 0.3, 0.3), (1, 2, 3))])
def test_a_dense_part_is_closed_and_has_the_same_surface(part):
    v, n, f = part_mesh(part, edge=0.05, rng=np.random.default_rng(0), noise=0.002)
    assert len(f) > len(part_mesh(part)[2])
    if part.kind == "box":                     # cells of at most 5 cm: their diagonals at most 7.1 cm
        tri = v[f]
        assert np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=-1).max() <= 0.05 * 2 ** 0.5 + 0.005
    if part.kind != "sphere":                 # (a sphere's poles are fans of degenerate triangles, dense or not)
        assert (_edge_uses(v, f) == 2).all()                      # every edge between two triangles: no crack
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum()
    assert area == pytest.approx(part_area(part), rel=0.02 if part.kind == "box" else 0.05)
    lo, hi = part.bounds()
    assert (v >= lo - 0.0021).all() and (v <= hi + 0.0021).all()
    if part.kind == "box":                  # the faces are no longer flat: a vertex is off its face by up to 2 mm
        off = np.minimum(np.abs(v - lo), np.abs(v - hi)).min(1)
        assert 0.0005 < off.max() <= 0.0021


def test_a_dense_house_is_deterministic_and_labelled_as_the_plain_one(tmp_path):
    from ver_sim.labels import LabelMaker
    from ver_sim.scene.procedural import generate_house, write_house_files
    from ver_sim.scene.scan import Scan

    h = generate_house(0, 0)
    write_house_files(h, tmp_path / "plain", textured=False)
    write_house_files(h, tmp_path / "dense", textured=False, edge=0.1)
    write_house_files(h, tmp_path / "again", textured=False, edge=0.1)
    ply = f"v1/scans/{h.scan}/house_segmentations/{h.scan}.ply"
    assert (tmp_path / "dense" / ply).read_bytes() == (tmp_path / "again" / ply).read_bytes()
    plain, dense = Scan.load(tmp_path / "plain", h.scan), Scan.load(tmp_path / "dense", h.scan)
    assert len(dense.mesh.faces) > 20 * len(plain.mesh.faces)
    assert np.array_equal(np.unique(plain.mesh.segment_id), np.unique(dense.mesh.segment_id))
    a, b = LabelMaker(plain).grid, LabelMaker(dense).grid
    assert a.labels.shape == b.labels.shape
    occ = (a.labels > 0) | (b.labels > 0)
    assert (a.labels[occ] == b.labels[occ]).mean() > 0.98
