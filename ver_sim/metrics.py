"""VLN metrics as the peers implement them (reference/vln_formats.md §3).

We follow DUET (`map_nav_src/r2r/env.py:_eval_item`, `eval_utils.py`) where peers differ, and say so:
- TL = sum of shortest distances between consecutive viewpoints of the flattened trajectory.
- NE = D[final][goal]; SR = NE < 3 m (strict); OSR = min over the path of D[v][goal] < 3 m.
- SPL = SR * L_ref / max(TL, L_ref, 0.01) with L_ref the length of the *reference path* (DUET; the
  official R2R eval uses the start-goal shortest distance instead: equal except for the few
  reference paths that are not shortest, and for R4R).
- nDTW = exp(-DTW / (3 |R|)); SDTW = SR * nDTW with DUET's success (NE < 3; google-research's
  r4r/dtw.py uses <= on the last point).
- CLS = PC * LS, PC = mean_r exp(-min_p D[r][p] / 3), EPL = PC L(R), LS = EPL / (EPL + |EPL - L(P)|),
  lengths by shortest distances (DUET; google-research sums edge weights: equal on adjacent steps).
- REVERIE (DUET `reverie/env.py`): SR = final viewpoint among those that see the target object
  (no distance test); OSR = any; SPL as above; RGS = predicted object id == target id;
  RGSPL = RGS * L_ref / max(TL, L_ref, 0.01).
TL and NE are metres; the others are percentages, as the paper's tables.
"""
from __future__ import annotations

import math
from typing import Iterable, Mapping

import numpy as np

ERROR_MARGIN = 3.0


def path_length(D: Mapping[str, Mapping[str, float]], path: list[str]) -> float:
    return float(sum(D[a][b] for a, b in zip(path[:-1], path[1:])))


def dtw(D, pred: list[str], ref: list[str]) -> float:
    n, m = len(pred), len(ref)
    M = np.full((n + 1, m + 1), np.inf)
    M[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            M[i, j] = D[pred[i - 1]][ref[j - 1]] + min(M[i - 1, j], M[i, j - 1], M[i - 1, j - 1])
    return float(M[n, m])


def ndtw(D, pred, ref, threshold: float = ERROR_MARGIN) -> float:
    return math.exp(-dtw(D, pred, ref) / (threshold * len(ref)))


def cls(D, pred, ref, threshold: float = ERROR_MARGIN) -> float:
    pc = float(np.mean([math.exp(-min(D[r][p] for p in pred) / threshold) for r in ref]))
    epl = pc * path_length(D, ref)
    lp = path_length(D, pred)
    ls = epl / (epl + abs(epl - lp)) if epl + abs(epl - lp) > 0 else 0.0
    return pc * ls


def score_r2r(D, path: list[str], ref: list[str]) -> dict[str, float]:
    """Metrics of one episode: `path` is the flattened trajectory (start first), `ref` the reference."""
    goal = ref[-1]
    tl = path_length(D, path)
    ne = D[path[-1]][goal]
    oe = min(D[v][goal] for v in path)
    ref_len = path_length(D, ref)
    sr = float(ne < ERROR_MARGIN)
    nd = ndtw(D, path, ref)
    return {
        "tl": tl, "ne": ne, "osr": 100 * float(oe < ERROR_MARGIN), "sr": 100 * sr,
        "spl": 100 * sr * ref_len / max(tl, ref_len, 0.01),
        "ndtw": 100 * nd, "sdtw": 100 * sr * nd, "cls": 100 * cls(D, path, ref),
    }


def score_reverie(D, path: list[str], ref: list[str], goal_viewpoints: Iterable[str],
                  pred_objid, gt_objid) -> dict[str, float]:
    goals = set(goal_viewpoints)
    tl = path_length(D, path)
    ref_len = path_length(D, ref)
    sr = float(path[-1] in goals)
    rgs = float(str(pred_objid) == str(gt_objid))
    denom = max(tl, ref_len, 0.01)
    return {
        "tl": tl, "osr": 100 * float(any(v in goals for v in path)), "sr": 100 * sr,
        "spl": 100 * sr * ref_len / denom, "rgs": 100 * rgs, "rgspl": 100 * rgs * ref_len / denom,
    }


def summarize(per_episode: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    """Mean of each metric over episodes, with the episode count."""
    if not per_episode:
        return {"episodes": 0}
    keys = next(iter(per_episode.values())).keys()
    out = {k: float(np.mean([m[k] for m in per_episode.values()])) for k in keys}
    out["episodes"] = len(per_episode)
    return out
