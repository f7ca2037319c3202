"""The sensor stage: a camera's sensor and image pipeline on the finished linear image.

    process(samples)    adds the `image` layer (8-bit sRGB as the camera saved it) and a
                        `sensor` index record with every parameter drawn

Built from the `sensor` section; skipped entirely (no layer, no record, no cost) when it is off.
Runs after completion (IMAGE_STAGES order): its input is the `composite` layer when the
completion stage wrote one, else `beauty`. Neither is changed: the EXR keeps the clean linear
render, and `image` is the training input. Every draw comes from
`stage_rng(job_seed, STAGE_SENSOR, sample index)` in a fixed order (datagen.isp has the steps).
"""

from __future__ import annotations

import math
import time

import numpy as np

from .. import isp
from ..registry import LayerSpec
from ..sampling import STAGE_SENSOR, stage_rng


def draw_sensor(section, rng: np.random.Generator, width: int, height: int) -> dict:
    """Every parameter of one sample's camera pipeline, in a fixed order of draws."""
    s = section

    def u(r):
        return float(r[0]) if r[0] == r[1] else float(rng.uniform(r[0], r[1]))

    ev = u(s.ev_error)
    vignetting = u(s.vignetting)
    crosstalk = [u(s.crosstalk) for _ in range(6)]
    iso = float(s.iso[0]) if s.iso[0] == s.iso[1] else float(math.exp(u([math.log(s.iso[0]), math.log(s.iso[1])])))
    wb_true = [u(s.wb_red_gain), u(s.wb_blue_gain)]
    err = rng.normal(0.0, 1.0, size=2) * s.wb_error
    tone = u(s.tone_strength)
    sharpen = u(s.sharpen_amount)
    quality = int(rng.integers(s.jpeg_quality[0], s.jpeg_quality[1] + 1))
    down = rng.uniform() < s.downscale_probability
    factor = u(s.downscale_factor)
    gain = iso / 100.0
    return {
        "metering_target": s.metering_target, "ev_error": ev, "vignetting": vignetting, "crosstalk": crosstalk,
        "cam_from_rgb": isp.cam_from_rgb(crosstalk).tolist(), "bayer": s.bayer, "iso": iso,
        "lambda_shot": s.shot_noise_iso100 * gain, "lambda_read": s.read_noise_iso100 * gain**2,
        "noise": bool(s.shot_noise_iso100 > 0 or s.read_noise_iso100 > 0),
        "wb_true": wb_true, "wb_log_error": err.tolist(),
        "wb_applied": [float(g * math.exp(e)) for g, e in zip(wb_true, err)],
        "tone_strength": tone, "sharpen_amount": sharpen, "sharpen_sigma_px": s.sharpen_sigma_px,
        "jpeg_quality": quality, "chroma_subsampling": s.chroma_subsampling,
        "downscale": ([max(1, round(width * factor)), max(1, round(height * factor))] if down else None),
    }


class SensorStage:
    name = "sensor"
    layers = (LayerSpec("image"),)

    def __init__(self, manifest):
        self.m = manifest
        self.enabled = bool(manifest.sensor.enabled)

    def groups(self, specs):
        return [specs]  # one sample at a time inside any group: no constraint of its own

    def process(self, samples) -> None:
        if not self.enabled:
            return
        for rs in samples:
            if rs.status != "ok":
                continue
            source = "composite" if "composite" in rs.passes else "beauty"
            if source not in rs.passes:
                rs.extra_records["sensor"] = {"skipped": "no beauty layer (render.passes) to process"}
                continue
            t0 = time.perf_counter()
            cam = rs.spec.camera
            rng = stage_rng(self.m.job.seed, STAGE_SENSOR, rs.spec.index)
            p = draw_sensor(self.m.sensor, rng, cam.width, cam.height)
            linear = rs.passes[source]
            if p["vignetting"] > 0:  # optics, before the meter and the sensor see the image
                linear = linear * isp.vignetting_gain(cam, p["vignetting"])[..., None]
            metered = isp.meter(linear, rs.passes.get("skin_mask"))
            p["metered_luminance"] = metered
            p["exposure"] = float(p["metering_target"] / max(metered, 1e-12) * 2.0 ** p["ev_error"])
            image, nbytes = isp.process(linear, p, rng)
            rs.passes["image"] = image
            rs.extra_records["sensor"] = {**p, "source_layer": source, "jpeg_bytes": nbytes,
                                          "model": "datagen.isp (Brooks et al. 2019 order)",
                                          "seed": "SeedSequence(job_seed, spawn_key=(25, sample_index))"}
            rs.timings["sensor"] = time.perf_counter() - t0
