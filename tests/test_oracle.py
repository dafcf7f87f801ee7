"""The oracle VER (ver_sim.oracle): ground-truth classes of every viewpoint, and the room-type channels."""

import h5py
import numpy as np
import pytest


def test_oracle_features_are_the_ground_truth_classes(benchmark_dir, oracle_train):
    from ver_sim.geometry import GridSpec
    from ver_sim.labels import LabelMaker
    from ver_sim.scene.scan import Scan

    scan_id = sorted(p.stem for p in oracle_train.glob("*.h5"))[0]
    scan = Scan.load(benchmark_dir, scan_id)
    vid = scan.graph.viewpoints[0]
    with h5py.File(oracle_train / f"{scan_id}.h5", "r") as f:
        feat = f[vid][()]
    occ = LabelMaker(scan).occupancy(scan.viewpoint_position(vid), GridSpec(shape=(4, 15, 15)))
    assert feat.shape == (17, 4, 15, 15) and set(np.unique(feat)) <= {0.0, 1.0}
    known = occ < 17
    np.testing.assert_array_equal(feat.argmax(0)[known], occ[known])
    assert (feat.sum(0)[known] == 1).all() and (feat.sum(0)[~known] == 0).all()
    assert (occ == 2).any()                                                       # the floor is in the volume


def test_oracle_room_channels_name_the_region_of_every_viewpoint(benchmark_dir, tmp_path):
    """oracle+rooms: the 17 class channels unchanged, then one-hot room types; the cell under each
    viewpoint carries the room word of the region Scan.region_of finds there."""
    from ver_model.nav_setup import oracle_features, split_scans
    from ver_sim.episodes.instructions import room_word
    from ver_sim.oracle import ROOM_CHANNELS, points_in_polygon
    from ver_sim.scene.scan import Scan

    scan_id = split_scans(benchmark_dir, ["r2r"], "train")[0]
    plain = oracle_features(benchmark_dir, [scan_id])
    rooms = oracle_features(benchmark_dir, [scan_id], kind="oracle+rooms")
    assert rooms != plain
    scan = Scan.load(benchmark_dir, scan_id)
    hits = 0
    with h5py.File(plain / f"{scan_id}.h5", "r") as fp, h5py.File(rooms / f"{scan_id}.h5", "r") as fr:
        for vid in scan.graph.viewpoints:
            a, b = fp[vid][()], fr[vid][()]
            assert b.shape == (17 + len(ROOM_CHANNELS), 4, 15, 15)
            np.testing.assert_array_equal(b[:17], a)
            r = b[17:]
            assert (r.sum(0) <= 1).all() and (r == r[:, :1]).all()              # one room a column, every z
            region = scan.region_of(scan.viewpoint_position(vid))
            if region >= 0:
                hits += 1
                assert ROOM_CHANNELS[int(r[:, 0, 7, 7].argmax())] == room_word(scan.regions[region].label)
    assert hits >= len(scan.graph.viewpoints) // 2
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    assert points_in_polygon(np.array([[1.0, 1.0], [3.0, 1.0], [1.0, -0.5]]), square).tolist() == [True, False, False]
    with pytest.raises(ValueError, match="oracle kind"):
        oracle_features(benchmark_dir, [scan_id], kind="rooms")


def test_class_shares_count_every_sub_sample_the_majority_rule_drops(benchmark_dir):
    """A synthetic 0.05 m grid of 2 x 2 x 2 cells of 0.8 m (16^3 samples each): a cell three quarters wall and
    one quarter door is 'wall' to the majority rule and 0.75 / 0.25 in shares; an eighth of chair in an empty
    cell is 'chair' and 0.125 (0.875 empty); an ignored category counts in no channel."""
    from ver_sim.geometry import GridSpec
    from ver_sim.labels import LabelMaker, SceneGrid
    from ver_sim.scene.scan import Scan

    scan = Scan.load(benchmark_dir, sorted(p.name for p in (benchmark_dir / "v1" / "scans").iterdir())[0])
    lm = LabelMaker(scan, method="accumulate")
    lab = np.zeros((32, 32, 32), np.uint8)                                          # [z, y, x]
    lab[:16, :16, :12], lab[:16, :16, 12:16] = 1, 4                                 # cell (0, 0, 0)
    lab[:16, 16:, :2] = 6                                                           # cell (0, 1, 0)
    lab[16:, 16:, 16:24] = 255                                                      # cell (1, 1, 1)
    grid = SceneGrid(lab, np.zeros(3), 0.05)
    spec = GridSpec(lo=(-0.8, -0.8, -0.8), hi=(0.8, 0.8, 0.8), shape=(2, 2, 2))
    centre = np.array([0.8, 0.8, 0.8])
    occ = lm.occupancy(centre, spec, grid)
    shares = lm.class_shares(centre, spec, grid)
    assert shares.shape == (17, 2, 2, 2) and occ[0, 0, 0] == 1 and occ[0, 1, 0] == 6 and occ[1, 1, 1] == 255
    np.testing.assert_allclose(shares[[1, 4], 0, 0, 0], [0.75, 0.25])
    np.testing.assert_allclose(shares[[0, 6], 0, 1, 0], [0.875, 0.125])
    np.testing.assert_allclose(shares[:, 1, 1, 1].sum(), 0.5)                      # half ignored, half empty
    np.testing.assert_allclose(shares[0, 1, 0, 1], 1.0)                            # an empty cell
    assert shares.sum(0).max() <= 1 + 1e-6


def test_oracle_share_features_keep_the_one_hot_classes_and_more(benchmark_dir):
    """oracle_share: one channel a class, shares in [0, 1] summing to at most 1; the majority class of every
    occupied cell has the largest non-empty share, and some cells hold classes the one-hot oracle drops."""
    from ver_model.nav_setup import oracle_features, split_scans
    from ver_sim.oracle import write_oracle_features

    scan_id = split_scans(benchmark_dir, ["r2r"], "train")[0]
    plain = oracle_features(benchmark_dir, [scan_id])
    share = oracle_features(benchmark_dir, [scan_id], kind="oracle_share")
    assert share != plain
    dropped = 0
    with h5py.File(plain / f"{scan_id}.h5", "r") as fp, h5py.File(share / f"{scan_id}.h5", "r") as fs:
        assert fs.attrs["encoding"] == "share" and fp.attrs["encoding"] == "one_hot"
        for vid in fp:
            a, s = fp[vid][()], fs[vid][()]
            assert s.shape == a.shape == (17, 4, 15, 15) and s.min() >= 0 and s.sum(0).max() <= 1 + 1e-5
            occupied = a[1:].sum(0) > 0
            np.testing.assert_array_equal(s[1:].argmax(0)[occupied], a[1:].argmax(0)[occupied])
            assert (s[1:][a[1:] > 0] > 0).all()
            dropped += int(((s[1:] > 0) & (a[1:] == 0)).sum())
    assert dropped > 0
    with pytest.raises(ValueError, match="oracle encoding"):
        write_oracle_features(benchmark_dir, [scan_id], share, encoding="fractions")
