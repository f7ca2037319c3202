"""`datagen validate DIR`: a dataset checked against its index and against itself.

Per sample, in order (a sample stops at its first failing file check):
  files     listed files exist, sha256 and size match the index
  exr       opens, holds the layers the manifest asked for, no NaN/Inf in any channel
  usd       opens, every OpenUSD validator (pxr.UsdValidation) passes without errors
  deep      ground truth re-derived from the USD alone agrees with what was recorded:
            - the rig evaluated by UsdSkel with the sample's weights reproduces the posed points
            - landmarks projected through the USD camera land within 0.01 px of the 2D record
            - for every foreground pixel, the point rebuilt from (triangle id, barycentrics)
              and the USD points projects onto the pixel centre and lies at the recorded depth
            - depth at visible landmarks matches the landmark's depth
            - on the torso, garment, glasses and set (EXR layer mesh_triangle_id), the point
              rebuilt from (the part's indexed USD mesh prim, triangle id, barycentrics)
              projects onto the pixel centre and lies at the recorded depth; every pixel of
              an indexed part has an id (_check_mesh_triangles; the set's window continues
              the room's numbering: datagen:meshTriangleIdFirst)
            - the skin mask equals the coverage of the kept region, recomputed by casting rays
              through the USD camera at a mesh built from the USD points (a fresh scene).
            - with parts beyond the face model (legend ids >= 64), that fresh scene also holds
              every labelled shape of the stage: the torso, garment and glasses meshes, the
              scalp groom (identities/<id>/groom.usdc through /World/Hair's transform) and the
              brows, lashes and beard curves (B-splines of the USD widths / 2), and the area
              lights' rectangles as occluders; then the segmentation equals the re-cast's
              first-hit labels, the skin mask its kept coverage (hair and body occlude it), and
              the depth of strand, body, accessory and set pixels the re-cast's (the procedural
              set is /World/Set/Room and /World/Set/Window; painted backplates are misses in both).
              With a hair_orientation layer, the tangent of the USD curve's B-spline centre line
              at each strand pixel's re-cast hit, projected through the USD camera, has the
              recorded angle to 1e-3 rad (mod pi); both channels are 0 off the strands.
              Datasets whose curves carry no datagen:partId (written before it) fall back to
              the head-only cast: pixels whose first hit is a part >= 64 are left out of the
              comparison (checks.skin_mask_hair_pixels_not_rederived) and must not be kept.
  neural    every recorded inpainting variant has its layers; each composite is the render
            where the composite alpha is 1
Every texture a sample's looks read (UsdUVTexture file: the identity's skin maps, the sample's
eyeball textures and wrinkled normal map, the plate) must exist and decode with finite texels.
Quarantined samples must have no files. Every record (and dataset.json) must be free of NaN/Inf.
Identity assets, topology and rig must match assets.sha256.json (recorded at write time, see
datagen.io.checksums) when the dataset has one; a sample whose identity assets changed fails.
Exit status 1 and a per-sample report on any failure.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from .io.shards import DatasetLayout, nonfinite_paths, sha256_file
from .registry import FIRST_FREE_PART_ID
from .render.jit_arrays import jit_array

REPROJECTION_TOL_PX = 0.01
DEPTH_TOL_CM = 1e-3
RIG_TOL_CM = 1e-3
LANDMARK_DEPTH_SLACK_CM = 0.05  # plus the depth spread of the 4 pixel centres around the landmark
LANDMARK_SURFACE_SPREAD_CM = 1.0  # wider spread = a depth edge (silhouette): not comparable
MASK_MISMATCH_TOL = 0.002  # fraction of pixels (float ties on silhouettes)
ORIENTATION_TOL_RAD = 1e-3  # strand angle at the pixel centre vs the USD curves' (mod pi)
# Strand pixels whose angle may differ by more (at least one per sample): where two strands cross
# at the pixel centre within DEPTH_TOL_CM (hair draped onto the body lies in layers), the re-cast
# into the USD curves (head-space float32 points under the head transform) may meet the other one
# first. The quickstart had one such pixel per few thousand (0.021 rad); a wrong transform or
# corrupted angles move far more than this share.
ORIENTATION_OUTLIER_BUDGET = 0.001
ORIENTATION_MIN_SINE = 0.02  # strands within ~1.1 deg of the viewing ray: direction not compared
ORIENTATION_CONF_TOL = 1e-3  # confidence vs the USD re-cast's, per strand pixel
ORIENTATION_CONF_BUDGET = 0.01  # fraction of strand pixels a grazing sub-sample may change (quickstart: <= 0.15 %)
ORIENTATION_CONF_GRAZE_MAX = 2 / 17 + 1e-3  # at most two grazing sub-samples (1/17 each) in one pixel
ALPHA_TOL = 1e-6  # strand-pixel alpha vs the USD re-cast's (both are counts over the same grid)
ALPHA_BUDGET = 0.02  # fraction of strand pixels a grazing sub-sample may change
ALPHA_GRAZE_SUBSAMPLES = 3  # and by at most this many sub-samples in one pixel


@dataclass
class SampleReport:
    shard: int
    index: int
    errors: list = field(default_factory=list)
    checks: dict = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.errors


@dataclass
class Report:
    root: str
    errors: list = field(default_factory=list)  # dataset-level
    samples: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not self.errors and all(s.ok for s in self.samples)

    def to_dict(self) -> dict:
        return {"root": self.root, "ok": self.ok, "errors": self.errors,
                "samples": [{"shard": s.shard, "index": s.index, "ok": s.ok, "errors": s.errors, "checks": s.checks}
                            for s in self.samples]}

    def summary(self) -> str:
        bad = [s for s in self.samples if not s.ok]
        lines = [f"{self.root}: {len(self.samples)} samples checked, {len(bad)} failed, "
                 f"{len(self.errors)} dataset errors -> {'OK' if self.ok else 'FAILED'}"]
        lines += [f"  dataset: {e}" for e in self.errors]
        hair = [s.checks["skin_mask_hair_pixels_not_rederived"] for s in self.samples
                if "skin_mask_hair_pixels_not_rederived" in s.checks]
        if hair:
            lines.append(f"  note: {sum(hair)} hair, body and accessory pixels in {len(hair)} samples left out of the "
                         "skin-mask re-cast (a dataset written before its curves carried datagen:partId: the cast "
                         "traces the head mesh only, so their occlusion is not re-derived)")
        for s in bad:
            lines += [f"  sample {s.index} (shard {s.shard}): {e}" for e in s.errors]
        return "\n".join(lines)


class _Topology:
    """Triangles and part subsets read from the dataset's topology.usdc (not from the model)."""

    def __init__(self, path: Path):
        from pxr import Usd, UsdGeom

        stage = Usd.Stage.Open(str(path))
        mesh = UsdGeom.Mesh(stage.GetDefaultPrim())
        counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
        if not np.all(counts == 3):
            raise ValueError("topology mesh is not all triangles")
        self.triangles = np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int64).reshape(-1, 3)
        self.subsets = {}
        for sub in UsdGeom.Subset.GetGeomSubsets(mesh):
            self.subsets[sub.GetPrim().GetName()] = np.asarray(sub.GetIndicesAttr().Get(), np.int64)
        self._tri_part = None

    def tri_part(self, part_ids: dict) -> np.ndarray:
        """(T,) the legend's part id of every triangle (from the "part" subsets)."""
        if self._tri_part is None:
            out = np.zeros(len(self.triangles), np.int64)
            for name, idx in self.subsets.items():
                if name in part_ids:
                    out[idx] = part_ids[name]
            self._tri_part = out
        return self._tri_part


