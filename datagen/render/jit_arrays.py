"""numpy -> Dr.Jit arrays that start on a 64-byte boundary, so kernels depend on content only.

Dr.Jit's LLVM backend maps a CPU numpy array without copying it, and the kernel it records
depends on whether that address is aligned to the vector width (32 bytes for float32 at 8
lanes): an aligned buffer is read with packet loads, an unaligned one element by element, and
the two are different kernels. numpy's allocator only promises 16 bytes, so the same scene
built from arrays at other addresses recompiled the path tracer for every sample (three
kernels of ~20k ops, ~2.5 s each on this machine, on top of the smaller ones). Every
numpy -> Dr.Jit conversion in datagen goes through `jit_array`, which copies the array to a
64-byte boundary first (64 covers float64 at 8 lanes); the copy is a memcpy per array.
"""

from __future__ import annotations

import numpy as np

ALIGN = 64


def aligned(a: np.ndarray) -> np.ndarray:
    """`a` itself when C-contiguous and 64-byte aligned, else a copy that is."""
    if a.flags.c_contiguous and a.ctypes.data % ALIGN == 0:
        return a
    raw = np.empty(a.nbytes + ALIGN, np.uint8)
    start = (-raw.ctypes.data) % ALIGN
    out = raw[start:start + a.nbytes].view(a.dtype).reshape(a.shape)
    out[...] = a
    return out


def jit_array(cls, *args, **kwargs):
    """cls(*args, **kwargs) (a Mitsuba/Dr.Jit array type) with every numpy argument aligned."""
    return cls(*(aligned(x) if isinstance(x, np.ndarray) else x for x in args), **kwargs)
