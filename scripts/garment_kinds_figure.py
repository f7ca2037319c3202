"""Garment kinds side by side (docs/garment_kinds.png): one row per kind (T-shirt, collared
shirt, hoodie, sweater), the same quickstart identities and samples in every row.

The quickstart (hair on, neural stage off, glasses off so the necklines show) with
clothing.kinds set to one kind per row; the camera is pulled back (distance_cm) so the shoulders
and chest are in frame, as scripts/body_contact_sheet.py does. Usage:
    python scripts/garment_kinds_figure.py OUT.png [--resolution 256] [--samples 3] [--distance 140 150]
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

from datagen.display import contact_sheet, write_png
from datagen.figures import beauty_tile, figure_manifest, with_section
from datagen.pipeline import Worker
from datagen.sampling import plan_sample

KINDS = ("tshirt", "collared_shirt", "hoodie", "sweater")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--distance", type=float, nargs=2, default=[140.0, 150.0])
    ap.add_argument("--kinds", default=",".join(KINDS))
    a = ap.parse_args()
    q = figure_manifest(a.samples, a.resolution, distance_cm=a.distance, accessories={"enabled": False})
    kinds = a.kinds.split(",")
    tiles = []
    for kind in kinds:
        m = with_section(q, "clothing", kinds={kind: 1.0})
        w = Worker(m, tempfile.mkdtemp())
        for i in range(a.samples):
            tiles.append(beauty_tile(w.render(plan_sample(m, i), complete=False).passes))
        print(f"{kind}: {a.samples} samples", flush=True)
    write_png(a.out, contact_sheet(tiles, columns=a.samples))
    print(f"wrote {a.out}: rows = {kinds}; {a.samples} quickstart samples at {a.resolution}², camera {a.distance} cm")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
