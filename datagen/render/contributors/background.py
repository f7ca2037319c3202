"""What the camera sees behind the subject (manifest [background], datagen.backgrounds).

Backplate samples: `set_sample` decodes the sample's photo (render/backplate.py), crops it to
the frame and scales it to the sample's exposure; the scene (render/scene.py) then gives every
beauty sample whose camera ray reaches no surface the plate's radiance at its film position,
instead of the environment the ray would see. The plate is the background of the render
itself, so antialiased silhouettes and single hair strands blend with it correctly. Its pixels
carry the `background` part id and no depth (0, as every background pixel). The photo is taken
to lie on a plane `background.plate_behind_subject_cm` behind the head: a thin-lens camera sees
it defocused by that plane's circle of confusion (render/backplate.defocus_plate), and the
sample's USD holds it as a card on that plane (`posed_meshes`, render/backplate.plate_card).

The set: one mesh of fixed size (a room of five walls with its side beyond the camera open, and
`background.set_boxes[1]` box slots, 4 vertices per face so every face is flat and has its own
colour) with a two-sided diffuse BSDF coloured per vertex, and one rectangle emitter (the
window, 0.5 cm in front of a side or the back wall). Samples without the set, and unused box slots, are
parked 1 km below the head at 1 mm size; the parked window emits nothing. Both shapes are
labelled `set`: depth, normals, position and albedo there come from the exact casts
(render/passes.py); triangle_id is the background value (they are not face-model triangles).
Both are `mesh_triangle_keys` shapes, numbered through the set's two USD prims in turn: the
room's faces start with the USD Room's (room quads, then the sample's boxes; parked slots follow
and are never seen), so its ids are /World/Set/Room's; the window continues after them
(`mesh_triangle_offsets`: the sample's Room face count) with the two triangles Mitsuba meshes a
rectangle into (WINDOW_CORNERS, WINDOW_FACES), which /World/Set/Window repeats.
"""

from __future__ import annotations

import time

import numpy as np

from ...registry import PartSpec
from .base import PARK_Y_CM, SceneContext, SceneContributor
from .lights import PARKED_RECTANGLE
from ..jit_arrays import jit_array

BACKGROUND_PART_ID = 87
SET_PART_ID = 88
SET_KEY, WINDOW_KEY = "set_room", "set_window"
BACKPLATE_PRIM = "/World/Background/Plate"
PLATE_CARD_FAR_CM = 1e5  # the card of a plate record without a depth
# After the face meshes, before the hair (1 << 29) and the lights (1 << 30).
SET_ORDER = (1 << 28,)
N_WALLS = 5
# Mitsuba 3's rectangle is a two-triangle mesh over these local corners (x, y; z = 0) with these
# faces (tests/test_mesh_triangle_ids.py checks it): the USD window repeats them, so a window
# pixel's hit face is a USD triangle too.
WINDOW_CORNERS = np.array([[-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0], [1.0, 1.0]])
WINDOW_FACES = np.array([[1, 2, 0], [1, 3, 2]])
PARKED = {"room": {"x": [0.0, 0.1], "y": [PARK_Y_CM, PARK_Y_CM + 0.1], "z": [0.0, 0.1], "wall_rgb": [0.0] * 3,
                   "side_rgb": [0.0] * 3, "floor_rgb": [0.0] * 3, "ceiling_rgb": [0.0] * 3}, "boxes": []}


def _quad(corner, u, v, want) -> tuple[np.ndarray, bool]:
    """4 corners of a parallelogram, wound so its geometric normal points along `want`."""
    corner, u, v = (np.asarray(a, np.float64) for a in (corner, u, v))
    if np.dot(np.cross(u, v), want) < 0:
        u, v = v, u
    return np.stack([corner, corner + u, corner + u + v, corner + v])


