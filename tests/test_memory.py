"""datagen.memory.trim_heap gives freed heap pages back (what keeps a soak's RSS flat)."""

from __future__ import annotations

import pytest

from datagen.memory import _libc, resident_mb as _rss_mb, trim_heap


@pytest.mark.skipif(_libc() is None, reason="malloc_trim is glibc's")
def test_trim_returns_freed_holes_inside_the_heap():
    # Interleave kept and freed 64 KiB blocks (below glibc's mmap threshold, so they live in the
    # heap): free() cannot shrink a heap with live blocks above the holes; malloc_trim can.
    keep, drop = [], []
    for _ in range(3000):
        drop.append(bytearray(64 * 1024))
        keep.append(bytearray(64 * 1024))
    for b in drop:
        b[::4096] = b"\x01" * len(b[::4096])  # touch every page
    del drop
    before = _rss_mb()
    trim_heap()
    after = _rss_mb()
    assert before - after > 100, (before, after)  # ~190 MB of holes
    assert len(keep) == 3000
