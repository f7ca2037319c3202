"""`datagen export nerf DIR --out DIR2`: each sequence of a dataset as a nerfstudio-style scene.

Reads only the written dataset (dataset.json, shard index records, EXR, USD, identity files) and
writes, per sequence (one subject), `DIR2/sequence_<s>/`:

    transforms.json        nerfstudio format: per frame fl_x fl_y cx cy w h camera_model ("OPENCV"
                           or "OPENCV_FISHEYE") k1 k2 k3 k4 p1 p2, transform_matrix (camera-to-world,
                           OpenGL camera axes), file_path, mask_path, depth_file_path;
                           train/val/test_filenames
    transforms_noisy.json  only when the dataset has `[calibration]` on: the same frames with the
                           estimated (perturbed) cameras, flagged "datagen_estimated": true
    images/frame_<f>.png   8-bit sRGB of the EXR `beauty` layer (the ray-traced render, never the
                           neural composite), one exposure for the whole sequence (no flicker)
    masks/frame_<f>.png    8-bit, 255 = the subject (segmentation != 0), 0 = background
    depth/frame_<f>.png    16-bit, camera-space Z (along the optical axis) in millimetres, 0 = none
                           (nerfstudio's default depth_unit_scale_factor 1e-3 turns it into metres)
    face_params.npz        per frame arrays (layout in face_params.json): ICT identity and
                           expression weights, ARKit weights, head pose, landmarks 2D/3D; with
                           `[calibration]` also the estimated expression weights (*_estimated)
    face_params.json       the names, units and conventions of face_params.npz, ICT->ARKit map
    meshes/canonical.npy   (V, 3) the subject's canonical mesh: its own neutral expression, head
                           pose R = I, t = 0 (RigNeRF's canonical space)
    meshes/triangles.npy   (T, 3) int32 triangle list (the dataset topology, `triangle_id` order)
    meshes/frame_<f>.npy   (V, 3) the posed mesh of the frame
    deformation/frame_<f>.npy  (H, W, 3) float32 Δ3DMM at the visible surface of each pixel
                           (canonical minus posed surface point, 0 on background)

Coordinates. The export's world is nerfstudio's: metres, +Z up. p_export = A p_datagen / 100
with A = [[1,0,0],[0,0,-1],[0,1,0]] (datagen +Y up -> +Z up; the neutral face looks along -Y);
transforms.json records A as `datagen_world_from_export`. transform_matrix = A4 · world_from_
camera · diag(1,-1,-1,1) with its translation in metres: OpenGL camera axes (x right, y up, z
back), as nerfstudio's data conventions require.

Principal point. datagen's pixel coordinates have their origin at the top-left corner of the
top-left pixel (pixel centres at i + 0.5), and so do nerfstudio's: its ray generator shoots the
ray of pixel (i, j) through (i + 0.5, j + 0.5) and subtracts cx, cy unchanged (the COLMAP
convention, which its colmap import copies as is). So cx_nerfstudio = cx_datagen and
cy_nerfstudio = cy_datagen, no shift; OpenCV's cv2.projectPoints (integer pixel centres) needs
cx - 0.5, cy - 0.5.

Distortion. From the index record's lens (`params.camera.lens`, datagen.lens; one lens per
sequence): "brown_conrady" (OpenCV's k1 k2 p1 p2 k3) -> camera_model "OPENCV" with k1 k2 k3 p1 p2
and k4 = 0 (nerfstudio's OPENCV radial term is 1 + k1 r^2 + k2 r^4 + k3 r^6 + k4 r^8, OpenCV's
with k4 = 0); "kannala_brandt" (OpenCV's fisheye k1..k4) -> "OPENCV_FISHEYE" with k1 k2 k3 k4 and
p1 = p2 = 0; no lens (a pinhole) -> "OPENCV" with zeros. The coefficients act on normalised
coordinates before K in both tools, so they are copied unchanged. nerfstudio reads camera_model
(and, when present, the coefficients) from the top of the file, so both are written there as well
as per frame; a sequence whose frames do not share one lens is refused.

Calibration noise. When the dataset was made with `[calibration]` on, every index record carries
`calibration_estimate` (datagen.calibration: {"estimated": true, "error_model", "camera" (the
perturbed camera), "expression" (perturbed weights, model order), "errors"}), one independent
draw per frame, as a per-frame estimator (COLMAP, DECA) would give. The export then writes
transforms_noisy.json: the same frames and images with the estimated fl_x fl_y cx cy and
transform_matrix (the lens is copied unchanged by the error model), each frame flagged
"datagen_estimated": true with its "datagen_calibration_errors" (focal_scale,
principal_point_px, rotation_axis_angle_rad about the OpenCV camera axes, translation_cm in the
datagen world), the top level with "datagen_estimated": true and the error model; and in
face_params.npz `ict_expression_estimated` / `arkit_expression_estimated` beside the exact
`ict_expression` / `arkit_expression` (face_params.json says which are estimates). The exact
transforms.json is never changed by it.

Time. Each frame's `time` is seconds since the sequence's start when the sequence has a frame
rate (capture modes, performance), else the normalised trajectory position t in [0, 1];
`frame_index` and `camera_index` (a rig's camera; 0 otherwise) come with it.

Splits (deterministic, no random draw). Frames of a multi-camera rig's held-out camera(s)
(sequence record `camera_index` >= rig cameras - held_out_cameras) are `novel_view`. Otherwise
the last `novel_expression` fraction of the sequence's time is `novel_expression` (a new part of
the performance: expressions and poses the training frames never showed), and every
`view_every`-th remaining frame is `novel_view`. nerfstudio reads train_filenames (train),
val_filenames (novel_view) and test_filenames (novel_expression).
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from ..core import EXPRESSION_NAMES
from ..display import meter_exposure, to_display, to_uint8
from .arkit import ARKIT_NAMES, ict_to_arkit, ict_to_arkit_mapping

# datagen world (cm, +Y up) -> export world (m, +Z up): p_export = A p / 100.
A_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
CM_PER_UNIT = 100.0
OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])


def world_to_export(p_cm: np.ndarray) -> np.ndarray:
    return np.asarray(p_cm, np.float64) @ A_WORLD.T / CM_PER_UNIT


def c2w_opengl(world_from_camera: np.ndarray) -> np.ndarray:
    """datagen's OpenCV world_from_camera (cm) -> nerfstudio transform_matrix (export world, m)."""
    A4 = np.eye(4)
    A4[:3, :3] = A_WORLD
    m = A4 @ np.asarray(world_from_camera, np.float64) @ OPENCV_TO_OPENGL
    m[:3, 3] /= CM_PER_UNIT
    return m