def validate_dataset(root: Path, deep: bool = True) -> Report:
    from .io import usd as usd_io

    layout = DatasetLayout(root)
    rep = Report(root=str(root))
    if not layout.dataset_json.is_file():
        rep.errors.append("dataset.json missing: not a datagen dataset")
        return rep
    try:
        header = json.loads(layout.dataset_json.read_text())
    except json.JSONDecodeError as exc:
        rep.errors.append(f"dataset.json unreadable: {exc}")
        return rep
    for p in (layout.topology, layout.rig):
        if not p.is_file():
            rep.errors.append(f"{p.name} missing")
        else:
            rep.errors += [f"{p.name}: {e}" for e in usd_io.validate_usd(p)]
    if rep.errors:
        return rep
    from .io.checksums import check_asset_checksums

    asset_errors, identity_errors, _recorded = check_asset_checksums(root)
    rep.errors += asset_errors
    rep.errors += [f"dataset.json: {e}" for e in nonfinite_paths(header)]
    topo = _Topology(layout.topology)
    legend = header["legend"]
    manifest = header["manifest"]
    keep = _keep_triangles(topo, legend["skin_mask"]["kept_vertex_ranges"])
    rendered = np.zeros(len(topo.triangles), bool)
    for part in legend["rendered_parts"]:
        if part not in topo.subsets:
            rep.errors.append(f"legend part {part!r} has no subset in topology.usdc")
            continue
        rendered[topo.subsets[part]] = True
    landmarks = np.asarray(legend.get("landmarks68_vertex_indices", []), np.int64)
    caster = _Caster(topo, rendered) if deep else None

    expected_shards = -(-manifest["job"]["samples"] // manifest["job"]["shard_size"])
    present = layout.committed_shards()
    if len(present) != expected_shards:
        missing = sorted(set(range(expected_shards)) - set(present))
        rep.errors.append(f"{len(present)} of {expected_shards} shards present; missing {missing[:10]}")
    seen = set()
    for shard in present:
        sdir = layout.shard_dir(shard)
        try:
            index = json.loads((sdir / "index.json").read_text())
        except (OSError, json.JSONDecodeError) as exc:
            rep.errors.append(f"shard {shard}: index.json unreadable: {exc}")
            continue
        for rec in index["samples"]:
            sr = SampleReport(shard=shard, index=rec["index"])
            rep.samples.append(sr)
            if rec["index"] in seen:
                sr.errors.append("duplicate sample index")
            seen.add(rec["index"])
            bad = nonfinite_paths(rec)
            if bad:
                sr.errors.append(f"index.json record holds {len(bad)} non-finite values: {', '.join(bad[:5])}"
                                 + (" ..." if len(bad) > 5 else ""))
            ident = rec.get("identity_assets") or ""
            if ident in identity_errors:
                sr.errors.append(f"identity assets {ident} it depends on: {identity_errors[ident][0]}")
            try:
                _check_sample(sr, sdir, rec, manifest, topo, keep, landmarks, caster, legend)
            except Exception as exc:  # a corrupt file must not stop the report
                sr.errors.append(f"{type(exc).__name__}: {exc}")
    return rep


class StagedShardValidator:
    """The validator's own per-sample check (`_check_sample`, the same code `validate` runs),
    for the driver to run on a staged shard before it commits it: a sample the validator
    would fail is quarantined with the validator's reason instead of being committed as ok.
    Built once per job (topology, legend, ray caster); `check` per shard."""

    def __init__(self, root: str | Path, deep: bool = True):
        layout = DatasetLayout(root)
        self.header = json.loads(layout.dataset_json.read_text())
        self.topo = _Topology(layout.topology)
        self.legend = self.header["legend"]
        self.manifest = self.header["manifest"]
        self.keep = _keep_triangles(self.topo, self.legend["skin_mask"]["kept_vertex_ranges"])
        rendered = np.zeros(len(self.topo.triangles), bool)
        for part in self.legend["rendered_parts"]:
            if part in self.topo.subsets:
                rendered[self.topo.subsets[part]] = True
        self.landmarks = np.asarray(self.legend.get("landmarks68_vertex_indices", []), np.int64)
        self.caster = _Caster(self.topo, rendered) if deep else None

    def check(self, staging: Path, index: dict) -> dict[int, list[str]]:
        """sample index -> the validator's errors, for every ok sample it would fail."""
        out = {}
        for rec in index["samples"]:
            if rec.get("status") != "ok":
                continue
            sr = SampleReport(shard=int(index.get("shard", -1)), index=rec["index"])
            bad = nonfinite_paths(rec)
            if bad:
                sr.errors.append(f"index.json record holds {len(bad)} non-finite values: {', '.join(bad[:5])}")
            try:
                _check_sample(sr, Path(staging), rec, self.manifest, self.topo, self.keep, self.landmarks,
                              self.caster, self.legend)
            except Exception as exc:  # noqa: BLE001 - a corrupt file is the sample's failure
                sr.errors.append(f"{type(exc).__name__}: {exc}")
            if sr.errors:
                out[rec["index"]] = sr.errors
        if self.caster is not None:
            # The next shard's renders run in this process: a Mitsuba scene left alive here
            # would join their virtual calls and recompile the path tracer (~15 s per shard).
            self.caster.release()
        return out

    def quarantine_failures(self, staging: Path, index: dict) -> dict[int, list[str]]:
        """check(), then quarantine (io.shards.quarantine_records) what it found; returns it."""
        from .io.shards import quarantine_records

        found = self.check(staging, index)
        if found:
            quarantine_records(Path(staging), index, {k: "validation failed before commit: " + "; ".join(v)[:500]
                                                      for k, v in found.items()})
        return found


def _keep_triangles(topo: _Topology, ranges) -> np.ndarray:
    n = int(topo.triangles.max()) + 1
    inside = np.zeros(n, bool)
    for lo, hi in ranges:
        inside[lo : hi + 1] = True
    return inside[topo.triangles].all(axis=1)


def _check_part_masks(sr, layers, legend) -> None:
    """Every label the legend promises is in the file; visible ⊆ amodal; visible = segmentation."""
    for layer, spec in legend.get("part_mask_layers", {}).items():
        got = layers.get(layer, {})
        for ch in spec["channels"]:
            part = ch.split(".", 1)[1]
            if part not in got:
                sr.errors.append(f"legend label {ch} missing from the EXR")
    vis, amo = layers.get("visible", {}), layers.get("amodal", {})
    for part, v in vis.items():
        if part in amo and np.any((v > 0.5) & ~(amo[part] > 0.5)):
            sr.errors.append(f"visible.{part} not inside amodal.{part} on {int(np.sum((v > 0.5) & ~(amo[part] > 0.5)))} px")
        if "segmentation" in layers and part in legend["parts"]:
            seg = layers["segmentation"] == legend["parts"][part]
            if np.any(seg != (v > 0.5)):
                sr.errors.append(f"visible.{part} disagrees with the segmentation")


def _check_neural(sr, layers, rec) -> None:
    """Each recorded inpainting variant has its projection and composite; every composite is the
    render bit for bit wherever the composite alpha keeps it (alpha = 1); the crop's edge is no
    seam (composite.seam_ratio <= MAX_SEAM_RATIO); composite_segmentation labels every painted
    pixel 'inpainted'. A skipped completion (projection.keep = rendered) wrote no layers.
    Datasets written before the composite kept HDR (no "keep" in the record) are compared up to
    the display clip, as they were made."""
    from .composite import MAX_SEAM_RATIO, seam_ratio
    from .display import to_display
    from .io.exr import variant_layer
    from .registry import INPAINTED_LABEL

    neural = rec.get("neural")
    if not neural:
        return
    if neural.get("skipped") and "variants" not in neural:
        extra = [k for k in layers if k.startswith(("projection", "composite", "neural_"))]
        if extra:
            sr.errors.append(f"completion was skipped ({neural.get('reason', '')}) yet the EXR holds {extra}")
        return
    variants = [v["variant"] for v in neural.get("variants", [{"variant": 0}])]
    beauty, alpha = layers.get("beauty"), layers.get("neural_alpha")
    exact = "keep" in neural
    worst, worst_seam = 0.0, 0.0
    for v in variants:
        for base in ("projection", "composite"):
            if variant_layer(base, v) not in layers:
                sr.errors.append(f"variant {v}: EXR lacks {variant_layer(base, v)}")
        comp = layers.get(variant_layer("composite", v))
        if comp is None or beauty is None or alpha is None:
            continue
        if exact:
            kept = alpha >= 1.0
            if kept.any() and not np.array_equal(comp[kept], beauty[kept]):
                sr.errors.append(f"variant {v}: composite differs from the render where alpha = 1 "
                                 f"on {int(np.sum(np.any(comp[kept] != beauty[kept], axis=-1)))} px")
            if "neural_valid" in layers:
                e = neural["exposure"]
                worst_seam = max(worst_seam, seam_ratio(to_display(comp, e), layers["neural_valid"] > 0.5,
                                                        to_display(beauty, e)))
            continue
        kept = (alpha >= 1.0) & np.all(beauty * neural["exposure"] < 0.999, axis=-1)
        if kept.any():
            rel = np.abs(comp[kept] - beauty[kept]) / np.maximum(np.abs(beauty[kept]), 1e-4)
            worst = max(worst, float(rel.max()))
    if exact:
        sr.checks["seam_ratio"] = worst_seam
        if worst_seam > MAX_SEAM_RATIO:
            sr.errors.append(f"seam at the generator crop's edge: ratio {worst_seam:.2f} > {MAX_SEAM_RATIO}")
        if "composite_segmentation" in layers and "segmentation" in layers and alpha is not None:
            want = np.where(alpha >= 1.0, layers["segmentation"], INPAINTED_LABEL)
            if not np.array_equal(layers["composite_segmentation"], want):
                sr.errors.append("composite_segmentation: not the render's labels where kept and "
                                 f"{INPAINTED_LABEL} (inpainted) where painted")
        return
    sr.checks["composite_kept_max_rel_err"] = worst
    if worst > 5e-3:  # float32 sRGB encode/decode round trip is ~1e-6
        sr.errors.append(f"composite differs from the render where alpha = 1 (max relative error {worst:.2e})")


def _check_sample(sr, sdir, rec, manifest, topo, keep, landmarks, caster, legend=None) -> None:
    from .io import usd as usd_io
    from .io.exr import read_exr

    if rec["status"] != "ok":
        if rec.get("files"):
            sr.errors.append(f"status {rec['status']} but files were written")
        sr.checks["quarantined"] = rec.get("reason", "")
        return
    for key in ("exr", "usd"):
        if key not in rec["files"]:
            sr.errors.append(f"index lists no {key} file")
    for key, f in rec["files"].items():
        p = sdir / f["path"]
        if not p.is_file():
            sr.errors.append(f"{f['path']}: missing")
        elif p.stat().st_size != f["bytes"]:
            sr.errors.append(f"{f['path']}: {p.stat().st_size} bytes, index says {f['bytes']}")
        elif sha256_file(p) != f["sha256"]:
            sr.errors.append(f"{f['path']}: sha256 mismatch")
    if sr.errors:
        return
    try:
        layers, _ = read_exr(sdir / rec["files"]["exr"]["path"])
    except Exception as exc:
        sr.errors.append(f"{rec['files']['exr']['path']}: cannot be read as EXR: {exc}")
        return
    want = set(manifest["render"]["passes"]) - {"part_masks"}
    missing = sorted(want - set(layers))
    if missing:
        sr.errors.append(f"EXR lacks requested layers {missing}")
    for name, arr in layers.items():
        for sub, a in (arr.items() if isinstance(arr, dict) else [("", arr)]):
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                sr.errors.append(f"EXR layer {name}{'.' + sub if sub else ''}: "
                                 f"{int(np.sum(~np.isfinite(a)))} NaN/Inf values")
    _check_part_masks(sr, layers, legend)
    _check_neural(sr, layers, rec)
    usd_path = sdir / rec["files"]["usd"]["path"]
    errs = usd_io.validate_usd(usd_path)
    sr.errors += [f"USD: {e}" for e in errs]
    if not errs:
        _check_look_textures(sr, usd_path)
    if sr.errors or caster is None:
        return

    st = usd_io.read_sample_stage(usd_path)
    pts = st["points"].astype(np.float64)
    rig = usd_io.evaluate_rig(usd_path)
    err = float(np.abs(rig - pts).max())
    sr.checks["rig_max_err_cm"] = err
    if err > RIG_TOL_CM:
        sr.errors.append(f"rig evaluated with the sample's weights is {err:.4g} cm off the posed points")

    cam = st["camera"]
    wfc = np.asarray(cam["world_from_camera"], np.float64)
    cfw = np.linalg.inv(wfc)
    if len(landmarks):
        xy = usd_io.project_points(usd_path, pts[landmarks])
        rec_xy = np.asarray(rec["landmarks68"]["xy"], np.float64)
        lm_err = float(np.abs(xy - rec_xy).max())
        sr.checks["landmark_max_err_px"] = lm_err
        if lm_err > REPROJECTION_TOL_PX:
            k = int(np.argmax(np.abs(xy - rec_xy).max(axis=1)))
            sr.errors.append(f"landmark {k}: recorded {rec_xy[k].round(4).tolist()} but the USD camera "
                             f"projects it to {xy[k].round(4).tolist()} ({lm_err:.4g} px)")
    _check_backplate(sr, rec, usd_path, layers, cam)
    tri = layers.get("triangle_id")
    if tri is not None and "barycentric" in layers:
        fg = tri >= 0
        rows, cols = np.nonzero(fg)
        t = tri[fg]
        b = layers["barycentric"][fg].astype(np.float64)
        v = pts[topo.triangles[t]]
        p = (1 - b[:, :1] - b[:, 1:]) * v[:, 0] + b[:, :1] * v[:, 1] + b[:, 1:] * v[:, 2]
        xy = usd_io.project_points(usd_path, p)
        d = np.hypot(xy[:, 0] - (cols + 0.5), xy[:, 1] - (rows + 0.5))
        sr.checks["pixel_reprojection_max_px"] = float(d.max()) if d.size else 0.0
        if d.size and d.max() > REPROJECTION_TOL_PX:
            sr.errors.append(f"{int(np.sum(d > REPROJECTION_TOL_PX))} pixels: surface point from triangle id + "
                             f"barycentrics projects {d.max():.4g} px from the pixel centre")
        if "depth" in layers:
            z = p @ cfw[2, :3] + cfw[2, 3]
            dz = np.abs(z - layers["depth"][fg])
            sr.checks["depth_max_err_cm"] = float(dz.max()) if dz.size else 0.0
            if dz.size and dz.max() > DEPTH_TOL_CM:
                sr.errors.append(f"depth differs from the rebuilt surface by up to {dz.max():.4g} cm")
            if len(landmarks):
                _check_landmark_depth(sr, layers, rec, pts[landmarks] @ cfw[2, :3] + cfw[2, 3], cam)
    if "mesh_triangle_id" in layers:
        _check_mesh_triangles(sr, layers, usd_path, cfw)
    shapes = usd_io.read_labelled_shapes(usd_path) if (legend and _has_extra_parts(legend)) else None
    # Every labelled shape is in the stage (curves written before they carried their part are
    # not): the re-cast holds the whole scene and re-derives every pixel's label.
    whole = shapes is not None and not shapes["unlabelled_curves"]
    if "skin_mask" in layers or (whole and "segmentation" in layers):
        cast = caster.cast(pts, cam, shapes=shapes if whole else None, lights=st["lights"] if whole else ())
        hit_tri = cast["triangle"]
        mask_usd = (hit_tri >= 0) & keep[np.maximum(hit_tri, 0)]
        if whole and "segmentation" in layers:
            _check_labels(sr, layers, legend, topo, cast, cfw)
            if "hair_orientation" in layers:
                _check_hair_orientation(sr, layers, cast, usd_path, wfc[:3, 3], shapes["curves"], cam)
            if "alpha" in layers and shapes["curves"] and "curve_rays" in cast:
                _check_strand_alpha(sr, layers["alpha"], layers["segmentation"], cast, shapes["curves"], cam,
                                    int(manifest["render"].get("alpha_edge_grid", 0)))
    if "skin_mask" in layers:
        kept = layers["skin_mask"] > 0.5
        hair = np.zeros_like(kept) if whole else _hair_pixels(sr, layers, legend, kept, mask_usd)
        mism = float(np.mean((mask_usd != kept) & ~hair))
        sr.checks["skin_mask_mismatch_fraction"] = mism
        if mism > MASK_MISMATCH_TOL:
            sr.errors.append(f"skin mask differs from the kept region's coverage on {mism:.2%} of pixels")


def _check_look_textures(sr, usd_path) -> None:
    """Every texture a look of the sample's USD reads (UsdUVTexture file: the identity's skin
    maps, the sample's eyeball textures and wrinkled normal map, the plate) exists, decodes as
    an EXR with finite texels, and, for the eyeballs and the skin, is the size of its kind."""
    from .io import usd as usd_io

    sizes: dict[str, set] = {}
    n = 0
    for shader, asset, path in usd_io.look_texture_assets(usd_path):
        n += 1
        try:
            shape = _decoded_texture_shape(str(path), *_stat_key(path))
        except FileNotFoundError:
            sr.errors.append(f"look {shader}: texture {asset} is missing")
            continue
        except Exception as exc:
            sr.errors.append(f"look {shader}: texture {asset} does not decode: {exc}")
            continue
        if shape is None:
            sr.errors.append(f"look {shader}: texture {asset} holds non-finite texels")
            continue
        kind = "eyeball" if "/M_Iris" in shader else "skin" if "/skin/" in shader else None
        if kind:
            sizes.setdefault(kind, set()).add(shape[:2])
    sr.checks["look_textures"] = n
    for kind, got in sizes.items():
        if len(got) > 1:
            sr.errors.append(f"the {kind} looks' textures differ in size: {sorted(got)}")


def _stat_key(path) -> tuple[int, int]:
    st = Path(path).stat()  # FileNotFoundError for a missing file
    return st.st_size, st.st_mtime_ns


@lru_cache(maxsize=256)
def _decoded_texture_shape(path: str, size: int, mtime_ns: int) -> tuple | None:
    """The texture's shape, None when a texel is not finite; cached per file version (an
    identity's maps are read by each of its samples)."""
    from .io.exr import read_texture

    a = read_texture(path)
    return tuple(a.shape) if np.all(np.isfinite(a)) else None


def _check_backplate(sr, rec, usd_path, layers, cam) -> None:
    """A backplate sample's USD holds the plate's card: it fills the frame exactly (its corners
    project to the frame's corners), lies behind every surface the depth layer holds, and its
    texture is the sample's listed plate file."""
    from .io import usd as usd_io

    bg = (rec.get("params") or {}).get("background") or {}
    if bg.get("kind") != "backplate":
        return
    card = usd_io.read_backplate(usd_path)
    if card is None:
        sr.errors.append("a backplate sample's USD holds no plate card (/World/Background/Plate)")
        return
    xy = usd_io.project_points(usd_path, card["points"])
    w, h = cam["width"], cam["height"]
    corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], np.float64)
    err = float(np.abs(xy - corners).max())
    sr.checks["backplate_card_corner_err_px"] = err
    if err > REPROJECTION_TOL_PX:
        sr.errors.append(f"the plate card's corners project {err:.4g} px from the frame's corners")
    listed = (rec["files"].get("plate") or {}).get("path")
    if listed is None or Path(card["texture"]).name != listed:
        sr.errors.append(f"the plate card's texture {Path(card['texture']).name} is not the sample's plate file {listed}")
    depth = layers.get("depth")
    if depth is not None and np.any(depth > 0) and float(depth.max()) >= card["depth_cm"]:
        sr.errors.append(f"a surface at depth {float(depth.max()):.4g} cm lies behind the plate card "
                         f"({card['depth_cm']:.4g} cm)")


