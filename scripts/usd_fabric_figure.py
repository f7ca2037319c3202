"""Figure: what Blender renders from a sample's USD, before and after the fabric looks read the
identity's repeating tiles instead of their mean colour (docs/usd_fabric_blender.png).

    PYTHONPATH=<tree> python scripts/usd_fabric_figure.py render OUT.npz [--res 256] [--bpy PYTHON]
    python scripts/usd_fabric_figure.py figure BEFORE.npz AFTER.npz docs/usd_fabric_blender.png

Run `render` once with the code before and once after: the manifest and seed are the same, so
datagen's image is too, and only the USD differs. Columns: datagen (Mitsuba) | Blender from the
USD before | Blender from the USD now. One striped sweater (yoke and band) and a beanie.
"""

from __future__ import annotations


import numpy as np

MANIFEST = {
    "job": {"samples": 1, "shard_size": 1, "seed": 5, "name": "usd-fabric"},
    "identity": {"count": 1},
    "camera": {"fov_deg": [20.0, 20.0], "distance_cm": [105.0, 105.0], "yaw_deg": [15.0, 15.0],
               "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
    "head_pose": {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]},
    "lights": {"point": {"count": [0, 0]}},
    "body": {"enabled": True},
    "clothing": {"enabled": True, "kinds": {"sweater": 1.0}, "stripe_probability": 1.0},
    "accessories": {"enabled": True, "glasses_probability": 0.0, "headwear_probability": 1.0,
                    "headwear_kinds": ["beanie"]},
    "render": {"spp": 36, "denoise": True,
               "parts": ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth",
                         "gums_tongue", "eyelashes"]},
}


def render(out: str, res: int, bpy: str) -> None:
    from datagen.figures import render_in_both

    layers, blender, _ = render_in_both(MANIFEST, res, bpy)
    np.savez_compressed(out, datagen=layers["beauty"], blender=blender)
    print(f"wrote {out}")

def _tone(x, gain: float) -> np.ndarray:
    return (np.clip(np.asarray(x, np.float64) * gain, 0, 1) ** (1 / 2.2) * 255).astype(np.uint8)


def figure(before: str, after: str, out: str) -> None:
    from PIL import Image

    from datagen.figures import save_titled

    a, b = np.load(before), np.load(after)
    gain = 0.5 / max(float(np.percentile(b["datagen"], 99)), 1e-6)  # one exposure for all three
    tiles = [_tone(b["datagen"], gain), _tone(a["blender"], gain), _tone(b["blender"], gain)]
    row = np.concatenate([np.pad(t, ((0, 0), (0, 4), (0, 0)), constant_values=255) for t in tiles], axis=1)
    im = Image.fromarray(row).resize((row.shape[1] * 2, row.shape[0] * 2), Image.LANCZOS)
    titles = ("datagen (Mitsuba)", "Blender, USD before (mean colour)", "Blender, USD now (tiles)")
    print(out, save_titled(out, np.asarray(im), titles, im.width // 3))


def main() -> None:
    from datagen.figures import blender_figure_main

    blender_figure_main(render, figure, default_res=256)


if __name__ == "__main__":
    main()
