"""The model zoo: trained checkpoints committed with the recipe that made them (zoo/<name>/).

Each entry is a folder holding `checkpoint.pt` and `card.json`: the recipe script and its command, the commit, the
figures the recipe's row reports, and the digests of the houses it trained on (the sha256 of each training scan's
segmentation PLY, which holds the geometry without the scan's name). `unseen(card, data, scans)` says which of
`scans` the entry never trained on, so that an evaluation on another benchmark (the demo's) can show that its houses
are new to the model: by name, and by geometry in case two seeds ever drew the same house.

A navigation entry reads the oracle VER (`features` "oracle") or the VER of a perception model (`features`
"learned"): then its card names that model's entry of the same zoo (`perception`), which has to be new to the
houses too, and whose export of their views the agent reads (`perception_of`).
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

from ver_sim.io import atomic_write_text
from ver_sim.scene.scan import source_files

CARD_KEYS = ("name", "kind", "features", "recipe", "command", "commit", "expected", "train_scans", "train_ply_sha256")


def repo_zoo() -> Path | None:
    """The zoo folder of a source checkout (beside the packages), or None for an installed wheel."""
    path = Path(__file__).resolve().parent.parent / "zoo"
    return path if path.is_dir() else None


def ply_digest(data: str | Path, scan: str) -> str:
    h = hashlib.sha256()
    with open(source_files(data, scan)[1], "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def load_card(entry: str | Path) -> dict:
    """An entry's card, checked: every key present and the checkpoint beside it."""
    entry = Path(entry)
    path = entry / "card.json"
    try:
        card = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a zoo card ({e}); an entry is a folder with card.json and checkpoint.pt") from None
    missing = [k for k in CARD_KEYS if k not in card]
    if missing:
        raise ValueError(f"{path}: missing {', '.join(missing)}; write the card with ver_model.zoo.write_card")
    if card["kind"] == "navigation" and card["features"] == "learned" and not card.get("perception"):
        raise ValueError(f"{path}: features 'learned' and no 'perception': name the zoo entry of the perception model "
                         "whose VER the agent reads")
    if not (entry / "checkpoint.pt").is_file():
        raise ValueError(f"{entry}: no checkpoint.pt beside card.json")
    card["checkpoint"] = str(entry / "checkpoint.pt")
    return card


def entries(zoo: str | Path | None) -> list[dict]:
    """Every entry of the zoo folder, by name."""
    if zoo is None:
        return []
    return [load_card(p) for p in sorted(Path(zoo).iterdir()) if (p / "card.json").exists()]


def perception_of(card: dict, zoo: str | Path) -> dict:
    """The perception entry (of the zoo folder `zoo`) whose VER the navigation entry `card` reads."""
    entry = Path(zoo) / card["perception"]
    if not (entry / "card.json").exists():
        raise ValueError(f"{Path(card['checkpoint']).parent / 'card.json'}: perception {card['perception']!r} is not an "
                         f"entry of {zoo}: commit that entry beside it or correct the name")
    p = load_card(entry)
    if p["kind"] != "perception":
        raise ValueError(f"{entry / 'card.json'}: kind {p['kind']!r}, not 'perception': {card['name']}'s perception "
                         "names a perception entry")
    return p


def unseen(card: dict, data: str | Path, scans: list[str]) -> tuple[list[str], list[str]]:
    """(scans the entry never trained on, scans it did: by name or by the bytes of their geometry)."""
    names = set(card["train_scans"])
    digests = set(card["train_ply_sha256"])
    new, seen = [], []
    for s in scans:
        (seen if s in names or ply_digest(data, s) in digests else new).append(s)
    return new, seen


def write_card(entry: str | Path, data: str | Path, train_scans: list[str], **fields) -> Path:
    """card.json of an entry trained on `train_scans` of benchmark `data` (fields: the other CARD_KEYS, and any
    more, such as the figures the entry itself scored)."""
    card = dict(fields)
    card["train_scans"] = sorted(train_scans)
    card["train_ply_sha256"] = sorted({ply_digest(data, s) for s in train_scans})
    missing = [k for k in CARD_KEYS if k not in card]
    if missing:
        raise ValueError(f"write_card: missing {', '.join(missing)}")
    path = Path(entry) / "card.json"
    atomic_write_text(path, json.dumps(card, indent=1) + "\n")
    return path
