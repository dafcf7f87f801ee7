"""Reading and comparing what scripts/evaluate.py wrote, for the diagnostics that score its results again
(diagnostics/r4r_stops.py, nav_errors.py, paired_sr.py): one result is a prefix DIR/NAME of DIR/NAME_metrics.json and
DIR/NAME_trajectories.json.

- read_episodes, read_result, Graphs: the episodes, one result's per-episode metrics and trajectories, each scan's
  navigation graph;
- successes, sign_test, compare, paired: two agents' success on the same instructions, paired by instruction, and
  the exact two-sided sign test on the instructions where exactly one succeeds (McNemar's exact test; every p-value
  of a sign test in docs/notebook/RESULTS.md is this one);
- CLASSES, departure: the class of an episode's first departure from its reference path (nav_errors.py's table).
"""
from __future__ import annotations

import json
from math import comb
from pathlib import Path

from . import geometry
from .episodes.instructions import _turn
from .evaluation import load_results
from .graph import NavGraph
from .scene.connectivity import connectivity_path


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


# Paired comparison of two agents' success on the same instructions: the exact two-sided sign test. Two results of
# scripts/evaluate.py on one split (NAME_metrics.json: per episode, `sr` is 100 or 0) are paired by instruction; only
# the instructions where exactly one agent succeeds count (b and c), and under "no difference" each of those goes
# either way with probability 1/2, so p = min(1, 2 P[Binomial(b + c, 1/2) <= min(b, c)]) (McNemar's exact test).

def successes(path: Path, metric: str = "sr") -> dict[str, bool]:
    """instr_id -> success of one evaluate.py metrics file; a file without per-episode results or the metric is a
    clear error."""
    try:
        per = json.loads(Path(path).read_text())["per_episode"]
    except FileNotFoundError:
        raise SystemExit(f"{path}: no such file (give evaluate.py's NAME_metrics.json)") from None
    except (json.JSONDecodeError, KeyError, TypeError):
        raise SystemExit(f"{path}: not an evaluate.py metrics file (no 'per_episode' table)") from None
    out = {}
    for k, v in per.items():
        if not isinstance(v, dict) or metric not in v:
            raise SystemExit(f"{path}: episode {k} has no '{metric}' (metrics there: {sorted(v) if isinstance(v, dict) else v})")
        out[k] = float(v[metric]) > 0
    return out


