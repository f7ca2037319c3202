"""Shoulders and torso (skin) and a garment over them: datagen.body's meshes in the scene.

Fixed slots: the torso is one mesh of (neck-loop vertices) x (torso rows), the garment one of
(loop + 1) x GARMENT_ROWS, whatever the identity; an identity without a garment parks it 1 km
below the head. Per identity: the torso's vertex colours (the neck's own albedo at the seam,
blending into the neck's median albedo a few rows down, so the seam has no colour step either)
and the garment's fabric tile. Per sample: both meshes posed with datagen.body (row 0 of the
torso is the posed neck's edge itself; its normals are the head's normals there).

Materials: the torso's skin is `principled` (roughness and specular close to the head's mean;
the subsurface pass blurs it with the head's skin: it is listed in `skin_part_ids`). The garment
is `principled` with sheen (Mitsuba 3 has no cloth BSDF: sheen brightens fibres at grazing
angles, high roughness keeps the body matte) and a bitmap base colour.

Ground truth: `ground_truth_labels` names both meshes (segmentation ids TORSO_PART_ID,
GARMENT_PART_ID; albedo from the BSDF); they carry no face-model triangle (triangle_id -1).
Both are `mesh_triangle_keys`: the writer puts the same face lists (body.torso_faces,
body.garment_faces) in the USD, so a pixel's mesh_triangle_id indexes the prim's triangles.

Garment kinds (datagen.body.garment_kinds, only when clothing.kinds names one beyond the
T-shirt): one more fixed slot per trim of each named kind (collar + placket, buttons, hood,
drawstrings, neck band), parked when the identity's garment has no such trim. Per identity its
faces (padded with faces over parked vertices), texture coordinates and tile; per sample posed
with the garment's own pose blend. Each is labelled `garment` and is a `mesh_triangle_keys`
shape numbered after the garment body (`mesh_triangle_offsets`), in TRIM_ORDER, as the writer's
/World/Body/Garment<Trim> prims carry them (datagen:meshTriangleIdFirst). The jacket's shell
and collar (datagen.body.jacket) also take their BSDF scalars (roughness, specular, sheen) per
identity from the jacket's fabric, as opaque values (no kernel rebuild between identities).
"""

from __future__ import annotations

import numpy as np

from ...body.garment import GARMENT_ROWS, TEXTURE_RES
from ...body.garment_kinds import TRIM_ORDER, TRIMS, slot_sizes
from ...body.jacket import look as jacket_look
from ...body.names import GARMENT_PART_ID, TORSO_PART_ID
from ...body.torso import neck_loop_size, torso_rows
from ...registry import PartSpec
from .base import PARK_Y_CM, SceneContext, SceneContributor, parked_points
from ..jit_arrays import jit_array

TORSO_KEY, GARMENT_KEY = "torso", "garment"
BODY_ORDER = (1 << 28,)  # after the face meshes, before hair and the lights
# Skin of the torso: the head's skin maps average about these (appearance.py).
TORSO_SKIN = {"roughness": 0.5, "specular": 0.35}
FABRIC = {"roughness": 0.85, "specular": 0.2, "sheen": 0.7, "sheen_tint": 0.4}
SEAM_BLEND_ROWS = 5  # rows over which the torso's colour goes from the neck's edge to its median
# The trims' materials: fabric trims take a tile (the garment's, or the band's rib); buttons are
# a smooth plastic, drawstrings a woven cord.
TEXTURED_TRIMS = ("Yoke", "Collar", "Hood", "Band", "Jacket", "JacketCollar")
JACKET_TRIMS = ("Jacket", "JacketCollar")  # their BSDF scalars per identity (the jacket's fabric)
BUTTON = {"roughness": 0.3, "specular": 0.5}
CORD = {"roughness": 0.8, "specular": 0.2, "sheen": 0.5, "sheen_tint": 0.4}


def trim_key(name: str) -> str:
    return f"garment_{name.lower()}"


def trim_tile(body, name: str) -> str | None:
    """Which of the identity's fabric tiles ("garment", "band", "jacket"; fabric_tile) a trim is
    rendered with, or None for an untextured trim (buttons, drawstrings)."""
    if name not in TEXTURED_TRIMS:
        return None
    if name in JACKET_TRIMS:
        return "band" if name == "JacketCollar" and body.style.jacket_style == "bomber" else "jacket"
    return "band" if name == "Band" else "garment"


