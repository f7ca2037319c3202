"""The 68 landmarks in iBUG 300-W semantics, computed exactly from the posed mesh and the camera.

`landmarks68` (the vertex set) are 68 fixed mesh vertices: an exact 3D correspondence, but not
what the 300-W annotators marked (and every 68-point detector learnt). `landmarks68_300w` keeps
the same 68 points and changes three groups:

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

* Eye lids (37, 38, 40, 41, 43, 44, 46, 47) and inner lips (61-63, 65-67): on the visible margin
  of the opening, as seen from the camera. Each upper/lower pair (EYE_PAIRS, LIP_PAIRS) shares one
  image line, through the middle of the pair's vertex projections and perpendicular to the line
  of the corners (36-39, 42-45, 60-64). Camera rays along it (MARGIN_STEP_PX apart, reaching
  MARGIN_REACH of the corner distance beyond the vertices) meet the posed head's triangles
  (MARGIN_OCCLUDERS the scene shows; not the kit's lash card nor hair, which annotators look
  through); each first hit is the opening (eyeball; teeth, gums, tongue, mouth socket), the
  upper rim or the lower rim (lid / lip skin above or below the opening on the neutral head) or
  something else. The upper point is where the upper rim gives way to the opening, the lower
  where the opening gives way to the lower rim, each bisected to MARGIN_BISECTIONS steps and
  put on the rim's surface: a point of the segmentation edge. No opening on the line (a closed
  mouth, lids that meet): both points where the upper rim meets the lower, so they coincide.
  An opening not framed by both rims (occluded, or outside the scan) keeps the vertices.
  Landmarks300W.on_margin says which moved.

Nose, eye corners (36, 39, 42, 45), the outer lip (48-59) and the inner mouth corners (60, 64)
stay the vertex ones: the corners are where the kit's upper and lower lid / lip meet, the outer
lip is the vermilion border on the skin. Visibility is the unoccluded ray from the camera, as for
the vertex set (contour points are tested a hair in front of the surface, since the camera ray
grazes them).
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np

from .facemodel import PART_ID, FaceTopology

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
    on_margin: np.ndarray | None = None  # (68,) bool: an eye-lid / inner-lip point on the visible margin


def landmarks_300w(points_world: np.ndarray, vertex_landmarks_world: np.ndarray, neutral: np.ndarray,
                   topo: FaceTopology, camera_centre: np.ndarray, camera=None,
                   parts=None) -> Landmarks300W:
    """The 300-W landmarks of a posed head (points_world (V, 3)) seen from `camera_centre`;
    with `camera` (a CameraSpec at that centre) the eye-lid and inner-lip points too, among the
    face-model `parts` the scene shows."""
    out = np.array(vertex_landmarks_world, np.float64)
    on_margin = np.zeros(68, bool)
    if camera is not None:
        out, on_margin = margin_points(points_world, out, neutral, topo, camera, parts)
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
    return Landmarks300W(xyz_world=out, on_contour=on, on_margin=on_margin)


# Eye and lip margins (see the module docstring). Each pair is (upper, lower): the upper lid /
# lip point and the lower one that 300-W puts on the same vertical through the eye / mouth.
EYE_PAIRS = ((37, 41), (38, 40), (43, 47), (44, 46))
LIP_PAIRS = ((61, 67), (62, 66), (63, 65))
MARGINS = tuple(k for pair in EYE_PAIRS + LIP_PAIRS for k in pair)
# The surfaces a camera ray can meet around the eyes and mouth: the kit's real-time shells and its
# lash card are not surfaces an annotator sees (strand lashes are hair, looked through too).
MARGIN_OCCLUDERS = ("face", "head_neck", "mouth_socket", "eye_socket", "gums_tongue", "teeth",
                    "eye_left", "eye_right")
# Regions: (corner landmarks, pairs, parts seen through the opening, skin parts of its rims,
# radius on the neutral head within which rim triangles count as upper / lower rim).
MARGIN_REGIONS = (((36, 39), EYE_PAIRS[:2], ("eye_left", "eye_right"), ("face", "eye_socket"), 2.0),
                  ((42, 45), EYE_PAIRS[2:], ("eye_left", "eye_right"), ("face", "eye_socket"), 2.0),
                  ((60, 64), LIP_PAIRS, ("mouth_socket", "gums_tongue", "teeth"), ("face",), 3.5))
# The scan runs this fraction of the corner distance beyond each vertex of the pair, in steps of
# MARGIN_STEP_PX, then each crossing is bisected MARGIN_BISECTIONS times.
MARGIN_REACH = 0.25
MARGIN_STEP_PX = 0.25
MARGIN_BISECTIONS = 14
_OTHER, _OPENING, _UPPER, _LOWER = 0, 1, 2, 3


@dataclass(frozen=True)
class MarginAnchors:
    """Per triangle of the head: its class for each margin region (_OTHER, _OPENING: the
    eyeball / mouth interior seen through the opening, _UPPER / _LOWER rim: the lid or lip above
    / below the opening on the neutral head)."""

    region_class: np.ndarray  # (3, T) int8


def build_margin_anchors(neutral: np.ndarray, topo: FaceTopology) -> MarginAnchors:
    """Rims split on the neutral head by the line through the corners (eyes) or the mouth's
    middle line (corners and the midpoints of the inner lip pairs): the neutral eyes and mouth
    are open, so the split runs through the opening and never cuts a lid or a lip."""
    p = np.asarray(neutral, np.float64)
    lm = topo.landmarks68
    cen = p[topo.triangles].mean(axis=1)
    cls = np.zeros((len(MARGIN_REGIONS), len(topo.triangles)), np.int8)
    for r, (corners, pairs, opening, rims, radius) in enumerate(MARGIN_REGIONS):
        a, b = p[lm[corners[0]]], p[lm[corners[1]]]
        knots = [a] + [0.5 * (p[lm[u]] + p[lm[v]]) for u, v in pairs] + [b]
        knots = np.array(sorted(knots, key=lambda q: q[0]))
        mid_y = np.interp(cen[:, 0], knots[:, 0], knots[:, 1])  # constant beyond the corners
        centre = 0.5 * (a + b)
        near = np.linalg.norm(cen - centre, axis=1) < radius
        rim = near & np.isin(topo.tri_part, [PART_ID[n] for n in rims])
        cls[r, rim & (cen[:, 1] >= mid_y)] = _UPPER
        cls[r, rim & (cen[:, 1] < mid_y)] = _LOWER
        cls[r, np.isin(topo.tri_part, [PART_ID[n] for n in opening])] = _OPENING
    return MarginAnchors(region_class=cls)


def _first_hits(camera, xy, tri_sets, pts, topo):
    """(triangle (N,) or -1, point (N, 3)) of the first triangle each pixel's ray meets among
    its own candidates tri_sets (N, C) (-1 = padding)."""
    o, d = camera.rays(xy[:, 0], xy[:, 1])
    v = pts[topo.triangles[np.maximum(tri_sets, 0)]]  # (N, C, 3, 3)
    e1, e2 = v[:, :, 1] - v[:, :, 0], v[:, :, 2] - v[:, :, 0]
    pv = np.cross(d[:, None], e2)
    det = np.einsum("nck,nck->nc", pv, e1)
    ok = (np.abs(det) > 1e-12) & (tri_sets >= 0)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = o - v[:, :, 0]
    u = np.einsum("nck,nck->nc", pv, tv) * inv
    qv = np.cross(tv, e1)
    w = np.einsum("nk,nck->nc", d, qv) * inv
    t = np.einsum("nck,nck->nc", qv, e2) * inv
    t = np.where(ok & (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 1e-6), t, np.inf)
    i = np.argmin(t, axis=1) if t.shape[1] else np.zeros(len(xy), np.int64)
    tt = t[np.arange(len(xy)), i] if t.shape[1] else np.full(len(xy), np.inf)
    hit = np.isfinite(tt)
    tri = np.where(hit, tri_sets[np.arange(len(xy)), i] if t.shape[1] else -1, -1)
    return tri, o + np.where(hit, tt, 0.0)[:, None] * d


def margin_points(points_world: np.ndarray, vertex_landmarks_world: np.ndarray, neutral: np.ndarray,
                  topo: FaceTopology, camera, parts=None) -> tuple[np.ndarray, np.ndarray]:
    """(68, 3) landmarks with the eye-lid and inner-lip pairs on the visible margins, and (68,)
    bool: which points moved (see the module docstring). `parts`: the face-model parts in the
    scene (render.parts; None: all of MARGIN_OCCLUDERS); a region whose opening is not among
    them keeps its vertices."""
    anchors = _margin_anchors(neutral, topo)
    shown = [PART_ID[p] for p in (MARGIN_OCCLUDERS if parts is None else parts) if p in MARGIN_OCCLUDERS]
    pts = np.asarray(points_world, np.float64)
    out = np.array(vertex_landmarks_world, np.float64)
    moved = np.zeros(68, bool)
    lm_xy, _ = camera.project(out)
    down = lm_xy[33] - lm_xy[27]  # the face's down in the image: nose bridge to nose base
    all_xy, _ = camera.project(pts)
    occ = np.nonzero(np.isin(topo.tri_part, shown))[0]
    tri_xy = all_xy[topo.triangles[occ]]  # (T', 3, 2): the triangles a ray can meet
    box_lo, box_hi = tri_xy.min(axis=1), tri_xy.max(axis=1)
    for r, (corners, pairs, opening_parts, _, _) in enumerate(MARGIN_REGIONS):
        if not any(PART_ID[p] in shown for p in opening_parts):
            continue
        cls = anchors.region_class[r]
        e = lm_xy[corners[1]] - lm_xy[corners[0]]
        width = float(np.linalg.norm(e))
        if width < 1e-6:
            continue
        n = np.array([-e[1], e[0]]) / width
        if n @ down < 0:
            n = -n
        reach = MARGIN_REACH * width
        lines = []  # per pair: (upper, lower, line centre, scan parameters)
        for up, lo in pairs:
            m = 0.5 * (lm_xy[up] + lm_xy[lo])
            s_up, s_lo = (lm_xy[up] - m) @ n, (lm_xy[lo] - m) @ n
            s = np.arange(min(s_up, s_lo) - reach, max(s_up, s_lo) + reach + MARGIN_STEP_PX, MARGIN_STEP_PX)
            lines.append((up, lo, m, s))
        # Per scan line, the triangles a ray can meet whose image the line crosses (a pixel of
        # slack), with their extent along the line: each ray then tests those its pixel can be in.
        tangent = np.array([n[1], -n[0]])
        ends = np.concatenate([[m + s[0] * n, m + s[-1] * n] for _, _, m, s in lines])
        near = np.nonzero((box_hi >= ends.min(axis=0) - 1.0).all(axis=1) & (box_lo <= ends.max(axis=0) + 1.0).all(axis=1))[0]
        sets = []
        for _, _, m, s in lines:
            dist, along = (tri_xy[near] - m) @ tangent, (tri_xy[near] - m) @ n
            c = np.nonzero((dist.min(1) <= 1.0) & (dist.max(1) >= -1.0)
                           & (along.max(1) >= s[0] - 1.0) & (along.min(1) <= s[-1] + 1.0))[0]
            sets.append((occ[near[c]], along[c].min(1) - 1.0, along[c].max(1) + 1.0))

        def ray_sets(line: np.ndarray, at: np.ndarray) -> np.ndarray:
            rows = [sets[q][0][(sets[q][1] <= a) & (sets[q][2] >= a)] for q, a in zip(line, at)]
            out = np.full((len(rows), max(1, max(len(x) for x in rows))), -1, np.int64)
            for i, x in enumerate(rows):
                out[i, : len(x)] = x
            return out

        line_of = np.concatenate([np.full(len(s), q) for q, (*_, s) in enumerate(lines)])
        at_s = np.concatenate([s for *_, s in lines])
        xy = np.concatenate([m + s[:, None] * n for _, _, m, s in lines])
        tri, _ = _first_hits(camera, xy, ray_sets(line_of, at_s), pts, topo)
        c_all = np.where(tri >= 0, cls[np.maximum(tri, 0)], _OTHER)
        jobs = []  # (landmark, scan line, rim-side parameter, parameter towards the opening, rim class)
        at = 0
        for q, (up, lo, m, s) in enumerate(lines):
            c = c_all[at: at + len(s)]
            at += len(s)
            opening = np.nonzero(c == _OPENING)[0]
            if len(opening):
                i0, i1 = opening[0], opening[-1]
                if i0 == 0 or i1 == len(s) - 1 or c[i0 - 1] != _UPPER or c[i1 + 1] != _LOWER:
                    continue  # the opening is not framed by the two rims here: keep the vertices
                jobs += [(up, q, s[i0 - 1], s[i0], _UPPER), (lo, q, s[i1 + 1], s[i1], _LOWER)]
            else:  # closed: the rims meet, both points where the upper rim gives way to the lower
                j = np.nonzero((c[:-1] == _UPPER) & (c[1:] == _LOWER))[0]
                if len(j):
                    jobs += [(up, q, s[j[0]], s[j[0] + 1], _UPPER), (lo, q, s[j[0] + 1], s[j[0]], _LOWER)]
        if not jobs:
            continue
        line = np.array([jb[1] for jb in jobs])
        centre, job_sets = np.array([lines[q][2] for q in line]), ray_sets(line, np.array([jb[2] for jb in jobs]))
        inside = np.array([jb[2] for jb in jobs])
        outside = np.array([jb[3] for jb in jobs])
        side = np.array([jb[4] for jb in jobs])
        # Bisect every crossing at once: `inside` stays on the rim, `outside` off it.
        for _ in range(MARGIN_BISECTIONS):
            mid = 0.5 * (inside + outside)
            t_mid, _ = _first_hits(camera, centre + mid[:, None] * n, job_sets, pts, topo)
            on_rim = (t_mid >= 0) & (cls[np.maximum(t_mid, 0)] == side)
            inside, outside = np.where(on_rim, mid, inside), np.where(on_rim, outside, mid)
        _, p = _first_hits(camera, centre + inside[:, None] * n, job_sets, pts, topo)
        for (k, *_), q in zip(jobs, p):
            out[k], moved[k] = q, True
    return out, moved


_MARGIN_CACHE: dict = {}


def _margin_anchors(neutral: np.ndarray, topo: FaceTopology) -> MarginAnchors:
    hit = _MARGIN_CACHE.get(id(topo))
    if hit is None or hit[0] is not topo:
        hit = (topo, build_margin_anchors(neutral, topo))
        _MARGIN_CACHE.clear()
        _MARGIN_CACHE[id(topo)] = hit
    return hit[1]