def set_geometry(rec: dict, n_boxes: int) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) positions and (V, 3) colours of the set mesh for a set record (or PARKED)."""
    r = rec["room"]
    (x0, x1), (y0, y1), (z0, z1) = r["x"], r["y"], r["z"]
    X, Y, Z = np.array([x1 - x0, 0, 0]), np.array([0, y1 - y0, 0]), np.array([0, 0, z1 - z0])
    quads = [(_quad([x0, y0, z0], X, Z, [0, 1, 0]), r["floor_rgb"]),
             (_quad([x0, y1, z0], X, Z, [0, -1, 0]), r["ceiling_rgb"]),
             (_quad([x0, y0, z0], X, Y, [0, 0, 1]), r["wall_rgb"]),
             (_quad([x0, y0, z0], Y, Z, [1, 0, 0]), r["side_rgb"]),
             (_quad([x1, y0, z0], Y, Z, [-1, 0, 0]), r["side_rgb"])]
    boxes = list(rec["boxes"])[:n_boxes]
    park = {"min": [0.0, PARK_Y_CM, 0.0], "max": [0.1, PARK_Y_CM + 0.1, 0.1], "rgb": [0.0] * 3}
    boxes += [park] * (n_boxes - len(boxes))
    for b in boxes:
        lo, hi = np.asarray(b["min"], np.float64), np.asarray(b["max"], np.float64)
        e = hi - lo
        ex, ey, ez = np.array([e[0], 0, 0]), np.array([0, e[1], 0]), np.array([0, 0, e[2]])
        for corner, u, v, n in ((lo, ex, ey, [0, 0, -1]), (lo + ez, ex, ey, [0, 0, 1]), (lo, ex, ez, [0, -1, 0]),
                                (lo + ey, ex, ez, [0, 1, 0]), (lo, ey, ez, [-1, 0, 0]), (lo + ex, ey, ez, [1, 0, 0])):
            quads.append((_quad(corner, u, v, n), b["rgb"]))
    pos = np.concatenate([q for q, _ in quads]).astype(np.float32)
    col = np.repeat(np.asarray([c for _, c in quads], np.float32), 4, axis=0)
    return pos, col


def window_matrix(w: dict) -> np.ndarray:
    """Mitsuba rectangle to_world of a window record (its rigid frame, scaled to its size)."""
    return np.asarray(w["to_world"], np.float64) @ np.diag([w["width"] / 2, w["height"] / 2, 1.0, 1.0])


def room_face_count(rec: dict) -> int:
    """Triangles of a set record's room mesh in the USD: walls and its boxes, two per quad."""
    return 2 * (N_WALLS + 6 * len(rec["boxes"]))


def set_faces(n_quads: int) -> np.ndarray:
    base = np.arange(n_quads, dtype=np.uint32)[:, None] * 4
    return np.concatenate([base + [0, 1, 2], base + [0, 2, 3]], axis=1).reshape(-1, 3)


