"""Scalp hair against the glasses' temples, before and after the press, and the press's cost.

Quickstart people (seed 2026, figure_manifest) with long hair and glasses on every identity. Per
identity: samples of the drawn B-splines (16 per span) inside an arm's tube and over it (within its
width across the head, outside its centre line, within 3 cm), counted where the arm clears the skin
by 2 mm; before = the identity's groom without the press, after = the identity's groom; and the
time of `press_under_temples` alone on the unpressed groom. `--quickstart-sample N`: instead, the
identity of the quickstart's own sample N (manifests/quickstart.toml as it is: sample 4 is its
identity with sunglasses and long hair). Usage:
    python scripts/hair_temples_measure.py [--people 3] [--quickstart-sample 4]
"""

from __future__ import annotations

import argparse
import tempfile
import time

from datagen.accessories.temple_press import arm_hits, press_under_temples
from datagen.figures import QUICKSTART, figure_manifest, with_section
from datagen.groom.groom import HeadCollider, _skin_triangles
from datagen.manifest import load_manifest
from datagen.pipeline import Worker
from datagen.sampling import plan_sample


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--people", type=int, default=3)
    ap.add_argument("--quickstart-sample", type=int, default=None)
    a = ap.parse_args()
    if a.quickstart_sample is not None:
        m, samples = load_manifest(QUICKSTART), [a.quickstart_sample]
    else:
        m = figure_manifest(a.people, 128, accessories={"enabled": True, "glasses_probability": 1.0,
                                                         "headwear_probability": 0.0, "face_mask_probability": 0.0})
        m, samples = with_section(m, "hair", styles=["long"]), range(a.people)
    w = Worker(m, tempfile.mkdtemp())
    tri = _skin_triangles(w.model.topology)
    for i in samples:
        spec = plan_sample(m, i)
        ident = w.geometry.identity(spec)
        before = w.geometry.groom(spec, ident.mesh, None, ident.body)
        t0 = time.perf_counter()
        press_under_temples(before, ident.accessories.glasses, ident.mesh, tri)
        dt = time.perf_counter() - t0
        col = HeadCollider(ident.mesh, tri)
        print(f"sample {i}'s identity: {before.points.shape[0]} strands x {before.points.shape[1]}, "
              f"inside/over the arms before {arm_hits(before.points, ident.accessories.glasses, col)}, "
              f"after {arm_hits(ident.groom.points, ident.accessories.glasses, col)}, "
              f"{ident.groom.params.get('under_glasses')}, press {dt:.2f} s", flush=True)


if __name__ == "__main__":
    main()
