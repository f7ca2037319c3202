"""docs/hair_lod.png: the hair level of detail against the full groom (issue 13 item 4).

One row per (sample, resolution): full groom (hair.lod off) | LOD at the default width (0.4 px) |
LOD at 0.8 px | each one's crop of the hair beside the face (the row's image scaled to 256 px, the
crop 3x nearest). Quickstart manifest, neural completion off; one exposure per row (the full
render's), so the columns differ only by the hair. Each panel's title line is printed (strands
traced) in the order drawn.

    python scripts/hair_lod_figure.py docs/hair_lod.png [--samples 4] [--resolutions 128,256]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile

import numpy as np

from datagen.display import meter_light_exposure, to_display, to_uint8, write_png
from datagen.manifest import load_manifest
from datagen.pipeline import Worker
from datagen.sampling import plan_sample

VARIANTS = (("full", {"lod": False}), ("lod 0.4 px", {"lod": True, "lod_width_px": 0.4}),
            ("lod 0.8 px", {"lod": True, "lod_width_px": 0.8}))
PANEL = 256


def render(m, res: int, index: int, hair: dict):
    m = dataclasses.replace(m, camera=dataclasses.replace(m.camera, resolution=[res, res]),
                            projection=dataclasses.replace(m.projection, enabled=False),
                            hair=dataclasses.replace(m.hair, **hair))
    w = Worker(m, tempfile.mkdtemp())
    spec = plan_sample(m, index)
    rs = w.render(spec, complete=False)
    return rs.passes, w.geometry.identity(spec).groom.n_strands


def upscale(img: np.ndarray, size: int) -> np.ndarray:
    f = size // img.shape[0]
    return np.kron(img, np.ones((f, f, 1), np.uint8)) if f > 1 else img


def side_crop(img: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """A third-size window on the hair hanging beside the face (side_hair_band of the full
    render's segmentation, else the hair pixels), 3x nearest."""
    from datagen.bench.hair import side_hair_band

    h = img.shape[0]
    band = side_hair_band(seg)
    ys, xs = np.nonzero(band if band.sum() > 20 else seg == 64)
    cy, cx = (int(np.median(ys)), int(np.median(xs))) if len(xs) else (h // 2, h // 2)
    s = h // 3
    y0, x0 = int(np.clip(cy - s // 2, 0, h - s)), int(np.clip(cx - s // 2, 0, h - s))
    return np.kron(img[y0:y0 + s, x0:x0 + s], np.ones((3, 3, 1), np.uint8))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--manifest", default="manifests/quickstart.toml")
    ap.add_argument("--samples", default="4")
    ap.add_argument("--resolutions", default="128,256")
    a = ap.parse_args()
    m = load_manifest(a.manifest)
    rows = []
    for index in [int(x) for x in a.samples.split(",")]:
        for res in [int(x) for x in a.resolutions.split(",")]:
            full, crops, exposure, seg0 = [], [], None, None
            for name, hair in VARIANTS:
                passes, n = render(m, res, index, hair)
                b = passes["beauty"][..., :3]
                if exposure is None:
                    msk = passes["skin_mask"] > 0.5
                    exposure = meter_light_exposure(b, msk if msk.ndim == 3 else msk[..., None], passes["albedo"][..., :3])
                    seg0 = passes["segmentation"]
                img = to_uint8(to_display(b, exposure))
                print(f"sample {index} {res}^2 {name}: {n} strands", flush=True)
                full.append(upscale(img, PANEL))
                crop = side_crop(img, seg0)
                crops.append(upscale(np.pad(crop, ((0, res - crop.shape[0]), (0, res - crop.shape[1]), (0, 0))), PANEL))
            rows.append(np.concatenate(full + crops, axis=1))
    write_png(a.out, np.concatenate(rows, axis=0))


if __name__ == "__main__":
    main()
