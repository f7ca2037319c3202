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
        "camera": {"resolution": [size, size], "fov_deg": [13.0, 13.0], "distance_cm": [75.0, 75.0],
                   "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "principal_point_jitter_px": 0.0},
        "head_pose": {"yaw_deg": [-12.0, -12.0], "pitch_deg": [-4.0, -4.0], "roll_deg": [0.0, 0.0]},
        "lights": {"environment": {"sources": ["studio"], "intensity": [1.0, 1.0]}, "point": {"count": [0, 0]},
                   "area": {"count": [1, 1]}},
        "appearance": {"texture_resolution": 512, "wrinkles": {"enabled": on}},
        "render": {"spp": 35, "passes": ["beauty", "segmentation"],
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

    brow = L[17:27].mean(0)
    fore = (brow[0], brow[1] - 0.09 * S)
    eye = (L[36, 0] - 0.02 * S, L[36, 1])  # the image-left eye corner
    half = S // 16
    rows = []
    for name in EXPRESSIONS:
        tiles = []
        for on in (False, True):
            full = tone(imgs[f"{name}|{on}"])
            sub = np.concatenate([crop(full, *fore, half), crop(full, *eye, half)], 0)
            tiles += [full, sub]
        rows.append(np.concatenate(tiles, 1))
    sep = np.full((4, rows[0].shape[1], 3), 255, np.uint8)
    fig = np.concatenate([x for r in rows for x in (r, sep)][:-1], 0)
    write_png(dst, fig)


if __name__ == "__main__":
    if sys.argv[1] == "render":
        render(sys.argv[2], int(sys.argv[3]) if len(sys.argv) > 3 else 512)
    else:
        figure(sys.argv[2], sys.argv[3])