NS_COEFFS = ("k1", "k2", "k3", "k4", "p1", "p2")
NS_MODEL = {"brown_conrady": "OPENCV", "kannala_brandt": "OPENCV_FISHEYE"}


def lens_fields(cam: dict) -> dict:
    """nerfstudio's camera_model and k1 k2 k3 k4 p1 p2 of a camera record's lens (datagen.lens
    record, or none: a pinhole, "OPENCV" with zeros). See the module docstring."""
    lens = cam.get("lens") or {"model": "none"}
    model = lens["model"]
    if model == "none":
        return {"camera_model": "OPENCV", **{k: 0.0 for k in NS_COEFFS}}
    if model not in NS_MODEL:
        raise ValueError(f"camera.lens.model {model!r}: the nerf export knows {sorted(NS_MODEL)} and 'none'")
    return {"camera_model": NS_MODEL[model], **{k: float(lens.get(k, 0.0)) for k in NS_COEFFS}}


def assign_splits(frames: list[dict], novel_expression: float = 0.2, view_every: int = 8,
                  held_out_cameras: int = 1) -> list[str]:
    """Split name per frame (see the module docstring); `frames` carry t, camera_index, rig_cameras."""
    out = []
    rig = any(f.get("rig_cameras", 1) > 1 for f in frames)
    for k, f in enumerate(frames):
        if rig:
            held = f["camera_index"] >= f["rig_cameras"] - held_out_cameras
            out.append("novel_view" if held else ("novel_expression" if f["t"] > 1 - novel_expression + 1e-9 else "train"))
        elif f["t"] > 1 - novel_expression + 1e-9:
            out.append("novel_expression")
        elif view_every > 0 and k % view_every == view_every - 1:
            out.append("novel_view")
        else:
            out.append("train")
    return out