def sign_test(only_a: int, only_b: int) -> float:
    """Exact two-sided p of the sign test on the discordant pairs."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    k = min(only_a, only_b)
    return min(1.0, 2 * sum(comb(n, i) for i in range(k + 1)) / 2 ** n)


def compare(a: dict[str, bool], b: dict[str, bool], names=("A", "B")) -> dict:
    if a.keys() != b.keys():
        missing = sorted(a.keys() ^ b.keys())
        raise SystemExit(f"{names[0]} and {names[1]} score different instructions ({len(missing)} in one only, e.g. "
                         f"{missing[:3]}): evaluate both on the same split and --scans")
    only_a = sum(a[k] and not b[k] for k in a)
    only_b = sum(b[k] and not a[k] for k in a)
    return {"episodes": len(a), "sr_a": 100 * sum(a.values()) / len(a), "sr_b": 100 * sum(b.values()) / len(b),
            "only_a": only_a, "only_b": only_b, "p": sign_test(only_a, only_b)}


def paired(a: str, b: str, metric: str = "sr") -> dict:
    """compare of two metrics files `a` and `b` on `metric`, printed as one line (diagnostics/paired_sr.py)."""
    r = compare(successes(a, metric), successes(b, metric), (a, b))
    print(f"{r['episodes']} instructions: {metric} A {r['sr_a']:.2f}, B {r['sr_b']:.2f}; only A {r['only_a']}, "
          f"only B {r['only_b']}; two-sided sign test p = {r['p']:.2g}")
    return r


# Where a closed-loop R2R episode first leaves its reference path (the path teacher's labels). Sectors and turns are
# those of the generator (`instructions._turn`, 35 and 135 degrees), from the heading of arrival (the start heading
# at the first step): an inner departure is split by the turn the reference makes there (straight, which the
# instruction does not name, or left / right / around, which it does: `instructions.compose` writes a clause for
# every turn that is not straight) and by whether the agent's pick lies in the same turn sector as the reference's
# edge (the right turn, the wrong edge of it) or in another (the turn misread).

CLASSES = ["stops on the path, at the goal", "stops on the path, early", "walks past the goal",
           "leaves at the first step: same sector", "leaves at the first step: another sector",
           "leaves at an inner step, straight: same sector", "leaves at an inner step, straight: another sector",
           "leaves at an inner step, a named turn: same sector", "leaves at an inner step, a named turn: another sector"]


def _heading(g: NavGraph, a: str, b: str) -> float:
    return float(geometry.direction_to_heading(g.position(b) - g.position(a)))


def departure(g: NavGraph, path: list[str], heading: float, walk: list[str]) -> tuple[str, float | None]:
    """The class (one of CLASSES) of the first place `walk` (viewpoints, start first, no repeats) leaves `path`,
    and for a departure by a move, the detour of its pick: d(here, pick) + d(pick, goal) - d(here, goal) on the
    graph (None otherwise)."""
    if not walk or walk[0] != path[0]:
        raise ValueError(f"the trajectory starts at {walk[:1]}, the reference at {path[0]}")
    for k in range(len(path)):
        if k + 1 >= len(walk):
            return (CLASSES[0] if k == len(path) - 1 else CLASSES[1]), None
        if k == len(path) - 1:
            return CLASSES[2], None
        if walk[k + 1] == path[k + 1]:
            continue
        arrive = heading if k == 0 else _heading(g, path[k - 1], path[k])
        ref = _turn(_heading(g, path[k], path[k + 1]) - arrive)
        same = _turn(_heading(g, path[k], walk[k + 1]) - arrive) == ref
        here, pick, goal = path[k], walk[k + 1], path[-1]
        detour = g.distance(here, pick) + g.distance(pick, goal) - g.distance(here, goal)
        if k == 0:
            return (CLASSES[3] if same else CLASSES[4]), detour
        if ref == "straight":
            return (CLASSES[5] if same else CLASSES[6]), detour
        return (CLASSES[7] if same else CLASSES[8]), detour
    raise AssertionError("unreachable")


def add_result_args(ap, data_help: str) -> None:
    """The arguments of a diagnostic that scores evaluate.py's results again: --data, --split and the prefixes."""
    ap.add_argument("--data", required=True, help=data_help)
    ap.add_argument("--split", default="val_unseen")
    ap.add_argument("results", nargs="+", help="evaluate.py prefixes: DIR/NAME for DIR/NAME_metrics.json")


# The arms of experiments/compare_views.sh, read back from its output folder: each arm's runs by seed (ROOT/<run>/eval/
# <name>_metrics.json, and <name>_zero_visual_metrics.json where the arm was scored with zeros too), their means, and
# the sign tests paired by seed that docs/results/navigation.md reports ("The volume against the views").

VIEWS_ARMS = {   # arm -> (label, its runs' (folder, result name) on R2R, on REVERIE); {s}: the seed
    "ver": ("learned VER, no volume state", [("ver_s{s}", "ver")], [("ver_reverie_s{s}", "ver")]),
    "views": ("learned views, the views agent", [("views_s{s}", "views")], [("views_reverie_s{s}", "views")]),
    "views_oracle": ("oracle views, the views agent", [("views_oracle_s{s}", "views_oracle")],
                     [("views_oracle_reverie_s{s}", "views_oracle")]),
    # on R2R the oracle VER arm is compare_views.sh's, or experiments/nav_oracle_ver.sh's with
    # OUT=ROOT/oracle_ver_nostate_s{s} (the same flags), which made the page's rows
    "oracle_ver": ("oracle VER, no volume state", [("oracle_ver_s{s}", "oracle_ver"),
                                                   ("oracle_ver_nostate_s{s}", "ver_oracle")],
                   [("oracle_ver_reverie_s{s}", "oracle_ver")]),
    "blind": ("vision-free (VER zeroed, no volume state)", [("blind_s{s}", "ver_blind")],
              [("blind_reverie_s{s}", "ver_blind")]),
}
VIEWS_PAIRS = (("ver", "views"), ("oracle_ver", "views_oracle"))   # the question: the volume against the views


