"""`datagen bench identity`: are datagen's identities as distinct as real people, and as stable?

Renders `--identities` identities x `--views` views of the manifest (default the quickstart;
neural completion off, nothing written): the head yaw spans +-`--yaw` degrees (camera yaw 0, so
the head angle is the face's angle to the camera), expressions and lights are the manifest's
draws. Each beauty is display-encoded (datagen.display) and embedded with dlib's ResNet
face-recognition model, trained on real faces (datagen.bench.realface). Reported:

  same / diff     Euclidean embedding distance of every same-identity / different-identity pair
  diff_above      fraction of different-identity pairs above 0.6 (the embedding's standard
                  same-person threshold): "told apart like two real people"
  same_below      fraction of same-identity pairs below 0.6: "recognised as one person"
  rank1           fraction of views whose nearest other view is of the same identity
  auc             P(distance of a random different pair > a random same pair)

A contact sheet (one row per identity) is written beside the JSON.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from .spine import DEFAULT_MANIFEST, _machine


def add_parser(sub) -> None:
    p = sub.add_parser("identity", help="identity separability with a real-face recognition embedding")
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--identities", type=int, default=12)
    p.add_argument("--views", type=int, default=4, help="renders per identity")
    p.add_argument("--yaw", type=float, default=30.0, help="head yaw range +- degrees")
    p.add_argument("--resolution", type=int, default=256)
    p.add_argument("--spp", type=int, default=0, help="override render.spp (0: the manifest's)")
    p.add_argument("--seed", type=int, default=-1, help="job seed (-1: the manifest's)")
    p.add_argument("--exposure", choices=("skin", "frame"), default="skin",
                   help="display exposure metered on the skin (datagen.display, the default: every skin tone "
                        "lands at the same mid-grey) or on the whole frame (a camera's auto-exposure)")
    p.add_argument("--out", default="bench_identity", help="folder for identity.json and the contact sheet")
    p.set_defaults(func=run)


def bench_manifest(m, identities: int, views: int, yaw: float, resolution: int, spp: int = 0, seed: int = -1):
    """The manifest the bench renders: identities own contiguous blocks of `views` samples."""
    r = dataclasses.replace
    return r(m, job=r(m.job, samples=identities * views, seed=m.job.seed if seed < 0 else seed),
             identity=r(m.identity, count=identities),
             head_pose=r(m.head_pose, yaw_deg=[-yaw, yaw]),
             camera=r(m.camera, resolution=[resolution, resolution], yaw_deg=[0.0, 0.0]),
             render=r(m.render, spp=spp or m.render.spp),
             projection=r(m.projection, enabled=False))


def render_views(m, progress: bool = False, exposure: str = "skin") -> list[dict]:
    """Render every sample of `m`: [{identity, yaw, image (uint8), landmarks_xy, rendered}]."""
    import sys
    import tempfile

    from ..display import meter_exposure, to_display, to_uint8
    from ..pipeline import Worker
    from ..sampling import plan_sample

    out = []
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        for i in range(m.job.samples):
            spec = plan_sample(m, i)
            rs = w.render(spec, complete=False)
            beauty = rs.passes["beauty"]
            mask = rs.passes.get("skin_mask") if exposure == "skin" else None
            img = to_uint8(to_display(beauty, meter_exposure(beauty, mask)))
            out.append({"identity": spec.identity_index, "yaw": float(spec.head_euler_deg[0]),
                        "preset": spec.expression_preset, "image": img, "landmarks_xy": rs.landmarks_2d,
                        "rendered": rs})
            if progress:
                print(f"  rendered {i + 1}/{m.job.samples}", file=sys.stderr, flush=True)
    return out


def separability(emb: np.ndarray, labels: np.ndarray, threshold: float | None = None) -> dict:
    """Distance statistics of embeddings (N, D) with identity labels (N,)."""
    from .realface import SAME_PERSON_THRESHOLD

    thr = SAME_PERSON_THRESHOLD if threshold is None else threshold
    d = np.linalg.norm(emb[:, None] - emb[None], axis=-1)
    iu = np.triu_indices(len(emb), 1)
    same_mask = (labels[:, None] == labels[None])[iu]
    same, diff = d[iu][same_mask], d[iu][~same_mask]
    dd = d + np.diag(np.full(len(emb), np.inf))
    nearest = np.argmin(dd, axis=1)
    auc = float(np.mean(diff[None, :] > same[:, None]) + 0.5 * np.mean(diff[None, :] == same[:, None])) \
        if len(same) and len(diff) else float("nan")

    def summary(x):
        if len(x) == 0:
            return None
        return {"n": int(len(x)), "mean": float(x.mean()), "min": float(x.min()), "p5": float(np.percentile(x, 5)),
                "median": float(np.median(x)), "p95": float(np.percentile(x, 95)), "max": float(x.max())}

    return {"threshold": thr, "same": summary(same), "diff": summary(diff),
            "diff_above": float(np.mean(diff > thr)) if len(diff) else float("nan"),
            "same_below": float(np.mean(same < thr)) if len(same) else float("nan"),
            "rank1": float(np.mean(labels[nearest] == labels)), "auc": auc}


def run(args) -> int:
    from ..display import contact_sheet, write_png
    from ..manifest import load_manifest
    from .realface import embed, models

    models()  # fail early (exit 2) when dlib is missing
    m = bench_manifest(load_manifest(args.manifest), args.identities, args.views, args.yaw, args.resolution,
                       args.spp, args.seed)
    t0 = time.perf_counter()
    views = render_views(m, progress=True, exposure=args.exposure)
    t_render = time.perf_counter() - t0
    embs, detected = [], []
    for v in views:
        e, ok = embed(v["image"], v["landmarks_xy"])
        embs.append(e)
        detected.append(ok)
    labels = np.array([v["identity"] for v in views])
    res = separability(np.stack(embs), labels)
    res.update({"machine": _machine(), "manifest": args.manifest, "seed": m.job.seed, "identities": args.identities,
                "views": args.views, "yaw_deg": args.yaw, "resolution": args.resolution, "spp": m.render.spp,
                "detected": float(np.mean(detected)), "render_s": t_render, "exposure": args.exposure,
                "views_meta": [{"identity": v["identity"], "yaw": v["yaw"], "preset": v["preset"]} for v in views]})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "identity.json").write_text(json.dumps(res, indent=1))
    write_png(out / "identity_sheet.png", contact_sheet([v["image"] for v in views], columns=args.views))
    s, d = res["same"], res["diff"]
    print(f"# {res['machine']}; {args.identities} identities x {args.views} views, yaw +-{args.yaw:g}, "
          f"{args.resolution}^2 spp {m.render.spp}, seed {m.job.seed}, exposure on the {args.exposure}; detector found {res['detected']:.0%}; "
          f"render {t_render:.0f} s")
    print(f"same-identity distance  mean {s['mean']:.3f}  median {s['median']:.3f}  p95 {s['p95']:.3f}  max {s['max']:.3f}")
    print(f"diff-identity distance  mean {d['mean']:.3f}  min {d['min']:.3f}  p5 {d['p5']:.3f}  median {d['median']:.3f}")
    print(f"different pairs > 0.6: {res['diff_above']:.1%}   same pairs < 0.6: {res['same_below']:.1%}   "
          f"rank-1 {res['rank1']:.1%}   AUC {res['auc']:.3f}")
    print(f"wrote {out / 'identity.json'} and {out / 'identity_sheet.png'}")
    return 0
