"""The 2D strand-orientation map: the target hair-reconstruction models train on.

    hair_orientation(renderer, gt, strand_parts) -> (H, W, 2) float32 (angle, confidence)

angle: the direction of the strand the pixel-centre ray meets first, as the image shows it: the
tangent of the strand's centre line (the cubic B-spline of its control points) at the hit's
segment parameter, at the centre-line point, projected through the camera (lens included), in
image pixel coordinates (x right, y down, origin top-left). angle = atan2(dy, dx)
folded into [0, pi): 0 is a horizontal strand, pi/2 a vertical one; the angle grows from +x
towards +y, i.e. CLOCKWISE as the image is viewed. A strand has no sign (root and tip look
alike), hence the fold mod pi. Exact at the pixel centre (the hit's own tangent, no filtering).

confidence in [0, 1]: |sum over the strand hits of (cos 2a_k, sin 2a_k)| / (1 + n^2) over the
pixel centre and the fixed n x n grid of sub-pixel positions (cell centres, ORIENTATION_GRID;
each sample's own hit tangent, projected): the coherence of the doubled angles (1 for parallel
strands, 0 for crossing ones) times the fraction of the samples on a strand. Doubled, because a
and a + pi are one orientation. The centre is one of the samples, so a strand pixel never reads
0 unless its strands cancel exactly (a strand thinner than the grid spacing can pass the centre
and miss all 16 grid positions).

Pixels whose centre meets no strand part (skin, body, background, an area-light panel): angle 0
and confidence 0 (no NaN in files). Nothing is cast when no pixel centre is on a strand.
"""

from __future__ import annotations

import numpy as np
from .jit_arrays import jit_array

ORIENTATION_GRID = 4  # n x n sub-pixel positions per strand pixel for the confidence
TANGENT_STEP_CM = 1e-4  # central difference along the unit tangent for the projection (float64)
ANGLE_MAX = np.nextafter(np.float32(np.pi), np.float32(0))  # float32 angles stay below pi


