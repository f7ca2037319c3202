"""Before/after contact sheet of the body, garment and glasses (docs/body_before_after.png).

Renders the same samples of the quickstart (hair on, neural stage off) twice in one process:
top row with [body], [clothing] and [accessories] off (what datagen rendered before them), bottom
row with them on; the camera is pulled back (distance_cm) so the shoulders are in frame, and
glasses are drawn for half the identities so they show. Usage:
    python scripts/body_contact_sheet.py OUT.png [--resolution 192] [--samples 4] [--distance 105 120]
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--resolution", type=int, default=192)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--distance", type=float, nargs=2, default=[105.0, 120.0])
    a = ap.parse_args()
    q = load_manifest(REPO / "manifests" / "quickstart.toml")
    q = dataclasses.replace(
        q, job=dataclasses.replace(q.job, samples=a.samples), identity=dataclasses.replace(q.identity, count=a.samples),
        camera=dataclasses.replace(q.camera, resolution=[a.resolution] * 2, distance_cm=list(a.distance)),
        projection=dataclasses.replace(q.projection, enabled=False),
        accessories=dataclasses.replace(q.accessories, glasses_probability=0.5))
    off = dataclasses.replace(q, body=dataclasses.replace(q.body, enabled=False),
                              clothing=dataclasses.replace(q.clothing, enabled=False),
                              accessories=dataclasses.replace(q.accessories, enabled=False))
    rows = []
    for m in (off, q):
        w = Worker(m, tempfile.mkdtemp())
        for i in range(a.samples):
            rs = w.render(plan_sample(m, i), complete=False)
            b = rs.passes["beauty"]
            rows.append(to_uint8(to_display(b, meter_exposure(b, rs.passes["skin_mask"]))))
    write_png(a.out, contact_sheet(rows, columns=a.samples))
    print(f"wrote {a.out}: top = before (no body), bottom = with body, garment, glasses; "
          f"{a.samples} samples at {a.resolution}², camera {a.distance} cm")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
