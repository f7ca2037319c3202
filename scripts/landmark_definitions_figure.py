"""docs/landmark_definitions.png: the vertex `landmarks68` and the 300-W `landmarks68_300w` drawn
over the beauty of three views of one quickstart identity (256², neural stage off, nothing
written): frontal neutral, head yawed 25° neutral, and a smile with the mouth open.

`render` makes the views and keeps, per view, the display-encoded beauty, the face's outline
(segmentation edge between the head and what lies behind it), both landmark sets with
visibility and `on_contour`; `figure` draws them: full views on top, eye and mouth crops below.
Usage (the checkout on PYTHONPATH):
    python scripts/landmark_definitions_figure.py render /tmp/lmk_views.npz
    python scripts/landmark_definitions_figure.py figure /tmp/lmk_views.npz docs/landmark_definitions.png
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
# (title, head yaw degrees, expression weights)
VIEWS = (("frontal, neutral", 0.0, {}),
         ("head yaw 25°, neutral", 25.0, {}),
         ("smile, mouth open", 0.0, {"mouthSmile_L": 0.6, "mouthSmile_R": 0.6, "jawOpen": 0.45,
                                     "mouthLowerDown_L": 0.3, "mouthLowerDown_R": 0.3}))
LABELLED = (0, 4, 8, 12, 16, 17, 21, 22, 26, 36, 39, 42, 45, 48, 51, 54, 57, 62, 66)


def render(out: str, resolution: int = 256, seed: int = 2026) -> None:
    from datagen.core import EXPRESSION_NAMES, euler_yxz_deg
    from datagen.display import meter_exposure, to_display, to_uint8
    from datagen.manifest import load_manifest
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    r = dataclasses.replace
    m = load_manifest(REPO / "manifests" / "quickstart.toml")
    m = r(m, job=r(m.job, samples=1, seed=seed), identity=r(m.identity, count=1),
          head_pose=r(m.head_pose, yaw_deg=[0.0, 0.0], pitch_deg=[0.0, 0.0], roll_deg=[0.0, 0.0]),
          camera=r(m.camera, resolution=[resolution, resolution], yaw_deg=[0.0, 0.0], pitch_deg=[0.0, 0.0],
                   principal_point_jitter_px=0.0),
          accessories=r(m.accessories, glasses_probability=0.0),
          render=r(m.render, landmark_sets=["landmarks68_300w"]), projection=r(m.projection, enabled=False))
    keep: dict = {"titles": np.array([v[0] for v in VIEWS])}
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        base = plan_sample(m, 0)
        for k, (title, yaw, ex) in enumerate(VIEWS):
            e = np.zeros(len(EXPRESSION_NAMES), np.float32)
            for n, v in ex.items():
                e[EXPRESSION_NAMES.index(n)] = v
            spec = r(base, expression=e, expression_preset="figure", head_euler_deg=(yaw, 0.0, 0.0),
                     head_rotation=euler_yxz_deg(yaw, 0.0, 0.0))
            rs = w.render(spec, complete=False)
            beauty = rs.passes["beauty"]
            keep[f"image{k}"] = to_uint8(to_display(beauty, meter_exposure(beauty, rs.passes.get("skin_mask"))))
            keep[f"seg{k}"] = rs.passes["segmentation"]
            keep[f"depth{k}"] = np.asarray(rs.passes["depth"], np.float32).reshape(resolution, resolution)
            keep[f"vertex{k}"] = np.asarray(rs.landmarks_2d, np.float64)
            keep[f"vertex_visible{k}"] = np.asarray(rs.landmarks_visible, bool)
            lw = rs.landmark_sets["landmarks68_300w"]
            keep[f"w300{k}"] = np.asarray(lw["xy"], np.float64)
            keep[f"w300_visible{k}"] = np.asarray(lw["visible"], bool)
            keep[f"on_contour{k}"] = np.asarray(lw["on_contour"], bool)
            print(f"rendered {title}")
    np.savez_compressed(out, **keep)


def _outline(seg: np.ndarray, depth: np.ndarray, step_cm: float = 1.0) -> np.ndarray:
    """The head's occluding contours: pixels of the face model (labels 1-63, not hair, body or
    garment) whose neighbour lies step_cm or more behind them or is a miss (the jaw over the
    neck, the cheek over the ear or the background)."""
    z = np.where(depth > 0, depth, np.inf)
    head = (seg >= 1) & (seg < 64)
    edge = np.zeros(seg.shape, bool)
    for ax in (0, 1):
        for sh in (1, -1):
            nb = np.roll(z, sh, axis=ax)
            edge |= head & (nb > z + step_cm)
    return edge


def _polyline(ax, pts, idx, **kw):
    p = pts[list(idx)]
    ax.plot(p[:, 0], p[:, 1], **kw)


GROUP_LINES = ((range(0, 17), False), (range(17, 22), False), (range(22, 27), False), (range(27, 31), False),
               (range(31, 36), False), (range(36, 42), True), (range(42, 48), True), (range(48, 60), True),
               (range(60, 68), True))
CROPS = (("right eye (36-41)", (36, 42), 5.0), ("left eye (42-47)", (42, 48), 5.0), ("mouth (48-67)", (48, 68), 5.0))


def _draw_sets(ax, d, k, size, labels=True):
    v, w = d[f"vertex{k}"], d[f"w300{k}"]
    vis_w, on = d[f"w300_visible{k}"], d[f"on_contour{k}"]
    for idx, closed in GROUP_LINES:
        idx = list(idx) + ([idx[0]] if closed else [])
        _polyline(ax, v, idx, color="#ff3b30", lw=0.9, ls="--", alpha=0.9)
        _polyline(ax, w, idx, color="#34e04a", lw=1.2, alpha=0.95)
    ax.scatter(v[:, 0], v[:, 1], s=size, facecolors="none", edgecolors="#ff3b30", linewidths=1.0, zorder=3)
    filled = vis_w
    ax.scatter(w[filled, 0], w[filled, 1], s=size * 0.7, c="#34e04a", marker="o", zorder=4, edgecolors="k",
               linewidths=0.3)
    ax.scatter(w[~filled, 0], w[~filled, 1], s=size * 0.7, facecolors="none", edgecolors="#34e04a", marker="o",
               zorder=4)
    ax.scatter(w[on, 0], w[on, 1], s=size * 1.6, marker="D", facecolors="none", edgecolors="#00e5ff",
               linewidths=0.9, zorder=5)
    if labels:
        for i in LABELLED:
            ax.annotate(str(i), w[i], xytext=(4, -4), textcoords="offset points", fontsize=6.5, color="white",
                        bbox=dict(boxstyle="round,pad=0.1", fc="black", ec="none", alpha=0.55), zorder=6)


def figure(npz: str, out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    d = np.load(npz)
    titles = [str(t) for t in d["titles"]]
    n = len(titles)
    fig, axes = plt.subplots(2, n, figsize=(4.4 * n, 9.6), gridspec_kw={"height_ratios": [3, 2.0]})
    for k in range(n):
        img, seg = d[f"image{k}"], d[f"seg{k}"]
        edge = _outline(seg, d[f"depth{k}"])
        shown = img.copy()
        shown[edge] = (255, 220, 0)
        h, wd = img.shape[:2]
        ax = axes[0, k]
        ax.imshow(shown, extent=(0, wd, h, 0), interpolation="nearest")
        _draw_sets(ax, d, k, 14)
        # The face and a margin: the figure is about the landmarks, not the shoulders.
        allp = np.concatenate([d[f"vertex{k}"], d[f"w300{k}"]])
        lo, hi = allp.min(0) - 14, allp.max(0) + 14
        c, half = 0.5 * (lo + hi), 0.5 * (hi - lo).max()
        ax.set_xlim(c[0] - half, c[0] + half)
        ax.set_ylim(c[1] + half, c[1] - half)
        ax.set_title(titles[k], fontsize=10)
        ax.axis("off")
        # Crops: both eyes, and the mouth, of this view.
        sub = axes[1, k]
        sub.axis("off")
        boxes = [sub.inset_axes(b) for b in ([0.0, 0.55, 0.49, 0.45], [0.51, 0.55, 0.49, 0.45], [0.0, 0.0, 1.0, 0.45])]
        for a, (name, (i0, i1), margin) in zip(boxes, CROPS):
            pts = np.concatenate([d[f"vertex{k}"][i0:i1], d[f"w300{k}"][i0:i1]])
            lo, hi = pts.min(0) - margin, pts.max(0) + margin
            a.imshow(shown, extent=(0, wd, h, 0), interpolation="nearest")
            _draw_sets(a, d, k, 26, labels=False)
            # Equal aspect: widen the box to the panel's shape.
            bw, bh = a.get_position().width * fig.get_figwidth(), a.get_position().height * fig.get_figheight()
            c, span = 0.5 * (lo + hi), hi - lo
            span = np.maximum(span, [span[1] * bw / bh, span[0] * bh / bw])
            a.set_xlim(c[0] - span[0] / 2, c[0] + span[0] / 2)
            a.set_ylim(c[1] + span[1] / 2, c[1] - span[1] / 2)
            a.set_xticks([]), a.set_yticks([])
            a.set_title(name, fontsize=8)
    handles = [Line2D([], [], color="#ff3b30", ls="--", marker="o", mfc="none", label="landmarks68 (mesh vertices)"),
               Line2D([], [], color="#34e04a", marker="o", mec="k", label="landmarks68_300w (hollow: not visible)"),
               Line2D([], [], color="none", marker="D", mfc="none", mec="#00e5ff",
                      label="300-W jaw point on the occluding contour (on_contour)"),
               Line2D([], [], color="#ffdc00", lw=2, label="rendered occluding contour of the head (depth edge)")]
    fig.legend(handles=handles, loc="lower center", ncol=2, fontsize=8.5, frameon=False)
    fig.suptitle("68 landmarks: vertex set (red) and iBUG 300-W semantics (green). 300-W: jaw on the visible "
                 "outline, brows on the brow centre line,\nlid and inner-lip pairs on the visible margin of the eye / "
                 "mouth opening (one point when closed)", fontsize=10)
    fig.tight_layout(rect=(0, 0.06, 1, 0.96))
    fig.savefig(out, dpi=110)
    print(f"wrote {out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("render")
    p.add_argument("out")
    p.add_argument("--resolution", type=int, default=256)
    p.add_argument("--seed", type=int, default=2026)
    p = sub.add_parser("figure")
    p.add_argument("npz")
    p.add_argument("out")
    a = ap.parse_args()
    if a.cmd == "render":
        render(a.out, a.resolution, a.seed)
    else:
        figure(a.npz, a.out)


if __name__ == "__main__":
    main()
