"""The backplate through the lens (docs/backplate_defocus.png): the same quickstart people in
front of the same procedural room plate, seen through a pinhole (top row) and through a thin
lens at f/2 focused on the face (bottom row: the plate blurred as a wall
background.plate_behind_subject_cm behind the head would be).

Plates: `datagen backgrounds plates DIR`. Usage:
    python scripts/backplate_defocus_figure.py PLATES_DIR OUT.png [--resolution 256] [--samples 3]
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

from datagen.display import contact_sheet, write_png
from datagen.figures import beauty_tile, figure_manifest, with_section
from datagen.manifest import parse_manifest
from datagen.pipeline import Worker
from datagen.sampling import plan_sample


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("plates")
    ap.add_argument("out")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--samples", type=int, default=3)
    ap.add_argument("--f-stop", type=float, default=2.0)
    a = ap.parse_args()
    q = figure_manifest(a.samples, a.resolution, accessories={"enabled": False})
    q = with_section(q, "background", kinds={"backplate": 1.0}, backplate_dir=a.plates)
    rows = []
    for f_stop in ([], [a.f_stop, a.f_stop]):
        m = with_section(q, "camera", lens=with_section(q.camera, "lens", f_stop=f_stop).lens)
        m = parse_manifest(m.to_dict())  # the cross-field checks, as a job file gets them
        w = Worker(m, tempfile.mkdtemp())
        tiles = []
        for i in range(a.samples):
            rs = w.render(plan_sample(m, i), complete=False)
            tiles.append(beauty_tile(rs.passes))
            print(f"f_stop {f_stop or 'pinhole'} sample {i}: defocus "
                  f"{rs.extra_records.get('backplate_defocus_px', 0.0):.2f} px", flush=True)
        rows.append(tiles)
    write_png(a.out, contact_sheet(rows[0] + rows[1], columns=a.samples))
    print(f"wrote {a.out}: rows pinhole / f/{a.f_stop}; {a.resolution}²")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