def _check_mesh_triangles(sr, layers, usd_path, cfw) -> None:
    """Dense correspondence on the torso, garment, glasses and set: every pixel with a
    mesh_triangle_id names a triangle of a USD mesh prim of its part (the prims that carry
    datagen:meshTriangleIdLayer and the pixel's datagen:partId; a prim's row k is id
    datagen:meshTriangleIdFirst + k); the point rebuilt from that triangle's USD points and the
    pixel's barycentrics projects through the USD camera onto the pixel centre and lies at the
    pixel's depth. Every pixel of an indexed part has an id."""
    from .io import usd as usd_io

    tri = layers["mesh_triangle_id"]
    fg = tri >= 0
    sr.checks["mesh_triangle_pixels"] = int(fg.sum())
    if "segmentation" not in layers or "barycentric" not in layers:
        if np.any(fg):
            sr.errors.append("mesh_triangle_id needs the segmentation and barycentric layers to be checked")
        return
    meshes = usd_io.read_indexed_meshes(usd_path)
    seg = layers["segmentation"].astype(np.int64)
    missing = np.isin(seg, list(meshes)) & ~fg
    if np.any(missing):
        sr.errors.append(f"{int(missing.sum())} pixels of parts {sorted(np.unique(seg[missing]).tolist())} "
                         "carry no mesh_triangle_id")
    rows, cols = np.nonzero(fg)
    if rows.size == 0:
        return
    t, pid = tri[fg].astype(np.int64), seg[fg]
    b = layers["barycentric"][fg].astype(np.float64)
    p = np.zeros((len(t), 3))
    ok = np.zeros(len(t), bool)
    for part in np.unique(pid):
        on = pid == part
        if int(part) not in meshes:
            sr.errors.append(f"{int(on.sum())} pixels of part {int(part)} carry a mesh_triangle_id but the USD "
                             "has no indexed mesh prim for that part")
            continue
        for _, first, pts, faces in meshes[int(part)]:
            idx = np.nonzero(on & (t >= first) & (t < first + len(faces)))[0]
            v = pts[faces[t[idx] - first]]
            bb = b[idx]
            p[idx] = (1 - bb[:, :1] - bb[:, 1:]) * v[:, 0] + bb[:, :1] * v[:, 1] + bb[:, 1:] * v[:, 2]
            ok[idx] = True
        stray = on & ~ok
        if np.any(stray):
            sr.errors.append(f"{int(stray.sum())} pixels of part {int(part)}: mesh_triangle_id outside the "
                             "triangles of the part's USD prims")
    if not np.any(ok):
        return
    xy = usd_io.project_points(usd_path, p[ok])
    d = np.hypot(xy[:, 0] - (cols[ok] + 0.5), xy[:, 1] - (rows[ok] + 0.5))
    sr.checks["mesh_triangle_reprojection_max_px"] = float(d.max())
    if d.max() > REPROJECTION_TOL_PX:
        sr.errors.append(f"{int(np.sum(d > REPROJECTION_TOL_PX))} pixels: surface point from mesh_triangle_id + "
                         f"barycentrics and the USD mesh projects {d.max():.4g} px from the pixel centre")
    if "depth" in layers:
        z = p[ok] @ cfw[2, :3] + cfw[2, 3]
        dz = np.abs(z - layers["depth"][rows[ok], cols[ok]])
        sr.checks["mesh_triangle_depth_max_err_cm"] = float(dz.max())
        if dz.max() > DEPTH_TOL_CM:
            sr.errors.append(f"depth differs from the surface rebuilt from mesh_triangle_id by up to {dz.max():.4g} cm")


