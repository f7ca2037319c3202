"""What the docs figures (scripts/*_figure.py) share: the manifest they render and the tile they show.

A figure shows one part on a few quickstart people: one identity per sample (so every tile is
another person), at a square resolution, with neural completion off (the figures are about the
render). Tiles are the beauty pass, exposed on the skin as the contact sheet is.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .display import meter_exposure, to_display, to_uint8
from .manifest import load_manifest

QUICKSTART = Path(__file__).resolve().parents[1] / "manifests" / "quickstart.toml"
# The job seed the docs figures were made with (the quickstart's until stop 26, now 2042): a
# figure's people stay the same when the quickstart's seed moves.
FIGURE_SEED = 2026


def figure_manifest(samples: int, resolution: int, *, seed: int = FIGURE_SEED,
                    distance_cm: list[float] | None = None, **sections):
    """The quickstart with `samples` samples of as many identities at resolution², completion off.

    Each keyword names a manifest section and maps to the fields to replace in it, e.g.
    ``accessories={"enabled": False}``.
    """
    q = load_manifest(QUICKSTART)
    job = {"samples": samples, "seed": seed}
    camera = {"resolution": [resolution] * 2}
    if distance_cm is not None:
        camera["distance_cm"] = list(distance_cm)
    changes = {"job": job, "identity": {"count": samples}, "camera": camera, "projection": {"enabled": False},
               **sections}
    return dataclasses.replace(q, **{name: dataclasses.replace(getattr(q, name), **fields)
                                     for name, fields in changes.items()})


def with_section(m, name: str, **fields):
    """`m` with fields of one section replaced."""
    return dataclasses.replace(m, **{name: dataclasses.replace(getattr(m, name), **fields)})


def beauty_tile(passes: dict) -> np.ndarray:
    """(H, W, 3) uint8: the beauty pass, displayed at the skin's exposure."""
    b = passes["beauty"]
    return to_uint8(to_display(b, meter_exposure(b, passes.get("skin_mask"))))


BLENDER_SCRIPT = Path(__file__).resolve().parent / "io" / "blender_render_usd.py"


def render_in_both(manifest: dict, res: int, bpy: str, spp: int = 64) -> tuple[dict, np.ndarray, dict]:
    """(datagen's EXR layers, Blender's (res, res, 3) linear render of the sample's USD, the index
    record) of sample 0 of a one-sample job: the Blender-figures' pair. `bpy`: a Python with
    bpy (Blender runs in its own process, io/blender_render_usd.py)."""
    import json
    import subprocess
    import tempfile

    from .executors.local import run_job
    from .io import exr
    from .io.shards import DatasetLayout
    from .manifest import parse_manifest

    tmp = Path(tempfile.mkdtemp())
    m = {**manifest, "camera": {**manifest.get("camera", {}), "resolution": [res, res]}}
    run_job(parse_manifest(m), tmp / "ds", workers=1)
    sdir = DatasetLayout(tmp / "ds").shard_dir(0)
    rec = json.loads((sdir / "index.json").read_text())["samples"][0]
    layers, _ = exr.read_exr(sdir / rec["files"]["exr"]["path"])
    out = tmp / "blender"
    out.mkdir()
    r = subprocess.run([bpy, str(BLENDER_SCRIPT), str(sdir / rec["files"]["usd"]["path"]), str(out), "--width",
                        str(res), "--height", str(res), "--spp", str(spp)], capture_output=True, text=True, cwd=out)
    if r.returncode:
        raise RuntimeError(f"Blender failed: {r.stdout[-2000:]}{r.stderr[-2000:]}")
    return layers, np.load(out / "render.npy")[..., :3], rec


def blender_figure_main(render, figure, default_res: int) -> None:
    """The Blender figures' command line: `render OUT.npz [--res N] [--bpy PYTHON]` (run once per
    code version) and `figure BEFORE.npz AFTER.npz OUT.png`."""
    import argparse
    import os

    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("render")
    r.add_argument("out")
    r.add_argument("--res", type=int, default=default_res)
    r.add_argument("--bpy", default=os.environ.get("DATAGEN_BPY_PYTHON",
                                                   str(Path(__file__).resolve().parents[1] / ".venv-bpy" / "bin" / "python")))
    f = sub.add_parser("figure")
    f.add_argument("before")
    f.add_argument("after")
    f.add_argument("out")
    args = ap.parse_args()
    if args.cmd == "render":
        render(args.out, args.res, args.bpy)
    else:
        figure(args.before, args.after, args.out)


def save_titled(out, image_u8: np.ndarray, titles, column_width: int) -> tuple[int, int]:
    """Save image_u8 (H, W, 3) under a white strip holding one title per column of column_width
    px (the side-by-side figures' header); returns the saved size."""
    from PIL import Image, ImageDraw

    im = Image.fromarray(image_u8)
    canvas = Image.new("RGB", (im.width, im.height + 18), "white")
    canvas.paste(im, (0, 18))
    d = ImageDraw.Draw(canvas)
    for i, t in enumerate(titles):
        d.text((i * column_width + 4, 3), t, fill="black")
    canvas.save(out)
    return canvas.size


def figure_parser(*, resolution: int = 256, count_flag: str = "--people", count: int = 3, seed: int = FIGURE_SEED):
    """The argparse prologue the part figures share: out, --resolution, how many people (the
    script's own flag name: --people, --samples, --identities) and --seed."""
    import argparse

    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--resolution", type=int, default=resolution)
    ap.add_argument(count_flag, type=int, default=count)
    ap.add_argument("--seed", type=int, default=seed)
    return ap
