"""Before/after contact sheet of the body, garment and glasses (docs/body_before_after.png).

Renders the same samples of the quickstart (hair on, neural stage off) twice in one process:
top row with [body], [clothing] and [accessories] off (what datagen rendered before them), bottom
row with them on; the camera is pulled back (distance_cm) so the shoulders are in frame, and
glasses are drawn for half the identities so they show. Usage:
    python scripts/body_contact_sheet.py OUT.png [--resolution 192] [--samples 4] [--distance 105 120]
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

from datagen.display import contact_sheet, write_png
from datagen.figures import beauty_tile, figure_manifest
from datagen.pipeline import Worker
from datagen.sampling import plan_sample


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--resolution", type=int, default=192)
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--distance", type=float, nargs=2, default=[105.0, 120.0])
    a = ap.parse_args()
    q = figure_manifest(a.samples, a.resolution, distance_cm=a.distance, accessories={"glasses_probability": 0.5})
    off = figure_manifest(a.samples, a.resolution, distance_cm=a.distance, body={"enabled": False},
                          clothing={"enabled": False}, accessories={"glasses_probability": 0.5, "enabled": False})
    rows = []
    for m in (off, q):
        w = Worker(m, tempfile.mkdtemp())
        for i in range(a.samples):
            rows.append(beauty_tile(w.render(plan_sample(m, i), complete=False).passes))
    write_png(a.out, contact_sheet(rows, columns=a.samples))
    print(f"wrote {a.out}: top = before (no body), bottom = with body, garment, glasses; "
          f"{a.samples} samples at {a.resolution}², camera {a.distance} cm")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
