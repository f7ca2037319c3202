"""Earrings on quickstart samples turned to show an ear (docs/earrings.png).

Renders quickstart samples (hair, body, garment, glasses as configured; neural stage off) with
earrings on every identity (accessories.earring_probability = 1), the head turned by
--yaw (alternately to either side, so either ear faces the camera), even columns studs, odd
columns hoops. Top row: the sample; bottom row: the ear's region (a quarter of the image around
the earring's pixels, or the image centre when hair hides it) enlarged 4x. Usage:
    python scripts/earrings_figure.py OUT.png [--resolution 256] [--samples 4] [--seed 2026] [--yaw 70]
"""

from __future__ import annotations

import tempfile
import time

import numpy as np

from datagen.accessories.names import EARRINGS_PART_ID
from datagen.display import contact_sheet, write_png
from datagen.figures import beauty_tile, figure_manifest, figure_parser, with_section
from datagen.pipeline import Worker
from datagen.sampling import plan_sample


def main() -> None:
    ap = figure_parser(count_flag="--samples", count=4)
    ap.add_argument("--yaw", type=float, default=70.0)
    a = ap.parse_args()
    q = figure_manifest(a.samples, a.resolution, seed=a.seed)
    tops, crops = [], []
    for i in range(a.samples):
        yaw = a.yaw if i % 2 == 0 else -a.yaw
        m = with_section(with_section(q, "head_pose", yaw_deg=[yaw - 5.0, yaw + 5.0]), "accessories",
                         enabled=True, earring_probability=1.0, earring_kinds=["stud"] if i % 2 == 0 else ["hoop"])
        w = Worker(m, tempfile.mkdtemp())
        spec = plan_sample(m, i)
        t0 = time.perf_counter()
        rs = w.render(spec, complete=False)
        e = w.geometry.identity(spec).accessories.earrings
        on = rs.passes["segmentation"] == EARRINGS_PART_ID
        print(f"sample {i}: {time.perf_counter() - t0:.2f} s, head yaw {spec.head_euler_deg[0]:+.0f}, "
              f"{e.params.kind} {e.params.metal} ({int(on.sum())} earring pixels)", flush=True)
        img = beauty_tile(rs.passes)
        tops.append(img)
        h = a.resolution // 8
        ys, xs = np.nonzero(on)
        cy, cx = (int(ys.mean()), int(xs.mean())) if len(ys) else (a.resolution // 2, a.resolution // 2)
        cy, cx = int(np.clip(cy, h, a.resolution - h)), int(np.clip(cx, h, a.resolution - h))
        crops.append(np.repeat(np.repeat(img[cy - h:cy + h, cx - h:cx + h], 4, 0), 4, 1))
    write_png(a.out, contact_sheet(tops + crops, columns=a.samples))
    print(f"wrote {a.out}: top = samples, bottom = the ear enlarged 4x; {a.samples} samples at {a.resolution}²")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
