"""`datagen bench body`: what the torso, garment, glasses and face masks add to a sample's render.

For each resolution, a Worker per configuration renders `--samples` samples of the manifest
(default the quickstart, neural completion off, nothing written): "off" (no body, no
accessories), "torso", "torso+garment", "torso+garment+glasses" (glasses on every identity), "face_mask" (a mask on every identity, no
body, no glasses), "earrings" (a pair on every identity, no body, no glasses), "headwear" (a beanie or
cap on every identity, no body, no glasses; the hair under it trimmed), "headscarf" (likewise, a
headscarf), and one per garment kind
("collared_shirt", "hoodie", "sweater", "jacket": torso and that garment on every identity, no glasses).
The first sample is cold (scene build, kernels, identity maps) and left out; the warm ones give
the mean seconds of the render stage and of each step, the body's own hook time (posing and
normals), and the share of pixels the new parts cover.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from .spine import DEFAULT_MANIFEST

CONFIGS = {"off": (False, False, False), "torso": (True, False, False), "torso+garment": (True, True, False),
           "torso+garment+glasses": (True, True, True)}
MASK_CONFIGS = {"face_mask": (False, False, False)}  # (body, garment, glasses) with a mask on every identity
MASK_CONFIGS["earrings"] = (False, False, False)  # earrings on every identity (own line: merges)
MASK_CONFIGS["headwear"] = (False, False, False)  # a hat on every identity (own line: merges)
MASK_CONFIGS["headscarf"] = (False, False, False)  # a headscarf on every identity
# A garment kind on every identity (torso + garment; clothing.kinds = {kind = 1}): what its trims add
# over "torso+garment" (the T-shirt).
KIND_CONFIGS = {"collared_shirt": (True, True, False), "hoodie": (True, True, False), "sweater": (True, True, False),
                "jacket": (True, True, False)}


def add_parser(sub) -> None:
    p = sub.add_parser("body", help="added per-sample cost of the torso, garment and glasses by resolution")
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--resolutions", default="256,512", help="comma-separated square resolutions")
    p.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated, from {list(CONFIGS) + list(MASK_CONFIGS) + list(KIND_CONFIGS)}")
    p.add_argument("--samples", type=int, default=3, help="samples per configuration (first is cold)")
    p.add_argument("--json", help="write the figures here as JSON")
    p.set_defaults(func=run)


def bench_one(manifest, res: int, config: str, n: int) -> dict:
    from ..pipeline import Worker
    from ..sampling import plan_sample

    mask_on = config in MASK_CONFIGS and config not in ("earrings", "headwear", "headscarf")
    ear_on = config == "earrings"
    hat_on = config in ("headwear", "headscarf")
    body_on, cloth_on, glasses_on = {**CONFIGS, **MASK_CONFIGS, **KIND_CONFIGS}[config]
    kinds = {config: 1.0} if config in KIND_CONFIGS else {"tshirt": 1.0}
    m = dataclasses.replace(
        manifest, camera=dataclasses.replace(manifest.camera, resolution=[res, res]),
        job=dataclasses.replace(manifest.job, samples=max(n, manifest.job.samples)),
        projection=dataclasses.replace(manifest.projection, enabled=False),
        body=dataclasses.replace(manifest.body, enabled=body_on),
        clothing=dataclasses.replace(manifest.clothing, enabled=cloth_on, probability=1.0, kinds=kinds),
        accessories=dataclasses.replace(manifest.accessories, enabled=glasses_on or mask_on or ear_on or hat_on,
                                        glasses_probability=1.0 if glasses_on else 0.0,
                                        face_mask_probability=1.0 if mask_on else 0.0,
                                        earring_probability=1.0 if ear_on else 0.0,
                                        headwear_probability=1.0 if hat_on else 0.0,
                                        headwear_kinds=["headscarf"] if config == "headscarf"
                                        else manifest.accessories.headwear_kinds))
    per, stages, share = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        for i in range(n):
            spec = plan_sample(m, i)
            t0 = time.perf_counter()
            rs = w.render(spec, complete=False)
            per.append(time.perf_counter() - t0)
            stages.append(rs.timings)
            seg = rs.passes.get("segmentation")
            if seg is not None:
                share.append(float(np.isin(seg, [80, 81, 82, 83, 84, 85, 86]).mean()))
        hooks = {k: v for k, v in w.renderer.stats.contributor_s.items() if k in ("body", "glasses", "face_mask", "earrings",
                                                                                     "headwear")}
    warm = stages[1:] or stages
    keys = sorted({k for s in warm for k in s})
    return {"resolution": res, "config": config, "spp": m.render.spp, "samples": n,
            "warm_render_stage_mean_s": statistics.mean(per[1:] or per),
            "warm_step_mean_s": {k: statistics.mean(s.get(k, 0.0) for s in warm) for k in keys},
            "new_part_pixel_share": statistics.mean(share[1:] or share) if share else None,
            "contributor_hook_s_total": hooks}


def run(args) -> int:
    from ..manifest import load_manifest

    m = load_manifest(args.manifest)
    rows = []
    print(f"# {platform.machine()}, Python {platform.python_version()}, manifest {args.manifest}")
    for res in [int(x) for x in args.resolutions.split(",")]:
        base = None
        for config in args.configs.split(","):
            r = bench_one(m, res, config, args.samples)
            if config == "off":
                base = r["warm_render_stage_mean_s"]
            r["added_vs_off_s"] = None if base is None else r["warm_render_stage_mean_s"] - base
            rows.append(r)
            st = r["warm_step_mean_s"]
            added = "" if r["added_vs_off_s"] is None else f"  added {r['added_vs_off_s']:+.3f} s"
            print(f"{res:5d}^2 {config:22s}: render stage {r['warm_render_stage_mean_s']:.3f} s/sample{added} "
                  f"(update {st.get('scene_update', 0):.3f}, gt {st.get('ground_truth', 0):.3f}, "
                  f"beauty {st.get('render', 0):.3f}, sss {st.get('subsurface', 0):.3f}, "
                  f"denoise {st.get('denoise', 0):.3f}); new parts {r['new_part_pixel_share'] or 0:.1%} of pixels; "
                  f"hooks {json.dumps({k: {p: round(s, 4) for p, s in v.items()} for k, v in r['contributor_hook_s_total'].items()})}",
                  flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0
