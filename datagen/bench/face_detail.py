"""`datagen bench face-detail`: what the eyes, mouth and makeup add to a sample, and the iris noise.

For each resolution, Workers render `--samples` samples of the manifest (default the
quickstart without hair and neural completion, nothing written) in three configurations:
    base      eyes.textured = false, eyes.extra_spp = 0 (the old eyes)
    textured  the procedural iris, pupil and sclera, no extra samples
    full      textured + eyes.extra_spp (the default)
The first sample is cold (scene build, kernels) and left out. Per identity it times the eye
look, the mouth look and the makeup layers; per sample the eye texture and the extra eye pass
(with the pixels it covered, and the same with the eyes closed: ICT's blink). Iris noise: the
RMS difference of two renders with different Monte Carlo seeds over the eye pixels, before the
denoiser (half of it is one render's noise, times sqrt 2), base vs full.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import statistics
import tempfile
import time

import numpy as np

from .common import add_common_arguments, bench_manifest, resolutions


def add_parser(sub) -> None:
    p = sub.add_parser("face-detail", help="cost of the textured eyes, extra eye samples, mouth and makeup; iris noise")
    add_common_arguments(p)
    p.add_argument("--configs", default="base,textured,full", help="comma-separated: base, textured, full")
    p.set_defaults(func=run)


def _manifest(base, res: int, n: int, **eyes):
    return bench_manifest(base, res, n, hair={"enabled": False}, eyes=eyes)


def _eye_mask(rs):
    from ..facemodel import PART_ID

    return np.isin(rs.passes["segmentation"], (PART_ID["eye_left"], PART_ID["eye_right"]))


def bench_config(m, n: int) -> dict:
    from ..pipeline import Worker
    from ..sampling import plan_sample

    out = {"render_s": [], "eyes_s": [], "eye_pixels": [], "texture_s": []}
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        for i in range(n):
            spec = plan_sample(m, i)
            t0 = time.perf_counter()
            rs = w.render(spec, complete=False)
            if i == 0:
                continue  # cold
            out["render_s"].append(time.perf_counter() - t0 - rs.timings.get("identity", 0.0))
            out["eyes_s"].append(rs.timings.get("eyes", 0.0))
            out["eye_pixels"].append(rs.timings.get("eye_pixels", 0))
            out["texture_s"].append(w.renderer.stats.contributor_s.get("eyes", {}).get("sample", 0.0) / (i + 1))
        # Noise: the last sample again with another Monte Carlo seed.
        spec = plan_sample(m, n - 1)
        rs_a = w.render(dataclasses.replace(spec, seeds={**spec.seeds, "render": 1, "eyes": 2}), complete=False)
        rs_b = w.render(dataclasses.replace(spec, seeds={**spec.seeds, "render": 3, "eyes": 4}), complete=False)
        eye = _eye_mask(rs_a)
        # before the denoiser: render the beauty only
        r = w.renderer
        raw = []
        for seed in (1, 3):
            img = r.render_beauty(m.render.spp, seed)
            if m.eyes.extra_spp > 0 and eye.any():
                idx = np.flatnonzero(eye.reshape(-1))
                flat = img.reshape(-1, 3).astype(np.float64)
                flat[idx] = (flat[idx] * m.render.spp + r.render_pixels(idx, m.eyes.extra_spp, seed + 1)
                             * m.eyes.extra_spp) / (m.render.spp + m.eyes.extra_spp)
                img = flat.reshape(img.shape)
            raw.append(img)
        lum = lambda a: a @ np.array([0.2126, 0.7152, 0.0722])  # noqa: E731
        mean = float(lum(raw[0])[eye].mean()) if eye.any() else 1.0
        out["iris_noise_raw"] = float(np.sqrt(np.mean((lum(raw[0]) - lum(raw[1]))[eye] ** 2) / 2) / mean) if eye.any() else 0.0
        out["iris_noise_denoised"] = (float(np.sqrt(np.mean((lum(rs_a.passes["beauty"]) - lum(rs_b.passes["beauty"]))[eye] ** 2) / 2)
                                      / mean) if eye.any() else 0.0)
        # Eyes closed: the blink preset on the last sample.
        from ..core import EXPRESSION_NAMES, EXPRESSION_PRESETS

        ex = np.zeros(len(EXPRESSION_NAMES), np.float32)
        for k, v in EXPRESSION_PRESETS["blink"].items():
            ex[EXPRESSION_NAMES.index(k)] = v
        rs = w.render(dataclasses.replace(spec, expression=ex), complete=False)
        out["closed_eye_pixels"] = rs.timings.get("eye_pixels", 0)
        out["closed_eyes_s"] = rs.timings.get("eyes", 0.0)
        # Per identity: the eye look, the mouth look, makeup.
        from ..eyes import make_eye_look
        from ..makeup import apply_makeup, draw_makeup
        from ..mouth import make_mouth_look

        g = w.geometry
        t0 = time.perf_counter()
        make_mouth_look(np.random.default_rng(0), 0.1, g._mouth_geo) if g._mouth_geo is not None else None
        out["mouth_look_s"] = time.perf_counter() - t0
        if g._eye_atlas is not None:
            t0 = time.perf_counter()
            make_eye_look(np.random.default_rng(0), spec.iris, (0.2, 0.1, 0.05), g._eye_atlas)
            out["eye_look_s"] = time.perf_counter() - t0
        ident = g.identity(spec)
        mk = dataclasses.replace(m.makeup, lipstick=1.0, blush=1.0, eyeliner=1.0)
        t0 = time.perf_counter()
        apply_makeup(ident.maps, g._atlas.with_vertices(ident.mesh), draw_makeup(np.random.default_rng(0), mk))
        out["makeup_s"] = time.perf_counter() - t0
    summary = {k: (statistics.mean(v) if isinstance(v, list) and v else v) for k, v in out.items()}
    return summary


def run(args) -> int:
    from ..manifest import load_manifest

    base = load_manifest(args.manifest)
    figures = {"machine": platform.processor() or platform.machine(), "manifest": args.manifest, "results": []}
    for res in resolutions(args):
        for name, eyes in (("base", {"textured": False, "extra_spp": 0}), ("textured", {"textured": True, "extra_spp": 0}),
                           ("full", {"textured": True})):
            if name not in args.configs.split(","):
                continue
            m = _manifest(base, res, args.samples, **eyes)
            f = bench_config(m, args.samples)
            f.update(resolution=res, config=name, spp=m.render.spp, extra_spp=m.eyes.extra_spp)
            figures["results"].append(f)
            print(f"{res:5d}  {name:9s} render {f['render_s']:.2f} s  eye pass {f['eyes_s']:.3f} s over "
                  f"{f['eye_pixels']:.0f} px (closed: {f['closed_eye_pixels']} px, {f['closed_eyes_s']:.3f} s)  "
                  f"eye texture {f['texture_s']:.3f} s/sample  iris noise raw {f['iris_noise_raw']:.3f} "
                  f"denoised {f['iris_noise_denoised']:.3f}  eye look {f.get('eye_look_s', 0):.3f} s  "
                  f"mouth look {f['mouth_look_s']:.3f} s  makeup {f['makeup_s']:.3f} s (per identity)", flush=True)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(figures, fh, indent=1)
    return 0
