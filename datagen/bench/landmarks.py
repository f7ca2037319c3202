"""`datagen bench landmarks`: how far each 68-point set lies from what a 300-W detector sees.

Renders `--samples` views (default the quickstart, head yaw +-`--yaw`, camera yaw 0, neural
completion off, nothing written) and runs dlib's 68-point shape predictor, trained on iBUG
300-W (datagen.bench.realface), in the detector's box of the face. For each landmark set
(`landmarks68`, the mesh vertices, and `landmarks68_300w`, datagen.landmarks) the NME is the
mean point-to-point distance to the predictor's points over the outer-eye-corner distance
(points 36-45 of the vertex set), per landmark group and per |yaw| bin. The predictor is itself
a few per cent off on real faces, so the figures are a distance to a convention, not an error.
An overlay per view (vertex red, 300-W green, predictor blue) is written beside the JSON.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .spine import DEFAULT_MANIFEST, _machine

GROUPS = {"jaw": range(0, 17), "brows": range(17, 27), "nose": range(27, 36), "eyes": range(36, 48),
          "mouth": range(48, 68), "all": range(0, 68)}
SETS = ("landmarks68", "landmarks68_300w")


def add_parser(sub) -> None:
    p = sub.add_parser("landmarks", help="NME of the vertex and 300-W landmark sets against dlib's 300-W predictor")
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--identities", type=int, default=6)
    p.add_argument("--views", type=int, default=4)
    p.add_argument("--yaw", type=float, default=30.0, help="head yaw range +- degrees")
    p.add_argument("--bins", default="0,10,20,30", help="|yaw| bin edges, degrees")
    p.add_argument("--resolution", type=int, default=256)
    p.add_argument("--spp", type=int, default=0)
    p.add_argument("--seed", type=int, default=-1)
    p.add_argument("--out", default="bench_landmarks")
    p.set_defaults(func=run)


def nme_table(rows: list[dict], bins: list[float]) -> dict:
    """rows: {yaw, pred (68, 2), sets: {name: (68, 2)}, iod}; NME per set, group and |yaw| bin."""
    out = {}
    for name in SETS:
        per = {}
        for g, idx in GROUPS.items():
            idx = list(idx)
            cell = {}
            for lo, hi in zip(bins[:-1], bins[1:]):
                sel = [r for r in rows if lo <= abs(r["yaw"]) < hi or (hi == bins[-1] and abs(r["yaw"]) == hi)]
                if sel:
                    cell[f"{lo:g}-{hi:g}"] = float(np.mean([np.linalg.norm(r["sets"][name][idx] - r["pred"][idx], axis=1).mean()
                                                            / r["iod"] for r in sel]))
            cell["all"] = float(np.mean([np.linalg.norm(r["sets"][name][idx] - r["pred"][idx], axis=1).mean() / r["iod"]
                                         for r in rows]))
            per[g] = cell
        per["per_point"] = np.mean([np.linalg.norm(r["sets"][name] - r["pred"], axis=1) / r["iod"] for r in rows],
                                   axis=0).tolist()
        out[name] = per
    return out


def _draw(img: np.ndarray, pts: np.ndarray, rgb, scale: int) -> None:
    for x, y in np.asarray(pts) * scale:
        xi, yi = int(x), int(y)
        img[max(yi - 1, 0): yi + 2, max(xi - 1, 0): xi + 2] = rgb


def run(args) -> int:
    from ..display import contact_sheet, write_png
    from ..manifest import load_manifest
    from .identity import bench_manifest, render_views
    from .realface import models, predict68

    models()
    m = bench_manifest(load_manifest(args.manifest), args.identities, args.views, args.yaw, args.resolution,
                       args.spp, args.seed)
    if "landmarks68_300w" not in m.render.landmark_sets:
        import dataclasses

        m = dataclasses.replace(m, render=dataclasses.replace(m.render, landmark_sets=["landmarks68_300w"]))
    t0 = time.perf_counter()
    views = render_views(m, progress=True)
    t_render = time.perf_counter() - t0
    rows, overlays, detected = [], [], []
    for v in views:
        rs = v["rendered"]
        pred, ok = predict68(v["image"], v["landmarks_xy"])
        detected.append(ok)
        sets = {"landmarks68": np.asarray(rs.landmarks_2d, np.float64),
                "landmarks68_300w": np.asarray(rs.landmark_sets["landmarks68_300w"]["xy"], np.float64)}
        iod = float(np.linalg.norm(sets["landmarks68"][36] - sets["landmarks68"][45]))
        rows.append({"yaw": v["yaw"], "pred": pred, "sets": sets, "iod": iod})
        s = 2
        img = np.repeat(np.repeat(v["image"], s, axis=0), s, axis=1).copy()
        _draw(img, sets["landmarks68"], (255, 40, 40), s)
        _draw(img, sets["landmarks68_300w"], (40, 255, 40), s)
        _draw(img, pred, (60, 120, 255), s)
        overlays.append(img)
    bins = [float(x) for x in args.bins.split(",")]
    table = nme_table(rows, bins)
    res = {"machine": _machine(), "manifest": args.manifest, "seed": m.job.seed, "samples": len(views),
           "yaw_deg": args.yaw, "resolution": args.resolution, "detected": float(np.mean(detected)),
           "render_s": t_render, "nme": table, "normalised_by": "outer eye corners (36, 45) of landmarks68"}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "landmarks.json").write_text(json.dumps(res, indent=1))
    write_png(out / "landmarks_overlay.png", contact_sheet(overlays, columns=args.views))
    print(f"# {res['machine']}; {len(views)} views, yaw +-{args.yaw:g}, {args.resolution}^2, seed {m.job.seed}; "
          f"detector found {res['detected']:.0%}; render {t_render:.0f} s")
    print("NME (% of outer-eye-corner distance) vs dlib's 300-W predictor")
    cols = [c for c in table["landmarks68"]["jaw"] if c != "all"] + ["all"]
    print(f"{'set':18s} {'group':6s} " + " ".join(f"{'|yaw| ' + c if c != 'all' else 'all':>12s}" for c in cols))
    for name in SETS:
        for g in GROUPS:
            print(f"{name:18s} {g:6s} " + " ".join(f"{100 * table[name][g].get(c, float('nan')):12.2f}" for c in cols))
    print(f"wrote {out / 'landmarks.json'} and {out / 'landmarks_overlay.png'}")
    return 0