def _has_extra_parts(legend) -> bool:
    return any(i >= FIRST_FREE_PART_ID for i in legend.get("parts", {}).values())


def _check_hair_orientation(sr, layers, cast, usd_path, eye, curves, cam: dict) -> None:
    """The strand-orientation map (render/orientation.py) re-derived from the USD curves: where
    the re-cast's first hit is a curve with the recorded label and depth, the tangent of that
    curve's B-spline centre line (the USD points of the hit segment, at the hit's parameter),
    projected through the USD camera, has the recorded angle (mod pi) to ORIENTATION_TOL_RAD.
    Left out (counted): strands within ORIENTATION_MIN_SINE of the viewing ray (a dot: its image
    direction is ill-conditioned) and grazing pixels whose depth differs (budgeted in
    _check_labels). Off the strands both channels are 0; the angle lies in [0, pi) and the
    confidence in [0, 1] everywhere."""
    from .io import usd as usd_io
    from .render.orientation import along_ray_sine, bspline_point_tangent, projected_angle

    angle, conf = layers["hair_orientation"][..., 0], layers["hair_orientation"][..., 1]
    if np.any((angle < 0) | (angle >= np.pi)) or np.any((conf < 0) | (conf > 1)):
        sr.errors.append("hair_orientation: angle outside [0, pi) or confidence outside [0, 1]")
    seg = layers["segmentation"]
    strand = np.isin(seg, sorted({c[2] for c in curves}))
    off = ~strand & ((angle != 0) | (conf != 0))
    if np.any(off):
        sr.errors.append(f"hair_orientation: {int(off.sum())} pixels off the strands are not 0")
    curve = cast.get("curve", np.full(angle.shape, -1))
    on = (curve >= 0) & (cast["label"] == seg)
    if "depth" in layers:
        on &= np.abs(cast["depth"] - layers["depth"]) <= DEPTH_TOL_CM
    rows, cols = np.nonzero(on)
    pts, tan = np.zeros((rows.size, 3)), np.zeros((rows.size, 3))
    for i, (_, _, _, ctrl, _) in enumerate(curves):
        sel = curve[rows, cols] == i
        if not np.any(sel):
            continue
        k = ctrl.shape[1]  # k control points per strand: k - 3 cubic segments
        prim = cast["curve_segment"][rows[sel], cols[sel]]
        strand_i, first = prim // (k - 3), prim % (k - 3)
        cp = np.asarray(ctrl, np.float32).astype(np.float64)[strand_i[:, None], first[:, None] + np.arange(4)]
        pts[sel], tan[sel] = bspline_point_tangent(cp, cast["curve_u"][rows[sel], cols[sel]])
    sine = along_ray_sine(pts, tan, eye)
    ok = sine >= ORIENTATION_MIN_SINE
    usd = projected_angle(lambda q: usd_io.project_points(usd_path, q), pts[ok], tan[ok])
    d = np.abs(np.mod(angle[rows[ok], cols[ok]] - usd + np.pi / 2, np.pi) - np.pi / 2)
    sr.checks["hair_orientation_checked_pixels"] = int(ok.sum())
    sr.checks["hair_orientation_foreshortened_pixels"] = int((~ok).sum())
    sr.checks["hair_orientation_max_err_rad"] = float(d.max()) if d.size else 0.0
    sr.checks["hair_orientation_median_err_rad"] = float(np.median(d)) if d.size else 0.0
    bad = int(np.sum(d > ORIENTATION_TOL_RAD))
    sr.checks["hair_orientation_outlier_pixels"] = bad
    if bad > max(1, int(ORIENTATION_OUTLIER_BUDGET * d.size)):
        sr.errors.append(f"hair_orientation: {bad} strand pixels differ from the USD curves' projected tangent "
                         f"by up to {d.max():.4g} rad (budget {max(1, int(ORIENTATION_OUTLIER_BUDGET * d.size))} "
                         f"of {d.size} checked pixels)")
    if "curve_rays" in cast:
        _check_hair_orientation_confidence(sr, conf, strand & (curve >= 0), cast, usd_path, curves, cam)


