"""Figure: what Blender renders from a sample's USD, before and after the USD carried the
eyeball textures and the wrinkled normal map (docs/usd_maps_blender.png).

    # one close-up sample (brows raised: forehead creases), datagen's render and Blender's of its USD
    PYTHONPATH=<tree> python scripts/usd_maps_figure.py render OUT.npz [--res 384] [--bpy PYTHON]
    python scripts/usd_maps_figure.py figure BEFORE.npz AFTER.npz docs/usd_maps_blender.png

Run `render` once with the code before (e.g. PYTHONPATH=<main's tree>) and once with this
branch: the manifest and seed are the same, so datagen's image is too, and only the USD differs.
Columns: datagen (Mitsuba) | Blender from the USD before | Blender from the USD now | their
difference x 10; rows: the image-left eye, and the forehead above the brows (raised: creases).
"""

from __future__ import annotations

import json

import numpy as np

MANIFEST = {
    "job": {"samples": 1, "shard_size": 1, "seed": 11, "name": "usd-maps"},
    "identity": {"count": 1},
    "camera": {"fov_deg": [20.0, 20.0], "distance_cm": [55.0, 55.0], "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0],
               "roll_deg": [0.0, 0.0]},
    "appearance": {"texture_resolution": 512, "wrinkles": {"enabled": True, "strength": [1.5, 1.5]}},
    "expression": {"presets": ["surprise"], "preset_probability": 1.0, "preset_strength": [1.0, 1.0]},
    "render": {"spp": 36, "parts": ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right",
                                    "teeth", "gums_tongue", "eyelashes"]},
}


def render(out: str, res: int, bpy: str) -> None:
    from datagen.figures import render_in_both

    layers, blender, rec = render_in_both(MANIFEST, res, bpy)
    np.savez_compressed(out, datagen=layers["beauty"], blender=blender, segmentation=layers["segmentation"],
                        files=json.dumps(sorted(rec["files"])))
    print(f"{out}: files {sorted(rec['files'])}")

def _tone(x, gain=1.0):
    return (np.clip(np.asarray(x, np.float64) * gain, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8)


def figure(before: str, after: str, out: str) -> None:
    from PIL import Image

    from datagen.figures import save_titled

    from datagen.facemodel import PART_ID

    a, b = np.load(before), np.load(after)
    H = b["segmentation"].shape[0]
    eye = np.isin(b["segmentation"], [PART_ID["eye_left"], PART_ID["eye_right"]])
    ys, xs = np.nonzero(eye)
    left = xs < (xs.min() + xs.max()) / 2  # the eye on the image's left
    pad = 3
    eye_crop = (slice(ys[left].min() - pad, ys[left].max() + pad), slice(xs[left].min() - pad, xs[left].max() + pad))
    # The forehead above the brows (the camera of MANIFEST frames its lower part in the top tenth).
    forehead = (slice(0, int(0.1 * H)), slice(xs.min() - pad, xs.max() + pad))
    rows = []
    for crop, width in ((eye_crop, 1200), (forehead, 1200)):
        tiles = [_tone(b["datagen"][crop]), _tone(a["blender"][crop]), _tone(b["blender"][crop]),
                 _tone(10 * np.abs(b["blender"][crop] - a["blender"][crop]).sum(-1, keepdims=True).repeat(3, -1))]
        row = np.concatenate([np.pad(t, ((0, 0), (0, 2), (0, 0)), constant_values=255) for t in tiles], axis=1)
        scale = max(1, width // row.shape[1])
        rows.append(np.asarray(Image.fromarray(row).resize((row.shape[1] * scale, row.shape[0] * scale), Image.NEAREST)))
    w = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 4), (0, w - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    titles = ("datagen (Mitsuba)", "Blender, USD before", "Blender, USD now", "|now - before| x 10")
    print(out, save_titled(out, np.concatenate(rows, axis=0), titles, rows[0].shape[1] // 4))


def main() -> None:
    from datagen.figures import blender_figure_main

    blender_figure_main(render, figure, default_res=384)


if __name__ == "__main__":
    main()
