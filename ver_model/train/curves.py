"""A training's JSON-lines log, opened for a resumed run; a loss-curve PNG from it, drawn with PIL (no plotting
library needed)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from ver_sim.io import atomic_path, atomic_write_text


def open_log(path: str | Path, step: int):
    """The log opened for appending, cut back to the rows of steps up to `step` (the checkpoint a run starts from):
    a killed run (or one whose checkpoint met a full disk) may have logged steps past its last checkpoint, which
    the resumed run logs again, and its last line may be torn. Rewritten atomically, and only where it changes."""
    path = Path(path)
    if path.is_file():
        lines = path.read_text().splitlines(keepends=True)
        keep = [l for l in lines if l.endswith("\n") and _step(l) is not None and _step(l) <= step]
        if keep != lines:
            atomic_write_text(path, "".join(keep))
    return open(path, "a")


def _step(line: str) -> int | None:
    try:
        row = json.loads(line)
    except json.JSONDecodeError:
        return None
    return row.get("step") if isinstance(row, dict) and isinstance(row.get("step"), int) else None


def loss_curve_png(log: str | Path, out: str | Path, key: str = "total", size=(640, 360)) -> None:
    rows = [json.loads(l) for l in Path(log).read_text().splitlines() if l.strip()]
    rows = [r for r in rows if key in r]
    img = Image.new("RGB", size, "white")
    d = ImageDraw.Draw(img)
    w, h = size
    m = 40
    d.rectangle([m, 10, w - 10, h - m], outline=(0, 0, 0))
    if len(rows) >= 2:
        x = np.array([r["step"] for r in rows], float)
        y = np.log10(np.maximum([r[key] for r in rows], 1e-6))
        sx = lambda v: m + (v - x.min()) / max(x.max() - x.min(), 1e-9) * (w - 10 - m)          # noqa: E731
        sy = lambda v: h - m - (v - y.min()) / max(y.max() - y.min(), 1e-9) * (h - m - 10)     # noqa: E731
        d.line([(sx(a), sy(b)) for a, b in zip(x, y)], fill=(200, 30, 30), width=2)
        d.text((m, h - m + 5), f"step {int(x.min())}", fill=(0, 0, 0))
        d.text((w - 120, h - m + 5), f"step {int(x.max())}", fill=(0, 0, 0))
        d.text((m + 5, 12), f"log10 {key} loss: {10 ** y.max():.3g} .. {10 ** y.min():.3g}", fill=(0, 0, 0))
    with atomic_path(out) as tmp:
        img.save(tmp, format="PNG")
