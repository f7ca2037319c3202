"""What hair.drape_on_body costs per identity and what it does: the groom's build time with the
drape off and on, and the share of the hair's B-spline points inside the posed torso / garment /
trims over a quickstart-like set of samples (each sample's own head pose), off and on.

    python scripts/hair_drape_cost.py [--manifest manifests/quickstart.toml] [--samples 8] [--long]

--long: every identity with long hair (hair.styles = ["long"]), as the figure. Prints one JSON
line per identity and a summary (means over samples; the worst sample's share too).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time

import numpy as np

from datagen.manifest import load_manifest
from datagen.pipeline import Worker
from datagen.sampling import plan_sample


def inside_share(ident, spec) -> float:
    from datagen.groom.drape import posed_penetration
    from datagen.groom.groom import _bspline_basis, pose_groom

    g = ident.groom
    k = g.points.shape[1]
    if not len(g.points):
        return 0.0
    curve = np.einsum("mk,nkc->nmc", _bspline_basis(k, np.linspace(0, 1, 4 * (k - 3) + 1)), g.points.astype(np.float64))
    world = pose_groom(dataclasses.replace(g, points=curve.astype(np.float32)), spec.head_rotation, spec.head_translation)
    return float(np.mean(posed_penetration(world, ident.body, spec) < 0))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--manifest", default="manifests/quickstart.toml")
    ap.add_argument("--samples", type=int, default=8)
    ap.add_argument("--long", action="store_true")
    a = ap.parse_args()
    q = load_manifest(a.manifest)
    q = dataclasses.replace(q, job=dataclasses.replace(q.job, samples=a.samples))
    if a.long:
        q = dataclasses.replace(q, hair=dataclasses.replace(q.hair, styles=["long"]))
    rows = {}
    for on in (False, True):
        m = dataclasses.replace(q, hair=dataclasses.replace(q.hair, drape_on_body=on))
        w = Worker(m, tempfile.mkdtemp())
        for i in range(m.job.samples):
            spec = plan_sample(m, i)
            ident = w.geometry.identity(spec)
            r = rows.setdefault(spec.identity_index, {"identity": spec.identity_index, "off": [], "on": []})
            if (on and "groom_s_on" not in r) or (not on and "groom_s_off" not in r):
                mesh, facial = ident.mesh, w.geometry.facial_params(spec)
                t0 = time.perf_counter()
                w.geometry.groom(spec, mesh, facial, ident.body)
                r["groom_s_on" if on else "groom_s_off"] = time.perf_counter() - t0
                r["style"] = ident.groom.params["style"]
                r["length_cm"] = round(ident.groom.params["length_cm"], 1)
                r["kind"] = ident.body.style.kind if ident.body.style else "tshirt"
            r["on" if on else "off"].append(inside_share(ident, spec))
    for r in rows.values():
        out = {**r, "off": round(float(np.mean(r["off"])), 4), "on": round(float(np.mean(r["on"])), 4),
               "on_worst": round(float(np.max(r["on"])), 4),
               "groom_s_off": round(r["groom_s_off"], 2), "groom_s_on": round(r["groom_s_on"], 2)}
        print(json.dumps(out))
    off = np.concatenate([r["off"] for r in rows.values()])
    on = np.concatenate([r["on"] for r in rows.values()])
    print(json.dumps({"samples": int(len(off)), "inside_off": round(float(off.mean()), 4),
                      "inside_on": round(float(on.mean()), 4), "inside_on_worst_sample": round(float(on.max()), 4)}))


if __name__ == "__main__":
    main()