class BackgroundContributor(SceneContributor):
    name = "background"

    def __init__(self, section, env_resolution):
        self.has_plates = section.kinds.get("backplate", 0.0) > 0
        self.has_set = section.kinds.get("set", 0.0) > 0
        self.n_boxes = int(section.set_boxes[1])
        self.n_quads = N_WALLS + 6 * self.n_boxes
        self.mesh_triangle_keys = (SET_KEY, WINDOW_KEY) if self.has_set else ()
        self._room_faces = 0  # the current sample's USD Room face count (where the window's ids start)
        self.env_resolution = tuple(env_resolution)
        parts = []
        if self.has_plates:
            parts.append(PartSpec(name="background", id=BACKGROUND_PART_ID, usd_prim="/World/Background"))
        if self.has_set:
            parts.append(PartSpec(name="set", id=SET_PART_ID, usd_prim="/World/Set"))
        self.parts = tuple(parts)
        self.miss_radiance = None  # (2H, 2W, 3) plate radiance of the current sample, or None
        self.plate_exposure = None
        self.plate_depth_cm = None  # camera depth of the plate's plane (a thin lens defocuses it)
        self.plate_defocus_px = 0.0  # its circle of confusion's radius, film pixels
        self._card = {}  # {BACKPLATE_PRIM: the plate's card} of the current sample
        self._report = ({}, {})

    # ---------------------------------------------------------------- scene
    def objects(self, mi) -> list:
        if not self.has_set:
            return []
        pos, col = set_geometry(PARKED, self.n_boxes)
        faces = set_faces(self.n_quads)
        props = mi.Properties()
        props["bsdf"] = mi.load_dict({"type": "twosided", "bsdf": {
            "type": "diffuse", "reflectance": {"type": "mesh_attribute", "name": "vertex_color"}}})
        mesh = mi.Mesh(SET_KEY, len(pos), len(faces), props=props, has_vertex_normals=False,
                       has_vertex_texcoords=False)
        p = mi.traverse(mesh)
        p["vertex_positions"] = jit_array(mi.Float, pos.ravel())
        p["faces"] = jit_array(mi.UInt32, faces.ravel())
        p.update()
        mesh.add_attribute("vertex_color", 3, jit_array(mi.Float, col.ravel()))
        window = {"type": "rectangle", "to_world": mi.ScalarTransform4f(PARKED_RECTANGLE),
                  "bsdf": {"type": "diffuse", "reflectance": 0.0},
                  "emitter": {"type": "area", "radiance": {"type": "rgb", "value": 0.0}}}
        return [(SET_ORDER + (0,), SET_KEY, mesh), (SET_ORDER + (1,), WINDOW_KEY, window)]

    def bind(self, params) -> None:
        if self.has_set and len(params[f"{SET_KEY}.vertex_positions"]) != 4 * self.n_quads * 3:
            raise RuntimeError("set mesh does not hold the expected face slots")

    def ground_truth_labels(self) -> list:
        """[(scene key, part id, albedo)]: albedo None = the BSDF's own (per-face colours)."""
        return [(SET_KEY, SET_PART_ID, None), (WINDOW_KEY, SET_PART_ID, None)] if self.has_set else []

    def mesh_triangle_offsets(self) -> dict:
        """{scene key: first mesh_triangle_id of its faces} for the current sample."""
        return {WINDOW_KEY: self._room_faces} if self.has_set else {}

    # ---------------------------------------------------------------- per sample
    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        rec = (spec.background if spec is not None else None) or {"kind": "environment"}
        self.miss_radiance = None
        self.plate_exposure = None
        self.plate_depth_cm = None
        self.plate_defocus_px = 0.0
        self._card = {}
        self._report = ({}, {})
        if self.has_set:
            self._place_set(ctx, rec if rec["kind"] == "set" else None)
        if rec["kind"] == "backplate":
            from ..backplate import defocus_plate, defocus_radius_px, plate_card

            sharp = self._plate(spec, rec)
            # Records drawn before the plate had a depth: a plane far away.
            self.plate_depth_cm = rec.get("depth_cm") or PLATE_CARD_FAR_CM
            # The camera sees the plate through its lens; the card holds the photo itself, which
            # a DCC's own thin lens blurs alike.
            self.plate_defocus_px = defocus_radius_px(spec.camera, self.plate_depth_cm)
            t0 = time.perf_counter()
            self.miss_radiance = defocus_plate(sharp, self.plate_defocus_px)
            self._report = ({"backplate_defocus": time.perf_counter() - t0},
                            {"backplate_defocus_px": self.plate_defocus_px})
            self._card = {BACKPLATE_PRIM: plate_card(spec.camera, self.plate_depth_cm, sharp)}

    def sample_report(self) -> tuple[dict, dict]:
        """The plate's defocus: its cost and circle of confusion (backplate samples only)."""
        return self._report

    def posed_meshes(self) -> dict:
        """The plate's card (render/backplate.plate_card) for the sample's USD."""
        return dict(self._card)

    def _place_set(self, ctx: SceneContext, rec: dict | None) -> None:
        mi, p, o = ctx.mi, ctx.params, ctx.opaque
        pos, col = set_geometry(rec or PARKED, self.n_boxes)
        self._room_faces = room_face_count(rec) if rec is not None else 0
        p[f"{SET_KEY}.vertex_positions"] = jit_array(mi.Float, pos.ravel())
        p[f"{SET_KEY}.vertex_color"] = jit_array(mi.Float, col.ravel())
        if rec is not None:
            m = window_matrix(rec["window"])
        else:
            m = PARKED_RECTANGLE
        # The window is a shape and an emitter: move it in a shape update of its own before its
        # emission changes (as the area lights do, render/contributors/lights.py).
        p[f"{WINDOW_KEY}.to_world"] = o(mi.Transform4f(m))
        ctx.update_shapes()
        on = rec is not None
        p[f"{WINDOW_KEY}.emitter.radiance.value"] = o(jit_array(mi.Color3f, *(rec["window"]["radiance_rgb"] if on else (0.0,) * 3)))
        p[f"{WINDOW_KEY}.emitter.sampling_weight"] = 1.0 if on else 0.0

    def _plate(self, spec, rec: dict) -> np.ndarray:
        from ...colour import REC709_LUMA
        from ..backplate import frame_plate, view_mean_luminance
        from ..environment import environment_image

        cam = spec.camera
        plate = frame_plate(rec["plate"], (cam.width, cam.height), rec["crop"])  # SampleAssetError if undecodable
        env = spec.lights[0]
        if rec["hdr"] is not None:
            ew, eh = self.env_resolution
            target = view_mean_luminance(environment_image(env, ew, eh), env["rotation_deg"], cam)
            mean = float(np.mean(plate.reshape(-1, 3) @ REC709_LUMA))
            scale = target / mean if mean > 0 else 0.0
        else:
            scale = float(env["radiance_scale"])
        self.plate_exposure = scale
        return (plate * np.float32(scale)).astype(np.float32)
