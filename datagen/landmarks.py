"""The 68 landmarks in iBUG 300-W semantics, computed exactly from the posed mesh and the camera.

`landmarks68` (the vertex set) are 68 fixed mesh vertices: an exact 3D correspondence, but not
what the 300-W annotators marked (and every 68-point detector learnt). `landmarks68_300w` keeps
the same 68 points and changes two groups:

* Jaw contour (0-16): 300-W marks the visible outline of the face, so under yaw the far-side
  points slide along the occluding contour. Each jaw point owns a fixed path on the skin: the
  cross-section of the neutral head by the plane through the vertex landmark perpendicular to
  the jaw line, swept from inside the cheek (towards the face centre) out past the vertex
  (towards the ear, under the chin; never onto the ear nor more than MAX_SLIDE_OUT_CM beyond
  the vertex), stored as (triangle, barycentric) so it deforms with identity and expression.
  The point is where the path crosses the occluding contour: the step from a triangle facing
  the camera to one facing away that is nearest the vertex along the path. That step is a mesh
  edge on the silhouette, so the point projects onto the rendered outline. A path that never
  turns away (the near side under yaw: the cheek faces the camera all the way to the ear) keeps
  the vertex landmark, flagged `on_contour = False`.
* Brows (17-26): along the brow's centre line instead of its upper edge: the vertex landmark
  moved down by BROW_CENTRE_DROP_CM onto the skin, the centre of the brow tube that
  datagen.appearance darkens (region "brows").

Eye (36-47), nose and lip points stay the vertex ones. Visibility is the unoccluded ray from the
camera, as for the vertex set (contour points are tested a hair in front of the surface, since
the camera ray grazes them).
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np

from .facemodel import FaceTopology

JAW = tuple(range(0, 17))
BROWS = tuple(range(17, 27))
# The brow tube of datagen.appearance (region "brows") runs 0.15 cm below the brow landmarks.
BROW_CENTRE_DROP_CM = 0.15
# Jaw paths: rays from a centre this deep inside the head (along the inward normal at the vertex
# landmark), swept in the plane perpendicular to the jaw line from INNER_DEG (towards the face)
# to OUTER_DEG (towards the ear / under the chin), in STEPS steps.
PATH_DEPTH_CM = 4.0
PATH_INNER_DEG = -80.0
PATH_OUTER_DEG = 75.0
PATH_STEPS = 621
EAR_MARGIN_CM = 0.6
MAX_SLIDE_OUT_CM = 0.5
LIP_MARGIN_CM = 1.2
MIN_AWAY_CM = 0.5
# Contour points are tested for occlusion this far in front of the surface (towards the camera).
CONTOUR_VISIBILITY_OFFSET_CM = 0.05


@dataclass(frozen=True)
class ContourPaths:
    """Per jaw landmark, PATH_STEPS surface samples ordered inner -> outer (on the neutral head).

    tri: (17, S) int64 triangle (-1 where the ray missed the skin); bary: (17, S, 2) (b1, b2)
    with p = (1 - b1 - b2) v0 + b1 v1 + b2 v2; vertex_step: (17,) the step nearest the vertex."""

    tri: np.ndarray
    bary: np.ndarray
    vertex_step: np.ndarray


def _ray_triangles(o, d, v0, v1, v2):
    """Möller-Trumbore: t (R, T) of rays (o, d (R, 3)) against triangles, inf on a miss."""
    e1, e2 = v1 - v0, v2 - v0
    pv = np.cross(d[:, None], e2[None])
    det = np.einsum("rtk,tk->rt", pv, e1)
    ok = np.abs(det) > 1e-12
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = o[None, :] - v0  # (T, 3): one origin per call
    u = np.einsum("rtk,tk->rt", pv, tv) * inv
    qv = np.cross(tv, e1)  # (T, 3)
    v = np.einsum("rk,tk->rt", d, qv) * inv
    t = np.einsum("tk,tk->t", qv, e2)[None] * inv
    hit = ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-6)
    return np.where(hit, t, np.inf), u, v


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    p = np.asarray(points, np.float64)
    fn = np.cross(p[triangles[:, 1]] - p[triangles[:, 0]], p[triangles[:, 2]] - p[triangles[:, 0]])
    n = np.zeros_like(p)
    for k in range(3):
        np.add.at(n, triangles[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def build_contour_paths(neutral: np.ndarray, topo: FaceTopology) -> ContourPaths:
    """The jaw paths on the neutral head (see the module docstring)."""
    p = np.asarray(neutral, np.float64)
    skin = np.nonzero(topo.triangle_mask(("face", "head_neck")))[0]
    tris = topo.triangles[skin]
    lm = topo.landmarks68
    normals = vertex_normals(p, topo.triangles)
    L = p[lm]
    phis = np.radians(np.linspace(PATH_INNER_DEG, PATH_OUTER_DEG, PATH_STEPS))
    tri = np.full((len(JAW), PATH_STEPS), -1, np.int64)
    bary = np.zeros((len(JAW), PATH_STEPS, 2))
    vstep = np.zeros(len(JAW), np.int64)
    for j, k in enumerate(JAW):
        tangent = L[min(k + 1, 16)] - L[max(k - 1, 0)]
        tangent /= np.linalg.norm(tangent)
        n = normals[lm[k]] - (normals[lm[k]] @ tangent) * tangent
        n /= np.linalg.norm(n)
        w = np.cross(tangent, n)
        if w[2] > 0:  # outward along the path = away from the face's front (+Z)
            w = -w
        o = L[k] - PATH_DEPTH_CM * n
        # Only triangles the plane through o (normal `tangent`) cuts can be hit by its rays.
        s = (p[tris] - o) @ tangent
        close = np.linalg.norm(p[tris[:, 0]] - L[k], axis=1) < PATH_DEPTH_CM + 4.0
        near = np.nonzero((s.min(axis=1) <= 1e-9) & (s.max(axis=1) >= -1e-9) & close)[0]
        d = np.cos(phis)[:, None] * n + np.sin(phis)[:, None] * w
        t, u, v = _ray_triangles(o, d, p[tris[near, 0]], p[tris[near, 1]], p[tris[near, 2]])
        first = np.argmin(t, axis=1)  # the nearest skin hit from inside = the outer surface
        rows = np.arange(PATH_STEPS)
        hit = np.isfinite(t[rows, first])
        tri[j, hit] = skin[near[first[hit]]]
        bary[j, hit, 0] = u[rows, first][hit]
        bary[j, hit, 1] = v[rows, first][hit]
        vstep[j] = int(np.argmin(np.abs(phis)))
        # The outline never runs outside the ear root: past EAR_MARGIN_CM beyond the vertex's
        # distance from the midline the path would climb onto the ear (points 0-2, 14-16).
        pts = _on_surface(p, topo, np.maximum(tri[j], 0), bary[j])
        # Nor further than MAX_SLIDE_OUT_CM (arc length) beyond the vertex: past it the path
        # reaches the creases before the ear and the neck, whose outlines are not the jaw's
        # (the chin's underside then keeps the vertex: the jaw line, not the neck's fold).
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        after = np.arange(PATH_STEPS) > vstep[j]
        outside = np.nonzero(after & ((np.abs(pts[:, 0]) > abs(L[k, 0]) + EAR_MARGIN_CM)
                                      | (arc - arc[vstep[j]] > MAX_SLIDE_OUT_CM)))[0]
        if len(outside):
            tri[j, outside[0]:] = -1
        # Nor inwards onto the lips (the lower lip's rim is a contour of its own).
        lip = np.linalg.norm(pts[:, None] - L[None, 48:60], axis=-1).min(axis=1) < LIP_MARGIN_CM
        inside = np.nonzero(lip & (np.arange(PATH_STEPS) < vstep[j]))[0]
        if len(inside):
            tri[j, : inside[-1] + 1] = -1
    return ContourPaths(tri=tri, bary=bary, vertex_step=vstep)


_CACHE: dict = {}


def _anchors(neutral: np.ndarray, topo: FaceTopology):
    """(contour paths, brow triangles, brow barycentrics), built once per face model."""
    key = id(topo)
    hit = _CACHE.get(key)
    if hit is None or hit[0] is not topo:
        hit = (topo, build_contour_paths(neutral, topo), *brow_anchor(neutral, topo))
        _CACHE.clear()
        _CACHE[key] = hit
    return hit[1:]


def brow_anchor(neutral: np.ndarray, topo: FaceTopology) -> tuple[np.ndarray, np.ndarray]:
    """(10,) triangles and (10, 2) barycentrics of the brow centre-line points on the neutral
    head: each brow vertex landmark moved down BROW_CENTRE_DROP_CM, then onto the face skin
    along -Z (the forehead faces +Z)."""
    p = np.asarray(neutral, np.float64)
    face = np.nonzero(topo.triangle_mask(("face",)))[0]
    tris = topo.triangles[face]
    out_t, out_b = np.zeros(len(BROWS), np.int64), np.zeros((len(BROWS), 2))
    for j, k in enumerate(BROWS):
        q = p[topo.landmarks68[k]] + np.array([0.0, -BROW_CENTRE_DROP_CM, 2.0])
        t, u, v = _ray_triangles(q, np.array([[0.0, 0.0, -1.0]]), p[tris[:, 0]], p[tris[:, 1]], p[tris[:, 2]])
        i = int(np.argmin(t[0]))
        out_t[j], out_b[j] = face[i], (u[0, i], v[0, i])
    return out_t, out_b


def _on_surface(points: np.ndarray, topo: FaceTopology, tri: np.ndarray, bary: np.ndarray) -> np.ndarray:
    v = np.asarray(points, np.float64)[topo.triangles[tri]]  # (..., 3, 3)
    b1, b2 = bary[..., :1], bary[..., 1:]
    return (1 - b1 - b2) * v[..., 0, :] + b1 * v[..., 1, :] + b2 * v[..., 2, :]


@dataclass
class Landmarks300W:
    xyz_world: np.ndarray  # (68, 3) cm
    on_contour: np.ndarray  # (68,) bool: a jaw point on the occluding contour (slid along its path)


def landmarks_300w(points_world: np.ndarray, vertex_landmarks_world: np.ndarray, neutral: np.ndarray,
                   topo: FaceTopology, camera_centre: np.ndarray) -> Landmarks300W:
    """The 300-W landmarks of a posed head (points_world (V, 3)) seen from `camera_centre`."""
    out = np.array(vertex_landmarks_world, np.float64)
    paths, bt, bb = _anchors(neutral, topo)
    pts = np.asarray(points_world, np.float64)
    c = np.asarray(camera_centre, np.float64)
    on = np.zeros(68, bool)
    for j, k in enumerate(JAW):
        ok = paths.tri[j] >= 0
        tri, bary = paths.tri[j][ok], paths.bary[j][ok]
        if len(tri) < 2:
            continue
        path = _on_surface(pts, topo, tri, bary)
        v = pts[topo.triangles[tri]]
        fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        front = np.einsum("sk,sk->s", fn, c - path) > 0
        # The step from facing the camera to facing away nearest the vertex along the path
        # (the lower lip's rim or the neck have contours of their own further along).
        # A crease (in front of the ear, under the lip) turns away for a few steps only: a
        # contour's far side keeps facing away for MIN_AWAY_CM of path or to the path's end.
        arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        turn = np.nonzero(front[:-1] & ~front[1:])[0]
        back_to_front = np.nonzero(~front[:-1] & front[1:])[0]
        keep = []
        for i in turn:
            nxt = back_to_front[back_to_front > i]
            if not len(nxt) or arc[nxt[0] + 1] - arc[i + 1] >= MIN_AWAY_CM:
                keep.append(i)
        turn = np.array(keep, np.int64)
        if len(turn):
            here = np.searchsorted(np.nonzero(ok)[0], paths.vertex_step[j])
            i = int(turn[np.argmin(np.abs(turn + 0.5 - here))])
            out[k] = 0.5 * (path[i] + path[i + 1])
            on[k] = True
    out[list(BROWS)] = _on_surface(pts, topo, bt, bb)
    return Landmarks300W(xyz_world=out, on_contour=on)
