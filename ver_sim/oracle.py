"""The oracle VER: the ground-truth occupancy of each viewpoint as one-hot class features, in the shape
of the exported VER (C, Z, Y, X), so that the navigation agent can be trained and evaluated on perfect
perception. It is the upper bound that separates navigation from perception (issue 10).

Channels: one per class id 0..16 (0 = empty); a cell labelled 255 (a category outside our classes) is
all zeros. With `rooms`, 12 more channels (ROOM_CHANNELS, the room words of the instructions): the room
type of the region holding each cell's column at the viewpoint's height, the same at every z, all zeros
outside every region. Occupancy alone names rooms only through their objects; the room channels are the
upper bound of an agent that also knows which room every cell belongs to (a diagnostic: the paper's
perception predicts room layouts, not room types). The grid is the agent's level (default 15 x 15 x 4 over the VER range, 0.8 m cells), with the
label maker's rule: a cell is occupied if any of its sub-samples is, and takes their majority class.
With `share`, each channel is instead the share of the cell's sub-samples in that class (channel 0: the empty
share): the majority rule keeps a door in 6% of the cells that hold one and a screen in 12% (RESULTS, "The
oracle VER at the learned VER's updates; the classes the majority rule drops"), so the one-hot oracle knows less
than the ground truth does.

    write_oracle_features(root, scans, out)      # out/<scan>.h5, one dataset per viewpoint, as the export
"""
from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from .categories import NUM_CLASSES
from .episodes.instructions import ROOM_WORDS, room_word
from .geometry import GridSpec
from .io import atomic_path, ensure_space

ORACLE_VERSION = 1
ENCODINGS = ("one_hot", "share")
ROOM_CHANNELS: tuple[str, ...] = tuple(sorted(set(ROOM_WORDS.values())))


def points_in_polygon(xy: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule for many points: xy (N, 2), poly (K, 2) -> (N,) bool."""
    x, y = xy[:, 0:1], xy[:, 1:2]
    x0, y0 = poly[:, 0][None], poly[:, 1][None]
    x1, y1 = np.roll(poly[:, 0], -1)[None], np.roll(poly[:, 1], -1)[None]
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xc = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return ((crosses & (xc > x)).sum(1) % 2).astype(bool)


def room_channels(scan, position: np.ndarray, spec: GridSpec) -> np.ndarray:
    """(len(ROOM_CHANNELS), Y, X) float32: one-hot room type of the region holding each cell column's
    centre (at the viewpoint's height; the first region in the file's order wins, as Scan.region_of)."""
    xs, ys, _ = spec.axis_centres()
    gx, gy = np.meshgrid(xs + position[0], ys + position[1])
    xy = np.stack([gx.ravel(), gy.ravel()], 1)
    out = np.zeros((len(ROOM_CHANNELS), len(xy)), np.float32)
    free = np.ones(len(xy), bool)
    z = float(position[2])
    for r in scan.regions:
        top = r.floor_z + (r.height if r.height > 0 else r.bbox[5] - r.bbox[2])
        if not r.floor_z - 0.5 <= z <= top + 0.5:
            continue
        if len(r.polygon) >= 3:
            inside = points_in_polygon(xy, np.asarray(r.polygon, float))
        else:
            b = r.bbox
            inside = (xy[:, 0] >= b[0]) & (xy[:, 0] <= b[3]) & (xy[:, 1] >= b[1]) & (xy[:, 1] <= b[4])
        inside &= free
        out[ROOM_CHANNELS.index(room_word(r.label)), inside] = 1.0
        free &= ~inside
    return out.reshape(len(ROOM_CHANNELS), len(ys), len(xs))


def one_hot(occupancy: np.ndarray) -> np.ndarray:
    """[Z, Y, X] class ids (255 = ignore) -> (NUM_CLASSES, Z, Y, X) float32."""
    out = np.zeros((NUM_CLASSES, *occupancy.shape), np.float32)
    z, y, x = np.nonzero(occupancy < NUM_CLASSES)
    out[occupancy[z, y, x], z, y, x] = 1.0
    return out


def write_oracle_features(root: str | Path, scans: list[str], out: str | Path,
                          shape: tuple[int, int, int] = (4, 15, 15), cache_dir: str | Path | None = None,
                          log=print, rooms: bool = False, encoding: str = "one_hot") -> Path:
    """Oracle features of every viewpoint of `scans` into out/<scan>.h5 (skipping complete files);
    `rooms` adds the room channels; `encoding` is one_hot (the majority class) or share (class shares)."""
    from .labels import LabelMaker
    from .scene.scan import Scan

    if encoding not in ENCODINGS:
        raise ValueError(f"oracle encoding must be one of {ENCODINGS}, got {encoding!r}")
    out = Path(out)
    spec = GridSpec(shape=tuple(shape))
    for scan_id in scans:
        path = out / f"{scan_id}.h5"
        if path.exists():
            with h5py.File(path, "r") as f:
                if (f.attrs.get("oracle_version") == ORACLE_VERSION and tuple(f.attrs.get("shape", ())) == tuple(shape)
                        and bool(f.attrs.get("rooms", False)) == rooms
                        and f.attrs.get("encoding", "one_hot") == encoding):
                    continue
        scan = Scan.load(root, scan_id)
        lm = LabelMaker(scan, cache_dir=cache_dir)
        with atomic_path(path) as tmp:
            with h5py.File(tmp, "w") as f:
                f.attrs["oracle_version"] = ORACLE_VERSION
                f.attrs["shape"] = np.asarray(shape)
                f.attrs["rooms"] = rooms
                f.attrs["encoding"] = encoding
                f.attrs["source"] = "ground-truth occupancy (ver_sim.oracle)"
                for vid in scan.graph.viewpoints:
                    pos = scan.viewpoint_position(vid)
                    feat = lm.class_shares(pos, spec) if encoding == "share" else one_hot(lm.occupancy(pos, spec))
                    if rooms:
                        r = room_channels(scan, pos, spec)
                        feat = np.concatenate([feat, np.broadcast_to(r[:, None], (len(r), *feat.shape[1:]))])
                    ensure_space(tmp, feat.nbytes + (8 << 10) * (len(f) + 1))     # the array and HDF5's metadata
                    f.create_dataset(vid, data=feat, compression="gzip", compression_opts=1)
        log(f"[oracle] {scan_id}: {len(scan.graph.viewpoints)} viewpoints -> {path}")
    return out
