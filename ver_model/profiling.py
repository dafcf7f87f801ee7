"""The peak of live heap memory while torch runs on the CPU, at the end of every aten operator.

    with LivePeak() as p:
        loss.backward()
    p.peak_bytes          # above the memory in use when the block was entered

The resident set (max RSS) also counts what glibc keeps after a free (its heap grows past the largest
live set when big blocks are freed and reallocated, docs/notebook/RESULTS.md, CVA memory): it measures
the process, not the layer. This counts the bytes glibc has handed out and not got back
(`mallinfo2`: in-use heap chunks plus mmapped blocks), sampled after every operator by a
TorchDispatchMode, so it is the CPU counterpart of torch.cuda.max_memory_allocated (what a layer
needs), to operator granularity: an operator's own scratch buffers freed before it returns are not
seen. Linux with glibc >= 2.33 only; `available()` says.
"""
from __future__ import annotations

import ctypes

from torch.utils._python_dispatch import TorchDispatchMode


class _Mallinfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")]


def _libc():
    try:
        lib = ctypes.CDLL("libc.so.6")
        lib.mallinfo2.restype = _Mallinfo2
        return lib
    except (OSError, AttributeError):
        return None


_LIBC = _libc()


def available() -> bool:
    return _LIBC is not None


def in_use() -> int:
    """Bytes of the heap in use now (all arenas) and of the mmapped blocks."""
    m = _LIBC.mallinfo2()
    return m.uordblks + m.hblkhd


class LivePeak(TorchDispatchMode):
    def __enter__(self):
        if not available():
            raise RuntimeError("LivePeak needs glibc's mallinfo2 (Linux, glibc >= 2.33)")
        self.base, self.peak_bytes = in_use(), 0
        out = super().__enter__()
        import torch
        torch.zeros(1).add_(1)            # the mode's first operator imports and allocates its own machinery
        self.base = in_use()
        return out

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        self.peak_bytes = max(self.peak_bytes, in_use() - self.base)
        return out
