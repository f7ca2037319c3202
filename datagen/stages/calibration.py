"""The calibration stage: a perturbed "estimated" camera and expression in each index record.

Built from the `calibration` section; skipped (no record, no cost) when it is off. Adds
`calibration_estimate` (datagen.calibration.estimate, keyed by sample index under
STAGE_CALIBRATION) beside the exact parameters; no layer changes.
"""

from __future__ import annotations

import dataclasses
import time

from .. import calibration


class CalibrationStage:
    name = "calibration"
    layers = ()

    def __init__(self, manifest):
        self.m = manifest
        self.enabled = bool(manifest.calibration.enabled)

    def groups(self, specs):
        return [specs]

    def process(self, samples) -> None:
        if not self.enabled:
            return
        model = {k: v for k, v in dataclasses.asdict(self.m.calibration).items() if k != "enabled"}
        for rs in samples:
            t0 = time.perf_counter()
            spec = rs.spec
            est = calibration.estimate(spec.camera.to_dict(), spec.expression, model,
                                       calibration.calibration_rng(self.m.job.seed, spec.index))
            rs.extra_records["calibration_estimate"] = {**est, "seed": "SeedSequence(job_seed, spawn_key=(26, sample_index))"}
            rs.timings["calibration"] = time.perf_counter() - t0
