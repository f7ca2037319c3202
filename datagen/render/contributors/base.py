"""What a scene contributor is, and the shared base for parts of the face model's mesh.

A contributor adds objects (shapes, materials, emitters) to the worker's one Mitsuba scene and
keeps them current through `mi.traverse` parameters:

    objects(mi)                     once, when the scene is built: [(order, key, object)]
    bind(params)                    once, after the build: look up its parameter keys
    set_identity(ctx, identity)     per identity (textures, colours): write parameters only
    set_sample(ctx, spec, head)     per sample (vertices, transforms): write parameters only
    set_irradiance_mode(ctx, on)    the subsurface pass renders diffuse irradiance (albedo 1)

Contributors only write parameters; the scene calls `params.update()` once per phase, so a
sample costs one acceleration-structure rebuild however many contributors move shapes. A
contributor whose set of shapes changes per identity must keep a fixed number of slots (park
unused ones, as the area lights do): changing the scene's structure means rebuilding it, which
recompiles every kernel (~2 s).

`parts` lists the PartSpecs it renders (see datagen.registry); `layers` the EXR layers it fills
(none yet: ground-truth layers come from the render stage's casts).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...facemodel import FaceTopology
from ...registry import face_model_part
from ..materials import PART_MATERIALS, material_key, principled_dict
from ..jit_arrays import jit_array


@dataclass
class MeshGroup:
    """Triangles of one part and material, with vertices split at UV seams."""

    key: str
    part: str
    material: str
    tri_ids: np.ndarray  # (n,) global triangle ids
    pos_index: np.ndarray  # (m,) position index of each render vertex
    faces: np.ndarray  # (n, 3) local render-vertex indices
    texcoords: np.ndarray  # (m, 2) Mitsuba uv (v flipped, skin atlas u halved)


def build_groups(topo: FaceTopology, parts: list[str]) -> list[MeshGroup]:
    from ...facemodel import PART_ID

    groups = []
    for part in parts:
        pid = PART_ID[part]
        for mat in np.unique(topo.tri_material[topo.tri_part == pid]):
            tri_ids = np.nonzero((topo.tri_part == pid) & (topo.tri_material == mat))[0].astype(np.int32)
            corners = np.stack([topo.triangles[tri_ids].ravel(), topo.tri_uvs[tri_ids].ravel()], axis=1)
            uniq, inverse = np.unique(corners, axis=0, return_inverse=True)
            uv = topo.uvs[uniq[:, 1]].astype(np.float64)
            # Skin atlas spans UDIM tiles 0-1 (u in [0, 2)); Mitsuba's v runs top-down.
            u = uv[:, 0] / 2.0 if material_key(part, topo.material_names[mat]) == "skin" else uv[:, 0] % 1.0
            groups.append(MeshGroup(
                key=f"{part}__{topo.material_names[mat]}", part=part, material=topo.material_names[mat],
                tri_ids=tri_ids, pos_index=uniq[:, 0].astype(np.int32),
                faces=inverse.reshape(-1, 3).astype(np.uint32),
                texcoords=np.stack([u, 1.0 - uv[:, 1]], axis=1).astype(np.float32)))
    return groups


class SceneContext:
    """What a contributor may touch during an update: the module, the parameters, and a way to
    apply shape moves before emitters change (see LightsContributor)."""

    def __init__(self, mi, params, update_shapes):
        self.mi = mi
        self.params = params
        self.update_shapes = update_shapes

    def opaque(self, value):
        """An opaque Dr.Jit value: a Python scalar would be a kernel literal (a recompile per sample)."""
        import drjit as dr

        dr.make_opaque(value)
        return value


# Unused shape slots are "parked": moved far below the scene (no ray reaches them) instead of
# being removed, so the scene keeps its structure and no kernel is recompiled.
PARK_Y_CM = -1e5


def parked_points(n: int) -> np.ndarray:
    """(n, 3) float32 vertices of a parked mesh: a tiny non-degenerate patch at PARK_Y_CM."""
    out = np.zeros((n, 3), np.float32)
    out[:, 0] = np.linspace(0.0, 0.1, n)
    out[:, 2] = np.linspace(0.0, 0.1, n) ** 2
    out[:, 1] = PARK_Y_CM
    return out


class SceneContributor:
    """Default no-op hooks; see the module docstring for the contract."""

    name = "contributor"
    parts: tuple = ()
    layers: tuple = ()

    def objects(self, mi) -> list:
        return []

    def bind(self, params) -> None:
        pass

    def set_identity(self, ctx: SceneContext, identity) -> None:
        pass

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        pass

    def set_irradiance_mode(self, ctx: SceneContext, on: bool) -> None:
        pass

    def guide_normals(self, normal, gt: dict, points_world):
        """The denoiser's normal guide with this contributor's per-sample shading detail (the
        head's expression wrinkles); most add none and hand it back unchanged."""
        return normal

    def sample_report(self) -> tuple[dict, dict]:
        """(timings {name: s}, index fields) of the last set_sample; most report nothing."""
        return {}, {}

    def posed_meshes(self) -> dict:
        """{USD prim: geometry} fitted in the last set_sample for this sample alone (the face mask);
        rigid or rebuilt-from-the-identity parts report nothing: the writer poses those itself."""
        return {}

    def sample_textures(self) -> dict:
        """{name: (H, W, 3) texels} this contributor composed for the last set_sample alone (the
        eyeballs at the sample's pupil, the wrinkled normal map), handed to the writer; most
        contributors' textures are the identity's and report nothing."""
        return {}


class FaceMeshContributor(SceneContributor):
    """Parts of the ICT mesh: one Mitsuba mesh per (part, material) group.

    Vertex positions come from the posed face-model mesh; vertex normals are computed once per
    sample over every rendered face-model triangle (so normals agree across part boundaries) and
    handed in by the scene (`head.normals`)."""

    def __init__(self, topology: FaceTopology, render_parts: list[str], owned: tuple[str, ...]):
        self.topology = topology
        # Scene order = the manifest's part order (stable shape order, stable renders).
        self.order = {p: k for k, p in enumerate(render_parts)}
        mine = [p for p in render_parts if p in owned]
        self.groups = build_groups(topology, mine)
        self.parts = tuple(face_model_part(p) for p in mine)
        self._materials: dict[str, object] = {}

    def active(self) -> bool:
        return bool(self.groups)

    def material(self, mi, key: str):
        """One BSDF instance per material key, shared by the groups that use it."""
        if key not in self._materials:
            self._materials[key] = mi.load_dict(principled_dict(PART_MATERIALS.get(key, PART_MATERIALS["mouth_socket"])))
        return self._materials[key]

    def group_bsdf(self, mi, g: MeshGroup):
        return self.material(mi, material_key(g.part, g.material))

    def make_mesh(self, mi, g: MeshGroup, bsdf):
        props = mi.Properties()
        props["bsdf"] = bsdf
        mesh = mi.Mesh(g.key, len(g.pos_index), len(g.faces), props=props,
                       has_vertex_normals=True, has_vertex_texcoords=True)
        p = mi.traverse(mesh)
        p["vertex_positions"] = jit_array(mi.Float, np.zeros(len(g.pos_index) * 3, np.float32))
        p["vertex_normals"] = jit_array(mi.Float, np.tile(np.array([0, 0, 1], np.float32), len(g.pos_index)))
        p["vertex_texcoords"] = jit_array(mi.Float, g.texcoords.ravel())
        p["faces"] = jit_array(mi.UInt32, g.faces.ravel())
        p.update()
        # Global triangle id as a face attribute: exact in float32 below 2^24.
        mesh.add_attribute("face_tri_id", 1, jit_array(mi.Float, g.tri_ids.astype(np.float32)))
        self.add_attributes(mi, g, mesh)
        return mesh

    def add_attributes(self, mi, g: MeshGroup, mesh) -> None:
        """Extra per-vertex attributes a subclass needs (e.g. the eyeball colours)."""

    def objects(self, mi) -> list:
        mat_order = {name: k for k, name in enumerate(self.topology.material_names)}
        return [((self.order[g.part], mat_order[g.material]), g.key, self.make_mesh(mi, g, self.group_bsdf(mi, g)))
                for g in self.groups]

    def set_sample(self, ctx: SceneContext, spec, head) -> None:
        mi, p = ctx.mi, ctx.params
        for g in self.groups:
            p[f"{g.key}.vertex_positions"] = jit_array(mi.Float, head.points_world[g.pos_index].ravel())
            p[f"{g.key}.vertex_normals"] = jit_array(mi.Float, head.normals[g.pos_index].ravel())
