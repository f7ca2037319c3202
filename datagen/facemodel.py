"""The ICT Face Model Light: evaluation, triangulation, named parts, landmarks, pose.

Conventions (model space): centimetres, +Y up, the face looks along +Z, right-handed.
A head is M(a_s, a_e) = neutral + sum_i a_s[i] S_i + sum_j a_e[j] E_j, then posed rigidly as
p_world = R p_model + t. Identity weights are in units of one standard deviation (the modes are
pre-scaled); expression weights live in [0, 1].

The model file is data the repository never carries: see `locate_face_model` and
`datagen assets import-ict`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from .errors import AssetError

MODEL_FILENAME = "ict_face_model_light.npz"
ENV_VAR = "DATAGEN_FACE_MODEL"

# Named parts as polygon ranges (inclusive, 0-based), from the ICT-FaceKit documentation.
# Part ids are 1-based so that 0 can mean "background" in label images.
PART_POLYGONS: dict[str, tuple[int, int]] = {
    "face": (0, 9229),
    "head_neck": (9230, 11143),
    "mouth_socket": (11144, 13225),
    "eye_socket": (13226, 14033),
    "gums_tongue": (14034, 17005),
    "teeth": (17006, 21495),
    "eye_left": (21496, 23093),
    "eye_right": (23094, 24691),
    "lacrimal_fluid": (24692, 25017),
    "eye_blend": (25018, 25047),
    "eye_occlusion": (25048, 25303),
    "eyelashes": (25304, 26383),
}
PART_NAMES: tuple[str, ...] = tuple(PART_POLYGONS)
PART_ID: dict[str, int] = {name: i + 1 for i, name in enumerate(PART_NAMES)}
# Shells made for real-time shaders (see the issue): never rendered, still in the USD mesh.
REALTIME_SHELLS = ("lacrimal_fluid", "eye_blend", "eye_occlusion")
SKIN_PARTS = ("face", "head_neck")
# The kit's "narrow face area": the default region whose skin the composite keeps.
NARROW_FACE_VERTICES = (0, 6705)


def default_model_candidates() -> list[Path]:
    """Where a face model is looked for when no path is configured, in order."""
    cands = []
    if os.environ.get(ENV_VAR):
        cands.append(Path(os.environ[ENV_VAR]))
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "datagen"
    cands.append(cache / MODEL_FILENAME)
    # A development checkout that sits beside a shared/ folder (this project's machines and CI).
    repo = Path(__file__).resolve().parent.parent
    cands.append(repo.parent / "shared" / "assets" / MODEL_FILENAME)
    return cands


def locate_face_model(path: str | os.PathLike | None = None) -> Path:
    """Resolve the face model file or explain how to get one."""
    if path is not None:
        p = Path(path).expanduser()
        try:
            kind = "dir" if p.is_dir() else ("file" if p.is_file() else ("other" if p.exists() else None))
        except OSError as exc:  # name too long and the like
            raise AssetError(f"face_model.path: {str(p)[:200]!r} is not a usable path ({exc.strerror})") from None
        if kind == "dir":
            raise AssetError(f"face_model.path: {str(p)!r} is a directory; name the model file itself "
                             f"(e.g. {str(p / MODEL_FILENAME)!r})")
        if kind == "other":
            raise AssetError(f"face_model.path: {str(p)!r} is not a regular file")
        if kind is None:
            raise AssetError(
                f"face_model.path: {str(p)!r} does not exist. Import the official ICT-FaceKit "
                f"release with `datagen assets import-ict PATH/TO/ICT-FaceKit --out {p}`."
            )
        return p
    for cand in default_model_candidates():
        if cand.is_file():
            return cand
    tried = ", ".join(str(c) for c in default_model_candidates())
    raise AssetError(
        "face model not found (looked in: " + tried + "). Get the ICT-FaceKit release "
        "(https://github.com/ICT-VGL/ICT-FaceKit, MIT licence), then run "
        "`datagen assets import-ict PATH/TO/ICT-FaceKit` to convert it into the user cache, "
        f"or set {ENV_VAR} / face_model.path in the manifest."
    )


@dataclass(frozen=True)
class FaceTopology:
    """Triangle topology of the whole head: one global triangle list, never renumbered.

    triangles : (T, 3) int32   position (vertex) indices, counter-clockwise seen from outside
    tri_uvs   : (T, 3) int32   indices into `uvs` (UVs are indexed apart from positions: seams)
    uvs       : (U, 2) float32 texture coordinates, UDIM-style (face tile u in [0,1), head tile [1,2), ...)
    tri_part  : (T,)   int8    part id per triangle (see PART_ID)
    tri_polygon: (T,)  int32   source polygon of each triangle
    landmarks68: (68,) int32   Multi-PIE 68 landmark vertex indices
    n_vertices : int
    """

    triangles: np.ndarray
    tri_uvs: np.ndarray
    uvs: np.ndarray
    tri_part: np.ndarray
    tri_polygon: np.ndarray
    landmarks68: np.ndarray
    n_vertices: int
    tri_material: np.ndarray | None = None  # (T,) int8 index into material_names
    material_names: tuple = ()
    # (V,) degrees between a vertex of an eyeball ("iris" object) and that eye's forward axis on
    # the neutral mesh; NaN for every other vertex. Drives the procedural iris/pupil colouring.
    eye_angle_deg: np.ndarray | None = None
    # {"M_IrisLeft"/"M_IrisRight": (eyeball vertex ids, pupil-rim vertex ids)}: the eye's axis
    # runs from the mean of the first through the mean of the second (see pupil_rim, eye_axis).
    eye_rims: dict | None = None

    def triangle_mask(self, parts) -> np.ndarray:
        ids = [PART_ID[p] for p in parts]
        return np.isin(self.tri_part, ids)

    def vertex_region_triangles(self, ranges) -> np.ndarray:
        """Triangles whose three vertices all lie in the given inclusive vertex ranges."""
        inside = np.zeros(self.n_vertices, dtype=bool)
        for lo, hi in ranges:
            inside[lo : hi + 1] = True
        return inside[self.triangles].all(axis=1)


def triangulate(counts: np.ndarray, pos_idx: np.ndarray, uv_idx: np.ndarray):
    """Fan-triangulate polygons (quads and triangles here); keeps UV indices per corner."""
    counts = counts.astype(np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    tris, tuvs, src = [], [], []
    for n in np.unique(counts):
        polys = np.nonzero(counts == n)[0]
        base = offsets[polys]
        for k in range(1, n - 1):
            corners = np.stack([base, base + k, base + k + 1], axis=1)
            tris.append(pos_idx[corners])
            tuvs.append(uv_idx[corners])
            src.append(polys)
    src = np.concatenate(src)
    order = np.argsort(src, kind="stable")  # triangles in polygon order
    return (
        np.concatenate(tris)[order].astype(np.int32),
        np.concatenate(tuvs)[order].astype(np.int32),
        src[order].astype(np.int32),
    )


class FaceModel:
    """A loaded morphable model. Arrays are float32; fp16 storage is widened once on load."""

    def __init__(self, path: str | os.PathLike | None = None):
        self.path = locate_face_model(path)
        try:
            data = np.load(self.path)
            self.neutral = data["neutral"].astype(np.float32)
            self.identity_basis = data["identity_deltas"].astype(np.float32)
            self.expression_basis = data["expression_deltas"].astype(np.float32)
            self.identity_names = [str(s) for s in data["identity_names"]]
            self.expression_names = [str(s) for s in data["expression_names"]]
            counts = data["face_vertex_counts"]
            pos_idx = data["face_vertex_indices"]
            uv_idx = data["face_uv_indices"]
            uvs = data["uvs"].astype(np.float32)
            landmarks = data["landmarks_multipie68"].astype(np.int32)
            face_material = data["face_material"].astype(np.int8)
            material_names = tuple(str(s) for s in data["material_names"])
        except Exception as exc:  # noqa: BLE001 - KeyError, ValueError, OSError, BadZipFile, EOFError...
            raise AssetError(f"face_model.path: {str(self.path)!r} is not a valid ICT model file "
                             f"({type(exc).__name__}: {str(exc)[:200]})") from exc
        tris, tri_uvs, src = triangulate(counts, pos_idx, uv_idx)
        tri_part = np.zeros(len(tris), dtype=np.int8)
        for name, (lo, hi) in PART_POLYGONS.items():
            tri_part[(src >= lo) & (src <= hi)] = PART_ID[name]
        self.topology = FaceTopology(
            triangles=tris, tri_uvs=tri_uvs, uvs=uvs, tri_part=tri_part, tri_polygon=src,
            landmarks68=landmarks, n_vertices=len(self.neutral),
            tri_material=face_material[src], material_names=material_names,
            eye_rims=(rims := {n: pupil_rim(self.neutral, tris, face_material[src], material_names, n)
                               for n in ("M_IrisLeft", "M_IrisRight") if n in material_names}),
            eye_angle_deg=_eye_angles(self.neutral, rims),
        )
        v = len(self.neutral)
        self._id_flat = self.identity_basis.reshape(len(self.identity_basis), v * 3)
        self._ex_flat = self.expression_basis.reshape(len(self.expression_basis), v * 3)

    @property
    def n_identity(self) -> int:
        return len(self.identity_basis)

    @property
    def n_expression(self) -> int:
        return len(self.expression_basis)

    @cached_property
    def sha256(self) -> str:
        from .hashing import sha256_file

        return sha256_file(self.path)

    def identity_mesh(self, identity: np.ndarray) -> np.ndarray:
        """Neutral-expression mesh of an identity, (V, 3) float32. Computed once per identity."""
        identity = np.asarray(identity, dtype=np.float32)
        n = len(identity)
        return self.neutral + _blend(identity, self._id_flat[:n]).reshape(-1, 3)

    def expression_offsets(self, expression: np.ndarray) -> np.ndarray:
        expression = np.asarray(expression, dtype=np.float32)
        return _blend(expression, self._ex_flat).reshape(-1, 3)

    def evaluate(self, identity: np.ndarray, expression: np.ndarray, identity_mesh=None) -> np.ndarray:
        """Unposed model-space points (V, 3)."""
        base = self.identity_mesh(identity) if identity_mesh is None else identity_mesh
        return base + self.expression_offsets(expression)


def _blend(weights: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """sum_i w_i B_i, bit-identical whatever the BLAS thread count (a BLAS matmul splits the
    sum differently with OMP_NUM_THREADS; einsum without optimisation runs numpy's own loop)."""
    return np.einsum("i,ij->j", weights, basis, optimize=False)


def pupil_rim(neutral, tris, tri_material, material_names, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(eyeball vertex ids, pupil-rim vertex ids) of one ICT eyeball ("iris" object).

    The eyeball is a thick shell with a round aperture, the pupil, which is not where its most
    forward vertex is (that one sits on the iris 2.5 mm nasal of it). The aperture is found
    where the front surface seen along +Z is missing (the deepest surface there lies behind
    the centre); its rim is the front vertices on that circle. The eye's axis runs from the
    mean of the eyeball's vertices through the mean of the rim's (gaze ground truth included).
    """
    tri = tris[tri_material == material_names.index(name)]
    verts = np.unique(tri)
    p = neutral.astype(np.float64)
    c = p[verts].mean(axis=0)
    h = 0.01  # cm grid of the front view, 2.6 cm square round the centre
    n = int(round(2.6 / h))
    xs, ys = c[0] - 1.3 + h * np.arange(n), c[1] - 1.3 + h * np.arange(n)
    zmax = np.full((n, n), -np.inf)
    for a, b, cc in p[tri]:
        i0, i1 = np.searchsorted(xs, min(a[0], b[0], cc[0])), np.searchsorted(xs, max(a[0], b[0], cc[0]))
        j0, j1 = np.searchsorted(ys, min(a[1], b[1], cc[1])), np.searchsorted(ys, max(a[1], b[1], cc[1]))
        den = (b[1] - cc[1]) * (a[0] - cc[0]) + (cc[0] - b[0]) * (a[1] - cc[1])
        if i1 <= i0 or j1 <= j0 or abs(den) < 1e-12:
            continue
        X, Y = np.meshgrid(xs[i0:i1], ys[j0:j1])
        l0 = ((b[1] - cc[1]) * (X - cc[0]) + (cc[0] - b[0]) * (Y - cc[1])) / den
        l1 = ((cc[1] - a[1]) * (X - cc[0]) + (a[0] - cc[0]) * (Y - cc[1])) / den
        inside = (l0 >= 0) & (l1 >= 0) & (l0 + l1 <= 1)
        z = l0 * a[2] + l1 * b[2] + (1 - l0 - l1) * cc[2]
        sub = zmax[j0:j1, i0:i1]
        zmax[j0:j1, i0:i1] = np.where(inside, np.maximum(sub, z), sub)
    near = ((xs[None, :] - c[0]) ** 2 + (ys[:, None] - c[1]) ** 2) < 0.5 ** 2
    hole = near & np.isfinite(zmax) & (zmax < c[2])
    jj, ii = np.nonzero(hole)
    if len(ii) < 10:  # no aperture (another eye model): the most forward vertex
        return verts, verts[[int(np.argmax(p[verts, 2]))]]
    hc = np.array([xs[ii].mean(), ys[jj].mean()])
    r = math.sqrt(len(ii) * h * h / math.pi)
    dxy = np.linalg.norm(p[verts, :2] - hc, axis=1)
    rim = verts[(np.abs(dxy - r) < 0.03) & (p[verts, 2] > c[2])]
    return verts, rim


def eye_axis(points, verts, rim) -> tuple[np.ndarray, np.ndarray]:
    """(centre, unit axis) of an eyeball in `points` (neutral or posed): mean of its vertices ->
    mean of its pupil rim's."""
    p = np.asarray(points, np.float64)
    centre = p[verts].mean(axis=0)
    g = p[rim].mean(axis=0) - centre
    return centre, g / np.linalg.norm(g)


def _eye_angles(neutral, rims: dict) -> np.ndarray:
    """Angle of each eyeball vertex from its eye's axis (centre -> pupil, see pupil_rim)."""
    out = np.full(len(neutral), np.nan, np.float32)
    for verts, rim in rims.values():
        centre, axis = eye_axis(neutral, verts, rim)
        d = neutral[verts].astype(np.float64) - centre
        cos = (d @ axis) / np.maximum(np.linalg.norm(d, axis=1), 1e-9)
        out[verts] = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    return out


def pose_points(points: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """p_world = R p + t (row vectors)."""
    # einsum, not a BLAS matmul: the result must not depend on the BLAS thread count.
    r = np.asarray(rotation, np.float64)
    return (np.einsum("vj,ij->vi", points.astype(np.float64), r, optimize=False)
            + np.asarray(translation, np.float64)).astype(np.float32)
