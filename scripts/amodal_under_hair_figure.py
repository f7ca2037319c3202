"""Figure: the amodal skin under long hair, before and after the peel stepped over strands.

    python scripts/amodal_under_hair_figure.py OUT.png --before DIR --after DIR --samples 4,5,6,7

DIR: two runs of the same manifest (e.g. the quickstart with PYTHONPATH at the older code, then at
this code). Per sample: the beauty, then amodal face ∪ head_neck before and after (white), and the
pixels only the second run finds (red over the beauty). Before stop 29 the peel cast every layer
through the full scene and stopped after 24 surfaces, which face rays under long hair exceeded.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _sample(root: Path, index: int) -> dict:
    from datagen.io.exr import read_exr

    for shard in sorted((root / "shards").iterdir()):
        for rec in json.loads((shard / "index.json").read_text())["samples"]:
            if rec["index"] == index:
                return read_exr(shard / rec["files"]["exr"]["path"])[0]
    raise SystemExit(f"sample {index} not in {root}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--before", required=True)
    p.add_argument("--after", required=True)
    p.add_argument("--samples", default="4,5,6,7")
    a = p.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    idx = [int(s) for s in a.samples.split(",")]
    fig, axes = plt.subplots(len(idx), 4, figsize=(10, 2.6 * len(idx)), squeeze=False)
    for row, i in zip(axes, idx):
        old, new = _sample(Path(a.before), i), _sample(Path(a.after), i)
        skin = [(d["amodal"]["face"] > 0.5) | (d["amodal"]["head_neck"] > 0.5) for d in (old, new)]
        show = np.clip(new["beauty"], 0, None) ** (1 / 2.2)
        show = np.clip(show / max(np.percentile(show, 99.5), 1e-6), 0, 1)
        gained = skin[1] & ~skin[0]
        over = show.copy()
        over[gained] = [1.0, 0.1, 0.1]
        for ax, img, title in zip(row, (show, skin[0], skin[1], over),
                                  (f"sample {i}", "amodal skin before", "after", f"+{int(gained.sum())} px (red)")):
            ax.imshow(img, cmap="gray" if img.ndim == 2 else None)
            ax.set_title(title, fontsize=9)
            ax.axis("off")
    fig.tight_layout()
    fig.savefig(a.out, dpi=110)
    print(a.out)


if __name__ == "__main__":
    main()
