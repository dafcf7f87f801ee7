"""The oracle VER (ver_sim.oracle): ground-truth classes of every viewpoint, and the room-type channels."""
import sys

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
    sys.path.insert(0, "scripts")
    from train_nav import oracle_features, split_scans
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
