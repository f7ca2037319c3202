"""The lips' own blood, before | after: docs/lips_before_after.png.

Rows: BEFORE then AFTER. Each row holds the mouth of quickstart samples 0 and 4 (one per identity),
beauty then albedo pass, 3x, cropped around landmarks 48-67; then, if given, the skin-tone strips
(`python scripts/skin_tone_figure.py strip OUT.npy`, one per checkout: types I-VI on one face).
It prints each mouth's lips against its cheeks (lip_figures). Usage (each run directory from
`datagen run manifests/quickstart.toml --out DIR` with that checkout):
    python scripts/lips_figure.py OUT.png --runs BEFORE_DIR AFTER_DIR [--strips BEFORE.npy AFTER.npy]
"""

from __future__ import annotations

import argparse

import numpy as np

from datagen.colour import REC709_LUMA
from datagen.display import to_display, to_uint8
from datagen.figures import save_titled
from datagen.io.dataset import Dataset

SAMPLES = (0, 4)
CROP = (80, 60)  # px around the mouth's landmark centre (w, h)
ZOOM = 3


def lip_and_cheek_masks(landmarks_xy: np.ndarray, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(lips, cheeks) (H, W) bool: inside the outer lip contour (landmarks 48-59) but not the
    inner one (60-67); two 4 px discs halfway between the eye and mouth corners (36/48, 45/54)."""
    from matplotlib.path import Path as Polygon

    h, w = shape
    yy, xx = np.mgrid[:h, :w]
    centres = np.stack([xx.ravel() + 0.5, yy.ravel() + 0.5], axis=1)
    lips = Polygon(landmarks_xy[48:60]).contains_points(centres) & ~Polygon(landmarks_xy[60:68]).contains_points(centres)
    cheeks = np.zeros(h * w, bool)
    for a, b in ((36, 48), (45, 54)):
        c = (landmarks_xy[a] + landmarks_xy[b]) / 2
        cheeks |= np.hypot(centres[:, 0] - c[0], centres[:, 1] - c[1]) < 4
    return lips.reshape(h, w), cheeks.reshape(h, w)


def lip_figures(sample: dict) -> str:
    """Lips against cheeks, beauty and albedo: luminance ratio and R/G (the cheek's in brackets)."""
    lips, cheeks = lip_and_cheek_masks(np.asarray(sample["landmarks68_xy"], float), sample["beauty"].shape[:2])
    out = []
    for name in ("beauty", "albedo"):
        img = np.asarray(sample[name], np.float64)[..., :3]
        lp, ck = img[lips].mean(0), img[cheeks].mean(0)
        out.append(f"{name} luminance {(lp @ REC709_LUMA) / (ck @ REC709_LUMA):.2f}, R/G {lp[0] / lp[1]:.2f} ({ck[0] / ck[1]:.2f})")
    return "; ".join(out)


def mouth_tiles(sample: dict) -> list[np.ndarray]:
    """Beauty (exposed at its 99th percentile) and albedo around the sample's mouth, zoomed."""
    from PIL import Image

    cx, cy = np.asarray(sample["landmarks68_xy"], float)[48:68].mean(0).astype(int)
    w, h = CROP
    x0, y0 = max(cx - w // 2, 0), max(cy - h // 2, 0)
    beauty = sample["beauty"]
    out = []
    for img, exposure in ((beauty, 1.0 / float(np.percentile(beauty, 99))), (sample["albedo"], 1.0)):
        crop = to_uint8(to_display(img[y0:y0 + h, x0:x0 + w, :3], exposure))
        out.append(np.asarray(Image.fromarray(crop).resize((crop.shape[1] * ZOOM, crop.shape[0] * ZOOM), Image.LANCZOS)))
    return out


def strip_row(path: str, width: int) -> np.ndarray:
    from PIL import Image

    tiles = np.load(path)
    row = np.concatenate(list(tiles), axis=1)
    scale = width / row.shape[1]
    return np.asarray(Image.fromarray(row).resize((width, int(round(row.shape[0] * scale))), Image.LANCZOS))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--runs", nargs=2, required=True, metavar=("BEFORE", "AFTER"))
    ap.add_argument("--strips", nargs=2, metavar=("BEFORE", "AFTER"))
    args = ap.parse_args()
    rows = []
    for k, run in enumerate(args.runs):
        data = Dataset(run, layers=["beauty", "albedo"])
        samples = [data.get(i) for i in SAMPLES]
        for i, sample in zip(SAMPLES, samples):
            print(f"{run} sample {i}: lips against cheeks: {lip_figures(sample)}")
        mouths = np.concatenate([t for sample in samples for t in mouth_tiles(sample)], axis=1)
        if args.strips:
            strip = strip_row(args.strips[k], mouths.shape[1])
            mouths = np.concatenate([mouths, strip], axis=0)
        rows.append(mouths)
        rows.append(np.full((6, mouths.shape[1], 3), 255, np.uint8))
    col = CROP[0] * ZOOM
    titles = [f"sample {s} {p}" for s in SAMPLES for p in ("beauty", "albedo")]
    size = save_titled(args.out, np.concatenate(rows[:-1], axis=0), titles, col)
    print(f"wrote {args.out} {size}: top {args.runs[0]}, bottom {args.runs[1]}")


if __name__ == "__main__":
    main()
