"""Progress bars that read in a log: tqdm's bar on a terminal; into a file, a pipe or CI, one plain line at every
5% of a known total (or every minute where the total is unknown), never carriage-return redraws.

    for item in progress(items, desc="houses", unit="house"): ...
    with progress(total=steps, initial=step, desc="train", unit="step") as bar: bar.update()
"""
from __future__ import annotations

import sys

from tqdm import tqdm

LOG_SHARE = 0.05           # a line at every 5% of the total
LOG_SECONDS = 60.0         # where the total is unknown: a line a minute


class _Lines:
    """A stream for tqdm that turns each redraw into one line of its own."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, s: str) -> None:
        s = s.replace("\r", "").rstrip()
        if s:
            self.stream.write(s + "\n")

    def flush(self) -> None:
        self.stream.flush()


class _LogBar(tqdm):
    """tqdm into a log: setting the postfix or the description (a training loop does it every step) waits for the
    next 5% line instead of drawing one of its own."""

    def set_postfix(self, ordered_dict=None, refresh=True, **kwargs):
        super().set_postfix(ordered_dict, refresh=False, **kwargs)

    def set_postfix_str(self, s="", refresh=True):
        super().set_postfix_str(s, refresh=False)

    def set_description(self, desc=None, refresh=True):
        super().set_description(desc, refresh=False)


def _total(iterable, total):
    if total is not None:
        return total
    try:
        return len(iterable)
    except TypeError:
        return None


def progress(iterable=None, *, file=None, **kw) -> tqdm:
    """tqdm(iterable, **kw) with the behaviour above; `file` defaults to stderr, as tqdm's."""
    stream = sys.stderr if file is None else file
    if kw.get("disable") or stream.isatty():
        return tqdm(iterable, file=stream, **kw)
    total = _total(iterable, kw.get("total"))
    if total:
        kw.update(miniters=max(1, int(total * LOG_SHARE)), mininterval=0.0, maxinterval=float("inf"))
    else:
        kw.update(mininterval=LOG_SECONDS)
    kw.setdefault("bar_format", "{desc}: {percentage:3.0f}% {n_fmt}/{total_fmt} [{elapsed}<{remaining}, {rate_fmt}{postfix}]"
                  if total else "{desc}: {n_fmt} [{elapsed}, {rate_fmt}{postfix}]")
    return _LogBar(iterable, file=_Lines(stream), **kw)
