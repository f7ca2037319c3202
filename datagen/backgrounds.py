"""Per-sample background draws (pure numpy: no renderer, no image decoding).

`draw_background(m, rng, camera, lights)` picks what the camera sees behind the subject
(manifest `[background]`) and returns a plain record for the renderer, plus the light list the
sample is lit by (a backplate brings its own environment light):

    {"kind": "environment"}
    {"kind": "backplate", "plate": path, "hdr": path | None, "crop": {"zoom", "x", "y"},
     "fill": "hdr" | "sh2", "depth_cm": the plate's plane, camera space}
    {"kind": "set", "room": {...}, "boxes": [{...}], "window": {...}}

The set is placed in world coordinates (cm, +Y up, the face looks along +Z, the camera orbits
on the +Z side): the back wall behind the head, side walls, floor and ceiling; the side beyond
the camera is open, so the environment light still enters the room as the rest of a larger
room would. The room is grown until it encloses every camera and light position the manifest
allows (its upper bounds), so no light or camera ever sits outside or inside a wall, and a
sequence keeps one room whatever its keyframes draw.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .manifest import Manifest, list_backplates

HDR_SUFFIXES = (".exr", ".hdr")
# Linear Rec.709 albedos: paints, floors, furniture (a seeded jitter is applied to each).
WALL_PAINTS = ((0.72, 0.70, 0.65), (0.62, 0.58, 0.50), (0.55, 0.56, 0.57), (0.45, 0.52, 0.58),
               (0.46, 0.52, 0.42), (0.60, 0.42, 0.32), (0.80, 0.78, 0.74), (0.35, 0.36, 0.40))
FLOORS = ((0.30, 0.20, 0.12), (0.45, 0.33, 0.22), (0.22, 0.22, 0.23), (0.55, 0.52, 0.48))
FURNITURE = ((0.40, 0.27, 0.16), (0.60, 0.45, 0.30), (0.75, 0.74, 0.72), (0.06, 0.06, 0.07),
             (0.20, 0.30, 0.45), (0.55, 0.20, 0.15), (0.30, 0.40, 0.25), (0.50, 0.50, 0.52))
DAYLIGHT_RGB = (0.85, 0.95, 1.15)  # a window's colour: slightly blue of white
MARGIN_CM = 30.0  # free space between a wall and any light or camera position


# dataset.json legend entry of jobs that can draw a backplate or the set (stages/writer.py).
LEGEND = {
    "background": "part id 87: pixels whose pixel-centre ray reaches no surface in a backplate sample, i.e. "
                  "where the photo is seen; they have no depth (depth, position and normal 0), triangle_id the "
                  "background value; amodal.background is 1 over the whole frame of a backplate sample (the plate "
                  "lies behind everything), 0 in other samples. Samples with the environment keep label 0 there.",
    "set": "part id 88: the procedural room (walls, floor, ceiling, boxes, the window emitter); depth, position, "
           "normal (flat, per face) and albedo are exact from the pixel-centre cast; triangle_id is the "
           "background value (not face-model triangles); in the USD as /World/Set/Room (room and boxes) and "
           "/World/Set/Window; mesh_triangle_id, when written, numbers Room's triangles, then Window's.",
    "alpha": "alpha covers any surface the camera ray reaches, the set included (the subject's own coverage "
             "is the visible.* masks of its parts)",
    "record": "params.background in each sample's index record (datagen.backgrounds)",
}


def paired_hdr(plate: Path) -> Path | None:
    """The HDR map paired with a plate: same name with .exr or .hdr, in the same folder."""
    for suf in HDR_SUFFIXES:
        for cand in (plate.with_suffix(suf), plate.with_suffix(suf.upper())):
            if cand.is_file():
                return cand
    return None


def _reach(dist_hi: float, az_deg, el_deg) -> np.ndarray:
    """(2, 3) min and max of x, y, z over positions at up to dist_hi from the target, at
    azimuth (about +Y, 0 = +Z) and elevation within the given ranges."""
    az = np.radians(np.linspace(az_deg[0], az_deg[1], 73))
    el = np.radians(np.linspace(el_deg[0], el_deg[1], 37))
    A, E = np.meshgrid(az, el)
    d = np.stack([np.sin(A) * np.cos(E), np.sin(E), np.cos(A) * np.cos(E)], -1).reshape(-1, 3)
    p = np.concatenate([d * dist_hi, np.zeros((1, 3))])
    return np.stack([p.min(0), p.max(0)])


def room_clearance(m: Manifest) -> np.ndarray:
    """(2, 3) box (world cm) every camera and light of the manifest can reach, plus MARGIN_CM."""
    c = m.camera
    w = c.resolution[0]
    cam_d = c.distance_cm[1]
    if c.framing > 0:  # the camera is moved back to fit the head (sampling.draw_camera)
        fx = (w / 2) / math.tan(math.radians(c.fov_deg[0]) / 2)
        if c.focal_length_mm:
            fx = max(fx, c.focal_length_mm[1] / 36.0 * w)
        cam_d = max(cam_d, fx * 24.0 / (c.framing * w))
    boxes = [_reach(cam_d + 10.0, c.yaw_deg, c.pitch_deg)]
    L = m.lights
    if L.point.count[1] > 0:
        boxes.append(_reach(L.point.distance_cm[1], L.point.azimuth_deg, L.point.elevation_deg))
    if L.area.count[1] > 0:  # a panel's corners reach half its diagonal beyond its centre
        boxes.append(_reach(L.area.distance_cm[1] + L.area.size_cm[1] * 0.71, L.area.azimuth_deg, L.area.elevation_deg))
    lo = np.min([b[0] for b in boxes], axis=0) - MARGIN_CM - abs(m.head_pose.translation_cm[1]) - 10.0
    hi = np.max([b[1] for b in boxes], axis=0) + MARGIN_CM + abs(m.head_pose.translation_cm[1]) + 10.0
    return np.stack([lo, hi])


def _colour(rng, palette, muted: float = 0.0) -> list:
    """A palette colour with seeded jitter; `muted` mixes it towards its own grey."""
    base = np.asarray(palette[int(rng.integers(len(palette)))])
    c = base * rng.uniform(0.85, 1.15, 3) * rng.uniform(0.8, 1.2)
    c = (1 - muted) * c + muted * float(c.mean())
    return np.clip(c, 0.02, 0.9).tolist()


def draw_set(m: Manifest, rng: np.random.Generator) -> dict:
    """A room around the subject: extents, colours, boxes against the walls, one window."""
    bg = m.background
    clear = room_clearance(m)
    room = {
        "x": [float(min(clear[0, 0], -rng.uniform(150, 260))), float(max(clear[1, 0], rng.uniform(150, 260)))],
        "y": [float(min(clear[0, 1], -rng.uniform(105, 150))), float(max(clear[1, 1], rng.uniform(110, 160)))],
        "z": [float(min(clear[0, 2], -rng.uniform(110, 260))), float(max(clear[1, 2], 0.0) + 1.0)],
        "wall_rgb": _colour(rng, WALL_PAINTS), "side_rgb": None, "floor_rgb": _colour(rng, FLOORS),
        "ceiling_rgb": np.clip(np.asarray(_colour(rng, WALL_PAINTS[:1] + WALL_PAINTS[6:7])) * 1.05, 0, 0.9).tolist(),
    }
    # An accent wall behind the subject half the time, else the side walls share its paint.
    room["side_rgb"] = _colour(rng, WALL_PAINTS) if rng.uniform() < 0.5 else list(room["wall_rgb"])
    (x0, x1), (y0, y1), (z0, _) = room["x"], room["y"], room["z"]
    boxes = []
    for _ in range(int(rng.integers(bg.set_boxes[0], bg.set_boxes[1] + 1))):
        width = rng.uniform(30, 130)
        cx = rng.uniform(x0 + width / 2 + 5, x1 - width / 2 - 5)
        if rng.uniform() < 0.3:  # a shelf or picture on the back wall
            h, d = rng.uniform(3, 45), rng.uniform(3, 30)
            ybot = rng.uniform(y0 + 80, max(y0 + 81, y1 - h - 20))
        else:  # a cabinet, bookcase or table standing on the floor against the back wall
            h, d = rng.uniform(40, min(210, y1 - y0 - 10)), rng.uniform(25, 60)
            ybot = y0
        boxes.append({"min": [float(cx - width / 2), float(ybot), float(z0)],
                      "max": [float(cx + width / 2), float(ybot + h), float(z0 + d)],
                      "rgb": _colour(rng, FURNITURE, muted=0.35)})
    ww, wh = rng.uniform(60, 140), rng.uniform(70, 140)
    # Mostly in a side wall (light from the side, as a room's window usually is); a fifth of the
    # time in the back wall, behind the subject (backlight).
    wall = ("left", "right", "back")[int(rng.choice(3, p=[0.4, 0.4, 0.2]))]
    y = float(rng.uniform(y0 + 90 + wh / 2, max(y0 + 91 + wh / 2, y1 - wh / 2 - 15)))
    z1 = room["z"][1]
    if wall == "back":
        c, u, n = [float(rng.uniform(x0 + ww / 2 + 10, x1 - ww / 2 - 10)), y, z0 + 0.5], [1.0, 0, 0], [0, 0, 1.0]
    else:
        zc = float(rng.uniform(z0 + 70 + ww / 2, max(z0 + 71 + ww / 2, z1 - ww / 2 - 20)))
        x = x0 + 0.5 if wall == "left" else x1 - 0.5
        c, n = [x, y, zc], [1.0 if wall == "left" else -1.0, 0, 0]
        u = [0, 0, -n[0]]  # u x (0, 1, 0) = n: a right-handed frame facing into the room
    to_world = np.eye(4)
    to_world[:3, 0], to_world[:3, 1], to_world[:3, 2], to_world[:3, 3] = u, [0, 1.0, 0], n, c
    window = {"wall": wall, "to_world": to_world.tolist(), "width": float(ww), "height": float(wh),
              "radiance_rgb": (np.asarray(DAYLIGHT_RGB) * rng.uniform(*bg.window_radiance)).tolist()}
    return {"kind": "set", "room": room, "boxes": boxes, "window": window}


def draw_background(m: Manifest, rng: np.random.Generator, camera, lights: list[dict]) -> tuple[dict | None, list]:
    """(record, lights) of one sample; record None when the manifest keeps today's default."""
    bg = m.background
    if bg.kinds == {"environment": 1.0}:
        return None, lights
    names = sorted(bg.kinds)
    p = np.array([bg.kinds[n] for n in names], np.float64)
    kind = names[int(rng.choice(len(names), p=p / p.sum()))]
    if kind == "environment":
        return {"kind": "environment"}, lights
    if kind == "set":
        return draw_set(m, rng), lights
    plates = list_backplates(bg.backplate_dir)
    plate = plates[int(rng.integers(len(plates)))]
    lo, hi = bg.plate_zoom
    crop = {"zoom": float(lo if lo == hi else rng.uniform(lo, hi)), "x": float(rng.uniform()), "y": float(rng.uniform())}
    hdr = paired_hdr(plate)
    env = dict(lights[0])
    fwd = np.asarray(camera.world_from_camera, np.float64)[:3, 2]
    if hdr is not None:
        # The plate was shot towards the map's centre column (+Z of the map): turn the map so
        # that column lies along the camera's horizontal view direction.
        env.update(source="hdr", hdr_path=str(hdr), tint_rgb=[1.0, 1.0, 1.0],
                   rotation_deg=float(math.degrees(math.atan2(fwd[0], fwd[2]))))
    else:
        env.update(source="backplate_sh", plate_path=str(plate), tint_rgb=[1.0, 1.0, 1.0], rotation_deg=0.0,
                   view_rotation=np.asarray(camera.world_from_camera, np.float64)[:3, :3].tolist())
    # The plate's plane: the head's depth (the world origin, which the camera aims at) plus the
    # manifest's distance behind it, in camera space along the optical axis.
    head_depth = -float(fwd @ np.asarray(camera.world_from_camera, np.float64)[:3, 3])
    rec = {"kind": "backplate", "plate": str(plate), "hdr": None if hdr is None else str(hdr), "crop": crop,
           "fill": "hdr" if hdr is not None else "sh2", "depth_cm": head_depth + float(bg.plate_behind_subject_cm)}
    return rec, [env] + list(lights[1:])
