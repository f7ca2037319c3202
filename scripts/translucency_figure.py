"""docs/translucency.png: a backlit ear, today's render | with render.translucency | a brute-force
reference (Mitsuba volumetric path tracing inside the head mesh), and the ear pixels' numbers.

The scene: one identity, head parts only (no hair), the head turned so an ear is seen, one point
light behind it, no environment light. The reference replaces the skin surface by an
index-matched (null) boundary around a homogeneous medium with the skin coefficients that
render/translucency.py cites (Jensen et al. 2001, skin1: sigma_s', sigma_a per mm; isotropic
phase function with the reduced scattering, by similarity), and path traces it with `volpath`
on a crop around the ear (same camera, same light, same posed mesh).

    python scripts/translucency_figure.py docs/translucency.png [--res 256 --spp 36 --ref-spp 1024]

Rows: the views in VIEWS; columns: today | translucency on | reference, one exposure per row.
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


# head yaw, light azimuth, elevation; "front_lit" (the light beside the camera) is for timings.
VIEWS = {"ear_turned": (-50.0, 130.0, 15.0), "three_quarter": (-30.0, 150.0, 20.0), "front_lit": (-30.0, 0.0, 15.0)}
FIGURE_VIEWS = ("ear_turned", "three_quarter")


def render_view(view: str, a) -> tuple[list, np.ndarray]:
    """Crops today | translucency | reference around the ear, and the crop's ear mask; prints the numbers."""
    yaw, az, el = VIEWS[view]
    imgs, timing = {}, {}
    for on in (False, True):
        m = backlit_manifest(a.res, a.spp, on, a.scale, yaw, az, el)
        w = Worker(m, tempfile.mkdtemp())
        spec = plan_sample(m, 0)
        rs = w.render(spec, complete=False)
        imgs[on] = rs.passes["beauty"][..., :3]
        ear = ear_pixels(w, rs)
        timing[on] = {k: round(v, 3) for k, v in rs.timings.items() if k.startswith("translucency") or k == "render"}
    rows, cols = np.nonzero(ear)
    pad = 4
    box = (max(0, rows.min() - pad), min(a.res, rows.max() + pad + 1), max(0, cols.min() - pad), min(a.res, cols.max() + pad + 1))
    r0, r1, c0, c1 = (int(v) for v in box)
    crops = [imgs[False][r0:r1, c0:c1], imgs[True][r0:r1, c0:c1]]
    e = ear[r0:r1, c0:c1]
    print(f"[{view}] head yaw {yaw}, light azimuth {az}, elevation {el}; ear pixels {int(e.sum())}, crop rows {r0}:{r1} cols {c0}:{c1}; "
          f"timings off {timing[False]}, on {timing[True]}")
    if a.ref_spp <= 0:
        return crops, e
    t0 = time.perf_counter()
    ref = reference(w, spec, (r0, r1, c0, c1), a.ref_spp)
    print(f"[{view}] reference {a.ref_spp} spp in {time.perf_counter() - t0:.1f} s")
    crops.append(ref)
    rm = ref[e].mean(axis=0)
    for name, c in zip(("today", "translucency", "reference"), crops):
        mu = c[e].mean(axis=0)
        err = np.abs(c[e] - ref[e]).mean() / max(1e-9, ref[e].mean())
        print(f"[{view}] {name:13s} ear mean rgb {mu.round(5).tolist()}  r/g {mu[0] / max(1e-9, mu[1]):.2f}  "
              f"mean colour error vs reference {(np.abs(mu - rm) / rm).round(2).tolist()}  per-pixel mean abs error (relative) {err:.2f}")
    return crops, e


def row(crops, e, height: int = 240) -> np.ndarray:
    exposure = 0.5 / max(1e-9, float(np.percentile(np.concatenate([c[e] for c in crops]), 95)))
    k = max(1, height // crops[0].shape[0])
    tiles = [np.kron((srgb_encode(np.clip(c * exposure, 0, None)).clip(0, 1) * 255).astype(np.uint8),
                     np.ones((k, k, 1), np.uint8)) for c in crops]
    gap = np.full((tiles[0].shape[0], 6, 3), 255, np.uint8)
    return np.concatenate([x for t in tiles for x in (t, gap)][:-1], axis=1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--res", type=int, default=256)
    ap.add_argument("--spp", type=int, default=36)
    ap.add_argument("--ref-spp", type=int, default=1024, help="0: no reference (timings only)")
    ap.add_argument("--scale", type=float, default=1.0, help="render.translucency_scale")
    ap.add_argument("--views", default=",".join(FIGURE_VIEWS))
    a = ap.parse_args()
    rows = [row(*render_view(v, a)) for v in a.views.split(",")]
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    sheet = np.concatenate([x for r in rows for x in (r, np.full((6, width, 3), 255, np.uint8))][:-1], axis=0)
    write_png(a.out, sheet)


if __name__ == "__main__":
    main()