def _write_png16(path: Path, a: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(np.ascontiguousarray(a, np.uint16)).save(path)


def _write_png8(path: Path, a: np.ndarray) -> None:
    from PIL import Image

    Image.fromarray(np.ascontiguousarray(a, np.uint8)).save(path)


def _load_topology(root: Path) -> np.ndarray:
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(os.fspath(root / "topology.usdc"))
    mesh = UsdGeom.Mesh(stage.GetDefaultPrim())
    return np.asarray(mesh.GetFaceVertexIndicesAttr().Get(), np.int32).reshape(-1, 3)


def _load_points(usd_path: Path, prim: str) -> np.ndarray:
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(os.fspath(usd_path))
    return np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(prim)).GetPointsAttr().Get(), np.float64)


def export_nerf(root: str | os.PathLike, out: str | os.PathLike, *, sequences=None, image_layer: str = "beauty",
                novel_expression: float = 0.2, view_every: int = 8, held_out_cameras: int = 1,
                meshes: bool = True, falloff_m: float = 0.01, progress: bool = False) -> dict:
    """Export every (or the listed) sequence of dataset `root` under `out`; returns a summary."""
    from ..io.dataset import Dataset
    from ..io.exr import read_exr

    root, out = Path(root), Path(out)
    ds = Dataset(root)
    by_seq: dict[int, list[dict]] = {}
    for rec in (r for r in ds.records if r["status"] == "ok"):
        seq = rec["params"].get("sequence")
        s = int(seq["index"]) if seq else int(rec["index"])
        by_seq.setdefault(s, []).append(rec)
    if sequences is not None:
        by_seq = {s: by_seq[s] for s in sequences}
    triangles = _load_topology(root) if meshes else None
    t0 = time.perf_counter()
    summary = {"sequences": {}, "frames": 0}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=sum(len(v) for v in by_seq.values()), unit="frame", desc="export nerf")
    for s, recs in sorted(by_seq.items()):
        recs.sort(key=lambda r: (r["params"].get("sequence", {}).get("frame", 0),
                                 r["params"].get("sequence", {}).get("camera_index", 0)))
        d = out / f"sequence_{s:04d}"
        info = _export_sequence(ds, recs, d, triangles, image_layer, novel_expression, view_every,
                                held_out_cameras, falloff_m, read_exr, bar)
        summary["sequences"][s] = {"dir": str(d), **info}
        summary["frames"] += len(recs)
    if bar is not None:
        bar.close()
    summary["wall_s"] = time.perf_counter() - t0
    return summary


def _frame_meta(rec: dict) -> dict:
    seq = rec["params"].get("sequence") or {}
    return {"t": float(seq.get("t", 0.0)), "frame": int(seq.get("frame", 0)),
            "camera_index": int(seq.get("camera_index", 0)), "rig_cameras": int(seq.get("rig_cameras", 1)),
            "time_s": seq.get("time_s")}


