"""`datagen bench ageing`: what identity.ageing costs (it is all per identity, nothing per sample).

For each texture resolution: the spots painted into the skin atlas of the manifest's identities
(default the quickstart's draws, with the identity count raised so old identities are in), timed
per identity, with the spot count; and the whole identity build (GeometryStage.identity) with
ageing off and on, best of `--reps`. The greying is one comparison inside the groom's draw.
Per sample ageing costs nothing: the spots are in the identity's albedo texture.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import time

from .common import DEFAULT_MANIFEST


def add_parser(sub) -> None:
    p = sub.add_parser("ageing", help="per-identity cost of the age spots (identity.ageing)")
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--textures", default="256,512,1024", help="comma-separated skin texture resolutions")
    p.add_argument("--identities", type=int, default=12, help="identities drawn (the oldest few have most spots)")
    p.add_argument("--reps", type=int, default=2)
    p.add_argument("--json", help="write the figures here as JSON")
    p.set_defaults(func=run)


def _manifest(base, tex: int, n: int, on: bool):
    idn = dataclasses.replace(base.identity, count=n, ageing=dataclasses.replace(base.identity.ageing, enabled=on))
    return dataclasses.replace(base, identity=idn, job=dataclasses.replace(base.job, samples=n),
                               appearance=dataclasses.replace(base.appearance, texture_resolution=tex),
                               hair=dataclasses.replace(base.hair, enabled=False),
                               projection=dataclasses.replace(base.projection, enabled=False))


def run(args) -> int:
    import tempfile

    from ..ageing import paint_age_spots
    from ..appearance import UVAtlas
    from ..manifest import load_manifest
    from ..pipeline import Worker
    from ..sampling import plan_sample

    base = load_manifest(args.manifest)
    rows = []
    for tex in (int(t) for t in args.textures.split(",")):
        on, off = _manifest(base, tex, args.identities, True), _manifest(base, tex, args.identities, False)
        specs = [plan_sample(on, i) for i in range(args.identities)]
        old = max(range(args.identities), key=lambda i: specs[i].ageing["age"])
        with tempfile.TemporaryDirectory() as tmp:
            w_on, w_off = Worker(on, tmp), Worker(off, tmp)
            ident = w_off.geometry.identity(plan_sample(off, old))
            atlas = UVAtlas(w_off.model.topology, w_off.model.neutral, resolution=tex).with_vertices(ident.mesh)
            paint = []
            for spec in specs:
                best = min(_time(lambda: paint_age_spots(ident.maps, atlas, spec.ageing)) for _ in range(args.reps))
                paint.append((spec.ageing["spots"], best))
            builds = {}
            for name, w, m in (("off", w_off, off), ("on", w_on, on)):
                times = []
                for _ in range(args.reps):
                    w.geometry.identity(plan_sample(m, (old + 1) % args.identities))  # another: the next build is fresh
                    t0 = time.perf_counter()
                    w.geometry.identity(plan_sample(m, old))
                    times.append(time.perf_counter() - t0)
                builds[name] = min(times)
        with_spots = [s for n, s in paint if n > 0]
        row = {"texture": tex, "identities": args.identities, "spots": [n for n, _ in paint],
               "paint_s": [s for _, s in paint], "paint_mean_s_with_spots": statistics.mean(with_spots) if with_spots else 0.0,
               "oldest": old, "identity_build_s": builds}
        rows.append(row)
        print(f"texture {tex}: spots per identity {row['spots']}; paint {row['paint_mean_s_with_spots'] * 1e3:.1f} ms "
              f"per identity with spots (max {max(row['paint_s']) * 1e3:.1f} ms); oldest identity's build "
              f"{builds['off']:.2f} s off / {builds['on']:.2f} s on (best of {args.reps}); per sample: nothing", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


def _time(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0