def _curve_angles(hits: dict, usd_path, curves) -> np.ndarray:
    """(N,) projected centre-line angle of each hit on a USD curve (hits["curve"] >= 0), 0 elsewhere."""
    from .io import usd as usd_io
    from .render.orientation import bspline_point_tangent, projected_angle

    a = np.zeros(len(hits["curve"]))
    for i, (_, _, _, ctrl, _) in enumerate(curves):
        sel = np.flatnonzero(hits["curve"] == i)
        if not sel.size:
            continue
        k = ctrl.shape[1]
        prim = hits["segment"][sel]
        strand_i, first = prim // (k - 3), prim % (k - 3)
        cp = np.asarray(ctrl, np.float32).astype(np.float64)[strand_i[:, None], first[:, None] + np.arange(4)]
        pts, tan = bspline_point_tangent(cp, hits["u"][sel])
        a[sel] = projected_angle(lambda q: usd_io.project_points(usd_path, q), pts, tan)
    return a


def _check_strand_alpha(sr, alpha, seg, cast, curves, cam: dict, edge_grid: int) -> None:
    """The alpha of strand pixels (the centre on a curve) re-derived from the USD, as
    render/passes.coverage_alpha makes it: the fraction of the edge_grid x edge_grid sub-pixel
    cell centres whose ray, cast through the USD camera into the stage's scene (head, labelled
    meshes, curves, area-light panels), meets anything -- or 1 where the pixel and its 8
    neighbours meet something at their centres and at all 4 x 4 positions (the renderer
    refines only pixels near a possible gap). A sub-sample grazing a strand can meet it in one
    cast and miss it in the other (float rounding of the rays): such pixels are counted
    against ALPHA_BUDGET, and none may differ by more than ALPHA_GRAZE_SUBSAMPLES sub-samples.
    Every alpha lies in [0, 1]."""
    from scipy.ndimage import binary_dilation

    from .render.passes import ALPHA_EDGE_REACH, ALPHA_GRID, film_rays, in_fixed_batches, sub_pixel_grid
    from .sampling import CameraSpec

    if np.any((alpha < 0) | (alpha > 1)):
        sr.errors.append("alpha: values outside [0, 1]")
    n = edge_grid if edge_grid > ALPHA_GRID else ALPHA_GRID
    strand = np.isin(seg, sorted({c[2] for c in curves}))
    px = np.flatnonzero(strand.reshape(-1))
    if not px.size:
        return
    c = CameraSpec.from_dict(cam)

    def covered(pixels, grid):
        o, d = film_rays(c, *sub_pixel_grid(pixels, c.width, grid))
        hit = in_fixed_batches(lambda oo, dd: cast["curve_rays"](oo, dd)["hit"], o, d)
        return hit.reshape(grid * grid, pixels.size).mean(axis=0)

    if n > ALPHA_GRID:  # which strand pixels the renderer refined (passes.edge_pixels' gap test)
        near = np.flatnonzero(binary_dilation(strand, iterations=ALPHA_EDGE_REACH).reshape(-1))
        gap = np.zeros(strand.size, bool)
        gap[near] = (covered(near, ALPHA_GRID) < 1) | (covered(near, 1) < 1)
        refined = binary_dilation(gap.reshape(strand.shape), iterations=ALPHA_EDGE_REACH).reshape(-1)[px]
        # The edge grid is cast on the refined pixels only (the rest are 1 either way): under
        # long hair most strand pixels are covered all around.
        usd = np.ones(px.size)
        if refined.any():
            usd[refined] = covered(px[refined], n)
        sr.checks["alpha_strand_refined_pixels"] = int(refined.sum())
    else:
        usd = covered(px, n)
    diff = np.abs(alpha.reshape(-1)[px].astype(np.float64) - usd)
    off = diff > ALPHA_TOL
    sr.checks["alpha_strand_checked_pixels"] = int(px.size)
    sr.checks["alpha_strand_grid"] = int(n)
    sr.checks["alpha_strand_differing_fraction"] = float(off.mean())
    sr.checks["alpha_strand_max_err"] = float(diff.max())
    if off.mean() > ALPHA_BUDGET or diff.max() > ALPHA_GRAZE_SUBSAMPLES / (n * n) + ALPHA_TOL:
        sr.errors.append(f"alpha: strand-pixel coverage differs from the USD re-cast's ({n}x{n} grid) on "
                         f"{off.mean():.2%} of strand pixels (budget {ALPHA_BUDGET:.0%}), by up to {diff.max():.3g}")


