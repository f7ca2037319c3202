"""`datagen bench orientation --data DIR`: the strand-orientation map of a written dataset.

Prints what the render stage spent on the `hair_orientation` pass per sample (the stage's own
timing, from each shard's timings.json, beside the whole render stage) and, with --figure,
writes beauty | orientation (hue = angle over [0, pi): red horizontal, cyan vertical; value =
confidence; black off the strands) of the chosen samples, side by side, enlarged.
"""

from __future__ import annotations

import colorsys
import json
from pathlib import Path

import numpy as np


def add_parser(sub) -> None:
    p = sub.add_parser("orientation", help="hair_orientation layer: per-sample cost and a figure")
    p.add_argument("--data", required=True, help="a dataset written with the hair_orientation pass")
    p.add_argument("--samples", default="0", help="comma-separated sample indices for the figure")
    p.add_argument("--figure", help="write the PNG here")
    p.add_argument("--scale", type=int, default=2, help="integer enlargement of the figure")
    p.set_defaults(func=run)


def orientation_rgb(orientation: np.ndarray) -> np.ndarray:
    """(H, W, 2) angle/confidence -> (H, W, 3) uint8: hue = angle / pi, value = confidence."""
    a, c = orientation[..., 0], orientation[..., 1]
    hsv = np.stack([np.mod(a / np.pi, 1.0), np.ones_like(a), np.clip(c, 0, 1)], axis=-1).reshape(-1, 3)
    rgb = np.array([colorsys.hsv_to_rgb(*v) for v in hsv]).reshape(a.shape + (3,))
    return np.round(rgb * 255).astype(np.uint8)


def run(args) -> int:
    from ..display import meter_exposure, to_display, to_uint8, write_png
    from ..io.exr import read_exr

    root = Path(args.data)
    recs, costs, stage = {}, [], []
    for sdir in sorted((root / "shards").iterdir()):
        if not (sdir / "index.json").is_file():
            continue
        for r in json.loads((sdir / "index.json").read_text())["samples"]:
            recs[r["index"]] = (sdir, r)
        t = sdir / "timings.json"
        if t.is_file():
            for tt in json.loads(t.read_text()):  # [{index, stage/step name: seconds}]
                if "hair_orientation" in tt:
                    costs.append(float(tt["hair_orientation"]))
                    stage.append(sum(float(v) for k, v in tt.items() if k != "index" and isinstance(v, float)))
    if costs:
        print(f"hair_orientation pass: mean {np.mean(costs):.3f} s, max {np.max(costs):.3f} s over {len(costs)} "
              f"samples; mean sum of the sample's timed steps {np.mean(stage):.2f} s "
              f"({100 * np.mean(costs) / np.mean(stage):.1f} %)")
    rows = []
    for k in (int(x) for x in args.samples.split(",")):
        sdir, r = recs[k]
        layers, _ = read_exr(sdir / r["files"]["exr"]["path"])
        beauty = layers["beauty"]
        exposure = meter_exposure(beauty, layers.get("skin_mask"))
        left = to_uint8(to_display(beauty, exposure))
        o = layers["hair_orientation"]
        strand = o[..., 1] > 0
        print(f"sample {k}: {int(strand.sum())} strand pixels, confidence median {np.median(o[..., 1][strand]):.3f}"
              if strand.any() else f"sample {k}: no strand pixels")
        rows.append(np.concatenate([left, np.full((left.shape[0], 4, 3), 255, np.uint8), orientation_rgb(o)], axis=1))
    if args.figure:
        img = np.concatenate([np.concatenate([r, np.full((4, r.shape[1], 3), 255, np.uint8)]) for r in rows])[:-4]
        img = img.repeat(args.scale, axis=0).repeat(args.scale, axis=1)
        write_png(args.figure, img)
        print(f"wrote {args.figure}")
    return 0
