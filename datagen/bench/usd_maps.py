"""`datagen bench usd-maps`: what the per-sample maps the USD looks read cost to write.

Per `--textures` resolution R (the skin atlas is R x 2R, the eyeballs R x R): the wrinkled
normal map of a sample that drives every crease (blend, then WriterStage's half-float encoded
write) and the two eyeball textures at the identity's pupil (compose, then write): median wall
time of `--reps` writes and the bytes of each file. No render: these are the writer's costs.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from pathlib import Path

from .common import median_seconds
from .spine import DEFAULT_MANIFEST
from .wrinkles import ALL_DRIVERS, _weights


def add_parser(sub) -> None:
    p = sub.add_parser("usd-maps", help="cost of the per-sample eyeball textures and wrinkled normal map")
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--textures", default="256,512", help="texture resolutions (skin atlas and eyeballs)")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--json", help="write the figures here as JSON")
    p.set_defaults(func=run)



def run(args) -> int:
    from ..io import exr as exr_io
    from ..io import usd as usd_io
    from ..manifest import load_manifest
    from ..pipeline import Worker
    from ..sampling import plan_sample
    from ..stages.geometry import GeometryStage

    m0 = load_manifest(args.manifest)
    out = {"cpus": os.cpu_count(), "load_avg": list(os.getloadavg()), "textures": {}}
    tmp = Path(tempfile.mkdtemp())
    for tex in (int(x) for x in args.textures.split(",")):
        app = dataclasses.replace(m0.appearance, texture_resolution=tex,
                                  wrinkles=dataclasses.replace(m0.appearance.wrinkles, enabled=True))
        m = dataclasses.replace(m0, appearance=app, eyes=dataclasses.replace(m0.eyes, textured=True, texture_resolution=tex),
                                projection=dataclasses.replace(m0.projection, enabled=False))
        g = GeometryStage(m, Worker(m, tmp / f"w{tex}").model)
        spec = plan_sample(m, 0)
        ident = g.identity(spec)
        w = ident.wrinkles
        a = w.activations(_weights(ALL_DRIVERS))
        nm = w.normal_map(a)
        normal = tmp / f"n{tex}_normal_encoded.exr"
        rec = {"blend_s": median_seconds(lambda: w.normal_map(a), args.reps),
               "normal_write_s": median_seconds(lambda: usd_io.write_encoded_normal(normal, nm), args.reps),
               "normal_bytes": normal.stat().st_size, "atlas": [tex, 2 * tex]}
        eyes = {s: ident.eyes.texture(s, spec.pupil_mm) for s in ("left", "right")}
        rec["eye_compose_s"] = median_seconds(lambda: [ident.eyes.texture(s, spec.pupil_mm) for s in eyes], args.reps)

        def write_eyes():
            for s, t in eyes.items():
                exr_io.write_half_texture(tmp / f"e{tex}_{s}.exr", t)

        rec["eye_write_s"] = median_seconds(write_eyes, args.reps)
        rec["eye_bytes"] = sum((tmp / f"e{tex}_{s}.exr").stat().st_size for s in eyes)
        out["textures"][tex] = rec
        print(f"texture {tex}: wrinkled normal map ({tex}x{2 * tex}) blend {rec['blend_s'] * 1e3:.1f} ms, "
              f"write {rec['normal_write_s'] * 1e3:.1f} ms, {rec['normal_bytes'] / 1e3:.1f} KB; "
              f"eyeball textures (2 x {tex}^2) compose {rec['eye_compose_s'] * 1e3:.1f} ms, "
              f"write {rec['eye_write_s'] * 1e3:.1f} ms, {rec['eye_bytes'] / 1e3:.1f} KB", flush=True)
    out["load_avg_after"] = list(os.getloadavg())
    print(f"load average {out['load_avg'][0]:.2f} -> {out['load_avg_after'][0]:.2f} on {out['cpus']} cores")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0
