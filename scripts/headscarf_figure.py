"""Headscarves on figure identities (docs/headscarf.png).

Renders identities of the quickstart (hair, body, garment as configured; neural stage off, other
accessories off) wearing a headscarf (accessories.headwear_probability = 1, headwear_kinds =
["headscarf"]), each from the front, at three-quarter and from behind (camera yaw 0, 45, 180;
head pose straight; each row at the exposure metered on its first tile's skin); the first column is the same identity without the scarf. One row per
identity. Usage:
    python scripts/headscarf_figure.py OUT.png [--resolution 256] [--identities 4] [--seed 2026]
"""

from __future__ import annotations

import tempfile
import time

import numpy as np

from datagen.accessories.names import HEADWEAR_PART_ID
from datagen.display import contact_sheet, meter_exposure, to_display, to_uint8, write_png
from datagen.figures import figure_manifest, figure_parser, with_section
from datagen.pipeline import Worker
from datagen.sampling import plan_sample

VIEWS = (("front", 0.0), ("three-quarter", 45.0), ("back", 180.0))


def main() -> None:
    ap = figure_parser(count_flag="--identities", count=4)
    a = ap.parse_args()
    q = figure_manifest(a.identities, a.resolution, seed=a.seed)
    q = with_section(q, "head_pose", yaw_deg=[0.0, 0.0], pitch_deg=[0.0, 0.0], roll_deg=[0.0, 0.0])
    off = with_section(q, "accessories", enabled=True, glasses_probability=0.0, headwear_probability=0.0,
                       earring_probability=0.0, face_mask_probability=0.0)
    on = with_section(off, "accessories", headwear_probability=1.0, headwear_kinds=["headscarf"])
    tiles = []
    for i in range(a.identities):
        exposure = None  # the front view's without the scarf for the whole row (from behind little skin shows)
        for label, m, yaw in (("without", off, 0.0),) + tuple((v, on, y) for v, y in VIEWS):
            m = with_section(m, "camera", yaw_deg=[yaw, yaw], pitch_deg=[0.0, 0.0], roll_deg=[0.0, 0.0])
            w = Worker(m, tempfile.mkdtemp())
            spec = plan_sample(m, i)
            t0 = time.perf_counter()
            rs = w.render(spec, complete=False)
            ident = w.geometry.identity(spec)
            hat = getattr(ident.accessories, "headwear", None) if ident.accessories is not None else None
            seg = rs.passes["segmentation"]
            sc = hat.params.scarf if hat else None
            print(f"identity {i} {label}: {time.perf_counter() - t0:.2f} s, "
                  f"hair {ident.groom.params.get('style') if ident.groom is not None else '-'}, "
                  f"scarf {hat.params.colour + ' ' + sc['print'] + ' ' + sc['ink'] + ' ' + sc['fabric'] if hat else '-'} "
                  f"({int((seg == HEADWEAR_PART_ID).sum())} px)", flush=True)
            b = rs.passes["beauty"]
            exposure = exposure if exposure is not None else meter_exposure(b, rs.passes.get("skin_mask"))
            tiles.append(to_uint8(to_display(b, exposure)))
    write_png(a.out, contact_sheet(tiles, columns=1 + len(VIEWS)))
    print(f"wrote {a.out}: rows = identities; columns = without, then with a headscarf from the front, at "
          f"three-quarter and from behind; {a.resolution}²")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
