"""Give freed heap memory back to the operating system between samples.

Measured with `datagen bench soak` (64², 2 spp, a new identity every 10 samples): without this,
resident memory rose 741 -> 938 MB over 150 samples in steps at identity switches, and fell back
only by chance; with `malloc_trim(0)` after every sample it stayed at 649-675 MB. Nothing leaked:
glibc keeps freed blocks in the per-thread arenas of the render, denoiser and torch threads,
whose allocation sizes change with every identity (texture uploads, maps), so the arenas grow
fragmented instead of being reused. Trimming returns those pages (all arenas, madvise) at a cost
of a few milliseconds per sample (the `release` stage in timings.json).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.lru_cache(maxsize=1)
def _libc():
    name = ctypes.util.find_library("c")
    try:
        lib = ctypes.CDLL(name) if name else None
    except OSError:
        return None
    return lib if lib is not None and hasattr(lib, "malloc_trim") else None  # glibc only


def trim_heap() -> bool:
    """malloc_trim(0) on glibc; a no-op elsewhere (musl, macOS). True when memory was released."""
    lib = _libc()
    return bool(lib.malloc_trim(0)) if lib is not None else False


def resident_mb() -> float:
    """This process's resident set size (VmRSS) in MB; NaN where /proc is not there."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")
