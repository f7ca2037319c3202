"""`datagen bench hair`: what scalp hair adds to a sample's render, by resolution and strand count,
and what the face-bound strands add on top (`--face off,lashes,brows,beard,all`).

For each resolution, a Worker per strand count (0 = hair off) renders `--samples` samples of the
manifest (default the quickstart, neural completion off, nothing written) with hair.strands
fixed to that count (so every identity fills every slot; a baldness pattern renders fewer).
The first sample is cold (scene build, kernels, identity maps, groom) and left out; the warm
ones give the mean seconds per render-stage step and the hair pixel share. The groom itself is
timed apart (per identity, in the geometry stage). The last sample is then timed again, fastest
of 3: beauty, the exact GT cast, the amodal peel, the alpha, the denoiser's guides and the shape update.

Each row also reads the speckle of the rendered (denoised) beauty: speckle_fraction below, the
mean over the configuration's samples; `--guide-grid 1,4` compares the denoiser's pixel-centre
guides with the sub-pixel-averaged ones (render.denoise_guide_grid), `--first-sample 4` starts at
the quickstart's long-haired identity.

`--lod off,on` runs each configuration with the hair level of detail (hair.lod) off and on
(`--lod-width-px` sets hair.lod_width_px for the "on" rows; `--style medium` fixes the style
family): each row gives the strands and control points traced, and an "on" row its look against
the "off" row of the same samples (lod_vs_full): the hair region's pixel-centre coverage, the
side band's background-through share (side_hair_band), the mean linear colour of the hair region
and the PSNR of the beauty over it.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

from .spine import DEFAULT_MANIFEST


STRAND_PARTS = (64, 65, 66, 67)  # hair, brows, lashes, beard
SPECKLE_RATIO = 2.0  # a pixel at least this far (x or 1/x) from its 5x5 median luminance is a speck


def speckle_fraction(beauty, segmentation, parts=STRAND_PARTS) -> tuple[float, int]:
    """(share of speckled pixels, pixels looked at) in the hair region of one image.

    The region: pixels within 1 px (3x3) of a strand part in the pixel-centre segmentation
    (strands, their edges, the skin or background between them). A pixel is a speck when its
    Rec.709 luminance is more than SPECKLE_RATIO times brighter or darker than the median of its
    5x5 neighbourhood: fireflies, dark dots where the skin should show, single-pixel glints.
    Real hair has such pixels too (a strand crossing skin), so a render's figure is read against
    the same sample's high-spp reference without denoiser: its share is the real structure's."""
    import numpy as np
    from scipy.ndimage import maximum_filter, median_filter

    lum = np.asarray(beauty, np.float64) @ np.array([0.2126, 0.7152, 0.0722])
    region = maximum_filter(np.isin(segmentation, list(parts)).astype(np.uint8), size=3) > 0
    if not region.any():
        return 0.0, 0
    eps = 0.01 * float(np.median(lum[region])) + 1e-12  # exposure-invariant floor for black pixels
    ratio = np.abs(np.log((lum + eps) / (median_filter(lum, size=5) + eps)))
    return float((ratio[region] > np.log(SPECKLE_RATIO)).mean()), int(region.sum())


BACKGROUND_PARTS = (0, 87, 88)  # nothing (the environment), a backplate, the set
SIDE_BAND_CLOSING_PX = 7  # gaps between strands narrower than this lie inside the hair's silhouette


def side_hair_band(segmentation, hair_part: int = 64, face_part: int = 1):
    """(H, W) bool: the hair hanging beside the face. The scalp hair's silhouette (its pixel-centre
    mask closed over SIDE_BAND_CLOSING_PX, so the gaps between strands belong to it) left and right
    of the face (outside the 5th-95th percentile of the face part's columns) and below the upper
    40 % of the face's rows. Empty without a face or hair."""
    import numpy as np
    from scipy.ndimage import binary_closing

    seg = np.asarray(segmentation)
    hair = seg == hair_part
    face = seg == face_part
    if not hair.any() or not face.any():
        return np.zeros(seg.shape, bool)
    sil = binary_closing(hair, structure=np.ones((SIDE_BAND_CLOSING_PX,) * 2, bool)) | hair
    ys, xs = np.nonzero(face)
    lo, hi = np.percentile(xs, 5), np.percentile(xs, 95)
    yy, xx = np.mgrid[: seg.shape[0], : seg.shape[1]]
    return sil & ((xx < lo) | (xx > hi)) & (yy > np.percentile(ys, 40))


def background_through(segmentation, band=None) -> tuple[float, int]:
    """(share of the side hair band whose pixel centre sees the background between strands,
    band pixels): what shows as light streaks through long dark hair (issue 13)."""
    import numpy as np

    band = side_hair_band(segmentation) if band is None else band
    if not band.any():
        return 0.0, 0
    return float(np.isin(segmentation, BACKGROUND_PARTS)[band].mean()), int(band.sum())


def bright_share(display_luminance, band, threshold: float = 0.45) -> float:
    """Share of band pixels brighter than `threshold` in display (sRGB-encoded) luminance."""
    import numpy as np

    return float((np.asarray(display_luminance)[band] > threshold).mean()) if band.any() else 0.0


def add_parser(sub) -> None:
    p = sub.add_parser("hair", help="added per-sample cost of ray-traced hair by resolution and strand count")
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--resolutions", default="128,256", help="comma-separated square resolutions")
    p.add_argument("--strands", default="0,5000,20000", help="comma-separated strand counts (0 = no hair)")
    p.add_argument("--samples", type=int, default=3, help="samples per configuration (first is cold)")
    p.add_argument("--spp", type=int, default=0, help="override render.spp (0: the manifest's)")
    p.add_argument("--face", default="manifest", help="comma-separated face-bound strand sets per strand count: "
                   "manifest (as the manifest says), off, lashes, brows, beard (every identity bearded), all")
    p.add_argument("--guide-grid", default="0", help="comma-separated render.denoise_guide_grid values per "
                   "configuration (0: the manifest's; 1: pixel-centre guides)")
    p.add_argument("--first-sample", type=int, default=0, help="index of the first sample rendered")
    p.add_argument("--lod", default="manifest", help="comma-separated hair.lod settings per configuration: "
                   "manifest, off, on")
    p.add_argument("--lod-width-px", type=float, default=0.0, help="hair.lod_width_px of the 'on' rows "
                   "(0: the manifest's)")
    p.add_argument("--style", default="", help="fix hair.styles to this family (e.g. medium; '': the manifest's)")
    p.add_argument("--json", help="write the figures here as JSON")
    p.set_defaults(func=run)


FACE_SETS = ("manifest", "off", "lashes", "brows", "beard", "all")


def face_hair(hair, face: str):
    """The hair section with one set of face-bound strands (lashes, brows, beard) switched on."""
    if face not in FACE_SETS:
        raise ValueError(f"--face: {face!r} is not one of {FACE_SETS}")
    if face == "manifest":
        return hair
    on = {"lashes": face in ("lashes", "all"), "brows": face in ("brows", "all"), "beard": face in ("beard", "all")}
    return dataclasses.replace(
        hair, lashes=dataclasses.replace(hair.lashes, enabled=on["lashes"]),
        brows=dataclasses.replace(hair.brows, enabled=on["brows"]),
        facial=dataclasses.replace(hair.facial, enabled=on["beard"], style_probabilities={"beard": 1.0}))


def lod_hair(hair, lod: str, width_px: float = 0.0, style: str = ""):
    """The hair section with hair.lod set ("manifest", "off", "on") and the style family fixed."""
    if lod not in ("manifest", "off", "on"):
        raise ValueError(f"--lod: {lod!r} is not one of manifest, off, on")
    if lod != "manifest":
        hair = dataclasses.replace(hair, lod=lod == "on")
    if lod == "on" and width_px > 0:
        hair = dataclasses.replace(hair, lod_width_px=width_px)
    return dataclasses.replace(hair, styles=[style]) if style else hair


def hair_region(*segmentations, hair_part: int = 64):
    """(H, W) bool: the union of the images' scalp hair pixels, closed over 5 px (the gaps between strands)."""
    import numpy as np
    from scipy.ndimage import binary_closing

    hair = np.zeros(np.shape(segmentations[0]), bool)
    for s in segmentations:
        hair |= np.asarray(s) == hair_part
    return binary_closing(hair, structure=np.ones((5, 5), bool)) | hair


def lod_vs_full(lod_passes: list, full_passes: list) -> dict:
    """The LOD's look against the full groom over the same samples (means over samples): pixel-centre
    coverage of the hair region, background-through share of the side band, mean linear RGB of the
    hair region and the beauty's PSNR over it (peak: the full render's 99.9th percentile there)."""
    import numpy as np

    out = {"coverage_full": [], "coverage_lod": [], "through_full": [], "through_lod": [],
           "colour_rel_diff": [], "psnr_db": []}
    for a, b in zip(lod_passes, full_passes):
        region = hair_region(a["segmentation"], b["segmentation"])
        if region.sum() < 50:
            continue
        out["coverage_lod"].append(float((a["segmentation"][region] == 64).mean()))
        out["coverage_full"].append(float((b["segmentation"][region] == 64).mean()))
        out["through_lod"].append(background_through(a["segmentation"])[0])
        out["through_full"].append(background_through(b["segmentation"])[0])
        if "beauty" in a and "beauty" in b:
            ca, cb = np.asarray(a["beauty"])[region][:, :3], np.asarray(b["beauty"])[region][:, :3]
            ma, mb = ca.mean(0), cb.mean(0)
            out["colour_rel_diff"].append(float(np.abs(ma - mb).max() / max(mb.max(), 1e-9)))
            peak = float(np.percentile(cb, 99.9))
            mse = float(((ca - cb) ** 2).mean())
            out["psnr_db"].append(float(10 * np.log10(peak ** 2 / max(mse, 1e-20))))
    return {k: (statistics.mean(v) if v else None) for k, v in out.items()}


def bench_one(manifest, res: int, strands: int, n: int, spp: int, face: str = "manifest", guide_grid: int = 0,
              first: int = 0, lod: str = "manifest", lod_width_px: float = 0.0, style: str = "") -> dict:
    from ..pipeline import Worker
    from ..sampling import plan_sample

    hair = face_hair(dataclasses.replace(manifest.hair, enabled=strands > 0, strands=[max(strands, 1)] * 2), face)
    hair = lod_hair(hair, lod, lod_width_px, style)
    render = dataclasses.replace(manifest.render, spp=spp or manifest.render.spp,
                                 denoise_guide_grid=guide_grid or manifest.render.denoise_guide_grid)
    m = dataclasses.replace(manifest, camera=dataclasses.replace(manifest.camera, resolution=[res, res]),
                            job=dataclasses.replace(manifest.job, samples=max(first + n, manifest.job.samples)),
                            projection=dataclasses.replace(manifest.projection, enabled=False),
                            render=render, hair=hair)
    per, stages, share, groom_s, speck, traced, kept = [], [], [], [], [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        for i in range(n):
            spec = plan_sample(m, first + i)
            t0 = time.perf_counter()
            w.geometry.identity(spec)
            groom_s.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            rs = w.render(spec, complete=False)
            per.append(time.perf_counter() - t0)
            stages.append(rs.timings)
            g = getattr(w.geometry.identity(spec), "groom", None)
            traced.append((g.n_strands, g.points.shape[1]) if g is not None else (0, 0))
            kept.append({k: rs.passes[k] for k in ("segmentation", "beauty") if k in rs.passes})
            seg = rs.passes.get("segmentation")
            if seg is not None:
                share.append(float((seg >= 64).mean()))
                if "beauty" in rs.passes:
                    speck.append(speckle_fraction(rs.passes["beauty"], seg)[0])
        # The last sample again, warm: the fastest of 3 (the least disturbed by other load) of
        # the beauty render, the exact GT cast, the amodal peel, the alpha, the denoiser's guides
        # and the per-sample shape update (BVH rebuild).
        from ..render.passes import cast_ground_truth, coverage_alpha, denoise_guides, peel_parts

        r, ident = w.renderer, w.geometry.identity(spec)
        head = w.geometry.pose(spec, ident)
        best = {"beauty": [], "gt_cast": [], "peel": [], "alpha": [], "shape_update": [], "denoise_guides": []}
        strand_ids = [i for c in w.render_stage.contributors for i in getattr(c, "strand_part_ids", ())]
        for _ in range(3):
            t0 = time.perf_counter()
            r.render_beauty(m.render.spp, 1)
            best["beauty"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            gt = cast_ground_truth(r, w.model.topology, w.render_stage.keep_triangles)
            best["gt_cast"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            peel_parts(r, w.model.topology)
            best["peel"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            coverage_alpha(r, gt=gt, strand_parts=strand_ids, edge_grid=m.render.alpha_edge_grid)
            best["alpha"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            if m.render.denoise and m.render.denoise_guide_grid > 1:
                denoise_guides(r, gt, m.render.denoise_guide_grid, strand_ids)
            best["denoise_guides"].append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            r.set_geometry(head.points_world, spec)
            best["shape_update"].append(time.perf_counter() - t0)
    warm = stages[1:] or stages
    keys = sorted({k for s in warm for k in s})
    return {"resolution": res, "strands": strands, "face": face, "spp": m.render.spp, "samples": n,
            "lod": bool(getattr(m.hair, "lod", False)) if strands > 0 else None,
            "lod_width_px": float(getattr(m.hair, "lod_width_px", 0.0)), "styles": list(m.hair.styles),
            "strands_traced_mean": statistics.mean(t[0] for t in traced),
            "points_per_strand": traced[-1][1], "_passes": kept,
            "warm_render_stage_mean_s": statistics.mean(per[1:] or per),
            "warm_step_mean_s": {k: statistics.mean(s.get(k, 0.0) for s in warm) for k in keys},
            "hair_pixel_share": statistics.mean(share[1:] or share) if share else None,
            "denoise_guide_grid": m.render.denoise_guide_grid,
            "speckle_fraction": statistics.mean(speck) if speck else None,  # every sample (cold one too)
            "first_identity_s (maps + groom)": groom_s[0],
            "min_of_3_s": {k: min(v) for k, v in best.items()}}


def run(args) -> int:
    from ..manifest import load_manifest

    m = load_manifest(args.manifest)
    rows = []
    print(f"# {platform.machine()}, Python {platform.python_version()}, manifest {args.manifest}")
    for res in [int(x) for x in args.resolutions.split(",")]:
        base, full = None, {}
        for strands, face, grid, lod in [(int(x), f, int(g), lo) for x in args.strands.split(",")
                                         for f in args.face.split(",") for g in args.guide_grid.split(",")
                                         for lo in args.lod.split(",")]:
            if strands == 0 and lod != args.lod.split(",")[0]:
                continue  # no hair: the LOD changes nothing
            r = bench_one(m, res, strands, args.samples, args.spp, face, grid, args.first_sample, lod,
                          args.lod_width_px, args.style)
            passes = r.pop("_passes")
            if r["lod"] is False:
                full[(strands, face, grid)] = passes
            elif r["lod"] and (strands, face, grid) in full:
                r["lod_vs_full"] = lod_vs_full(passes, full[(strands, face, grid)])
            if strands == 0 and base is None:
                base = r["warm_render_stage_mean_s"]
            r["added_vs_no_hair_s"] = None if base is None else r["warm_render_stage_mean_s"] - base
            rows.append(r)
            st = r["warm_step_mean_s"]
            added = "" if r["added_vs_no_hair_s"] is None else f"  added {r['added_vs_no_hair_s']:+.3f} s"
            share = "" if r["hair_pixel_share"] is None else f"  hair px {r['hair_pixel_share']:.1%}"
            if r["speckle_fraction"] is not None:
                share += f"  speckle {r['speckle_fraction']:.3f} (guides {r['denoise_guide_grid']}x{r['denoise_guide_grid']})"
            b = r["min_of_3_s"]
            if r["lod"] is not None:
                share += f"  lod {'on' if r['lod'] else 'off'}: {r['strands_traced_mean']:.0f} strands x {r['points_per_strand']} points"
            v = r.get("lod_vs_full")
            if v and v["coverage_lod"] is not None:
                share += (f" (vs full: coverage {v['coverage_lod']:.3f}/{v['coverage_full']:.3f}, background through "
                          f"{v['through_lod']:.3f}/{v['through_full']:.3f}, colour {v['colour_rel_diff'] or 0:.3f}, "
                          f"PSNR {v['psnr_db'] or 0:.1f} dB)")
            print(f"{res:5d}^2 {strands:6d} strands face {face:8s} spp {r['spp']}: render stage {r['warm_render_stage_mean_s']:.3f} s/sample"
                  f"{added} (update {st.get('scene_update', 0):.3f}, gt {st.get('ground_truth', 0):.3f}, "
                  f"beauty {st.get('render', 0):.3f}, sss {st.get('subsurface', 0):.3f}){share}; fastest of 3: "
                  f"beauty {b['beauty']:.3f}, gt cast {b['gt_cast']:.3f}, peel {b['peel']:.3f}, alpha {b['alpha']:.3f}, "
                  f"denoise guides {b['denoise_guides']:.3f}, "
                  f"shape update {b['shape_update']:.3f}",
                  flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    return 0
