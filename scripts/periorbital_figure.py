"""Periorbital darkening, off | on: docs/periorbital_before_after.png.

Renders quickstart sample 0's identity (its shape, camera and light; glasses and the neural stage
off) at 256² with the middle skin of Fitzpatrick types I, III, V and VI, each with
`appearance.periorbital` 0 and 1, and tiles the eye region of each pair (off left, on right), 3x.
It prints each type's under-eye change on the albedo map (texels of region weight > 0.7, CIE
L*a*b*). Usage:
    python scripts/periorbital_figure.py OUT.png
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "scripts"))
from skin_tone_figure import TYPES, lab, type_middles  # noqa: E402

SHOWN = (0, 2, 4, 5)  # types I, III, V, VI
ZOOM = 3


def texture_figures(atlas_resolution: int = 128) -> list[str]:
    from datagen import appearance as A
    from datagen.facemodel import FaceModel, locate_face_model

    fm = FaceModel(locate_face_model())
    atlas = A.UVAtlas(fm.topology, fm.neutral, atlas_resolution)
    out = []
    for k in SHOWN:
        mel, eu = type_middles()[k]
        base = dataclasses.replace(A.AppearanceParams(mottling=0.5), melanin=mel, eumelanin_ratio=eu, haemoglobin=0.015)
        off, on = (A.make_appearance_maps(dataclasses.replace(base, periorbital=s), atlas, seed=1) for s in (0.0, 1.0))
        under = on.regions["periorbital"] > 0.7
        d = np.subtract(lab(on.albedo[under].mean(0)), lab(off.albedo[under].mean(0)))
        out.append(f"type {TYPES[k]}: under-eye albedo dL* {d[0]:+.1f}, da* {d[1]:+.1f}, db* {d[2]:+.1f}")
    return out


def eye_tiles() -> list[np.ndarray]:
    from PIL import Image

    from datagen import display
    from datagen.manifest import load_manifest
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    r = dataclasses.replace
    q = load_manifest(REPO / "manifests" / "quickstart.toml")
    q = r(q, projection=r(q.projection, enabled=False), accessories=r(q.accessories, glasses_probability=0.0))
    crops = {}
    with tempfile.TemporaryDirectory() as tmp:
        base = plan_sample(q, 0)
        # one worker per setting, the same identity index in both: every other per-identity draw
        # (accessories, hair, age spots) is the same, and a worker caches one identity by index
        for s in (0.0, 1.0):
            w = Worker(q, str(Path(tmp) / str(s)))
            for k in SHOWN:
                mel, eu = type_middles()[k]
                spec = r(base, identity_index=2000 + k,
                         appearance={**base.appearance, "melanin": mel, "eumelanin_ratio": eu, "periorbital": s})
                res = w.render(spec, complete=False)
                p = res.passes
                e = display.meter_light_exposure(p["beauty"], p["skin_mask"], p["albedo"])
                img = display.to_uint8(display.to_display(p["beauty"], e))
                eyes = np.asarray(res.landmarks_2d, float)[36:48]
                (x0, y0), (x1, y1) = eyes.min(0) - (12, 14), eyes.max(0) + (12, 22)
                crop = img[int(y0):int(y1), int(x0):int(x1)]
                crops[k, s] = np.asarray(Image.fromarray(crop).resize((crop.shape[1] * ZOOM, crop.shape[0] * ZOOM), Image.LANCZOS))
    rows = []
    for k in SHOWN:
        pair = [crops[k, 0.0], crops[k, 1.0]]
        h, wd = min(t.shape[0] for t in pair), min(t.shape[1] for t in pair)
        rows.append(np.concatenate([t[:h, :wd] for t in pair], 1))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    args = ap.parse_args()
    for line in texture_figures():
        print(line)
    from datagen.figures import save_titled

    rows = eye_tiles()
    width = min(t.shape[1] for t in rows)
    sheet = np.concatenate([t[:, :width] for t in rows], 0)
    size = save_titled(args.out, sheet, ["periorbital 0", "periorbital 1"], width // 2)
    print(f"wrote {args.out} {size}: rows types {', '.join(TYPES[k] for k in SHOWN)}")


if __name__ == "__main__":
    main()
