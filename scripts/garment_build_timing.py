"""Per-identity build cost of each garment kind (make_body timed alone: torso, garment, trims,
tiles), quickstart seed, identities 0..N-1. Usage:
    python scripts/garment_build_timing.py [--kinds tshirt,jacket] [--identities 4]
"""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from datagen.body.assets import make_body
from datagen.body.torso import neck_loop_ids
from datagen.facemodel import FaceModel
from datagen.manifest import load_manifest
from datagen.sampling import plan_sample

REPO = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kinds", default="tshirt,collared_shirt,hoodie,sweater,jacket")
    ap.add_argument("--identities", type=int, default=4)
    a = ap.parse_args()
    q = load_manifest(REPO / "manifests" / "quickstart.toml")
    n = a.identities
    q = dataclasses.replace(q, identity=dataclasses.replace(q.identity, count=n),
                            job=dataclasses.replace(q.job, samples=n))
    fm = FaceModel(None)  # the configured model (DATAGEN_FACE_MODEL or the default places)
    ids = neck_loop_ids(fm.topology, fm.neutral)
    for kind in a.kinds.split(","):
        m = dataclasses.replace(q, clothing=dataclasses.replace(q.clothing, kinds={kind: 1.0}))
        for i in range(n):
            spec = plan_sample(m, i)
            mesh = fm.identity_mesh(spec.identity)
            t = time.perf_counter()
            b = make_body(m, spec.identity_index, mesh, fm.topology, loop_ids=ids)
            ms = 1000 * (time.perf_counter() - t)
            sub = b.style.jacket_style if b.style is not None and b.style.kind == "jacket" else ""
            trims = ", ".join(f"{t.name} {len(t.faces)} tris" for t in b.trims)
            print(f"{kind} {sub} identity {spec.identity_index}: {ms:.0f} ms  {trims}", flush=True)


if __name__ == "__main__":
    main()
