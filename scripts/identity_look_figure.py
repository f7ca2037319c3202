"""Before/after figure of the identity look (datagen.identity_look): the same identities, frontal,
neutral expression, with `[identity.look]` off (left) and on (right), and how far dlib's
real-face embedding moves between the two (the bench's recogniser, datagen.bench.realface).

    PYTHONPATH=. python scripts/identity_look_figure.py [--identities 4] [--out docs/identity_look_before_after.png]

or, from two `datagen bench identity` contact sheets (look off, look on; same seed, so the same
identities, views, expressions and lights), one view of every identity, before | after:

    PYTHONPATH=. python scripts/identity_look_figure.py --sheets OFF/identity_sheet.png ON/identity_sheet.png
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np


def render_frontal(m, identities: int) -> list[dict]:
    from datagen.bench.identity import bench_manifest, render_views

    bm = bench_manifest(m, identities, 1, 0.0, 256)
    return render_views(_neutral(bm), progress=True)


def _neutral(m):
    """Every sample neutral: no random expression, no preset."""
    r = dataclasses.replace
    return r(m, expression=r(m.expression, sparsity=1.0, preset_probability=0.0))


def sheet_pairs(off_png: str, on_png: str, view: int = 0, tile: int = 256, pad: int = 4, per_row: int = 2) -> np.ndarray:
    """One view of every identity (row of the bench sheet), off | on side by side, `per_row`
    pairs per figure row, full size (datagen.display.contact_sheet's tile and pad)."""
    import matplotlib.image as mpimg

    def load(path):
        a = mpimg.imread(path)[..., :3]
        return (a * 255 if a.dtype != np.uint8 else a).astype(np.uint8)

    a, b = load(off_png), load(on_png)
    step = tile + pad
    n = (a.shape[0] - pad) // step
    cut = lambda img, r: img[pad + r * step: pad + r * step + tile, pad + view * step: pad + view * step + tile]  # noqa: E731
    gap = np.full((tile, 4, 3), 255, np.uint8)
    pairs = [np.concatenate([cut(a, r), gap, cut(b, r)], axis=1) for r in range(n)]
    blank = np.zeros_like(pairs[0])
    pairs += [blank] * (-len(pairs) % per_row)
    sep = np.full((tile, 16, 3), 40, np.uint8)
    rows = [np.concatenate(sum(([p, sep] for p in pairs[k:k + per_row]), [])[:-1], axis=1)
            for k in range(0, len(pairs), per_row)]
    return np.concatenate(rows, axis=0)


def main(argv=None) -> int:
    from datagen.bench.identity import DEFAULT_MANIFEST
    from datagen.bench.realface import embed
    from datagen.display import contact_sheet, write_png
    from datagen.manifest import load_manifest

    ap = argparse.ArgumentParser()
    ap.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    ap.add_argument("--identities", type=int, default=4)
    ap.add_argument("--out", default="docs/identity_look_before_after.png")
    ap.add_argument("--sheets", nargs=2, metavar=("OFF", "ON"), help="compose two bench contact sheets instead")
    ap.add_argument("--view", type=int, default=0, help="with --sheets: which view of each identity")
    a = ap.parse_args(argv)
    if a.sheets:
        write_png(Path(a.out), sheet_pairs(*a.sheets, view=a.view))
        print(f"wrote {a.out}", file=sys.stderr)
        return 0
    m = load_manifest(a.manifest)
    r = dataclasses.replace
    off = r(m, identity=r(m.identity, look=r(m.identity.look, enabled=False)))
    on = r(m, identity=r(m.identity, look=r(m.identity.look, enabled=True)))
    views_off, views_on = render_frontal(off, a.identities), render_frontal(on, a.identities)
    images, moves = [], []
    from datagen.sampling import sample_look

    for i, (v0, v1) in enumerate(zip(views_off, views_on)):
        e0, _ = embed(v0["image"], v0["landmarks_xy"])
        e1, _ = embed(v1["image"], v1["landmarks_xy"])
        moves.append({"identity": i, "embedding_move": float(np.linalg.norm(e0 - e1)), "look": sample_look(on, i)})
        images += [v0["image"], v1["image"]]
    write_png(Path(a.out), contact_sheet(images, columns=2))
    print(json.dumps(moves, indent=1))
    print(f"wrote {a.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
