"""docs/hair_drape_before_after.png: long hair with hair.drape_on_body off and on.

One row per (garment kind, identity): T-shirt, hoodie, collared shirt, each on the same long-haired
identities (the quickstart with hair.styles = ["long"]); columns: front off | front on | 3/4 off |
3/4 on (the head facing the camera, then the camera swung round by --yaw). The camera is pulled
back (distance_cm) so the shoulders and chest are in frame, as scripts/garment_kinds_figure.py.

    python scripts/hair_drape_figure.py docs/hair_drape_before_after.png [--resolution 192] [--identities 2]
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

from datagen.display import write_png
from datagen.figures import beauty_tile, figure_manifest
from datagen.pipeline import Worker
from datagen.sampling import plan_sample
KINDS = ("tshirt", "hoodie", "collared_shirt")


def manifest(a, kind: str, yaw: float, drape: bool):
    fixed = [0.0, 0.0]
    return figure_manifest(a.identities, a.resolution,
                           camera={"resolution": [a.resolution] * 2, "distance_cm": list(a.distance),
                                   "yaw_deg": [yaw, yaw], "pitch_deg": [5.0, 5.0]},
                           head_pose={"yaw_deg": fixed, "pitch_deg": fixed, "roll_deg": fixed},
                           hair={"styles": ["long"], "drape_on_body": drape}, accessories={"enabled": False},
                           clothing={"kinds": {kind: 1.0}})


def render(m, n: int) -> list[np.ndarray]:
    w = Worker(m, tempfile.mkdtemp())
    out = []
    for i in range(n):
        out.append(beauty_tile(w.render(plan_sample(m, i), complete=False).passes))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--resolution", type=int, default=192)
    ap.add_argument("--identities", type=int, default=2)
    ap.add_argument("--distance", type=float, nargs=2, default=[130.0, 130.0])
    ap.add_argument("--yaw", type=float, default=40.0)
    ap.add_argument("--kinds", default=",".join(KINDS))
    a = ap.parse_args()
    gap = 6
    rows = []
    for kind in a.kinds.split(","):
        cols = [render(manifest(a, kind, yaw, drape), a.identities) for yaw in (0.0, a.yaw) for drape in (False, True)]
        for i in range(a.identities):
            tiles = [c[i] for c in cols]
            h = tiles[0].shape[0]
            sep = np.full((h, gap, 3), 255, np.uint8)
            rows.append(np.concatenate([x for t in tiles for x in (t, sep)][:-1], axis=1))
        print(f"{kind}: {a.identities} identities", flush=True)
    sheet = np.concatenate([x for r in rows for x in (r, np.full((gap, r.shape[1], 3), 255, np.uint8))][:-1], axis=0)
    write_png(a.out, sheet)
    print(f"wrote {a.out}: rows = kinds x identities; columns = front off | front on | {a.yaw:g} deg off | on")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