def _export_sequence(ds, recs, d: Path, triangles, image_layer, novel_expression, view_every,
                     held_out_cameras, falloff_m, read_exr, bar) -> dict:
    for sub in ("images", "masks", "depth", "deformation", "meshes"):
        (d / sub).mkdir(parents=True, exist_ok=True)
    metas = [_frame_meta(r) for r in recs]
    splits = assign_splits(metas, novel_expression, view_every, held_out_cameras)
    exposure = None
    frames, noisy_frames = [], []
    estimates = [r.get("calibration_estimate") for r in recs]
    calibrated = [isinstance(e, dict) and e.get("estimated") is True for e in estimates]
    if any(calibrated) and not all(calibrated):
        raise ValueError(f"{d.name}: only {sum(calibrated)} of {len(recs)} frames carry calibration_estimate")
    calibrated = all(calibrated)
    n = len(recs)
    ict_ex = np.zeros((n, len(EXPRESSION_NAMES)), np.float32)
    ict_ex_est = np.zeros((n, len(EXPRESSION_NAMES)), np.float32)
    ident = None
    head_R = np.zeros((n, 3, 3))
    head_t = np.zeros((n, 3))
    head_euler = np.zeros((n, 3))
    hic_R = np.zeros((n, 3, 3))
    hic_t = np.zeros((n, 3))
    lm3 = np.zeros((n, 68, 3))
    lm2 = np.zeros((n, 68, 2))
    lmv = np.zeros((n, 68), bool)
    canonical = None
    timings = {"read": 0.0, "write": 0.0}
    for k, rec in enumerate(recs):
        tr = time.perf_counter()
        sdir = ds.shard_dir_of(rec["index"])
        layers, _ = read_exr(sdir / rec["files"]["exr"]["path"])
        if image_layer not in layers:
            raise KeyError(f"sample {rec['index']}: no EXR layer {image_layer!r}; it has {sorted(layers)}")
        p = rec["params"]
        cam = p["camera"]
        if exposure is None:  # one exposure per sequence, metered on the first frame's skin
            exposure = meter_exposure(layers["beauty"], layers.get("skin_mask"))
        timings["read"] += time.perf_counter() - tr
        tw = time.perf_counter()
        name = f"frame_{k:05d}"
        _write_png8(d / "images" / f"{name}.png", to_uint8(to_display(layers[image_layer], exposure)))
        frame = {"file_path": f"images/{name}.png"}
        seg = layers.get("segmentation")
        if seg is None and "depth" in layers:
            seg = layers["depth"] > 0
        if seg is not None:
            _write_png8(d / "masks" / f"{name}.png", np.where(seg != 0, 255, 0).astype(np.uint8))
            frame["mask_path"] = f"masks/{name}.png"
        if "depth" in layers:  # 16-bit millimetres: 0.5 mm steps up to 65.5 m
            depth_mm = np.clip(np.rint(layers["depth"] * 10.0), 0, 65535)
            _write_png16(d / "depth" / f"{name}.png", depth_mm.astype(np.uint16))
            frame["depth_file_path"] = f"depth/{name}.png"
        frame.update({**_intrinsics(cam), "transform_matrix": c2w_opengl(cam["world_from_camera"]).tolist(),
                 "datagen_sample_index": int(rec["index"]), "datagen_split": splits[k],
                 "frame_index": metas[k]["frame"], "camera_index": metas[k]["camera_index"],
                 "time": metas[k]["t"] if metas[k]["time_s"] is None else metas[k]["time_s"]})
        frames.append(frame)
        if calibrated:  # the recorded estimate (datagen.calibration), beside the exact camera
            est = estimates[k]
            noisy_frames.append({**frame, **_intrinsics(est["camera"]),
                                 "transform_matrix": c2w_opengl(est["camera"]["world_from_camera"]).tolist(),
                                 "datagen_estimated": True, "datagen_calibration_errors": est["errors"]})
            ict_ex_est[k] = np.asarray(est["expression"], np.float32)
        # Face parameters.
        ident = np.asarray(p["identity"], np.float32) if ident is None else ident
        ex = p.get("expression", {})
        ict_ex[k] = [float(ex.get(nm, 0.0)) for nm in EXPRESSION_NAMES]
        R = np.asarray(p["head_pose"]["rotation"], np.float64)
        head_R[k] = A_WORLD @ R
        head_t[k] = world_to_export(p["head_pose"]["translation_cm"])
        head_euler[k] = p["head_pose"]["yaw_pitch_roll_deg"]
        hic = rec.get("head_in_camera", {})
        if hic:
            hic_R[k] = hic["rotation_opencv"]
            hic_t[k] = np.asarray(hic["translation_cm"]) / CM_PER_UNIT
        lm = rec["landmarks68"]
        lm3[k] = world_to_export(np.asarray(lm["xyz_world"], np.float64).reshape(-1, 3))
        lm2[k] = np.asarray(lm["xy"], np.float64).reshape(-1, 2)
        lmv[k] = np.asarray(lm["visible"], bool)
        # Meshes and the per-pixel Δ3DMM.
        if triangles is not None:
            if canonical is None:
                canonical = world_to_export(_load_points(ds.root / rec["identity_assets"] / "neutral.usdc", "/Identity"))
                np.save(d / "meshes" / "canonical.npy", canonical.astype(np.float32))
                np.save(d / "meshes" / "triangles.npy", triangles.astype(np.int32))
            posed = world_to_export(_load_points(sdir / rec["files"]["usd"]["path"], "/World/Head"))
            np.save(d / "meshes" / f"{name}.npy", posed.astype(np.float32))
            if "triangle_id" in layers and "barycentric" in layers:
                np.save(d / "deformation" / f"{name}.npy",
                        pixel_delta(layers["triangle_id"], layers["barycentric"], posed, canonical, triangles))
        timings["write"] += time.perf_counter() - tw
        if bar is not None:
            bar.update(1)
    split_names = {sp: [f["file_path"] for f, s in zip(frames, splits) if s == sp]
                   for sp in ("train", "novel_view", "novel_expression")}
    lens = {key: frames[0][key] for key in ("camera_model", *NS_COEFFS)}
    for f in frames + noisy_frames:  # nerfstudio takes the model (and coefficients) from the top
        if any(f[key] != v for key, v in lens.items()):
            raise ValueError(f"{d.name}: frame {f['file_path']} has lens {[f[x] for x in lens]}, the first frame "
                             f"{list(lens.values())}: nerfstudio's transforms.json has one camera model per file")
    header = {
        **lens,
        "frames": frames,
        "train_filenames": split_names["train"],
        "val_filenames": split_names["novel_view"],
        "test_filenames": split_names["novel_expression"],
        "datagen_splits": {"train": "training frames", "novel_view": "held-out viewpoints (val_filenames)",
                           "novel_expression": "held-out end of the performance (test_filenames)"},
        "datagen_world_from_export": _world_from_export().tolist(),
        "datagen_units": {"world": "m", "depth_png": "mm, camera-space Z (depth_unit_scale_factor 1e-3)",
                          "face_params": "see face_params.json"},
        "datagen_pixel_convention": "origin at the top-left corner of the top-left pixel (pixel centres at "
                                    "i + 0.5), the same as nerfstudio and COLMAP: cx, cy copied unchanged",
        "datagen_image_layer": image_layer,
        "datagen_fps": (recs[0]["params"].get("sequence") or {}).get("fps"),
        "datagen_capture": (recs[0]["params"].get("sequence") or {}).get("capture", "keyframes"),
        "datagen_exposure": float(exposure if exposure is not None else 1.0),
        "datagen_canonical": "meshes/canonical.npy: the subject's own neutral expression at head pose R = I, t = 0",
        "datagen_deformation": {"pixel_layer": "deformation/frame_<f>.npy (H, W, 3) float32 m: Δ3DMM at the "
                                "visible surface (canonical minus posed point), 0 on background",
                                "field": "datagen.export.deform.Delta3DMM(posed, canonical, triangles, "
                                         f"falloff={falloff_m})"},
    }
    _write_json(d / "transforms.json", header)
    if calibrated:
        _write_json(d / "transforms_noisy.json", {
            **header, "frames": noisy_frames, "datagen_estimated": True,
            "datagen_error_model": estimates[0]["error_model"],
            "datagen_note": "ESTIMATED cameras: the exact ones (transforms.json) perturbed by the recorded error "
                            "model (datagen.calibration), one draw per frame; the lens is the exact one; "
                            "datagen_calibration_errors per frame: focal_scale (fl *= s), principal_point_px "
                            "(cx, cy += d), rotation_axis_angle_rad (world_from_camera R_opencv <- R_opencv "
                            "Rodrigues(a)), translation_cm (camera centre += d, datagen world cm)"})
    estimated = ({"ict_expression_estimated": ict_ex_est,
                  "arkit_expression_estimated": ict_to_arkit(ict_ex_est).astype(np.float32)} if calibrated else {})
    np.savez_compressed(d / "face_params.npz", ict_identity=np.asarray(ident, np.float32), ict_expression=ict_ex,
                        arkit_expression=ict_to_arkit(ict_ex).astype(np.float32), **estimated,
                        head_rotation=head_R, head_translation_m=head_t, head_yaw_pitch_roll_deg=head_euler,
                        head_in_camera_rotation_opencv=hic_R, head_in_camera_translation_m=hic_t,
                        landmarks68_world_m=lm3, landmarks68_xy=lm2, landmarks68_visible=lmv,
                        sample_index=np.array([r["index"] for r in recs]), split=np.array(splits))
    _write_json(d / "face_params.json", face_params_doc(calibrated))
    return {"frames": n, "calibration_estimate": calibrated, "splits": {k: len(v) for k, v in split_names.items()}, "timings_s": timings}


