"""The sample counts Mitsuba's samplers actually take, without starting Mitsuba.

Some samplers round the requested samples per pixel up (stratified and orthogonal to a square
grid, multijitter to a w x h grid, ldsampler to a power of four). The manifest rejects counts
a sampler would change, and parsing a manifest must not boot the renderer (the HTTP service
validates every submitted job), so the rules are written out here; a test compares them with
Mitsuba's own samplers for every count up to 1024.
"""

from __future__ import annotations

import math

SAMPLERS = ("independent", "stratified", "multijitter", "orthogonal", "ldsampler")


def _is_prime(n: int) -> bool:
    return n >= 2 and all(n % d for d in range(2, math.isqrt(n) + 1))


def sampler_sample_count(sampler: str, spp: int) -> int:
    """The count `sampler` uses when asked for `spp` samples per pixel (spp >= 1)."""
    if spp < 1:
        raise ValueError(f"spp must be >= 1, got {spp}")
    if sampler == "independent":
        return spp
    if sampler == "stratified":
        return math.ceil(math.sqrt(spp)) ** 2
    if sampler == "multijitter":  # a w x h grid, w = floor(sqrt(spp)), h = ceil(spp / w)
        w = math.isqrt(spp)
        return w * -(-spp // w)
    if sampler == "orthogonal":  # a p x p grid with p prime (Bose construction), p >= 2
        p = max(2, math.isqrt(spp - 1) + 1)
        while not _is_prime(p):
            p += 1
        return p * p
    if sampler == "ldsampler":  # a power of four, at least 4
        n = 4
        while n < spp:
            n *= 4
        return n
    raise ValueError(f"unknown sampler {sampler!r}; known: {', '.join(SAMPLERS)}")


def valid_sample_counts(sampler: str, upto: int = 1024) -> list[int]:
    """The counts in [1, upto] that `sampler` takes exactly (for error messages and the schema)."""
    return [n for n in range(1, upto + 1) if sampler_sample_count(sampler, n) == n]
