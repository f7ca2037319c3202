"""docs/translucency.png: a backlit ear, today's render | with render.translucency | a brute-force
reference (Mitsuba volumetric path tracing inside the head mesh), and the ear pixels' numbers.

The scene: one identity, head parts only (no hair), the head turned so an ear is seen, one point
light behind it, no environment light. The reference replaces the skin surface by an
index-matched (null) boundary around a homogeneous medium with the skin coefficients that
render/translucency.py cites (Jensen et al. 2001, skin1: sigma_s', sigma_a per mm; isotropic
phase function with the reduced scattering, by similarity), and path traces it with `volpath`
on a crop around the ear (same camera, same light, same posed mesh).

    python scripts/translucency_figure.py docs/translucency.png [--res 256 --spp 16 --ref-spp 256]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time

import numpy as np

from datagen.display import srgb_encode, write_png
from datagen.manifest import parse_manifest
from datagen.pipeline import Worker
from datagen.render.translucency import SIGMA_A_PER_MM, SIGMA_S_PRIME_PER_MM
from datagen.sampling import plan_sample

PARTS = ["face", "head_neck", "mouth_socket", "eye_socket"]


def backlit_manifest(res: int, spp: int, on: bool, scale: float = 1.0, yaw: float = -50.0, light_az: float = 130.0, light_el: float = 15.0):
    return parse_manifest({
        "job": {"samples": 1, "seed": 5}, "identity": {"count": 1},
        "camera": {"resolution": [res, res], "fov_deg": [19.0, 19.0], "distance_cm": [77.5, 77.5], "yaw_deg": [0.0, 0.0],
                   "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
        "head_pose": {"yaw_deg": [yaw, yaw], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0], "translation_cm": [0.0, 0.0]},
        "lights": {"environment": {"intensity": [0.0, 0.0], "sources": ["studio"]}, "area": {"count": [0, 0]},
                   "point": {"count": [1, 1], "intensity": [3000.0, 3000.0], "azimuth_deg": [light_az, light_az],
                             "elevation_deg": [light_el, light_el], "distance_cm": [80.0, 80.0],
                             "color_temperature_k": [6500.0, 6500.0]}},
        "appearance": {"texture_resolution": 256},
        "render": {"parts": PARTS, "spp": spp, "denoise": False, "translucency": on, "translucency_scale": scale,
                   "passes": ["beauty", "segmentation", "triangle_id", "albedo", "depth", "normal", "position"]}})


def ear_pixels(w, rs) -> np.ndarray:
    """(H, W) bool: pixels of the pinna (the ear vertices within EAR_HEIGHT_CM of the ear's top, as
    groom.ear_boxes takes them: the ear mask also holds the neck's flare)."""
    from datagen.groom.groom import EAR_HEIGHT_CM, Scalp

    topo = w.model.topology
    ear_v = Scalp(topo, w.model.neutral).ear.copy()
    y = w.model.neutral[:, 1]
    for side in (1.0, -1.0):
        on = ear_v & (np.sign(w.model.neutral[:, 0]) == side)
        ear_v[on] &= y[on] > y[on].max() - EAR_HEIGHT_CM
    ear_tri = np.nonzero(ear_v[topo.triangles].all(axis=1))[0]
    return np.isin(rs.passes["triangle_id"], ear_tri)


def reference(w, spec, box, spp: int) -> np.ndarray:
    """(h, w, 3) volumetric path-traced radiance in the pixel box (r0, r1, c0, c1)."""
    from datagen.render.scene import CV_TO_MITSUBA_CAMERA

    r = w.render_stage.renderer
    mi, cam = r.mi, spec.camera
    tris = r.topology.triangles[r._rendered_tris]
    used, inv = np.unique(tris, return_inverse=True)
    st = 10.0 * (SIGMA_A_PER_MM + SIGMA_S_PRIME_PER_MM)  # per cm (scene units)
    alb = SIGMA_S_PRIME_PER_MM / (SIGMA_A_PER_MM + SIGMA_S_PRIME_PER_MM)
    medium = {"type": "homogeneous", "sigma_t": {"type": "rgb", "value": (st / st.max()).tolist()}, "scale": float(st.max()),
              "albedo": {"type": "rgb", "value": alb.tolist()}, "phase": {"type": "isotropic"}}
    r0, r1, c0, c1 = box
    light = next(l for l in spec.lights if l["type"] == "point")
    scene = mi.load_dict({
        "type": "scene", "integrator": {"type": "volpath", "max_depth": 1024, "rr_depth": 256},
        "sensor": {"type": "perspective", "fov": math.degrees(2 * math.atan(cam.width / (2 * cam.fx))), "fov_axis": "x",
                   "principal_point_offset_x": -(cam.cx - cam.width / 2) / cam.width,
                   "principal_point_offset_y": -(cam.cy - cam.height / 2) / cam.height,
                   "near_clip": 0.1, "far_clip": 1e6,
                   "to_world": mi.ScalarTransform4f(np.asarray(cam.world_from_camera) @ CV_TO_MITSUBA_CAMERA),
                   "sampler": {"type": "independent", "sample_count": spp},
                   "film": {"type": "hdrfilm", "width": cam.width, "height": cam.height, "crop_offset_x": int(c0),
                            "crop_offset_y": int(r0), "crop_width": int(c1 - c0), "crop_height": int(r1 - r0),
                            "pixel_format": "rgb", "rfilter": {"type": "box"}}},
        "light": {"type": "point", "position": light["position"], "intensity": {"type": "rgb", "value": light["intensity_rgb"]}},
        # The skin: an index-matched boundary around the tissue medium (face normals: the winding
        # decides inside from outside).
        "head": {"type": "obj", "filename": _write_obj(r.points_world[used], inv.reshape(-1, 3)), "face_normals": True,
                 "bsdf": {"type": "null"}, "interior": medium},
    })
    return np.array(mi.render(scene, spp=spp, seed=7), np.float32)


def _write_obj(pts, faces) -> str:
    path = tempfile.mktemp(suffix=".obj")
    with open(path, "w") as f:
        f.write("".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in pts))
        f.write("".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in faces))
    return path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=16)
    ap.add_argument("--ref-spp", type=int, default=256)
    ap.add_argument("--scale", type=float, default=1.0, help="render.translucency_scale")
    a = ap.parse_args()
    imgs, ear, timing = {}, None, {}
    for on in (False, True):
        m = backlit_manifest(a.res, a.spp, on, a.scale)
        w = Worker(m, tempfile.mkdtemp())
        spec = plan_sample(m, 0)
        rs = w.render(spec, complete=False)
        imgs[on] = rs.passes["beauty"][..., :3]
        ear = ear_pixels(w, rs)
        timing[on] = {k: v for k, v in rs.timings.items() if k.startswith("translucency") or k == "render"}
    rows, cols = np.nonzero(ear)
    pad = 4
    box = (max(0, rows.min() - pad), min(a.res, rows.max() + pad + 1), max(0, cols.min() - pad), min(a.res, cols.max() + pad + 1))
    t0 = time.perf_counter()
    ref = reference(w, spec, box, a.ref_spp)
    t_ref = time.perf_counter() - t0
    r0, r1, c0, c1 = box
    crops = [imgs[False][r0:r1, c0:c1], imgs[True][r0:r1, c0:c1], ref]
    e = ear[r0:r1, c0:c1]
    print(f"ear pixels {int(e.sum())}, crop {box}, reference {a.ref_spp} spp in {t_ref:.1f} s; timings {timing}")
    means = []
    for name, c in zip(("today", "translucency", "reference"), crops):
        mu = c[e].mean(axis=0)
        means.append(mu)
        err = np.abs(c[e] - ref[e]).mean() / max(1e-9, ref[e].mean())
        print(f"{name:13s} ear mean rgb {mu.round(5).tolist()}  added to today {(mu - means[0]).round(5).tolist()}  r/g {mu[0] / max(1e-9, mu[1]):.2f}  "
              f"mean abs error vs reference (relative) {err:.2f}")
    exposure = 0.5 / max(1e-9, float(np.percentile(np.concatenate([c[e] for c in crops]), 95)))
    scale = max(1, 256 // max(r1 - r0, c1 - c0))
    tiles = [np.kron((srgb_encode(np.clip(c * exposure, 0, None)).clip(0, 1) * 255).astype(np.uint8),
                     np.ones((scale, scale, 1), np.uint8)) for c in crops]
    gap = np.full((tiles[0].shape[0], 6, 3), 255, np.uint8)
    write_png(a.out, np.concatenate([tiles[0], gap, tiles[1], gap, tiles[2]], axis=1))


if __name__ == "__main__":
    main()
