"""Preview of an exported sequence: an animated WebP/GIF with its ground truth drawn over it, and
a figure of the per-frame pose and expression trajectories.

Each preview frame shows, left to right: the image with the 68 landmarks (green visible, red
occluded) and the head's axes (x red, y green, z blue, 5 cm, projected through the frame's
camera); the z-depth (near bright); |Δ3DMM| at the visible surface (0 to the sequence's
maximum). Reads only the export (transforms.json, face_params.npz, the PNGs, deformation/);
written with PIL (no video codec needed).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

AXIS_M = 0.05


def _project(fr: dict, pts: np.ndarray) -> np.ndarray:
    """Pixels of export-world points through a transforms.json frame, its lens included."""
    w2c = np.linalg.inv(np.asarray(fr["transform_matrix"], float))
    pc = pts @ w2c[:3, :3].T + w2c[:3, 3]
    x, y, z = pc[:, 0], -pc[:, 1], -pc[:, 2]  # OpenGL -> OpenCV camera axes
    k1, k2, k3, k4, p1, p2 = (float(fr.get(k, 0.0)) for k in ("k1", "k2", "k3", "k4", "p1", "p2"))
    if fr.get("camera_model") == "OPENCV_FISHEYE":
        rho = np.hypot(x, y)
        th = np.arctan2(rho, z)
        t2 = th * th
        s = th * (1 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4)))) / np.where(rho > 0, rho, 1.0)
        a, b = x * s, y * s
    else:
        a, b = x / z, y / z
        r2 = a * a + b * b
        rad = 1 + r2 * (k1 + r2 * (k2 + r2 * (k3 + r2 * k4)))
        a, b = a * rad + 2 * p1 * a * b + p2 * (r2 + 2 * a * a), b * rad + p1 * (r2 + 2 * b * b) + 2 * p2 * a * b
    return np.stack([fr["fl_x"] * a + fr["cx"], fr["fl_y"] * b + fr["cy"]], axis=1)


def _heat(a: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """A small perceptual-ish ramp (black -> purple -> orange -> yellow) without matplotlib."""
    u = np.clip((a - lo) / max(hi - lo, 1e-12), 0, 1)
    stops = np.array([[0, 0, 0], [90, 20, 130], [230, 90, 40], [250, 240, 120]], float)
    x = u * (len(stops) - 1)
    i = np.minimum(x.astype(int), len(stops) - 2)
    f = (x - i)[..., None]
    return (stops[i] * (1 - f) + stops[i + 1] * f).astype(np.uint8)


def preview_frames(scene: str | Path, scale: int = 0) -> list[np.ndarray]:
    from PIL import Image, ImageDraw

    scene = Path(scene)
    meta = json.loads((scene / "transforms.json").read_text())
    params = np.load(scene / "face_params.npz")
    frames = meta["frames"]
    deltas = []
    for fr in frames:
        p = scene / "deformation" / (Path(fr["file_path"]).stem + ".npy")
        deltas.append(np.linalg.norm(np.load(p), axis=-1) if p.is_file() else None)
    dmax = max((float(d.max()) for d in deltas if d is not None), default=0.0)
    out = []
    for k, fr in enumerate(frames):
        img = np.asarray(Image.open(scene / fr["file_path"]).convert("RGB"))
        h, w = img.shape[:2]
        # Small frames are enlarged by an integer factor, large ones shrunk to 256 px (a 300-frame
        # preview of 512² frames then holds ~180 MB of pixels, not 700).
        s = scale or (max(1, 256 // max(h, w)) if max(h, w) <= 256 else 256 / max(h, w))
        depth = (np.asarray(Image.open(scene / fr["depth_file_path"])).astype(np.float64)
                 if "depth_file_path" in fr else np.zeros((h, w)))
        fg = depth > 0
        dimg = np.zeros((h, w, 3), np.uint8)
        if fg.any():
            lo, hi = depth[fg].min(), depth[fg].max()
            dimg[fg] = (255 - 200 * (depth[fg] - lo) / max(hi - lo, 1e-9)).astype(np.uint8)[:, None]
        delta = deltas[k] if deltas[k] is not None else np.zeros((h, w))
        himg = _heat(delta, 0.0, dmax) * (delta > 0)[..., None]
        panel = Image.fromarray(np.concatenate([img, dimg, himg], axis=1)).resize(
            (int(round(3 * w * s)), int(round(h * s))), Image.NEAREST if s >= 1 else Image.BILINEAR)
        draw = ImageDraw.Draw(panel)
        xy = _project(fr, params["landmarks68_world_m"][k]) * s
        for (x, y), vis in zip(xy, params["landmarks68_visible"][k]):
            draw.ellipse([x - 1.5, y - 1.5, x + 1.5, y + 1.5], fill=(60, 230, 60) if vis else (230, 50, 50))
        R, t = params["head_rotation"][k], params["head_translation_m"][k]
        origin = R @ np.array([0.0, 0.005, 0.06]) + t  # the face centre (model cm 0, 0.5, 6)
        axes = _project(fr, np.stack([origin] + [origin + AXIS_M * R[:, i] for i in range(3)])) * s
        for i, col in enumerate(((255, 60, 60), (60, 255, 60), (80, 120, 255))):
            draw.line([tuple(axes[0]), tuple(axes[i + 1])], fill=col, width=max(1, int(s) // 2))
        draw.text((3, 2), f"{k} {fr.get('datagen_split', '')}", fill=(255, 255, 255))
        out.append(np.asarray(panel))
    return out


def write_preview(scene: str | Path, fps: float | None = None, name: str = "preview.webp") -> Path:
    """Animated WebP (lossless; or GIF, by `name`'s suffix) of preview_frames at the sequence's frame rate."""
    from PIL import Image

    scene = Path(scene)
    frames = preview_frames(scene)
    meta = json.loads((scene / "transforms.json").read_text())
    if fps is None:
        fps = float(meta.get("datagen_fps") or 10.0)
    path = scene / name
    ms = int(round(1000.0 / fps))
    ims = [Image.fromarray(f) for f in frames]
    if path.suffix.lower() == ".webp":  # lossless: the overlays keep their exact colours
        ims[0].save(path, save_all=True, append_images=ims[1:], duration=ms, loop=0, lossless=True)
    else:  # GIF: whole frames (no inter-frame transparency, which some readers show as white)
        ims[0].save(path, save_all=True, append_images=ims[1:], duration=ms, loop=0, optimize=False, disposal=2)
    return path


def write_trajectories(scene: str | Path, name: str = "trajectories.png") -> Path:
    """Figure: head yaw/pitch/roll, camera orbit and the most active ARKit weights per frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scene = Path(scene)
    params = np.load(scene / "face_params.npz")
    doc = json.loads((scene / "face_params.json").read_text())
    meta = json.loads((scene / "transforms.json").read_text())
    t = np.array([f.get("time", k) for k, f in enumerate(meta["frames"])], float)
    fig, ax = plt.subplots(3, 1, figsize=(7, 6.5), sharex=True)
    for i, n in enumerate(("yaw", "pitch", "roll")):
        ax[0].plot(t, params["head_yaw_pitch_roll_deg"][:, i], label=f"head {n}")
    ax[0].set_ylabel("degrees")
    ax[0].legend(fontsize=7, ncol=3)
    cam = np.array([np.asarray(f["transform_matrix"])[:3, 3] for f in meta["frames"]])
    ctr = params["head_translation_m"]
    rel = cam - ctr
    ax[1].plot(t, np.degrees(np.arctan2(rel[:, 0], -rel[:, 1])), label="camera azimuth about the head")
    ax[1].plot(t, np.degrees(np.arctan2(rel[:, 2], np.hypot(rel[:, 0], rel[:, 1]))), label="camera elevation")
    ax[1].set_ylabel("degrees")
    ax[1].legend(fontsize=7)
    ar = params["arkit_expression"]
    top = np.argsort(-ar.std(axis=0))[:8]
    for j in top:
        ax[2].plot(t, ar[:, j], label=doc["arkit_names"][j])
    ax[2].set_ylabel("ARKit weight")
    ax[2].set_xlabel("time (s)" if meta.get("datagen_fps") else "frame")
    ax[2].legend(fontsize=7, ncol=4)
    fig.tight_layout()
    path = scene / name
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
