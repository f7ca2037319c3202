"""Jackets over the T-shirt (docs/jacket.png): the top row the T-shirt each identity draws, the
bottom row the same identities and samples with clothing.kinds = {jacket = 1} (the same T-shirt
under an open bomber or blazer), and a third row the bottom row's chest, cropped and enlarged 2x.

The quickstart (hair on, neural stage off, glasses off so the collars show) with its identity
count raised so the picked identities exist; the camera pulled back (distance_cm) so shoulders
and chest are in frame, as scripts/garment_kinds_figure.py does. Usage:
    python scripts/jacket_figure.py OUT.png [--resolution 256] [--identities 0 1 5 7] [--distance 140 150]
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

from datagen.display import contact_sheet, write_png
from datagen.figures import beauty_tile, figure_manifest, with_section
from datagen.pipeline import Worker
from datagen.sampling import plan_sample


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--resolution", type=int, default=256)
    ap.add_argument("--identities", type=int, nargs="+", default=[0, 1, 5, 7])
    ap.add_argument("--distance", type=float, nargs=2, default=[140.0, 150.0])
    a = ap.parse_args()
    n = max(a.identities) + 1
    q = figure_manifest(n, a.resolution, distance_cm=a.distance, accessories={"enabled": False})
    index = {plan_sample(q, i).identity_index: i for i in range(n)}  # a sample of each identity
    rows = []
    for kind in ("tshirt", "jacket"):
        m = with_section(q, "clothing", kinds={kind: 1.0})
        w = Worker(m, tempfile.mkdtemp())
        tiles = []
        for ident in a.identities:
            spec = plan_sample(m, index[ident])
            tiles.append(beauty_tile(w.render(spec, complete=False).passes))
            style = w.geometry.identity(spec).body.style
            print(f"{kind} identity {ident}: {style.to_dict() if style else 'tshirt'}", flush=True)
        rows.append(tiles)
    r = a.resolution
    crops = [np.repeat(np.repeat(t[r // 2:, r // 4:3 * r // 4], 2, 0), 2, 1) for t in rows[1]]  # the chest, 2x
    crops = [c[:r, :r] for c in crops]
    write_png(a.out, contact_sheet(rows[0] + rows[1] + crops, columns=len(a.identities)))
    print(f"wrote {a.out}: identities {a.identities}, rows tshirt / jacket / jacket chest 2x, {r}², camera {a.distance} cm")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
