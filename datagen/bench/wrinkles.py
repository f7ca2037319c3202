"""`datagen bench wrinkles`: what appearance.wrinkles costs.

Per identity: the template build (datagen.wrinkles.make_wrinkle_templates) at each
`--textures` resolution. Per sample: the blend (normal_map: the window's normals re-derived,
the reach texels written back) for an expression that drives every crease, and in a real render
at each `--sizes` camera resolution (the manifest's other settings, neural completion off) the
render stage's `wrinkles` timing (blend + texture upload) and the whole render with the feature
off and on, alternated `--reps` times on one identity (off/on Workers kept warm).
"""

from __future__ import annotations

import dataclasses
import json
import platform
import statistics
import tempfile
import time

import numpy as np

from .spine import DEFAULT_MANIFEST

ALL_DRIVERS = {"browInnerUp_L": 0.8, "browInnerUp_R": 0.8, "browOuterUp_L": 0.6, "browOuterUp_R": 0.6,
               "mouthSmile_L": 0.9, "mouthSmile_R": 0.9, "cheekSquint_L": 0.5, "cheekSquint_R": 0.5,
               "eyeSquint_L": 0.5, "eyeSquint_R": 0.5, "noseSneer_L": 0.3, "noseSneer_R": 0.3}


def add_parser(sub) -> None:
    p = sub.add_parser("wrinkles", help="cost of the expression wrinkles (templates, blend, render A/B)")
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--textures", default="256,512", help="texture resolutions for the template/blend figures")
    p.add_argument("--sizes", default="256,512", help="camera resolutions for the render A/B")
    p.add_argument("--reps", type=int, default=2)
    p.add_argument("--json", help="write the figures here as JSON")
    p.set_defaults(func=run)


def _weights(d):
    from ..core import EXPRESSION_NAMES

    e = np.zeros(len(EXPRESSION_NAMES), np.float32)
    for k, v in d.items():
        e[EXPRESSION_NAMES.index(k)] = v
    return e


def run(args) -> int:
    from ..manifest import load_manifest
    from ..pipeline import Worker
    from ..sampling import plan_sample
    from ..stages.geometry import GeometryStage

    m0 = load_manifest(args.manifest)
    m0 = dataclasses.replace(m0, projection=dataclasses.replace(m0.projection, enabled=False))
    ex = _weights(ALL_DRIVERS)

    def with_(m, on, tex=None, size=None):
        app = dataclasses.replace(m.appearance, wrinkles=dataclasses.replace(m.appearance.wrinkles, enabled=on),
                                  texture_resolution=tex or m.appearance.texture_resolution)
        cam = m.camera if size is None else dataclasses.replace(m.camera, resolution=[size, size])
        return dataclasses.replace(m, appearance=app, camera=cam)

    out = {"machine": platform.node(), "cpus": __import__("os").cpu_count(),
           "load_avg": list(__import__("os").getloadavg()), "textures": {}, "renders": {}}
    for tex in (int(x) for x in args.textures.split(",")):
        m = with_(m0, True, tex)
        g = GeometryStage(m, Worker(m, tempfile.mkdtemp()).model)
        spec = plan_sample(m, 0)
        t0 = time.perf_counter()
        ident = g.identity(spec)
        t_ident = time.perf_counter() - t0
        w = ident.wrinkles
        a = w.activations(ex)
        blend = []
        for _ in range(max(3, args.reps)):
            t0 = time.perf_counter()
            w.normal_map(a)
            blend.append(time.perf_counter() - t0)
        r0, r1, c0, c1 = w.window
        out["textures"][tex] = {"identity_build_s": t_ident, "templates_build_s": w.build_s,
                                "blend_s": statistics.median(blend), "window": [r1 - r0, c1 - c0],
                                "atlas": [tex, 2 * tex]}
        print(f"texture {tex}: identity {t_ident:.2f} s of which templates {w.build_s:.3f} s; "
              f"blend {statistics.median(blend) * 1e3:.1f} ms (window {r1 - r0}x{c1 - c0})")
    for size in (int(x) for x in args.sizes.split(",")):
        workers = {on: Worker(with_(m0, on, size=size), tempfile.mkdtemp()) for on in (False, True)}
        spec = dataclasses.replace(plan_sample(workers[True].m, 0), expression=ex)
        for wk in workers.values():
            wk.render(spec, complete=False)  # warm: scene build, identity
        total = {False: [], True: []}
        wr = []
        for rep in range(args.reps):
            # a new expression each time (the head keeps an uploaded map whose activations repeat)
            s = dataclasses.replace(spec, expression=(ex * (1.0 - 0.02 * (rep + 1))).astype(np.float32))
            for on in (False, True):
                t0 = time.perf_counter()
                rs = workers[on].render(s, complete=False)
                total[on].append(time.perf_counter() - t0)
                if on:
                    wr.append(rs.timings.get("wrinkles", 0.0))
        # the idle path: a neutral sample after a wrinkled one restores the identity's map
        rs = workers[True].render(dataclasses.replace(spec, expression=np.zeros_like(ex)), complete=False)
        rec = {"render_off_s": statistics.median(total[False]), "render_on_s": statistics.median(total[True]),
               "wrinkles_s": statistics.median(wr), "restore_s": rs.timings.get("wrinkles", 0.0)}
        out["renders"][size] = rec
        print(f"{size}^2: render off {rec['render_off_s']:.2f} s, on {rec['render_on_s']:.2f} s; "
              f"wrinkles (blend + upload) {rec['wrinkles_s'] * 1e3:.1f} ms; restore {rec['restore_s'] * 1e3:.1f} ms")
    out["load_avg_after"] = list(__import__("os").getloadavg())
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0
