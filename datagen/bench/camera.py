"""`datagen bench camera`: what each camera effect costs per sample, by resolution.

One warm Worker per resolution renders sample 0 of the manifest (default the quickstart; hair,
subsurface and completion off, nothing written); then the same scene is rendered with each
camera in turn: the pinhole (Mitsuba's sensor), Brown-Conrady distortion, the Kannala-Brandt
fisheye, a thin lens (f/2), and distortion + thin lens (all datagen's own rays), and the pinhole
with motion blur (4 subframes, the head moved and the BVH rebuilt for each). For each the
fastest of `--repeat` beauty renders and exact GT casts is reported (least disturbed by other
load) and the difference to the pinhole. The image-stage effects (sensor pipeline, vignetting,
calibration record) are timed on the pinhole beauty the same way.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import tempfile
from pathlib import Path

import numpy as np

from .common import add_common_arguments, bench_manifest, resolutions, wall_times

BROWN = {"model": "brown_conrady", "k1": -0.3, "k2": 0.1, "p1": 0.002, "p2": -0.002, "k3": 0.0}
FISHEYE = {"model": "kannala_brandt", "k1": 0.02, "k2": -0.005, "k3": 0.001, "k4": 0.0}


def add_parser(sub) -> None:
    p = sub.add_parser("camera", help="per-sample cost of lens distortion, depth of field and the sensor pipeline")
    add_common_arguments(p, samples=None)
    p.add_argument("--spp", type=int, default=4, help="override render.spp (0: the manifest's)")
    p.add_argument("--repeat", type=int, default=2, help="timings per row (the fastest is reported)")
    p.set_defaults(func=run)


def _best(fn, n: int) -> float:
    return min(wall_times(fn, n))


def bench_resolution(manifest, res: int, spp: int, repeat: int) -> list[dict]:
    from .. import calibration, isp
    from ..manifest import SensorSection
    from ..pipeline import Worker
    from ..render.passes import cast_ground_truth
    from ..sampling import STAGE_SENSOR, plan_sample, stage_rng, thin_lens
    from ..stages.sensor import draw_sensor

    m = bench_manifest(manifest, res, hair={"enabled": False},
                       render={"spp": spp or manifest.render.spp, "subsurface": False, "denoise": False})
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        spec = plan_sample(m, 0)
        w.render(spec, complete=False)  # warm: scene, kernels, identity
        r = w.renderer
        cam0 = spec.camera
        dist = float(np.linalg.norm(cam0.world_from_camera[:3, 3] - (spec.head_rotation @ [0.0, 0.5, 6.0]
                                                                    + spec.head_translation)))
        ap = thin_lens(cam0.fx, res, 2.0, dist - 4.0)
        cams = {"pinhole": cam0, "brown_conrady": dataclasses.replace(cam0, lens=BROWN),
                "kannala_brandt": dataclasses.replace(cam0, lens=FISHEYE),
                "thin_lens_f2": dataclasses.replace(cam0, aperture=ap),
                "brown_conrady+thin_lens": dataclasses.replace(cam0, lens=BROWN, aperture=ap)}
        base = None
        beauty = None
        for name, cam in cams.items():
            r.set_camera(cam)
            r.render_beauty(m.render.spp, 1)  # the first launch with a new ray source compiles
            b = _best(lambda: r.render_beauty(m.render.spp, 1), repeat)
            g = _best(lambda: cast_ground_truth(r, w.model.topology, w.render_stage.keep_triangles), repeat)
            if name == "pinhole":
                base = (b, g)
                beauty = r.render_beauty(m.render.spp, 1)
            rows.append({"resolution": res, "spp": m.render.spp, "effect": name, "beauty_s": b, "gt_cast_s": g,
                         "added_s": (b - base[0]) + (g - base[1])})
        r.set_camera(cam0)
        # Motion blur: 4 subframes of spp / 4 samples (a shape update, BVH rebuild, each).
        motion = {"subframes": 4, "subframe_times_s": [((k + 0.5) / 4 - 0.5) * 0.02 for k in range(4)],
                  "angular_velocity_deg_s": [0.0, 30.0, 0.0], "linear_velocity_cm_s": [10.0, 0.0, 0.0]}
        if m.render.spp % 4 == 0:
            moving = dataclasses.replace(spec, camera=dataclasses.replace(cam0, motion=motion))
            head = w.geometry.pose(spec, w.geometry.identity(spec))
            b = _best(lambda: w.render_stage.motion_blurred_beauty(moving, head), repeat)
            rows.append({"resolution": res, "spp": m.render.spp, "effect": "motion_blur (4 subframes)", "beauty_s": b,
                         "gt_cast_s": base[1], "added_s": b - base[0]})
        sec = SensorSection(enabled=True, iso=[800.0, 800.0])
        p = draw_sensor(sec, stage_rng(0, STAGE_SENSOR, 0), res, res)
        p["exposure"] = float(0.18 / isp.meter(beauty, None))
        t = _best(lambda: isp.process(beauty, p, stage_rng(0, STAGE_SENSOR, 0)), repeat)
        rows.append({"resolution": res, "effect": "sensor_pipeline (iso 800, jpeg)", "added_s": t})
        t = _best(lambda: isp.vignetting_gain(cam0, 0.5), repeat)
        rows.append({"resolution": res, "effect": "vignetting gain map", "added_s": t})
        t = _best(lambda: calibration.estimate(cam0.to_dict(), spec.expression, {"focal_rel_sigma": 0.02},
                                               calibration.calibration_rng(0, 0)), repeat)
        rows.append({"resolution": res, "effect": "calibration estimate", "added_s": t})
    return rows


def run(args) -> int:
    from ..manifest import load_manifest

    m = load_manifest(args.manifest)
    rows = []
    print(f"# {platform.machine()}, Python {platform.python_version()}, manifest {args.manifest}, "
          f"fastest of {args.repeat}")
    for res in resolutions(args):
        for row in bench_resolution(m, res, args.spp, args.repeat):
            rows.append(row)
            extra = (f" beauty {row['beauty_s']:.3f} s, gt cast {row['gt_cast_s']:.3f} s (spp {row['spp']})"
                     if "beauty_s" in row else "")
            print(f"{res:5d}^2 {row['effect']:32s} added {row['added_s']:+.3f} s/sample{extra}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0
