"""`datagen backgrounds plates DIR`: a folder of procedural backplates, rendered here.

Nothing is downloaded or bundled: each plate is a photograph-like render of one procedural room
(datagen.backgrounds.draw_set: walls, floor, boxes, a window) seen from where a portrait
camera would stand, through a thin lens focused 60-90 cm away (the room is out of focus, as
behind a portrait), lit by its window, a sky through the open side and a ceiling panel, path
traced and denoised (OIDN with the albedo and normal guides), exposed on its median luminance and
written as 8-bit sRGB PNG. Plates are a pure function of (seed, index).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from .jit_arrays import jit_array

PLATE_STAGE_TAG = 0x91A7E  # spawn key (STAGE_BACKGROUND, tag, index): apart from every sample's draw


def _room_scene(mi, rec: dict, n_boxes: int, width: int, height: int, rng) -> dict:
    from .contributors.background import set_faces, set_geometry, window_matrix
    from .environment import sky_image

    pos, col = set_geometry(rec, n_boxes)
    faces = set_faces(len(pos) // 4)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "twosided", "bsdf": {
        "type": "diffuse", "reflectance": {"type": "mesh_attribute", "name": "vertex_color"}}})
    mesh = mi.Mesh("room", len(pos), len(faces), props=props, has_vertex_normals=False, has_vertex_texcoords=False)
    p = mi.traverse(mesh)
    p["vertex_positions"] = jit_array(mi.Float, pos.ravel())
    p["faces"] = jit_array(mi.UInt32, faces.ravel())
    p.update()
    mesh.add_attribute("vertex_color", 3, jit_array(mi.Float, col.ravel()))
    room, win = rec["room"], rec["window"]
    (x0, x1), (y0, y1), (z0, _) = room["x"], room["y"], room["z"]
    eye = np.array([rng.uniform(-40, 40), rng.uniform(-15, 20), rng.uniform(50, 110)])
    target = np.array([rng.uniform(-50, 50), rng.uniform(-25, 25), z0])
    focus = float(rng.uniform(60, 90))
    wm = window_matrix(win)
    panel = np.eye(4)
    panel[:3, 3] = [0.5 * (x0 + x1), y1 - 1.0, 0.5 * z0]
    panel = panel @ np.array([[60.0, 0, 0, 0], [0, 0, 1, 0], [0, -60.0, 0, 0], [0, 0, 0, 1]])  # faces down
    return {
        "type": "scene", "integrator": {"type": "aov", "aovs": "albedo:albedo,nn:sh_normal",
                                        "img": {"type": "path", "max_depth": 6}},
        "sensor": {"type": "thinlens", "fov": float(rng.uniform(38, 55)), "fov_axis": "x",
                   "aperture_radius": float(rng.uniform(0.6, 1.6)), "focus_distance": focus,
                   "to_world": mi.ScalarTransform4f().look_at(origin=eye.tolist(), target=target.tolist(), up=[0, 1, 0]),
                   "film": {"type": "hdrfilm", "width": width, "height": height, "pixel_format": "rgb",
                            "rfilter": {"type": "box"}},  # OIDN needs uncorrelated pixel noise
                   "sampler": {"type": "independent"}},
        "room": mesh,
        "window": {"type": "rectangle", "to_world": mi.ScalarTransform4f(wm),
                   "emitter": {"type": "area", "radiance": {"type": "rgb", "value": win["radiance_rgb"]}}},
        "panel": {"type": "rectangle", "to_world": mi.ScalarTransform4f(panel),
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": float(rng.uniform(0.5, 2.0))}}},
        "sky": {"type": "envmap", "bitmap": mi.Bitmap(sky_image(128, 64, 40.0, float(rng.uniform(-180, 180)), 10.0))},
    }


def render_plates(out_dir: str | Path, count: int = 8, width: int = 480, height: int = 360, seed: int = 0,
                  spp: int = 64) -> list[Path]:
    """Write `count` plates (plate_000.png, ...) into out_dir; returns their paths."""
    from ..colour import REC709_LUMA, srgb_encode
    from ..display import to_uint8, write_png
    from ..manifest import parse_manifest
    from ..sampling import STAGE_BACKGROUND
    from ..backgrounds import draw_set
    import pyoidn

    from .mitsuba_env import mitsuba

    mi = mitsuba()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = parse_manifest({"background": {"kinds": {"set": 1.0}, "set_boxes": [3, 7]}})
    paths = []
    for k in range(count):
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(STAGE_BACKGROUND, PLATE_STAGE_TAG, k)))
        rec = draw_set(m, rng)
        scene = mi.load_dict(_room_scene(mi, rec, m.background.set_boxes[1], width, height, rng))
        img = np.array(mi.render(scene, spp=spp, seed=k), np.float32)
        rgb, alb, nrm = img[..., :3], img[..., 3:6], img[..., 6:9]  # R G B, albedo, shading normal
        # The thin lens blurs the guides too: they are not noise-free (clean_aux off).
        rgb = np.maximum(np.asarray(pyoidn.denoise(np.ascontiguousarray(rgb), np.ascontiguousarray(np.clip(alb, 0, 1)),
                                                   np.ascontiguousarray(nrm), hdr=True, clean_aux=False,
                                                   quality="high"), np.float32), 0.0)
        lum = rgb @ REC709_LUMA
        exposure = 0.22 / max(float(np.median(lum)), 1e-6)
        path = out / f"plate_{k:03d}.png"
        write_png(path, to_uint8(srgb_encode(np.clip(rgb * exposure, 0, 1))))
        paths.append(path)
    return paths


def add_backgrounds_parser(sub) -> None:
    b = sub.add_parser("backgrounds", help="background assets")
    bsub = b.add_subparsers(dest="backgrounds_command", required=True)
    p = bsub.add_parser("plates", help="render a folder of procedural room backplates (PNG)")
    p.add_argument("dir")
    p.add_argument("--count", type=int, default=8)
    p.add_argument("--size", default="480x360", help="WIDTHxHEIGHT")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--spp", type=int, default=64)
    p.set_defaults(func=_cmd_plates)


def _cmd_plates(args) -> int:
    from ..errors import DatagenError

    try:
        w, h = (int(x) for x in args.size.lower().split("x"))
    except ValueError:
        raise DatagenError(f"--size {args.size!r}: expected WIDTHxHEIGHT, e.g. 480x360") from None
    if not (16 <= w <= 8192 and 16 <= h <= 8192 and 1 <= args.count <= 10000 and 1 <= args.spp <= 65536):
        raise DatagenError("backgrounds plates: size in [16, 8192], count in [1, 10000], spp in [1, 65536]")
    for path in render_plates(args.dir, args.count, w, h, args.seed, args.spp):
        print(path)
    return 0