def _check_hair_orientation_confidence(sr, conf, pixels, cast, usd_path, curves, cam: dict) -> None:
    """The confidence re-derived from the USD: the doubled-angle coherence over the pixel centre
    and the ORIENTATION_GRID x ORIENTATION_GRID sub-pixel cell centres (render/orientation.py),
    cast into the stage's scene through the USD camera. A sub-sample grazing a strand's edge can
    meet it in one cast and miss it (or meet the strand behind) in the other, which moves that
    pixel by 1/17 to 2/17: such pixels are counted against ORIENTATION_CONF_BUDGET, and none may
    differ by more than that."""
    from .render.orientation import ORIENTATION_GRID
    from .render.passes import film_rays
    from .sampling import CameraSpec

    rows, cols = np.nonzero(pixels)
    if not rows.size:
        return
    n = ORIENTATION_GRID
    cam = CameraSpec.from_dict(cam)
    f = (np.arange(n) + 0.5) / n
    gx = (cols[None, None, :] + f[None, :, None]).repeat(n, axis=0).ravel()
    gy = (rows[None, None, :] + f[:, None, None]).repeat(n, axis=1).ravel()
    grid = cast["curve_rays"](*film_rays(cam, gx, gy))
    centre = {"curve": cast["curve"][rows, cols], "segment": cast["curve_segment"][rows, cols],
              "u": cast["curve_u"][rows, cols]}
    a = np.concatenate([_curve_angles(centre, usd_path, curves), _curve_angles(grid, usd_path, curves)])
    hit = np.concatenate([centre["curve"], grid["curve"]]) >= 0
    a, hit = a.reshape(1 + n * n, rows.size), hit.reshape(1 + n * n, rows.size)
    c = np.where(hit, np.cos(2 * a), 0.0).sum(axis=0)
    s = np.where(hit, np.sin(2 * a), 0.0).sum(axis=0)
    usd = np.clip(np.hypot(c, s) / (1 + n * n), 0.0, 1.0)
    d = np.abs(conf[rows, cols].astype(np.float64) - usd)
    off = d > ORIENTATION_CONF_TOL
    sr.checks["hair_orientation_confidence_checked_pixels"] = int(rows.size)
    sr.checks["hair_orientation_confidence_differing_fraction"] = float(off.mean())
    sr.checks["hair_orientation_confidence_median_err"] = float(np.median(d))
    sr.checks["hair_orientation_confidence_max_err"] = float(d.max())
    if off.mean() > ORIENTATION_CONF_BUDGET or d.max() > ORIENTATION_CONF_GRAZE_MAX:
        sr.errors.append(f"hair_orientation: confidence differs from the USD re-cast's on {off.mean():.2%} of "
                         f"strand pixels (budget {ORIENTATION_CONF_BUDGET:.0%}), by up to {d.max():.3g}")