def fabric_tile(body, key: str) -> np.ndarray:
    """(TEXTURE_RES, TEXTURE_RES, 3) linear albedo of one of the identity's fabric tiles."""
    return {"garment": body.fabric, "band": body.band_fabric, "jacket": body.jacket_fabric}[key]


def trim_offsets(body) -> dict:
    """{trim name: first mesh_triangle_id of its faces}: after the garment body, in TRIM_ORDER."""
    out, first = {}, len(body.garment_faces)
    present = {t.name: t for t in body.trims}
    for name in TRIM_ORDER:
        if name in present:
            out[name] = first
            first += len(present[name].faces)
    return out


def _normals(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    from ..scene import vertex_normals

    return vertex_normals(points, faces.astype(np.int64))


def torso_colours(albedo_map, topology, loop: np.ndarray, rows: int) -> np.ndarray:
    """(len(loop) * rows, 3) the torso's vertex albedo: the neck's at the seam (row 0), blended
    over SEAM_BLEND_ROWS rows into the seam's median (the renderer's and the USD's)."""
    edge = vertex_albedo(np.asarray(albedo_map), topology, loop)
    median = np.median(edge, axis=0)
    w = np.clip(np.arange(rows) / SEAM_BLEND_ROWS, 0.0, 1.0)[None, :, None]
    return ((1 - w) * edge[:, None, :] + w * median[None, None, :]).astype(np.float32).reshape(-1, 3)


def vertex_albedo(albedo_map: np.ndarray, topology, vertex_ids: np.ndarray) -> np.ndarray:
    """(n, 3) skin albedo at the given ICT vertices (nearest texel of one of their UVs)."""
    res_v, res_u = albedo_map.shape[:2]
    # The UV of each vertex's first triangle corner (assigned in reverse: the first one wins).
    first = np.full(topology.n_vertices, -1, np.int64)
    first[topology.triangles.ravel()[::-1]] = topology.tri_uvs.ravel()[::-1]
    uv = topology.uvs[first[np.asarray(vertex_ids)]].astype(np.float64)
    col = np.clip((uv[:, 0] / 2.0 * res_u).astype(int), 0, res_u - 1)
    row = np.clip(((1.0 - uv[:, 1]) * res_v).astype(int), 0, res_v - 1)
    return albedo_map[row, col].astype(np.float32)


class BodyContributor(SceneContributor):
    name = "body"

    def __init__(self, topology, clothing: bool, garment_kinds=()):
        self.topology = topology
        self.n = neck_loop_size(topology)
        self.rows = len(torso_rows())
        self.clothing = bool(clothing)
        self.parts = (PartSpec(name="torso", id=TORSO_PART_ID, usd_prim="/World/Body/Torso"),)
        if self.clothing:
            self.parts += (PartSpec(name="garment", id=GARMENT_PART_ID, usd_prim="/World/Body/Garment"),)
        self.skin_part_ids = (TORSO_PART_ID,)
        self.mesh_triangle_keys = (TORSO_KEY, GARMENT_KEY) if self.clothing else (TORSO_KEY,)
        kinds = set(garment_kinds or ()) if self.clothing else set()
        self.trims = tuple(n for n in TRIM_ORDER if any(n in TRIMS.get(k, ()) for k in kinds))
        self.mesh_triangle_keys += tuple(trim_key(n) for n in self.trims)
        self._offsets = {}
        self.body = None
        self._colours = None
        self._loop_inner = None

    def _mesh(self, mi, key, n_verts, faces, bsdf, uv=None):
        props = mi.Properties()
        props["bsdf"] = bsdf
        mesh = mi.Mesh(key, n_verts, len(faces), props=props, has_vertex_normals=True,
                       has_vertex_texcoords=uv is not None)
        p = mi.traverse(mesh)
        park = np.zeros((n_verts, 3), np.float32)
        park[:, 0] = np.linspace(0.0, 0.1, n_verts)
        park[:, 1] = PARK_Y_CM
        p["vertex_positions"] = jit_array(mi.Float, park.ravel())
        p["vertex_normals"] = jit_array(mi.Float, np.tile(np.array([0, 0, 1], np.float32), n_verts))
        if uv is not None:
            p["vertex_texcoords"] = jit_array(mi.Float, uv.ravel())
        p["faces"] = jit_array(mi.UInt32, faces.ravel())
        p.update()
        # No face-model triangle: the casts read -1 here (the label decides the part).
        mesh.add_attribute("face_tri_id", 1, jit_array(mi.Float, np.full(len(faces), -1.0, np.float32)))
        return mesh

    def objects(self, mi) -> list:
        from ...body.garment import open_grid_faces
        from ...body.torso import grid_faces

        nv = self.n * self.rows
        skin = mi.load_dict({"type": "principled", "base_color": {"type": "mesh_attribute", "name": "vertex_color"},
                             **TORSO_SKIN})
        torso = self._mesh(mi, TORSO_KEY, nv, grid_faces(self.n, self.rows), skin)
        torso.add_attribute("vertex_color", 3, jit_array(mi.Float, np.full(nv * 3, 0.5, np.float32)))
        out = [(BODY_ORDER + (0,), TORSO_KEY, torso)]
        if self.clothing:
            ng = (self.n + 1) * GARMENT_ROWS
            tex = {"type": "bitmap", "raw": False, "filter_type": "bilinear", "wrap_mode": "repeat",
                   "data": jit_array(mi.TensorXf, np.full((TEXTURE_RES, TEXTURE_RES, 3), 0.5, np.float32))}
            cloth = mi.load_dict({"type": "principled", "base_color": tex, **FABRIC})
            uv = np.zeros((ng, 2), np.float32)
            out.append((BODY_ORDER + (1,), GARMENT_KEY,
                        self._mesh(mi, GARMENT_KEY, ng, open_grid_faces(self.n + 1, GARMENT_ROWS), cloth, uv)))
        for k, name in enumerate(self.trims):
            nv, nf = slot_sizes(name)
            if name in TEXTURED_TRIMS:
                tex = {"type": "bitmap", "raw": False, "filter_type": "bilinear", "wrap_mode": "repeat",
                       "data": jit_array(mi.TensorXf, np.full((TEXTURE_RES, TEXTURE_RES, 3), 0.5, np.float32))}
                bsdf = mi.load_dict({"type": "principled", "base_color": tex, **FABRIC})
            else:
                look = BUTTON if name == "Buttons" else CORD
                bsdf = mi.load_dict({"type": "principled", "base_color": {"type": "rgb", "value": [0.5] * 3}, **look})
            faces = np.arange(nf * 3, dtype=np.uint32).reshape(nf, 3) % nv
            out.append((BODY_ORDER + (2 + k,), trim_key(name),
                        self._mesh(mi, trim_key(name), nv, faces, bsdf,
                                   np.zeros((nv, 2), np.float32) if name in TEXTURED_TRIMS else None)))
        return out

    def bind(self, params) -> None:
        n = len(params[f"{TORSO_KEY}.vertex_positions"]) // 3
        if n != self.n * self.rows:
            raise RuntimeError(f"torso mesh holds {n} vertices, expected {self.n} x {self.rows}")

    def ground_truth_labels(self) -> list:
        """[(scene key, part id, albedo)]: albedo None = the BSDF's own (vertex colours, fabric)."""
        out = [(TORSO_KEY, TORSO_PART_ID, None)]
        if self.clothing:
            out.append((GARMENT_KEY, GARMENT_PART_ID, None))
        out += [(trim_key(n), GARMENT_PART_ID, None) for n in self.trims]
        return out

    def mesh_triangle_offsets(self) -> dict:
        """{scene key: first mesh_triangle_id} of the trims the current identity wears."""
        return {trim_key(n): first for n, first in self._offsets.items()}

    def set_identity(self, ctx: SceneContext, identity) -> None:
        body = getattr(identity, "body", None)
        if body is None:
            raise ValueError("body is enabled but the identity carries no body (GeometryStage builds it)")
        if len(body.loop) != self.n:
            raise ValueError(f"body of {len(body.loop)} columns does not fit the scene's {self.n}")
        self.body = body
        mi, p = ctx.mi, ctx.params
        self._colours = torso_colours(identity.maps.albedo, self.topology, body.loop, self.rows)
        p[f"{TORSO_KEY}.vertex_color"] = jit_array(mi.Float, self._colours.ravel())
        if self.clothing and body.garment is not None:
            p[f"{GARMENT_KEY}.bsdf.base_color.data"] = jit_array(mi.TensorXf, np.ascontiguousarray(body.fabric))
            p[f"{GARMENT_KEY}.vertex_texcoords"] = jit_array(mi.Float, body.garment_uv.ravel())
        self._set_trims(ctx, body)

    def _set_trims(self, ctx: SceneContext, body) -> None:
        """Per identity: each worn trim's faces (padded over parked vertices), uv and material."""
        mi, p = ctx.mi, ctx.params
        worn = {t.name: t for t in body.trims} if body.garment is not None else {}
        self._offsets = trim_offsets(body) if worn else {}
        for name in self.trims:
            key, (nv, nf) = trim_key(name), slot_sizes(name)
            trim = worn.get(name)
            if trim is None:
                continue  # set_sample parks it
            n_used = len(trim.points)
            pad = nf - len(trim.faces)
            filler = (n_used + np.arange(pad * 3) % max(nv - n_used, 3)).reshape(pad, 3) % nv
            faces = np.concatenate([trim.faces.astype(np.int64), filler]).astype(np.uint32)
            p[f"{key}.faces"] = jit_array(mi.UInt32, faces.ravel())
            if name in TEXTURED_TRIMS:
                uv = np.zeros((nv, 2), np.float32)
                uv[:n_used] = trim.uv
                p[f"{key}.vertex_texcoords"] = jit_array(mi.Float, uv.ravel())
                if name in JACKET_TRIMS:
                    self._set_look(ctx, key, jacket_look(body.style, name))
                tile = fabric_tile(body, trim_tile(body, name))
                p[f"{key}.bsdf.base_color.data"] = jit_array(mi.TensorXf, np.ascontiguousarray(tile))
            else:
                p[f"{key}.bsdf.base_color.value"] = ctx.opaque(jit_array(mi.Color3f, *trim.rgb))

    @staticmethod
    def _set_look(ctx: SceneContext, key: str, look: dict) -> None:
        mi, p = ctx.mi, ctx.params
        for name, value in look.items():
            field = f"{key}.bsdf.{name}" if name == "specular" else f"{key}.bsdf.{name}.value"
            p[field] = ctx.opaque(jit_array(mi.Float, value))

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        from ...body.assets import posed_garment, posed_torso

        if spec is None:
            raise ValueError("the body follows the head's pose: set_geometry needs the sample's spec")
        mi, p, b = ctx.mi, ctx.params, self.body
        pts = posed_torso(b, spec, head.points_world)
        faces = b.torso_faces
        nrm = _normals(pts, faces).reshape(self.n, self.rows, 3)
        nrm[:, 0] = head.normals[b.loop]  # the neck's own normals at the seam: no shading step
        p[f"{TORSO_KEY}.vertex_positions"] = jit_array(mi.Float, pts.ravel())
        p[f"{TORSO_KEY}.vertex_normals"] = jit_array(mi.Float, nrm.ravel())
        if not self.clothing:
            return
        if b.garment is None:
            park = np.zeros(((self.n + 1) * GARMENT_ROWS, 3), np.float32)
            park[:, 0] = np.linspace(0.0, 0.1, len(park))
            park[:, 1] = PARK_Y_CM
            p[f"{GARMENT_KEY}.vertex_positions"] = jit_array(mi.Float, park.ravel())
            self._pose_trims(ctx, b, spec)
            return
        g = posed_garment(b, spec)
        p[f"{GARMENT_KEY}.vertex_positions"] = jit_array(mi.Float, g.ravel())
        p[f"{GARMENT_KEY}.vertex_normals"] = jit_array(mi.Float, _normals(g, b.garment_faces).ravel())
        self._pose_trims(ctx, b, spec)

    def _pose_trims(self, ctx: SceneContext, b, spec) -> None:
        from ...body.assets import posed_trim

        mi, p = ctx.mi, ctx.params
        worn = {t.name: t for t in b.trims} if b.garment is not None else {}
        for name in self.trims:
            key, (nv, _) = trim_key(name), slot_sizes(name)
            pts = parked_points(nv)
            nrm = np.tile(np.array([0, 0, 1], np.float32), (nv, 1))
            trim = worn.get(name)
            if trim is not None:
                posed = posed_trim(b, trim, spec)
                pts[:len(posed)] = posed
                nrm[:len(posed)] = _normals(posed, trim.faces)
            p[f"{key}.vertex_positions"] = jit_array(mi.Float, pts.ravel())
            p[f"{key}.vertex_normals"] = jit_array(mi.Float, nrm.ravel())

    def set_irradiance_mode(self, ctx: SceneContext, on: bool) -> None:
        if self._colours is None:
            return
        mi, p = ctx.mi, ctx.params
        col = np.ones_like(self._colours) if on else self._colours
        p[f"{TORSO_KEY}.vertex_color"] = jit_array(mi.Float, col.ravel())
        p[f"{TORSO_KEY}.bsdf.specular"] = 0.0 if on else TORSO_SKIN["specular"]
