"""What the per-part benches share: their common arguments and the manifest they time.

Most benches answer "what does part X cost per sample at resolution R": they render a few
samples of a manifest (the quickstart by default) at R x R, with neural completion off (it is
timed by `bench completion` / `bench project`) and with the part under test switched per row.
"""

from __future__ import annotations

import dataclasses
import statistics
import time
from pathlib import Path

DEFAULT_MANIFEST = Path(__file__).resolve().parents[2] / "manifests" / "quickstart.toml"


def add_common_arguments(p, *, resolutions: str = "256,512", samples: int | None = 3,
                         json_help: str = "write the figures here as JSON") -> None:
    """--manifest, --resolutions, --samples (None: the bench has no such option) and --json."""
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--resolutions", default=resolutions, help="comma-separated square resolutions")
    if samples is not None:
        p.add_argument("--samples", type=int, default=samples, help="samples per configuration (first is cold)")
    p.add_argument("--json", help=json_help)


def resolutions(args) -> list[int]:
    return [int(r) for r in args.resolutions.split(",")]


def bench_manifest(base, res: int, samples: int | None = None, **sections):
    """`base` at res x res with neural completion off and at least `samples` samples.

    Each keyword names a manifest section and maps to the fields to replace in it, e.g.
    ``hair={"enabled": False}``.
    """
    changes = {"camera": dataclasses.replace(base.camera, resolution=[res, res]),
               "projection": dataclasses.replace(base.projection, enabled=False)}
    if samples is not None:
        changes["job"] = dataclasses.replace(base.job, samples=max(samples, base.job.samples))
    for name, fields in sections.items():
        section = changes.get(name, getattr(base, name))
        changes[name] = dataclasses.replace(section, **fields)
    return dataclasses.replace(base, **changes)


def wall_times(fn, reps: int) -> list[float]:
    """Wall seconds of each of `reps` calls of fn()."""
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def median_seconds(fn, reps: int) -> float:
    """Median wall time of `reps` calls of fn() (a few repetitions against a busy machine's noise)."""
    return statistics.median(wall_times(fn, reps))
