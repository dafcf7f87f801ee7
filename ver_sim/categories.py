"""Classes of VER-Sim, the mpcat40 categories of Matterport3D, the region labels, and colours.

Our class ids are fixed (docs/design.md, "Classes"): 0 empty; stuff 1-5; objects 6-16; 255 ignore.
5 stuff + 11 objects are the paper's 16 occupancy classes; the 11 objects are the detection classes.
mpcat40 indices and display colours are from niessner/Matterport `metadata/mpcat40.tsv`.
"""
from __future__ import annotations

import numpy as np

EMPTY = 0
IGNORE = 255

CLASS_NAMES: tuple[str, ...] = (
    "empty",
    "wall", "floor", "ceiling", "door", "window",
    "chair", "table", "sofa", "bed", "cabinet", "plant", "sink", "toilet", "tv_monitor",
    "bathtub", "counter",
)
NUM_CLASSES = len(CLASS_NAMES)          # 17 including empty
STUFF_CLASSES = tuple(range(1, 6))
OBJECT_CLASSES = tuple(range(6, 17))    # the detection classes
CLASS_ID = {name: i for i, name in enumerate(CLASS_NAMES)}
WALL_ID, FLOOR_ID, CEILING_ID = CLASS_ID["wall"], CLASS_ID["floor"], CLASS_ID["ceiling"]

# mpcat40 index -> name (metadata/mpcat40.tsv).
MPCAT40_NAMES: tuple[str, ...] = (
    "void", "wall", "floor", "chair", "door", "table", "picture", "cabinet", "cushion", "window",
    "sofa", "bed", "curtain", "chest_of_drawers", "plant", "sink", "stairs", "ceiling", "toilet",
    "stool", "towel", "mirror", "tv_monitor", "shower", "column", "bathtub", "counter", "fireplace",
    "lighting", "beam", "railing", "shelving", "blinds", "gym_equipment", "seating", "board_panel",
    "furniture", "appliances", "clothes", "objects", "misc", "unlabeled",
)
MPCAT40_INDEX = {name: i for i, name in enumerate(MPCAT40_NAMES)}
# mpcat40 'void' and 'unlabeled' carry no label: the label maker fills them from the nearest
# labelled voxel (paper §3.4); every other category outside our set is IGNORE.
MPCAT40_UNLABELED = (0, 41)

# Our class for each of the 16 mpcat40 categories we keep, one to one, by name.
_OUR_FROM_MPCAT40 = {
    "wall": "wall", "floor": "floor", "ceiling": "ceiling", "door": "door", "window": "window",
    "chair": "chair", "table": "table", "sofa": "sofa", "bed": "bed", "cabinet": "cabinet",
    "plant": "plant", "sink": "sink", "toilet": "toilet", "tv_monitor": "tv_monitor",
    "bathtub": "bathtub", "counter": "counter",
}
UNLABELED = 254  # internal to the label maker: a surface whose category is void/unlabeled


def _build_mpcat40_lut() -> np.ndarray:
    lut = np.full(256, IGNORE, dtype=np.uint8)
    for mp_name, ours in _OUR_FROM_MPCAT40.items():
        lut[MPCAT40_INDEX[mp_name]] = CLASS_ID[ours]
    for i in MPCAT40_UNLABELED:
        lut[i] = UNLABELED
    return lut


MPCAT40_TO_CLASS = _build_mpcat40_lut()


def class_from_mpcat40(mpcat40_index: int) -> int:
    """Our class id for an mpcat40 index (IGNORE outside our set, UNLABELED for void/unlabeled)."""
    if not 0 <= mpcat40_index < len(MPCAT40_NAMES):
        return IGNORE
    return int(MPCAT40_TO_CLASS[mpcat40_index])


# Display colours (RGB, uint8): the mpcat40.tsv hex colour of each class's source category.
_CLASS_HEX = {
    "empty": "000000", "wall": "aec7e8", "floor": "708090", "ceiling": "d9d9d9", "door": "d62728",
    "window": "c5b0d5", "chair": "1f77b4", "table": "ff7f0e", "sofa": "ffbb78", "bed": "2ca02c",
    "cabinet": "e377c2", "plant": "98df8a", "sink": "9467bd", "toilet": "8c564b",
    "tv_monitor": "17becf", "bathtub": "bcbd22", "counter": "dbdb8d",
}
CLASS_COLORS = np.zeros((256, 3), dtype=np.uint8)
for _name, _hex in _CLASS_HEX.items():
    CLASS_COLORS[CLASS_ID[_name]] = [int(_hex[i:i + 2], 16) for i in (0, 2, 4)]
CLASS_COLORS[IGNORE] = (60, 60, 60)

# Matterport3D region labels (data_organization.md), one character each.
REGION_LABELS = {
    "a": "bathroom", "b": "bedroom", "c": "closet", "d": "dining room", "e": "entryway/foyer/lobby",
    "f": "familyroom", "g": "garage", "h": "hallway", "i": "library", "j": "laundryroom/mudroom",
    "k": "kitchen", "l": "living room", "m": "meetingroom/conferenceroom", "n": "lounge",
    "o": "office", "p": "porch/terrace/deck/driveway", "r": "rec/game", "s": "stairs", "t": "toilet",
    "u": "utilityroom/toolroom", "v": "tv", "w": "workout/gym/exercise", "x": "outdoor",
    "y": "balcony", "z": "other room", "B": "bar", "C": "classroom", "D": "dining booth",
    "S": "spa/sauna", "Z": "junk", "-": "no label",
}
