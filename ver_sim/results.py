"""Reading what scripts/evaluate.py wrote, for the diagnostics that score its results again (r4r_stops.py,
nav_errors.py): one result is a prefix DIR/NAME of DIR/NAME_metrics.json and DIR/NAME_trajectories.json."""
from __future__ import annotations

import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ver_sim.evaluation import load_results  # noqa: E402
from ver_sim.graph import NavGraph  # noqa: E402
from ver_sim.scene.connectivity import connectivity_path  # noqa: E402


def _need(path: Path, what: str) -> Path:
    if not path.exists():
        raise SystemExit(f"{path}: no such file ({what}; give the prefix evaluate.py wrote, without _metrics.json)")
    return path


def read_episodes(path: Path, what: str) -> list[dict]:
    """An episodes file (R2R / R4R records), with a named error where it is missing."""
    return json.loads(_need(path, what).read_text())


def read_result(prefix: str) -> tuple[dict[str, dict], dict[str, list]]:
    """(per-episode metrics by instr_id, trajectory by instr_id) of one evaluate.py result."""
    metrics = json.loads(_need(Path(f"{prefix}_metrics.json"), "metrics").read_text())["per_episode"]
    trajs = load_results(_need(Path(f"{prefix}_trajectories.json"), "trajectories"))
    return metrics, {t["instr_id"]: t["trajectory"] for t in trajs}


class Graphs(dict):
    """Each scan's navigation graph under a benchmark root, read once: graphs[scan]."""

    def __init__(self, root: Path):
        super().__init__()
        self.root = Path(root)

    def __missing__(self, scan: str) -> NavGraph:
        self[scan] = NavGraph.from_file(connectivity_path(self.root, scan), scan)
        return self[scan]
