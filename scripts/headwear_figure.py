"""Headwear on quickstart samples (docs/headwear.png).

Renders the same samples of the quickstart (hair, body, garment, glasses as configured; neural
stage off) twice in one process: top row without headwear, bottom row with headwear on every
identity (accessories.headwear_probability = 1), even columns a beanie, odd columns a cap. Usage:
    python scripts/headwear_figure.py OUT.png [--resolution 256] [--samples 4] [--seed 2026]
"""

from __future__ import annotations

import tempfile
import time

import numpy as np

from datagen.accessories.names import HEADWEAR_PART_ID
from datagen.display import contact_sheet, write_png
from datagen.figures import beauty_tile, figure_manifest, figure_parser, with_section
from datagen.pipeline import Worker
from datagen.sampling import plan_sample


def main() -> None:
    ap = figure_parser(count_flag="--samples", count=4)
    a = ap.parse_args()
    q = figure_manifest(a.samples, a.resolution, seed=a.seed)
    top, bottom = [], []
    for i in range(a.samples):
        kind = "beanie" if i % 2 == 0 else "cap"
        on = with_section(q, "accessories", enabled=True, headwear_probability=1.0, headwear_kinds=[kind])
        for label, m, row in (("without", q, top), ("with", on, bottom)):
            w = Worker(m, tempfile.mkdtemp())
            spec = plan_sample(m, i)
            t0 = time.perf_counter()
            rs = w.render(spec, complete=False)
            ident = w.geometry.identity(spec)
            hat = getattr(ident.accessories, "headwear", None) if ident.accessories is not None else None
            seg = rs.passes["segmentation"]
            under = (ident.groom.params.get("under_headwear") if ident.groom is not None else None)
            print(f"{label} headwear, sample {i}: {time.perf_counter() - t0:.2f} s, head yaw {spec.head_euler_deg[0]:+.0f}, "
                  f"hair {ident.groom.params.get('style') if ident.groom is not None else '-'}, "
                  f"hat {hat.params.kind + ' ' + hat.params.colour if hat else '-'} "
                  f"({int((seg == HEADWEAR_PART_ID).sum())} px), strands {under}", flush=True)
            row.append(beauty_tile(rs.passes))
    write_png(a.out, contact_sheet(top + bottom, columns=a.samples))
    print(f"wrote {a.out}: top = without headwear, bottom = with (beanie, cap alternating); {a.samples} samples "
          f"at {a.resolution}²")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
