"""Age spots and greying (docs/ageing_before_after.png): the same quickstart identities with
identity.ageing off (top row) and on (middle row), and the middle row's face enlarged 2x (bottom).

The quickstart (neural stage off, glasses off so the face shows) with its identity count raised
so the picked identities exist, one sample of each. Usage:
    python scripts/ageing_figure.py OUT.png [--resolution 320] [--identities 19 28 10 12 5]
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
    ap.add_argument("--resolution", type=int, default=320)
    ap.add_argument("--identities", type=int, nargs="+", default=[19, 28, 10, 12, 5])
    ap.add_argument("--distance", type=float, nargs=2, default=[60.0, 62.0])
    a = ap.parse_args()
    n = max(a.identities) + 1
    q = figure_manifest(n, a.resolution, distance_cm=a.distance, accessories={"enabled": False})
    rows = []
    for on in (False, True):
        m = with_section(q, "identity", ageing=with_section(q.identity, "ageing", enabled=on).ageing)
        w = Worker(m, tempfile.mkdtemp())
        tiles = []
        for ident in a.identities:
            spec = plan_sample(m, ident)
            tiles.append(beauty_tile(w.render(spec, complete=False).passes))
            g = w.geometry.identity(spec).groom
            print(f"ageing {'on ' if on else 'off'} identity {ident}: {spec.ageing}, hair "
                  f"{g.params.get('colour') if g is not None else '-'}", flush=True)
        rows.append(tiles)
    r = a.resolution
    crops = [np.repeat(np.repeat(t[r // 4:3 * r // 4, r // 4:3 * r // 4], 2, 0), 2, 1) for t in rows[1]]
    write_png(a.out, contact_sheet(rows[0] + rows[1] + crops, columns=len(a.identities)))
    print(f"wrote {a.out}: identities {a.identities}, rows ageing off / on / on, face 2x; {r}², camera {a.distance} cm")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