def arm_runs(root: str | Path, arm: str, dataset: str, seeds=(0, 1, 2)) -> list[tuple[int, Path, Path | None]]:
    """(seed, metrics file, zeroed metrics file or None) of each seed of `arm` found under compare_views.sh's `root`
    (of a seed's candidate folders, the first that holds the result)."""
    _, r2r, reverie = VIEWS_ARMS[arm]
    runs = []
    for s in seeds:
        for folder, name in (r2r if dataset == "r2r" else reverie):
            ev = Path(root) / folder.format(s=s) / "eval"
            if (ev / f"{name}_metrics.json").exists():
                zero = ev / f"{name}_zero_visual_metrics.json"
                runs.append((s, ev / f"{name}_metrics.json", zero if zero.exists() else None))
                break
    return runs


def views_table(root: str | Path, dataset: str = "r2r", seeds=(0, 1, 2)) -> tuple[list[str], list[str]]:
    """(markdown table rows, sign-test lines) of compare_views.sh's arms under `root` on `dataset` (r2r: SR, SPL,
    nDTW; reverie: SR, SPL, RGS, RGSPL): every seed's SR (and RGS), the means, the zeroed SR's mean; then each pair of
    VIEWS_PAIRS and each arm against the vision-free one, seed by seed, on SR (and RGS)."""
    keys = ("sr", "spl", "ndtw") if dataset == "r2r" else ("sr", "spl", "rgs", "rgspl")
    metrics = ("sr",) if dataset == "r2r" else ("sr", "rgs")
    summary = lambda p: json.loads(Path(p).read_text())["summary"]           # noqa: E731
    runs = {arm: arm_runs(root, arm, dataset, seeds) for arm in VIEWS_ARMS}
    head = ["agent", "seeds", "SR, by seed", *[f"{k.upper()} mean" for k in keys]]
    if dataset == "reverie":
        head.insert(3, "RGS, by seed")
    rows = ["| " + " | ".join(head + ["SR zeroed, mean"]) + " |", "|" + "---|" * (len(head) + 1)]
    for arm, rs in runs.items():
        if not rs:
            continue
        ms = [summary(m) for _, m, _ in rs]
        cells = [VIEWS_ARMS[arm][0], " / ".join(str(s) for s, _, _ in rs), " / ".join(f"{m['sr']:.2f}" for m in ms)]
        if dataset == "reverie":
            cells.append(" / ".join(f"{m['rgs']:.2f}" for m in ms))
        cells += [f"{sum(m[k] for m in ms) / len(ms):.2f}" for k in keys]
        zs = [summary(z)["sr"] for _, _, z in rs if z]
        cells.append(f"{sum(zs) / len(zs):.2f}" if zs else "")
        rows.append("| " + " | ".join(cells) + " |")
    tests = []
    pairs = list(VIEWS_PAIRS) + [(arm, "blind") for arm in VIEWS_ARMS if arm != "blind"]
    for a, b in pairs:
        by_seed = {s: m for s, m, _ in runs[b]}
        for s, ma, _ in runs[a]:
            if s not in by_seed:
                continue
            for metric in metrics:
                r = compare(successes(ma, metric), successes(by_seed[s], metric), (str(ma), str(by_seed[s])))
                tests.append(f"{a} against {b}, seed {s}, {metric}: {r['sr_a']:.2f} against {r['sr_b']:.2f}, "
                             f"{r['only_a']}/{r['only_b']} instructions only one succeeds, p = {r['p']:.2g}")
    return rows, tests
