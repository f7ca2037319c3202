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


def _rays(cam, gx: np.ndarray, gy: np.ndarray):
    """World origins and unit directions through film positions (gx, gy), as pixel_rays makes them."""
    if getattr(cam, "lens", None) is not None:
        d_cam = cam.pixel_directions(gx, gy)
    else:
        d_cam = np.stack([(gx - cam.cx) / cam.fx, (gy - cam.cy) / cam.fy, np.ones_like(gx)], axis=-1)
    wfc = np.asarray(cam.world_from_camera, np.float64)
    d = d_cam @ wfc[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.broadcast_to(wfc[:3, 3], d.shape), d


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


def hair_orientation(renderer, gt: dict, strand_parts, n: int = ORIENTATION_GRID) -> np.ndarray:
    """(H, W, 2) float32: angle and confidence (module docstring) for the renderer's current scene;
    gt: cast_ground_truth's passes of that scene (their segmentation says which centres are strands)."""
    from .passes import _labelled, pixel_rays

    cam, w, h = renderer.camera, renderer.width, renderer.height
    out = np.zeros((h * w, 2), np.float32)
    strand_parts = [int(i) for i in strand_parts]
    px = np.flatnonzero(np.isin(gt["segmentation"].reshape(-1), strand_parts)) if strand_parts else np.zeros(0, int)
    if px.size == 0:
        return out.reshape(h, w, 2)
    mi = renderer.mi
    import drjit as dr

    # The pixel centre: the same ray as cast_ground_truth's (pixel_rays), for these pixels only.
    o_c, d_c = pixel_rays(cam, w, h)
    # The n x n grid, position-major (as denoise_guides lays it out).
    f = (np.arange(n) + 0.5) / n
    gx = ((px % w)[None, None, :] + f[None, :, None]).repeat(n, axis=0).ravel()
    gy = ((px // w)[None, None, :] + f[:, None, None]).repeat(n, axis=1).ravel()
    o_g, d_g = _rays(cam, gx, gy)
    o = np.concatenate([o_c[px], o_g])
    d = np.concatenate([d_c[px], d_g])
    ray = mi.Ray3f(mi.Point3f(*[mi.Float(o[:, k].astype(np.float32)) for k in range(3)]),
                   mi.Vector3f(*[mi.Float(d[:, k].astype(np.float32)) for k in range(3)]))
    pi = renderer.scene.ray_intersect_preliminary(ray)
    shapes = [shape for shape, pid, _ in _labelled(renderer) if int(pid) in strand_parts]
    on = [pi.shape == mi.ShapePtr(shape) for shape in shapes]
    dr.eval(pi.t, pi.prim_index, pi.prim_uv, *on)
    hit = np.isfinite(np.array(pi.t, np.float64))
    prim = np.array(pi.prim_index, np.int64)
    u = np.array(pi.prim_uv[0], np.float64)
    strand = np.zeros(len(o), bool)
    a = np.zeros(len(o))
    for shape, mask in zip(shapes, on):
        sel = np.flatnonzero(np.array(mask, dtype=bool) & hit)
        if sel.size:
            c, t = bspline_point_tangent(_scene_segments(mi, shape, prim[sel]), u[sel])
            a[sel] = projected_angle(lambda q: cam.project(q)[0], c, t)
            strand[sel] = True

    m = px.size
    centre = np.where(strand[:m], a[:m], 0.0)
    # The centre first, then the grid: 1 + n^2 samples per pixel.
    sub, hit = a.reshape(1 + n * n, m), strand.reshape(1 + n * n, m)
    c = np.where(hit, np.cos(2 * sub), 0.0).sum(axis=0)
    s = np.where(hit, np.sin(2 * sub), 0.0).sum(axis=0)
    conf = np.clip(np.hypot(c, s) / (1 + n * n), 0.0, 1.0)
    out[px, 0] = np.minimum(centre.astype(np.float32), ANGLE_MAX)
    out[px, 1] = np.where(strand[:m], conf, 0.0).astype(np.float32)
    return out.reshape(h, w, 2)