def _check_labels(sr, layers, legend, topo, cast, cfw) -> None:
    """The segmentation re-derived from the stage alone: per pixel, the part of the first surface
    a pixel-centre ray meets among the head's rendered triangles, every labelled mesh and curve
    of the stage (torso, garment, glasses, scalp hair, brows, lashes, beard) and the area-light
    panels (unlabelled occluders, as in the render's casts). Pixels the stage cannot explain
    are left out and counted: the procedural set (not in the USD) and painted backplates
    (a miss in both, labelled "background" in the render)."""
    parts = legend.get("parts", {})
    seg = layers["segmentation"].astype(np.int64)
    usd = np.where(cast["triangle"] >= 0, topo.tri_part(parts)[np.maximum(cast["triangle"], 0)], cast["label"])
    if "background" in parts:
        seg = np.where(seg == parts["background"], 0, seg)
    # The set is in the stage since it carries /World/Set; datasets from before skip its pixels.
    in_stage = cast.get("set_in_stage", False)
    skip = (seg == parts["set"]) if ("set" in parts and not in_stage) else np.zeros(seg.shape, bool)
    if "inpainted" in parts:
        skip |= seg == parts["inpainted"]
    diff = (usd != seg) & ~skip
    frac = float(np.mean(diff))
    sr.checks["segmentation_rederived_mismatch_fraction"] = frac
    sr.checks["segmentation_rederived_skipped_pixels"] = int(skip.sum())
    if frac > MASK_MISMATCH_TOL:
        worst = np.unique(seg[diff], return_counts=True)
        sr.errors.append(f"segmentation differs from the labels re-cast from the USD on {frac:.2%} of pixels "
                         f"(recorded labels there: {dict(zip(worst[0].tolist(), worst[1].tolist()))})")
    # Depth of the labelled shapes (triangle pixels are checked through their barycentrics). A
    # pixel-centre ray that grazes a strand can meet it in one cast and the strand behind (same
    # label) in the other: such grazing pixels are counted against the same float-tie budget as
    # label mismatches; every other pixel must agree to DEPTH_TOL_CM.
    if "depth" in layers:
        on = (cast["label"] > 0) & (usd == seg) & ~skip
        if np.any(on):
            dz = np.abs(cast["depth"][on] - layers["depth"][on])
            bad = dz > DEPTH_TOL_CM
            sr.checks["labelled_shape_depth_max_err_cm"] = float(dz[~bad].max()) if np.any(~bad) else 0.0
            sr.checks["labelled_shape_depth_grazing_pixels"] = int(bad.sum())
            if (frac + bad.sum() / seg.size) > MASK_MISMATCH_TOL:
                sr.errors.append(f"depth of {int(bad.sum())} strand/body/accessory pixels differs from the re-cast "
                                 f"USD shapes by up to {dz.max():.4g} cm (with the label mismatches, more than "
                                 f"{MASK_MISMATCH_TOL:.1%} of pixels)")


def _hair_pixels(sr, layers, legend, kept, mask_usd) -> np.ndarray:
    """Pixels whose first hit is hair (not in the USD yet, so not re-derivable): see the module
    docstring. Records what was left out; a mask that keeps a hair pixel is an error."""
    none = np.zeros_like(kept)
    # Every part kind beyond the face model's (ids >= 64: hair, torso, garment, glasses) is
    # missing from the re-cast's head mesh.
    extra = [i for i in (legend or {}).get("parts", {}).values() if i >= FIRST_FREE_PART_ID]
    if not extra:
        return none
    if "segmentation" in layers:
        hair = np.isin(layers["segmentation"], extra)
        how = "segmentation"
    elif "triangle_id" in layers and "depth" in layers:
        hair = (layers["triangle_id"] < 0) & (layers["depth"] > 0)
        how = "no triangle, depth > 0"
    else:
        hair = mask_usd & ~kept  # one-sided: only pixels the re-cast keeps and the mask does not
        how = "one-sided (no segmentation, triangle_id or depth layer)"
    sr.checks["skin_mask_hair_pixels_not_rederived"] = int(hair.sum())
    sr.checks["skin_mask_hair_pixels_from"] = how
    if np.any(kept & hair):
        sr.errors.append(f"skin mask keeps {int(np.sum(kept & hair))} hair pixels")
    return hair


def _check_landmark_depth(sr, layers, rec, lz, cam) -> None:
    """Visible landmarks against the depth map, bilinearly interpolated between the 4 pixel
    centres around each landmark, where those 4 lie on one continuous surface."""
    depth, tri = layers["depth"], layers["triangle_id"]
    vis = np.asarray(rec["landmarks68"]["visible"], bool)
    xy = np.asarray(rec["landmarks68"]["xy"], np.float64)
    worst, checked = 0.0, 0
    for k in np.nonzero(vis)[0]:
        fx, fy = xy[k, 0] - 0.5, xy[k, 1] - 0.5  # continuous index of pixel centres
        c0, r0 = int(np.floor(fx)), int(np.floor(fy))
        if not (0 <= c0 < cam["width"] - 1 and 0 <= r0 < cam["height"] - 1):
            continue
        quad = depth[r0 : r0 + 2, c0 : c0 + 2].astype(np.float64)
        if np.any(tri[r0 : r0 + 2, c0 : c0 + 2] < 0) or np.ptp(quad) > LANDMARK_SURFACE_SPREAD_CM:
            continue
        ax, ay = fx - c0, fy - r0
        z = (quad[0, 0] * (1 - ax) * (1 - ay) + quad[0, 1] * ax * (1 - ay)
             + quad[1, 0] * (1 - ax) * ay + quad[1, 1] * ax * ay)
        err = abs(z - lz[k])
        checked += 1
        # A crease narrower than the pixel spacing (closed lips at the inner-lip landmarks) is
        # invisible to the pixel centres: allow the depth one pixel spans at this distance.
        footprint = lz[k] / cam["fx"]
        if err > LANDMARK_DEPTH_SLACK_CM + np.ptp(quad) + footprint:
            sr.errors.append(f"landmark {k}: depth map says {z:.3f} cm at its position, the mesh {lz[k]:.3f} cm")
        worst = max(worst, err)
    sr.checks["landmark_depth_checked"] = checked
    sr.checks["landmark_depth_max_err_cm"] = worst