def projected_angle(project, p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(N,) angle in [0, pi) of the unit world tangents t (N, 3) at world points p (N, 3), as
    `project` ((N, 3) world -> (N, 2) pixel coordinates, x right, y down) images them."""
    p = np.asarray(p, np.float64)
    t = np.asarray(t, np.float64)
    t = t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
    n = len(p)
    xy = np.asarray(project(np.concatenate([p + TANGENT_STEP_CM * t, p - TANGENT_STEP_CM * t])), np.float64)
    d = xy[:n] - xy[n:]
    a = np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi)
    return np.where(a >= np.pi, a - np.pi, a)


def along_ray_sine(p: np.ndarray, t: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """(N,) sin of the angle between each tangent and its viewing ray: near 0 the strand points
    at the camera and its image direction is ill-conditioned (a dot, not a line)."""
    v = np.asarray(p, np.float64) - np.asarray(eye, np.float64)
    v /= np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-30)
    t = np.asarray(t, np.float64)
    t = t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-30)
    return np.linalg.norm(np.cross(t, v), axis=1)


def bspline_point_tangent(cp: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre line point and (unnormalised) tangent of uniform cubic B-spline segments: cp (N, 4, 3)
    the segments' control points, u (N,) the local parameter in [0, 1] (Mitsuba's prim_uv.x on a
    bsplinecurve hit). The tangent of the centre line, not dp_dv: Mitsuba's dp_dv is the fibre
    surface's, tilted from the strand by ~radius x curvature and by the side the ray hit."""
    cp = np.asarray(cp, np.float64)
    u = np.asarray(u, np.float64)[:, None]
    b = np.concatenate([(1 - u) ** 3, 3 * u ** 3 - 6 * u ** 2 + 4, -3 * u ** 3 + 3 * u ** 2 + 3 * u + 1, u ** 3], axis=1) / 6
    db = np.concatenate([-(1 - u) ** 2, 3 * u ** 2 - 4 * u, -3 * u ** 2 + 2 * u + 1, u ** 2], axis=1) / 2
    return np.einsum("nk,nkc->nc", b, cp), np.einsum("nk,nkc->nc", db, cp)


def _scene_segments(mi, shape, prim: np.ndarray) -> np.ndarray:
    """(N, 4, 3) control points of the scene's curve segments `prim` (as the scene holds them)."""
    p = mi.traverse(shape)
    cp = np.array(p["control_points"], np.float32).reshape(-1, 4)[:, :3]
    first = np.array(p["segment_indices"], np.int64)[prim]
    return cp[first[:, None] + np.arange(4)]


def _first_hits(renderer, o: np.ndarray, d: np.ndarray, keys) -> dict:
    """First hits of rays (o, d): t, prim_index, prim_uv.x and a mask per shape id in keys."""
    mi = renderer.mi
    import drjit as dr

    ray = mi.Ray3f(jit_array(mi.Point3f, *[jit_array(mi.Float, o[:, k].astype(np.float32)) for k in range(3)]),
                   jit_array(mi.Vector3f, *[jit_array(mi.Float, d[:, k].astype(np.float32)) for k in range(3)]))
    pi = renderer.scene.ray_intersect_preliminary(ray)
    by_id = {s.id(): s for s in renderer.scene.shapes()}
    on = {k: pi.shape == mi.ShapePtr(by_id[k]) for k in keys}
    dr.eval(pi.t, pi.prim_index, pi.prim_uv, *on.values())
    return {"t": np.array(pi.t, np.float64), "prim": np.array(pi.prim_index, np.int64),
            "u": np.array(pi.prim_uv[0], np.float64), "on": {k: np.array(v, dtype=bool) for k, v in on.items()}}


def _strand_angles(renderer, hits: dict, shapes: list) -> tuple[np.ndarray, np.ndarray]:
    """(on a strand (N,) bool, projected centre-line angle (N,), 0 elsewhere) of first hits."""
    cam = renderer.camera
    hit = np.isfinite(hits["t"])
    strand = np.zeros(len(hit), bool)
    a = np.zeros(len(hit))
    for shape in shapes:
        sel = np.flatnonzero(hits["on"][shape.id()] & hit)
        if sel.size:
            c, t = bspline_point_tangent(_scene_segments(renderer.mi, shape, hits["prim"][sel]), hits["u"][sel])
            a[sel] = projected_angle(lambda q: cam.project(q)[0], c, t)
            strand[sel] = True
    return strand, a


def _grid_subset(grid_hits: dict | None, px: np.ndarray, n: int, keys) -> dict | None:
    """denoise_guides' grid hits (render/passes.py) restricted to pixels px, laid out as
    hair_orientation's own grid cast; None when they do not cover px with this grid."""
    if not grid_hits or grid_hits.get("n") != n or not all(k in grid_hits["on"] for k in keys):
        return None
    gp = grid_hits["pixels"]
    idx = np.searchsorted(gp, px)
    if np.any(idx >= gp.size) or np.any(gp[np.minimum(idx, gp.size - 1)] != px):
        return None

    def pick(a):
        return a.reshape(n * n, gp.size)[:, idx].ravel()

    return {"t": pick(grid_hits["t"]), "prim": pick(grid_hits["prim"]), "u": pick(grid_hits["u"]),
            "on": {k: pick(grid_hits["on"][k]) for k in keys}}


def hair_orientation(renderer, gt: dict, strand_parts, n: int = ORIENTATION_GRID,
                     grid_hits: dict | None = None) -> np.ndarray:
    """(H, W, 2) float32: angle and confidence (module docstring) for the renderer's current scene;
    gt: cast_ground_truth's passes of that scene (their segmentation says which centres are strands).
    grid_hits: denoise_guides' hits of the same scene and grid, so no sub-pixel ray is traced twice;
    without them (or with another grid) the grid is cast here. The two agree up to the float
    rounding of the ray directions (numpy's matmul over other batches): a sub-sample grazing a
    strand's edge can hit it in one and miss it in the other (about 1 pixel in 500 then differs
    by 1/17 in confidence; the angle is the centre's, the same in both)."""
    from .passes import _labelled, film_rays, pixel_rays, sub_pixel_grid

    cam, w, h = renderer.camera, renderer.width, renderer.height
    out = np.zeros((h * w, 2), np.float32)
    strand_parts = [int(i) for i in strand_parts]
    px = np.flatnonzero(np.isin(gt["segmentation"].reshape(-1), strand_parts)) if strand_parts else np.zeros(0, int)
    if px.size == 0:
        return out.reshape(h, w, 2)
    shapes = [shape for shape, pid, _ in _labelled(renderer) if int(pid) in strand_parts]
    keys = [s.id() for s in shapes]
    # The pixel centre: cast_ground_truth's rays, all of them (a ray grazing two strands can
    # meet either in batches laid out otherwise: the same batch meets the strand gt recorded).
    centre = _first_hits(renderer, *pixel_rays(cam, w, h), keys)
    centre_hit, centre = _strand_angles(renderer, {"t": centre["t"][px], "prim": centre["prim"][px],
                                                   "u": centre["u"][px], "on": {k: v[px] for k, v in centre["on"].items()}},
                                        shapes)
    grid = _grid_subset(grid_hits, px, n, keys)
    if grid is None:  # the n x n grid, position-major (as denoise_guides lays it out)
        grid = _first_hits(renderer, *film_rays(cam, *sub_pixel_grid(px, w, n)), keys)
    grid_hit, grid_a = _strand_angles(renderer, grid, shapes)

    # The centre first, then the grid: 1 + n^2 samples per pixel.
    sub = np.concatenate([centre, grid_a]).reshape(1 + n * n, px.size)
    hit = np.concatenate([centre_hit, grid_hit]).reshape(1 + n * n, px.size)
    c = np.where(hit, np.cos(2 * sub), 0.0).sum(axis=0)
    s = np.where(hit, np.sin(2 * sub), 0.0).sum(axis=0)
    conf = np.clip(np.hypot(c, s) / (1 + n * n), 0.0, 1.0)
    out[px, 0] = np.minimum(np.where(centre_hit, centre, 0.0).astype(np.float32), ANGLE_MAX)
    out[px, 1] = np.where(centre_hit, conf, 0.0).astype(np.float32)
    return out.reshape(h, w, 2)
