"""Eyeshadow and foundation, off | on: docs/makeup_eyeshadow_foundation.png.

Renders quickstart samples 0 and 4 (one per identity; glasses and the neural stage off) at 384²
without makeup and with foundation + eyeshadow (+ eyeliner) worn, in the given shades, and tiles
each face crop off | on. It prints what the foundation does to the face's albedo: the spread of
luminance over the texels it covers (std / mean), without and with. Usage:
    python scripts/makeup_figure.py OUT.png [--eyeshadow bronze] [--foundation matched]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
SAMPLES = (0, 4)
RES = 384
TILE = 512  # px per face tile in the figure


def main() -> None:
    from PIL import Image

    from datagen import display
    from datagen.appearance import UVAtlas
    from datagen.colour import REC709_LUMA
    from datagen.figures import save_titled
    from datagen.makeup import foundation_mask
    from datagen.manifest import load_manifest
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--eyeshadow", default="bronze")
    ap.add_argument("--foundation", default="matched")
    args = ap.parse_args()
    r = dataclasses.replace
    q = load_manifest(REPO / "manifests" / "quickstart.toml")
    q = r(q, camera=r(q.camera, resolution=[RES, RES]), projection=r(q.projection, enabled=False),
          accessories=r(q.accessories, glasses_probability=0.0, headwear_probability=0.0))
    worn = r(q, makeup=r(q.makeup, eyeshadow=1.0, foundation=1.0, eyeliner=1.0, eyeshadow_shades=[args.eyeshadow],
                         foundation_shades=[args.foundation]))
    tiles = {}
    with tempfile.TemporaryDirectory() as tmp:
        for key, m in (("off", q), ("on", worn)):
            w = Worker(m, str(Path(tmp) / key))
            for i in SAMPLES:
                spec = plan_sample(m, i)
                res = w.render(spec, complete=False)
                p = res.passes
                e = display.meter_light_exposure(p["beauty"], p["skin_mask"], p["albedo"])
                img = display.to_uint8(display.to_display(p["beauty"], e))
                L = np.asarray(res.landmarks_2d, float)
                c, half = L.mean(0), 0.62 * float(np.ptp(L, axis=0).max())
                x0, y0 = (int(max(v - half, 0)) for v in c)
                crop = img[y0:int(c[1] + half), x0:int(c[0] + half)]
                tiles[key, i] = np.asarray(Image.fromarray(crop).resize((TILE, TILE), Image.LANCZOS))
                ident = w.geometry.identity(spec)
                if key == "on" and i == SAMPLES[0]:
                    print(f"sample {i} makeup: {spec.makeup}")
                maps = ident.maps
                fm = w.geometry.model
                atlas = UVAtlas(fm.topology, fm.neutral, m.appearance.texture_resolution).with_vertices(ident.mesh)
                mask = foundation_mask(maps, atlas) > 0.5
                lum = maps.albedo[mask].astype(np.float64) @ REC709_LUMA
                print(f"sample {i} {key}: face albedo luminance std/mean {lum.std() / lum.mean():.4f}")
    sheet = np.concatenate([np.concatenate([tiles["off", i], tiles["on", i]], 1) for i in SAMPLES], 0)
    size = save_titled(args.out, sheet, ["no makeup", f"foundation ({args.foundation}) + eyeshadow ({args.eyeshadow}) + eyeliner"],
                       TILE)
    print(f"wrote {args.out} {size}")


if __name__ == "__main__":
    main()
