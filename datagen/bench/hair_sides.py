"""`datagen bench hair-sides --data A [--data B ...]`: the long hair beside the face in written
datasets (issue 13: grey/white streaks where the background shows between dark strands).

Per sample with a side hair band (datagen.bench.hair.side_hair_band): the share of the band's pixel
centres that see the background (`background_through`), the band's mean coverage (`alpha`, where
the dataset has it) and the share of band pixels brighter than --threshold in display luminance
(the contact sheet's exposure, metered on the light falling on the skin). With --figure, the chosen
samples of every dataset, one row per dataset (the first on top), enlarged.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def add_parser(sub) -> None:
    p = sub.add_parser("hair-sides", help="background through and bright pixels in the side hair band")
    p.add_argument("--data", action="append", required=True, help="a written dataset (repeat to compare)")
    p.add_argument("--samples", default="", help="comma-separated sample indices (default: all with a band)")
    p.add_argument("--threshold", type=float, default=0.45, help="display luminance counted as bright")
    p.add_argument("--figure", help="write a PNG of the samples, one row per dataset")
    p.add_argument("--scale", type=int, default=2, help="integer enlargement of the figure")
    p.set_defaults(func=run)


def _samples(root: Path) -> dict:
    out = {}
    for sdir in sorted((root / "shards").iterdir()):
        if (sdir / "index.json").is_file():
            for r in json.loads((sdir / "index.json").read_text())["samples"]:
                if r.get("status") == "ok" and "exr" in r.get("files", {}):
                    out[r["index"]] = sdir / r["files"]["exr"]["path"]
    return out


def sample_figures(layers: dict, threshold: float) -> tuple[dict, np.ndarray]:
    from ..colour import REC709_LUMA
    from ..display import meter_light_exposure, to_display, to_uint8
    from .hair import background_through, bright_share, side_hair_band

    seg = layers["segmentation"]
    band = side_hair_band(seg)
    e = meter_light_exposure(layers["beauty"], layers.get("skin_mask"), layers.get("albedo"))
    disp = to_display(layers["beauty"], e)
    frac, n = background_through(seg, band)
    rec = {"band_px": n, "background_through": frac, "bright": bright_share(disp @ REC709_LUMA, band, threshold)}
    if "alpha" in layers and n:
        rec["alpha"] = float(np.asarray(layers["alpha"])[band].mean())
    return rec, to_uint8(disp)


def run(args) -> int:
    from ..display import contact_sheet, write_png
    from ..io.exr import read_exr

    wanted = [int(x) for x in args.samples.split(",") if x]
    rows, table = [], {}
    for d in args.data:
        recs = _samples(Path(d))
        tiles, per = [], {}
        for k in wanted or sorted(recs):
            layers, _ = read_exr(recs[k])
            rec, img = sample_figures(layers, args.threshold)
            if not wanted and rec["band_px"] == 0:
                continue
            per[k] = rec
            tiles.append(np.kron(img, np.ones((args.scale, args.scale, 1), np.uint8)))
            print(f"{d} sample {k}: band {rec['band_px']} px, background through {rec['background_through']:.3f}, "
                  f"bright (> {args.threshold}) {rec['bright']:.3f}"
                  + (f", alpha {rec['alpha']:.3f}" if "alpha" in rec else ""), flush=True)
        if per:
            mean = {key: float(np.mean([r[key] for r in per.values()])) for key in ("background_through", "bright")}
            print(f"{d}: mean over {len(per)} samples: background through {mean['background_through']:.3f}, "
                  f"bright {mean['bright']:.3f}")
        table[d] = per
        rows.append(tiles)
    if args.figure and rows and all(rows):
        n = min(len(r) for r in rows)
        write_png(args.figure, contact_sheet([t for r in rows for t in r[:n]], columns=n))
    return 0
