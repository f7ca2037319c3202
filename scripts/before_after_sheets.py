"""Two contact sheets side by side (e.g. main's quickstart contact_sheet.png and a branch's):
    python scripts/before_after_sheets.py BEFORE.png AFTER.png OUT.png
The left half is BEFORE, the right AFTER, a dark gap between; the shorter one is padded below."""

from __future__ import annotations

import sys

import numpy as np
from PIL import Image

from datagen.display import write_png

GAP_PX = 12


def side_by_side(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    h = max(left.shape[0], right.shape[0])
    out = np.full((h, left.shape[1] + GAP_PX + right.shape[1], 3), 20, np.uint8)
    out[:left.shape[0], :left.shape[1]] = left
    out[:right.shape[0], left.shape[1] + GAP_PX:] = right
    return out


def main() -> None:
    before, after, out = sys.argv[1:4]
    load = lambda p: np.asarray(Image.open(p).convert("RGB"))  # noqa: E731
    write_png(out, side_by_side(load(before), load(after)))
    print(f"wrote {out}: left {before}, right {after}")


if __name__ == "__main__":
    main()
