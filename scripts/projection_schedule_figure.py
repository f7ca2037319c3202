"""Held-out renders projected by the bundled prior: kept pixels | 20 steps today (constant lr 0.1) |
20 steps with the budget schedule (cosine lr 0.5, Adam β1 0.5) | 200 steps today | the render.

    python scripts/projection_schedule_figure.py DATA docs/projection_schedule.png [--samples 3]

DATA: a dataset of manifests/prior_training.toml (its 'test' split: identities the prior never saw).
Each panel's caption is its energy over the 200-step energy (fallback distance on the kept pixels)."""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np
import torch
from PIL import Image, ImageDraw

from datagen.bench.project import load_heldout
from datagen.neural.basis import SeededBasis
from datagen.neural.checkpoints import open_generator
from datagen.neural.energies import FallbackDistance
from datagen.neural.prior import BUNDLED_PRIOR
from datagen.neural.project import ProjectionOptions, project

TODAY = ProjectionOptions(iterations=20, energy="fallback", anchor=False)
BUDGET = replace(TODAY, lr=0.5, lr_schedule="cosine", adam_beta1=0.5)
SCALE = 3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("data")
    ap.add_argument("out")
    ap.add_argument("--samples", type=int, default=3)
    a = ap.parse_args()
    torch.set_num_threads(1)
    G = open_generator(BUNDLED_PRIOR)
    G.eval()
    R = G.img_resolution
    rows = []
    for s in load_heldout(a.data, "test", R, a.samples):
        t = torch.from_numpy(s["truth"]).permute(2, 0, 1)[None]
        k = torch.from_numpy(s["keep"])[None, None]
        v = torch.from_numpy(s["valid"])[None, None]
        target, m = (t * k) * 2 - 1, (k & v.bool()).float()
        b = SeededBasis(G, 64, seed=1000 + int(s["identity"] or 0), psi=0.7, segments_per_layer=64)
        res = [project(G, target, k.float(), b, o, valid=v.float(), noise_seed=int(s["index"]))
               for o in (TODAY, BUDGET, replace(TODAY, iterations=200))]
        e = [float(FallbackDistance()(target, r.images, m).sum()) for r in res]
        panels = [(t * k, "kept")] + [(((r.images.clamp(-1, 1) + 1) / 2), f"{n} {x / e[2]:.2f}")
                                      for r, n, x in zip(res, ("20 today", "20 cosine", "200 today"), e)]
        panels.append((t, f"render #{s['index']}"))
        rows.append(panels)
    W = R * SCALE
    sheet = Image.new("RGB", (W * 5, (W + 14) * len(rows)), "white")
    d = ImageDraw.Draw(sheet)
    for i, panels in enumerate(rows):
        for j, (img, cap) in enumerate(panels):
            arr = (img[0].permute(1, 2, 0).numpy().clip(0, 1) * 255).round().astype(np.uint8)
            sheet.paste(Image.fromarray(arr).resize((W, W), Image.NEAREST), (j * W, i * (W + 14) + 14))
            d.text((j * W + 3, i * (W + 14) + 1), cap, fill="black")
    sheet.save(a.out)
    print(a.out)


if __name__ == "__main__":
    main()
