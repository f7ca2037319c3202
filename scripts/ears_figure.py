"""docs/ears_tucked_before_after.png: quickstart samples of the long-haired identity with
hair.tuck_behind_ears off and on, one row per sample: off | on | off's nearer ear | on's nearer
ear (3x, nearest neighbour).

    python scripts/ears_figure.py docs/ears_tucked_before_after.png [--samples 4,6]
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


def render(m, indices):
    w = Worker(m, tempfile.mkdtemp())
    out = {}
    for i in indices:
        rs = w.render(plan_sample(m, i), complete=False)
        b = rs.passes["beauty"][..., :3]
        msk = rs.passes["skin_mask"] > 0.5
        msk = msk if msk.ndim == 3 else msk[..., None]
        out[i] = to_uint8(to_display(b, meter_light_exposure(b, msk, rs.passes["albedo"][..., :3])))
    return out


def ear_crop(img: np.ndarray) -> np.ndarray:
    """The image's left third at ear height (the nearer ear in these views), 3x nearest."""
    h = img.shape[0]
    r0, size = int(0.22 * h), -(-h // 3)
    return np.kron(img[r0:r0 + size, :size], np.ones((3, 3, 1), np.uint8))[:h, :h]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--samples", default="4,6")
    ap.add_argument("--manifest", default="manifests/quickstart.toml")
    a = ap.parse_args()
    idx = [int(s) for s in a.samples.split(",")]
    m = load_manifest(a.manifest)
    off = render(dataclasses.replace(m, hair=dataclasses.replace(m.hair, tuck_behind_ears=False)), idx)
    on = render(m, idx)
    gap = 6
    rows = []
    for i in idx:  # off | on | off's ear | on's ear
        tiles = [off[i], on[i], ear_crop(off[i]), ear_crop(on[i])]
        h = tiles[0].shape[0]
        sep = np.full((h, gap, 3), 255, np.uint8)
        rows.append(np.concatenate([x for t in tiles for x in (t, sep)][:-1], axis=1))
    sheet = np.concatenate([x for r in rows for x in (r, np.full((gap, r.shape[1], 3), 255, np.uint8))][:-1], axis=0)
    write_png(a.out, sheet)


if __name__ == "__main__":
    main()
