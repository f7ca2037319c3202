"""Face masks on quickstart samples (docs/face_mask.png).

Renders the same samples of the quickstart (hair, body, garment, glasses as configured; neural
stage off) twice in one process: top row without masks, bottom row with a mask on every identity
(accessories.face_mask_probability = 1, kinds from accessories.mask_kinds). `--yaw Y` turns
the heads to +-Y degrees (alternately), `--masked-only` renders the bottom row alone (the ear
loops: docs/face_mask_loops_before_after.png puts two of those side by side). Usage:
    python scripts/face_mask_figure.py OUT.png [--resolution 256] [--samples 4] [--seed 2026]
        [--yaw 65] [--masked-only]
"""

from __future__ import annotations

import tempfile
import time

import numpy as np

from datagen.display import contact_sheet, write_png
from datagen.figures import beauty_tile, figure_manifest, figure_parser, with_section
from datagen.pipeline import Worker
from datagen.sampling import plan_sample


def main() -> None:
    ap = figure_parser(count_flag="--samples", count=4)
    ap.add_argument("--yaw", type=float, default=None)
    ap.add_argument("--masked-only", action="store_true")
    a = ap.parse_args()
    q = figure_manifest(a.samples, a.resolution, seed=a.seed)
    on = with_section(q, "accessories", enabled=True, face_mask_probability=1.0)
    rows = []
    for label, base in ((("with", on),) if a.masked_only else (("without", q), ("with", on))):
        for i in range(a.samples):
            m = base
            if a.yaw is not None:
                yaw = a.yaw if i % 2 == 0 else -a.yaw
                m = with_section(base, "head_pose", yaw_deg=[yaw - 3.0, yaw + 3.0])
            w = Worker(m, tempfile.mkdtemp()) if i == 0 or a.yaw is not None else w
            spec = plan_sample(m, i)
            t0 = time.perf_counter()
            rs = w.render(spec, complete=False)
            acc = w.geometry.identity(spec).accessories
            mask = getattr(acc, "face_mask", None) if acc is not None else None
            print(f"{label} mask, sample {i}: {time.perf_counter() - t0:.2f} s, head yaw {spec.head_euler_deg[0]:+.0f}, expression {spec.expression_preset}, "
                  f"mask {mask.params.kind + ' ' + mask.params.colour if mask else '-'}", flush=True)
            rows.append(beauty_tile(rs.passes))
    write_png(a.out, contact_sheet(rows, columns=a.samples))
    print(f"wrote {a.out}: top = without masks, bottom = with; {a.samples} samples at {a.resolution}²")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