def _intrinsics(cam: dict) -> dict:
    return {"fl_x": float(cam["fx"]), "fl_y": float(cam["fy"]), "cx": float(cam["cx"]), "cy": float(cam["cy"]),
            "w": int(cam["width"]), "h": int(cam["height"]), **lens_fields(cam)}


def _world_from_export() -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = A_WORLD.T * CM_PER_UNIT
    return m


def pixel_delta(triangle_id, barycentric, posed, canonical, triangles) -> np.ndarray:
    """(H, W, 3) Δ3DMM of the visible surface point of every pixel (0 on background)."""
    tid = np.asarray(triangle_id, np.int64)
    fg = (tid >= 0) & (tid < len(triangles))
    b = np.asarray(barycentric, np.float64)
    w = np.stack([1 - b[..., 0] - b[..., 1], b[..., 0], b[..., 1]], axis=-1)[fg]
    T = triangles[tid[fg]]
    out = np.zeros(tid.shape + (3,), np.float32)
    out[fg] = np.einsum("nk,nkd->nd", w, canonical[T] - posed[T])
    return out


def face_params_doc(calibrated: bool = False) -> dict:
    estimated = {
        "ict_expression_estimated": "(F, 57) ESTIMATED ICT expression weights: ict_expression + N(0, "
                                    "expression_sigma) clipped to [0, 1] (the recorded calibration error model; "
                                    "transforms_noisy.json has the estimated cameras)",
        "arkit_expression_estimated": "(F, 52) the same estimate as ARKit weights",
    } if calibrated else {}
    return {
        "calibration_estimate": ("present: the *_estimated arrays are perturbed copies (flagged estimated), the "
                                 "others exact" if calibrated else "absent: every array is exact"),
        "arrays": {
            "ict_identity": "(n_identity,) ICT identity weights of the subject (model order, dataset.json rig)",
            "ict_expression": "(F, 57) ICT expression weights, names in ict_expression_names",
            "arkit_expression": "(F, 52) the same as ARKit blendshape weights (arkit_names, ict_to_arkit map)",
            "head_rotation": "(F, 3, 3) R: p_export = R p_model_m + t (model = ICT model frame in metres, "
                             "+Y up; R already includes the datagen->export world axes A)",
            "head_translation_m": "(F, 3) t in the export world, metres",
            "head_yaw_pitch_roll_deg": "(F, 3) datagen's head pose angles, R_datagen = Ry Rx Rz (datagen world)",
            "head_in_camera_rotation_opencv": "(F, 3, 3) head rotation in the OpenCV camera frame",
            "head_in_camera_translation_m": "(F, 3) head origin in the OpenCV camera frame, metres",
            "landmarks68_world_m": "(F, 68, 3) Multi-PIE 68 landmarks in the export world, metres",
            "landmarks68_xy": "(F, 68, 2) their pixels (origin top-left corner, as cx/cy)",
            "landmarks68_visible": "(F, 68) unoccluded from the camera centre",
            "sample_index": "(F,) the dataset sample of each frame",
            "split": "(F,) train | novel_view | novel_expression",
            **estimated,
        },
        "ict_expression_names": list(EXPRESSION_NAMES),
        "arkit_names": list(ARKIT_NAMES),
        "ict_to_arkit": ict_to_arkit_mapping(),
        "ict_to_arkit_rule": "by name: X_L -> XLeft, X_R -> XRight; browInnerUp and cheekPuff are the mean of "
                             "ICT's _L/_R; tongueOut has no ICT shape (0); PupilDilate_*, cheekRaiser_* have "
                             "no ARKit name",
        "other_3dmm": "FLAME/BFM cannot be shipped and no ICT->FLAME map exists without them: register the ICT "
                      "topology to the target model once (fit the target's shape to meshes/canonical.npy by "
                      "non-rigid ICP with the 68 landmarks as anchors, e.g. landmark-initialised NICP), take the "
                      "barycentric correspondence of every target vertex on the ICT surface, then per frame read "
                      "the target's vertices from meshes/frame_<f>.npy through it and fit its expression and "
                      "pose coefficients to them by least squares",
        "world_axes": "export world: metres, +Z up (nerfstudio); p_export = A p_datagen_cm / 100, "
                      "A = [[1,0,0],[0,0,-1],[0,1,0]]",
    }


