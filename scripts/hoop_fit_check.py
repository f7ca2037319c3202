"""Hoop fit on random ICT heads: the swing each ear's hoop needed and the pair's fit time.

    python scripts/hoop_fit_check.py [--heads 6] [--radii 0.6 1.5]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from datagen.accessories.earrings import (MAX_SWING_DEG, SWING_STEP_DEG, EarringParams, SkinDistance, find_lobes,
                                          fit_earrings, piercing, _through_lobe_shortfall)
from datagen.facemodel import PART_ID, FaceModel
from datagen.landmarks import vertex_normals


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--heads", type=int, default=6)
    ap.add_argument("--radii", type=float, nargs="+", default=[0.6, 1.5])
    a = ap.parse_args()
    fm = FaceModel(None)  # the default search (datagen.facemodel.locate_face_model)
    tris = fm.topology.triangles[np.isin(fm.topology.tri_part, [PART_ID["face"], PART_ID["head_neck"]])]
    for seed in range(a.heads):
        rng = np.random.default_rng(seed)
        pts = fm.evaluate(rng.normal(0.0, 1.0, fm.n_identity) * 0.8, np.zeros(fm.n_expression))
        nr = vertex_normals(pts, tris)
        lobes, dist = find_lobes(pts, nr, np.unique(tris)), SkinDistance(pts, tris)
        for r in a.radii:
            p = EarringParams(kind="hoop", metal="Au", roughness=0.1, stud_radius_cm=0.2, hoop_radius_cm=r,
                              wire_radius_cm=0.07)
            t0 = time.perf_counter()
            fit_earrings(p, pts, nr, tris)
            dt = time.perf_counter() - t0
            swings = []
            for lobe in lobes:
                top = piercing(lobe, dist)
                s = next((float(s) for s in np.arange(0.0, MAX_SWING_DEG + 1e-9, SWING_STEP_DEG)
                          if _through_lobe_shortfall(p, lobe, top, float(s), dist) <= 0.0), None)
                swings.append("none clears" if s is None else f"{s:.0f} deg")
            print(f"head {seed} hoop {r} cm: swing {swings}, fit {dt * 1000:.0f} ms", flush=True)


if __name__ == "__main__":
    main()
