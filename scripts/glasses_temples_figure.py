"""The glasses' temples at three-quarter views (docs/glasses_temples_before_after.png).

Quickstart people (seed 2026, figure_manifest) with glasses on every identity, no headwear, the
head straight and the camera at -35, 0 and +35 degrees of yaw. Run it once with the code before a
change and once after (PYTHONPATH picks the tree), then put the two sheets side by side with
--stack. Prints, per tile, the glasses_frame pixels the segmentation shows. Usage:
    python scripts/glasses_temples_figure.py OUT.png [--resolution 256] [--people 3]
    python scripts/glasses_temples_figure.py OUT.png --stack BEFORE.png AFTER.png
"""

from __future__ import annotations

import tempfile

import numpy as np

YAWS = (-35.0, 0.0, 35.0)


def render(out: str, people: int, resolution: int, seed: int) -> None:
    from datagen.accessories.names import GLASSES_FRAME_PART_ID
    from datagen.display import contact_sheet, write_png
    from datagen.figures import beauty_tile, figure_manifest, with_section
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    q = figure_manifest(people, resolution, seed=seed, distance_cm=[70.0, 70.0],
                        accessories={"enabled": True, "glasses_probability": 1.0, "headwear_probability": 0.0,
                                     "face_mask_probability": 0.0},
                        head_pose={"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]})
    tiles = []
    for i in range(people):
        for yaw in YAWS:
            m = with_section(q, "camera", yaw_deg=[yaw, yaw], pitch_deg=[0.0, 0.0], roll_deg=[0.0, 0.0])
            rs = Worker(m, tempfile.mkdtemp()).render(plan_sample(m, i), complete=False)
            frame = int((rs.passes["segmentation"] == GLASSES_FRAME_PART_ID).sum())
            print(f"person {i} camera yaw {yaw:+.0f}: glasses_frame {frame} px", flush=True)
            tiles.append(beauty_tile(rs.passes))
    write_png(out, contact_sheet(tiles, columns=len(YAWS)))
    print(f"wrote {out}: one row per person, camera yaw {YAWS}")


def stack(out: str, before: str, after: str) -> None:
    from PIL import Image

    from datagen.display import write_png

    a, b = (np.asarray(Image.open(p).convert("RGB")) for p in (before, after))
    gap = np.full((a.shape[0], 12, 3), 255, np.uint8)
    write_png(out, np.concatenate([a, gap, b], axis=1))
    print(f"wrote {out}: left = {before}, right = {after}")


def main() -> None:
    from datagen.figures import figure_parser

    ap = figure_parser()
    ap.add_argument("--stack", nargs=2, metavar=("BEFORE", "AFTER"))
    a = ap.parse_args()
    if a.stack:
        stack(a.out, *a.stack)
    else:
        render(a.out, a.people, a.resolution, a.seed)


if __name__ == "__main__":
    main()
