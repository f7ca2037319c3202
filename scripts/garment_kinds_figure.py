"""Garment kinds side by side (docs/garment_kinds.png): one row per kind (T-shirt, collared
shirt, hoodie, sweater), the same quickstart identities and samples in every row.

The quickstart (hair on, neural stage off, glasses off so the necklines show) with
clothing.kinds set to one kind per row; the camera is pulled back (distance_cm) so the shoulders
and chest are in frame, as scripts/body_contact_sheet.py does. Usage:
    python scripts/garment_kinds_figure.py OUT.png [--resolution 256] [--samples 3] [--distance 140 150]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from datagen.display import contact_sheet, meter_exposure, to_display, to_uint8, write_png
from datagen.manifest import load_manifest
from datagen.pipeline import Worker
from datagen.sampling import plan_sample

REPO = Path(__file__).resolve().parent.parent
KINDS = ("tshirt", "collared_shirt", "hoodie", "sweater")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--distance", type=float, nargs=2, default=[140.0, 150.0])
    ap.add_argument("--kinds", default=",".join(KINDS))
    a = ap.parse_args()
    q = load_manifest(REPO / "manifests" / "quickstart.toml")
    q = dataclasses.replace(
        q, job=dataclasses.replace(q.job, samples=a.samples), identity=dataclasses.replace(q.identity, count=a.samples),
        camera=dataclasses.replace(q.camera, resolution=[a.resolution] * 2, distance_cm=list(a.distance)),
        projection=dataclasses.replace(q.projection, enabled=False),
        accessories=dataclasses.replace(q.accessories, enabled=False))
    kinds = a.kinds.split(",")
    tiles = []
    for kind in kinds:
        m = dataclasses.replace(q, clothing=dataclasses.replace(q.clothing, kinds={kind: 1.0}))
        w = Worker(m, tempfile.mkdtemp())
        for i in range(a.samples):
            rs = w.render(plan_sample(m, i), complete=False)
            b = rs.passes["beauty"]
            tiles.append(to_uint8(to_display(b, meter_exposure(b, rs.passes["skin_mask"]))))
        print(f"{kind}: {a.samples} samples", flush=True)
    write_png(a.out, contact_sheet(tiles, columns=a.samples))
    print(f"wrote {a.out}: rows = {kinds}; {a.samples} quickstart samples at {a.resolution}², camera {a.distance} cm")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