def _write_json(path: Path, obj) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=_jsonable))
    tmp.replace(path)


def _jsonable(v):
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, np.ndarray):
        return v.tolist()
    raise TypeError(type(v).__name__)


def add_parser(sub) -> None:
    e = sub.add_parser("nerf", help="each sequence as a nerfstudio transforms.json scene (+ 3DMM, meshes, Δ3DMM)")
    e.add_argument("dir", help="a datagen dataset directory")
    e.add_argument("--out", required=True, help="export directory (one sequence_<s>/ per sequence)")
    e.add_argument("--sequence", type=int, action="append", help="export only this sequence (repeatable)")
    e.add_argument("--image-layer", default="beauty",
                   help="EXR layer of the images (default beauty: the ray-traced render; 'composite' is the "
                        "neural completion, painted per frame and not 3D-consistent)")
    e.add_argument("--novel-expression", type=float, default=0.2, help="held-out end fraction of the sequence")
    e.add_argument("--view-every", type=int, default=8, help="every n-th other frame is novel_view (0: none)")
    e.add_argument("--no-meshes", action="store_true", help="skip meshes/ and deformation/")
    e.add_argument("--preview", action="store_true", help="also write preview.webp (GT overlays) and trajectories.png per sequence")
    e.add_argument("--no-progress", action="store_true")
    e.set_defaults(func=_cmd)


def _cmd(args) -> int:
    from ..errors import DatagenError

    if not 0.0 <= args.novel_expression < 1.0:
        raise DatagenError(f"--novel-expression {args.novel_expression}: must be in [0, 1)")
    if not (Path(args.dir) / "dataset.json").is_file():
        raise DatagenError(f"{args.dir}: no dataset.json (not a datagen dataset)")
    s = export_nerf(args.dir, args.out, sequences=args.sequence, image_layer=args.image_layer,
                    novel_expression=args.novel_expression, view_every=args.view_every,
                    meshes=not args.no_meshes, progress=not args.no_progress)
    if args.preview:
        from .preview import write_preview, write_trajectories

        for info in s["sequences"].values():
            write_preview(info["dir"])
            write_trajectories(info["dir"])
    for seq, info in s["sequences"].items():
        print(f"{info['dir']}: {info['frames']} frames {info['splits']}")
    print(f"{s['frames']} frames in {s['wall_s']:.1f} s")
    return 0
