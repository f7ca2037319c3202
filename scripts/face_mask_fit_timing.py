"""Per-sample cost of fitting a face mask (sheet and ear loops) to the neutral ICT head: warm calls.

    python scripts/face_mask_fit_timing.py [--calls 4]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from datagen.accessories.face_mask import FaceMaskParams, fit_face_mask
from datagen.facemodel import PART_ID, FaceModel


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--calls", type=int, default=4)
    a = ap.parse_args()
    fm = FaceModel(None)
    topo = fm.topology
    tris = topo.triangles[np.isin(topo.tri_part, [PART_ID["face"], PART_ID["head_neck"]])]
    pts = fm.evaluate(np.zeros(fm.n_identity), np.zeros(fm.n_expression))
    params = FaceMaskParams(kind="surgical", colour="white", rgb=(0.7, 0.7, 0.7), print="none")
    times = []
    for _ in range(a.calls):
        t0 = time.perf_counter()
        fit_face_mask(params, pts, topo.landmarks68, np.unique(tris), tris)
        times.append(time.perf_counter() - t0)
    print(f"first call {times[0] * 1000:.0f} ms, warm {', '.join(f'{t * 1000:.0f}' for t in times[1:])} ms")


if __name__ == "__main__":
    main()
