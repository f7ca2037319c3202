"""docs/wrinkles_before_after.png: one identity at 512^2, brows raised / smile+squint / neutral,
with appearance.wrinkles off and on, plus forehead and eye-corner crops.

    python scripts/wrinkles_figure.py render /tmp/wrinkles.npz [size]
    python scripts/wrinkles_figure.py figure /tmp/wrinkles.npz docs/wrinkles_before_after.png
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time

import numpy as np

EXPRESSIONS = {
    "brows raised": {"browInnerUp_L": 0.9, "browInnerUp_R": 0.9, "browOuterUp_L": 0.8, "browOuterUp_R": 0.8},
    "smile + squint": {"mouthSmile_L": 0.9, "mouthSmile_R": 0.9, "cheekSquint_L": 0.6, "cheekSquint_R": 0.6,
                       "eyeSquint_L": 0.5, "eyeSquint_R": 0.5},
    "neutral": {},
}


def manifest(size: int, on: bool, seed: int = 2026):
    from datagen.manifest import parse_manifest

    return parse_manifest({
        "job": {"seed": seed, "samples": 1}, "identity": {"count": 1},
        "camera": {"resolution": [size, size], "fov_deg": [17.0, 17.0], "distance_cm": [75.0, 75.0],
                   "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "principal_point_jitter_px": 0.0},
        "head_pose": {"yaw_deg": [-12.0, -12.0], "pitch_deg": [6.0, 6.0], "roll_deg": [0.0, 0.0]},
        # the quickstart's studio environment and area light, plus a key light above the face
        "lights": {"environment": {"sources": ["studio"], "intensity": [0.8, 0.8]},
                   "point": {"count": [1, 1], "intensity": [1500.0, 1500.0], "distance_cm": [90.0, 90.0],
                             "elevation_deg": [45.0, 45.0], "azimuth_deg": [20.0, 20.0]},
                   "area": {"count": [1, 1]}},
        "appearance": {"texture_resolution": 512, "wrinkles": {"enabled": on}},
        # the quickstart's render settings (16 spp, denoised)
        "render": {"spp": 16, "denoise": True, "max_depth": 4, "passes": ["beauty", "segmentation"],
                   "parts": ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth",
                             "gums_tongue", "eyelashes"]},
    })


def render(out: str, size: int = 512) -> None:
    from datagen.core import EXPRESSION_NAMES
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    imgs, costs = {}, {}
    for on in (False, True):
        m = manifest(size, on)
        w = Worker(m, tempfile.mkdtemp())
        for name, ex in EXPRESSIONS.items():
            e = np.zeros(len(EXPRESSION_NAMES), np.float32)
            for k, v in ex.items():
                e[EXPRESSION_NAMES.index(k)] = v
            s = dataclasses.replace(plan_sample(m, 0), expression=e)
            t0 = time.perf_counter()
            rs = w.render(s, complete=False)
            costs[f"{name}|{on}"] = {"total_s": time.perf_counter() - t0, "wrinkles_s": rs.timings.get("wrinkles", 0.0)}
            imgs[f"{name}|{on}"] = rs.passes["beauty"]
            lm = rs.landmarks_2d
    print(costs)
    np.savez_compressed(out, names=np.array(list(imgs)), **{f"img{i}": v for i, v in enumerate(imgs.values())},
                        landmarks=lm)


def _tone(x, ref):
    from datagen.colour import srgb_encode

    x = np.clip(np.asarray(x, np.float64) / ref, 0, 1)
    return np.round(np.clip(srgb_encode(x), 0, 1) * 255).astype(np.uint8)


def figure(src: str, dst: str) -> None:
    from datagen.display import write_png

    z = np.load(src)
    names = list(z["names"])
    imgs = {n: z[f"img{i}"] for i, n in enumerate(names)}
    L = z["landmarks"]
    S = imgs[names[0]].shape[0]
    ref = max(np.percentile(v, 99.5) for v in imgs.values())
    tone = lambda x: _tone(x, ref)  # one exposure for every tile

    def crop(img, cx, cy, half):
        cx, cy = int(np.clip(cx, half, S - half)), int(np.clip(cy, half, S - half))
        c = img[cy - half:cy + half, cx - half:cx + half]
        return np.kron(c, np.ones((S // (4 * half), S // (4 * half), 1), np.uint8))

    c = 84  # crop size, shown 2x: forehead, the image-right eye's outer corner, its nasolabial fold
    brow = L[17:27].mean(0)
    centres = [(brow[0], brow[1] - 0.10 * S), (L[45, 0] + 0.08 * S, L[45, 1] + 0.01 * S),
               (0.5 * (L[35, 0] + L[54, 0]) + 0.04 * S, 0.5 * (L[35, 1] + L[54, 1]))]

    def crops(img):
        out = []
        for cx, cy in centres:
            x0 = int(np.clip(cx - c // 2, 0, S - c))
            y0 = int(np.clip(cy - c // 2, 0, S - c))
            out.append(np.kron(img[y0:y0 + c, x0:x0 + c], np.ones((2, 2, 1), np.uint8)))
        col = np.concatenate(out, 0)
        return np.concatenate([col, np.full((S - col.shape[0], col.shape[1], 3), 255, np.uint8)], 0)

    rows = []
    for name in EXPRESSIONS:
        off, on = tone(imgs[f"{name}|False"]), tone(imgs[f"{name}|True"])
        gap = np.full((S, 4, 3), 255, np.uint8)
        rows.append(np.concatenate([off, gap, on, gap, crops(off), gap, crops(on)], 1))
    sep = np.full((4, rows[0].shape[1], 3), 255, np.uint8)
    fig = np.concatenate([x for r in rows for x in (r, sep)][:-1], 0)
    write_png(dst, fig)


if __name__ == "__main__":
    if sys.argv[1] == "render":
        render(sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 512)
    else:
        figure(sys.argv[2], sys.argv[3])
