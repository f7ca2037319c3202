"""The lips' own blood, before | after: docs/lips_before_after.png.

Rows: BEFORE then AFTER. Each row holds the mouth of quickstart samples 0 and 4 (one per identity),
beauty then albedo pass, 3x, cropped around landmarks 48-67; then, if given, the skin-tone strips
(`python scripts/skin_tone_figure.py strip OUT.npy`, one per checkout: types I-VI on one face).
Usage (each run directory from `datagen run manifests/quickstart.toml --out DIR` with that checkout):
    python scripts/lips_figure.py OUT.png --runs BEFORE_DIR AFTER_DIR [--strips BEFORE.npy AFTER.npy]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from datagen.figures import save_titled

SAMPLES = (0, 4)
CROP = (80, 60)  # px around the mouth's landmark centre (w, h)
ZOOM = 3


def srgb_u8(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return (np.where(x <= 0.0031308, 12.92 * x, 1.055 * x ** (1 / 2.4) - 0.055) * 255 + 0.5).astype(np.uint8)


def mouth_tiles(run: Path, sample: int) -> list[np.ndarray]:
    """Beauty (exposed at its 99th percentile) and albedo around sample's mouth, zoomed."""
    import OpenEXR
    from PIL import Image

    for index in sorted(run.glob("shards/*/index.json")):
        rec = next((r for r in json.loads(index.read_text())["samples"] if int(r["index"]) == sample), None)
        if rec is not None:
            break
    else:
        raise SystemExit(f"{run}: no sample {sample}")
    ch = OpenEXR.File(str(index.parent / rec["files"]["exr"]["path"])).parts[0].channels
    cx, cy = np.asarray(rec["landmarks68"]["xy"], float)[48:68].mean(0).astype(int)
    w, h = CROP
    x0, y0 = max(cx - w // 2, 0), max(cy - h // 2, 0)
    beauty = ch["beauty"].pixels
    out = []
    for img in (beauty / np.percentile(beauty, 99), ch["albedo"].pixels):
        crop = srgb_u8(img[y0:y0 + h, x0:x0 + w, :3])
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
        mouths = np.concatenate([t for s in SAMPLES for t in mouth_tiles(Path(run), s)], axis=1)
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