class _Caster:
    """Pixel-centre ray caster over the rendered triangles of the USD mesh (a fresh scene), and,
    when a sample's stage holds labelled shapes, over those too (meshes, B-spline curves, and
    the area lights' rectangles as occluders), rebuilt from the stage alone.

    As the renderer does (render/contributors), a scene is built once per structure (how many
    shapes, of what sizes) and later samples only write new positions through `traverse`."""

    def __init__(self, topo: _Topology, rendered: np.ndarray):
        from .render.mitsuba_env import mitsuba

        self.mi = mitsuba()
        self.tri_ids = np.nonzero(rendered)[0]
        self.faces = topo.triangles[self.tri_ids]
        self.n_vertices = int(topo.triangles.max()) + 1
        self._scenes: dict = {}

    def release(self) -> None:
        """Free the cached scenes. Dr.Jit traces a virtual call over every live instance of
        a Mitsuba type in the process, so these shapes change the renderer's kernels while
        they exist; a scene is cheap to rebuild (once per shard), its kernels come back
        from the cache."""
        self._scenes.clear()

    def _head_mesh(self):
        mi = self.mi
        mesh = mi.Mesh("validate", self.n_vertices, len(self.faces))
        p = mi.traverse(mesh)
        p["faces"] = jit_array(mi.UInt32, self.faces.astype(np.uint32).ravel())
        p["vertex_positions"] = jit_array(mi.Float, np.zeros(self.n_vertices * 3, np.float32))
        p.update()
        return mesh

    def _mesh(self, name, points, faces):
        mi = self.mi
        mesh = mi.Mesh(name, len(points), len(faces))
        p = mi.traverse(mesh)
        p["faces"] = jit_array(mi.UInt32, np.asarray(faces, np.uint32).ravel())
        p["vertex_positions"] = jit_array(mi.Float, np.asarray(points, np.float32).ravel())
        p.update()
        return mesh

    def _scene(self, shapes, rects):
        """(scene, params, [(key, part id)]) for this structure, cached."""
        key = (tuple((len(p), len(f)) for _, _, _, p, f in shapes["meshes"]) if shapes else (),
               tuple(c.shape[:2] for _, _, _, c, _ in shapes["curves"]) if shapes else (), len(rects))
        hit = self._scenes.get(key)
        if hit is not None:
            return hit
        from .render.contributors.hair import curve_shape

        mi = self.mi
        desc = {"type": "scene", "head": self._head_mesh()}
        labels = []
        for i, (_, _, pid, pts, faces) in enumerate(shapes["meshes"] if shapes else ()):
            desc[f"mesh{i}"] = self._mesh(f"mesh{i}", pts, faces)
            labels.append((f"mesh{i}", pid))
        for i, (_, _, pid, ctrl, _) in enumerate(shapes["curves"] if shapes else ()):
            desc[f"curve{i}"] = curve_shape(mi, ctrl.shape[0], ctrl.shape[1])
            labels.append((f"curve{i}", pid))
        for i in range(len(rects)):
            desc[f"rect{i}"] = {"type": "rectangle"}
            labels.append((f"rect{i}", 0))
        scene = mi.load_dict(desc)
        hit = (scene, mi.traverse(scene), labels)
        if len(self._scenes) > 4:  # structures change with identities; keep a few
            self._scenes.clear()
        self._scenes[key] = hit
        return hit

    def cast(self, points: np.ndarray, cam: dict, shapes=None, lights=()) -> dict:
        """{"triangle": (H, W) head triangle id or -1, "label": (H, W) part id of a labelled
        shape (0: a miss, the head or an occluder), "depth": (H, W) camera z of the first hit}."""
        import drjit as dr

        from .render.passes import pixel_rays
        from .sampling import CameraSpec

        mi = self.mi
        rects = [l for l in lights if l.get("type") == "area"]
        scene, params, labels = self._scene(shapes, rects)
        params["head.vertex_positions"] = jit_array(mi.Float, points.astype(np.float32).ravel())
        for i, (_, _, _, pts, _) in enumerate(shapes["meshes"] if shapes else ()):
            params[f"mesh{i}.vertex_positions"] = jit_array(mi.Float, np.asarray(pts, np.float32).ravel())
        for i, (_, _, _, ctrl, radii) in enumerate(shapes["curves"] if shapes else ()):
            # The renderer writes x, y, z, radius per control point in float32 (hair.py); so does this.
            cp = np.concatenate([np.asarray(ctrl, np.float32), np.asarray(radii, np.float32)[..., None]], axis=-1)
            params[f"curve{i}.control_points"] = jit_array(mi.Float, cp.ravel())
        for i, light in enumerate(rects):
            m = np.asarray(light["to_world"], np.float64) @ np.diag([light["width"] / 2, light["height"] / 2, 1.0, 1.0])
            params[f"rect{i}.to_world"] = mi.Transform4f(m)
        params.update()
        c = CameraSpec.from_dict(cam)
        o, d = pixel_rays(c, c.width, c.height)
        ray = mi.Ray3f(jit_array(mi.Point3f, *[jit_array(mi.Float, o[:, k].astype(np.float32)) for k in range(3)]),
                       jit_array(mi.Vector3f, *[jit_array(mi.Float, d[:, k].astype(np.float32)) for k in range(3)]))
        pi = scene.ray_intersect_preliminary(ray)
        shape_ids = {s.id(): s for s in scene.shapes()}
        on_head = pi.shape == mi.ShapePtr(shape_ids["head"])
        on = [(pi.shape == mi.ShapePtr(shape_ids[key]), pid) for key, pid in labels]
        curve_keys = [key for key, _ in labels if key.startswith("curve")]  # curve{i} = shapes["curves"][i]
        on_curve = [pi.shape == mi.ShapePtr(shape_ids[key]) for key in curve_keys]
        dr.eval(pi.t, pi.prim_index, pi.prim_uv, on_head, *[x for x, _ in on], *on_curve)
        t = np.array(pi.t, np.float64)
        hit = np.isfinite(t)
        head = hit & np.array(on_head, bool)
        prim = np.array(pi.prim_index).astype(np.int64)
        tri = np.where(head, self.tri_ids[np.clip(prim, 0, len(self.tri_ids) - 1)], -1)
        label = np.zeros(len(t), np.int64)
        for mask, pid in on:
            label[np.array(mask, bool) & hit] = pid
        cfw = np.linalg.inv(np.asarray(cam["world_from_camera"], np.float64))
        pos = o + np.where(hit, t, 0.0)[:, None] * d
        depth = np.where(hit, pos @ cfw[2, :3] + cfw[2, 3], 0.0)
        shape = (c.height, c.width)
        in_set = any(prim.startswith("/World/Set/") for prim, *_ in (shapes["meshes"] if shapes else ()))
        out = {"triangle": tri.reshape(shape), "label": label.reshape(shape), "depth": depth.reshape(shape),
               "set_in_stage": in_set}
        if curve_keys:  # which curve shape, segment and segment parameter: the orientation map's check
            curve = np.full(len(t), -1, np.int64)
            for i, mask in enumerate(on_curve):
                curve[np.array(mask, bool) & hit] = i
            out["curve"] = curve.reshape(shape)
            out["curve_segment"] = prim.reshape(shape)
            out["curve_u"] = np.array(pi.prim_uv[0], np.float64).reshape(shape)
            out["curve_rays"] = lambda o, d: self._curve_hits(scene, shape_ids, curve_keys, o, d)
        return out

    def _curve_hits(self, scene, shape_ids, curve_keys, o, d) -> dict:
        """First hits of rays (o, d) in the scene as the last cast left it: which curve shape
        (index into the stage's curves, -1: something else or nothing), segment and parameter."""
        import drjit as dr

        mi = self.mi
        ray = mi.Ray3f(jit_array(mi.Point3f, *[jit_array(mi.Float, o[:, k].astype(np.float32)) for k in range(3)]),
                       jit_array(mi.Vector3f, *[jit_array(mi.Float, d[:, k].astype(np.float32)) for k in range(3)]))
        pi = scene.ray_intersect_preliminary(ray)
        on = [pi.shape == mi.ShapePtr(shape_ids[key]) for key in curve_keys]
        dr.eval(pi.t, pi.prim_index, pi.prim_uv, *on)
        hit = np.isfinite(np.array(pi.t, np.float64))
        curve = np.full(len(hit), -1, np.int64)
        for i, mask in enumerate(on):
            curve[np.array(mask, bool) & hit] = i
        return {"curve": curve, "segment": np.array(pi.prim_index).astype(np.int64),
                "u": np.array(pi.prim_uv[0], np.float64), "hit": hit}
