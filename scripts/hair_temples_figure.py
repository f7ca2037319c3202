"""Scalp hair under the glasses' temples, before and after the press (docs/hair_temples_before_after.png).

Quickstart people (seed 2026, figure_manifest) with long hair and glasses on every identity, no
headwear, seen from the side and at three-quarters (camera yaw fixed, head yaw 0). Each column
pair is one person: the top row without the press (GeometryStage.hair_under_glasses skipped: hair
passes over or through the arm, as before issue 13), the bottom row with it (the arm rests on the
hair, pressed beneath). Prints, per tile, the glasses_frame pixels the segmentation shows. Usage:
    python scripts/hair_temples_figure.py OUT.png [--resolution 256] [--people 3]
"""

from __future__ import annotations

import tempfile
import time

import numpy as np

from datagen.accessories.names import GLASSES_FRAME_PART_ID
from datagen.display import contact_sheet, write_png
from datagen.figures import beauty_tile, figure_manifest, figure_parser, with_section
from datagen.pipeline import Worker
from datagen.sampling import plan_sample

VIEWS = {"side": 90.0, "three-quarter": 60.0}  # camera yaw: the ear (where the arm meets the hair) in the middle


def main() -> None:
    ap = figure_parser()
    a = ap.parse_args()
    q = figure_manifest(a.people, a.resolution, seed=a.seed, distance_cm=[60.0, 60.0],
                        accessories={"enabled": True, "glasses_probability": 1.0, "headwear_probability": 0.0,
                                     "face_mask_probability": 0.0},
                        head_pose={"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]})
    q = with_section(q, "hair", styles=["long"])
    top, bottom = [], []
    for i in range(a.people):
        for view, yaw in VIEWS.items():
            m = with_section(q, "camera", yaw_deg=[yaw, yaw], pitch_deg=[0.0, 0.0], roll_deg=[0.0, 0.0])
            for label, row in (("before", top), ("after", bottom)):
                w = Worker(m, tempfile.mkdtemp())
                if label == "before":
                    w.geometry.hair_under_glasses = lambda groom, accessories, mesh: groom
                spec = plan_sample(m, i)
                t0 = time.perf_counter()
                rs = w.render(spec, complete=False)
                g = w.geometry.identity(spec).groom
                frame = int((rs.passes["segmentation"] == GLASSES_FRAME_PART_ID).sum())
                print(f"person {i} {view} {label}: {time.perf_counter() - t0:.1f} s, hair {g.params.get('style')}, "
                      f"glasses_frame {frame} px, {g.params.get('under_glasses')}", flush=True)
                row.append(beauty_tile(rs.passes))
    write_png(a.out, contact_sheet(top + bottom, columns=len(top)))
    print(f"wrote {a.out}: top = before (no press), bottom = after; per person a side and a three-quarter view")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
