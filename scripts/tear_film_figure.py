"""docs/tear_film_before_after.png: eye crops (4x nearest) of the same samples rendered with
eyes.tear_film off and on, from two datasets written by `datagen run` with one manifest that
differs only in that field.

    python scripts/tear_film_figure.py OFF_DATASET ON_DATASET docs/tear_film_before_after.png [n]
"""

from __future__ import annotations

import glob
import json
import os
import sys

import cv2
import numpy as np


def samples(root: str) -> dict:
    out = {}
    for idx in sorted(glob.glob(os.path.join(root, "shards", "*", "index.json"))):
        for rec in json.load(open(idx))["samples"]:
            if rec["status"] == "ok":
                out[rec["index"]] = (os.path.join(os.path.dirname(idx), rec["files"]["exr"]["path"]), rec)
    return out


def beauty_srgb(path: str) -> np.ndarray:
    from datagen.io.exr import read_exr

    img = np.clip(read_exr(path)[0]["beauty"][..., :3], 0, 1)
    s = np.where(img <= 0.0031308, 12.92 * img, 1.055 * np.power(img, 1 / 2.4) - 0.055)
    return (np.clip(s, 0, 1) * 255 + 0.5).astype(np.uint8)[..., ::-1]  # BGR for OpenCV


def eye_box(rec: dict, pad: float = 0.35) -> tuple[int, int, int, int]:
    xy = np.asarray(rec["landmarks68"]["xy"], np.float64)[36:48]
    lo, hi = xy.min(0), xy.max(0)
    w = hi[0] - lo[0]
    c = 0.5 * (lo + hi)
    half = np.array([0.5 * w * (1 + pad), 0.22 * w * (1 + pad)])
    x0, y0 = (c - half).astype(int)
    x1, y1 = (c + half).astype(int)
    return x0, y0, x1, y1


def main(off_root: str, on_root: str, out: str, n: int = 3) -> None:
    off, on = samples(off_root), samples(on_root)
    rows = []
    for k in sorted(set(off) & set(on))[:n]:
        a, b = beauty_srgb(off[k][0]), beauty_srgb(on[k][0])
        x0, y0, x1, y1 = eye_box(on[k][1])
        ca = cv2.resize(a[y0:y1, x0:x1], None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST)
        cb = cv2.resize(b[y0:y1, x0:x1], None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST)
        for img, label in ((ca, f"sample {k}: tear_film off"), (cb, f"sample {k}: tear_film on")):
            cv2.putText(img, label, (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 2, cv2.LINE_AA)
        rows.append(np.concatenate([ca, np.full((ca.shape[0], 6, 3), 255, np.uint8), cb], axis=1))
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 6), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    cv2.imwrite(out, np.concatenate(rows, axis=0))
    print(out)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], sys.argv[3], *(int(a) for a in sys.argv[4:5]))
