"""Exact ground-truth passes: one primary ray per pixel centre, no sampler, no filter.

Pixel (col i, row j) is sampled at (i + 0.5, j + 0.5) in the camera's pixel coordinates (see
sampling.CameraSpec), so every geometric pass is exact at a stated position: integer AOVs
(triangle ids) are never blended, and a surface point rebuilt from (triangle id,
barycentrics) projects back onto the pixel centre.

Shapes without face-model triangles that a contributor labels (`ground_truth_labels`: hair
strands, torso, garment) get their part id in `segmentation`, their albedo (the label's colour,
or the BSDF's own where the label gives none), and their true position, depth and
normal; `triangle_id` there is -1 (the background value: no triangle), uv and the skin mask 0.
Labelled *meshes* (torso, garment, glasses frame and lens, the set's room and window) also get
`mesh_triangle_id`, the hit face of that mesh (plus the shape's offset, where a part numbers
several prims in turn), and their barycentrics: each such mesh is written to the sample's USD
with the very face list the scene holds (writer.body_meshes, accessory_meshes, set_meshes), so
the id indexes the USD prim's triangles. Curves (hair) have none: -1 and barycentrics 0 there.
Emitters (area-light panels) stay unlabelled occluders.
"""

from __future__ import annotations

import numpy as np

from ..facemodel import FaceTopology
from .jit_arrays import jit_array

BACKGROUND_TRI = -1


def pixel_rays(cam, width: int, height: int, offset: tuple = (0.5, 0.5)) -> tuple[np.ndarray, np.ndarray]:
    """World-space origins and unit directions (H*W, 3) through every pixel centre (or the
    sub-pixel position `offset` of each pixel). Through the lens centre: with lens distortion
    (cam.lens) a pixel's ray is the undistorted ray of that distorted pixel position."""
    if getattr(cam, "lens", None) is not None:
        gx, gy = np.meshgrid(np.arange(width) + offset[0], np.arange(height) + offset[1])
        d_cam = cam.pixel_directions(gx.ravel(), gy.ravel())
    else:
        xs = (np.arange(width) + offset[0] - cam.cx) / cam.fx
        ys = (np.arange(height) + offset[1] - cam.cy) / cam.fy
        gx, gy = np.meshgrid(xs, ys)
        d_cam = np.stack([gx, gy, np.ones_like(gx)], axis=-1).reshape(-1, 3)
    wfc = np.asarray(cam.world_from_camera, np.float64)
    d = d_cam @ wfc[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = np.broadcast_to(wfc[:3, 3], d.shape)
    return o, d


def film_rays(cam, gx: np.ndarray, gy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World-space origins and unit directions (N, 3) through film positions (gx, gy) (N,), in
    pixels, as pixel_rays makes them for its grid."""
    o, d = cam.rays(gx, gy)
    return np.broadcast_to(o, d.shape), d


def cast_ground_truth(renderer, topo: FaceTopology, keep_triangles: np.ndarray) -> dict[str, np.ndarray]:
    """Cast pixel-centre rays into the renderer's current scene; returns (H, W[, C]) arrays.

    keep_triangles: (T,) bool, the triangles whose visible pixels form the skin mask."""
    mi = renderer.mi
    import drjit as dr

    cam, w, h = renderer.camera, renderer.width, renderer.height
    o, d = pixel_rays(cam, w, h)
    ray = mi.Ray3f(jit_array(mi.Point3f, *[jit_array(mi.Float, o[:, k].astype(np.float32)) for k in range(3)]),
                   jit_array(mi.Vector3f, *[jit_array(mi.Float, d[:, k].astype(np.float32)) for k in range(3)]))
    pi = renderer.scene.ray_intersect_preliminary(ray)
    si = pi.compute_surface_interaction(ray)
    # Only head meshes count: an area-light panel in front of the head is an occluder, not a
    # part (it has no triangle ids; reading the attribute there would give triangle 0).
    valid = si.is_valid() & ~si.shape.is_emitter()
    surface = si.is_valid()
    tri = si.shape.eval_attribute_1("face_tri_id", si)
    albedo = si.bsdf().eval_diffuse_reflectance(si)
    labels, indexed = _labelled(renderer), _indexed(renderer)
    on_label = [si.shape == mi.ShapePtr(shape) for shape, _, _ in labels]
    dr.eval(valid, surface, tri, pi.prim_uv, pi.prim_index, si.p, si.sh_frame.n, albedo, *on_label)
    renderer.stats.gt_casts += 1

    hit = np.array(valid, dtype=bool)  # any labelled surface: face-model parts and labelled shapes
    surface = np.array(surface, dtype=bool)
    label = np.zeros(len(hit), np.int64)  # part id of a labelled shape, 0 elsewhere
    label_albedo = np.zeros((len(hit), 3), np.float32)
    own_albedo = np.zeros(len(hit), bool)  # labelled meshes whose BSDF gives the albedo (rgb None)
    on_indexed = np.zeros(len(hit), bool)  # labelled meshes whose faces the USD prim repeats
    first = np.zeros(len(hit), np.int64)  # their first id (a part's later prims continue the count)
    offsets = _offsets(renderer)
    for (shape, pid, rgb), on in zip(labels, on_label):
        on = np.array(on, dtype=bool) & surface  # a labelled emitter (the set's window) is a part
        hit |= on
        label[on] = pid
        if shape.id() in indexed:
            on_indexed |= on
            first[on] = offsets.get(shape.id(), 0)
        if rgb is None:
            own_albedo |= on
        else:
            label_albedo[on] = rgb
    labelled = label > 0
    mesh_hit = hit & ~labelled
    tri_id = np.where(mesh_hit, np.rint(np.array(tri)).astype(np.int64), BACKGROUND_TRI)
    bary = np.stack([np.array(pi.prim_uv[0]), np.array(pi.prim_uv[1])], axis=1).astype(np.float32)
    mesh_bary = np.where(on_indexed[:, None], bary, 0.0).astype(np.float32)
    bary[~mesh_hit] = 0.0  # misses (and curve hits) carry other values
    mesh_tri = np.where(on_indexed, np.array(pi.prim_index).astype(np.int64) + first, BACKGROUND_TRI)
    pos = np.stack([np.array(si.p[k]) for k in range(3)], axis=1).astype(np.float32)
    nrm = np.stack([np.array(si.sh_frame.n[k]) for k in range(3)], axis=1).astype(np.float32)
    alb = np.stack([np.array(albedo[k]) for k in range(3)], axis=1).astype(np.float32)
    alb = np.where((labelled & ~own_albedo)[:, None], label_albedo, alb)

    safe = np.where(mesh_hit, tri_id, 0)
    # Barycentrics as Mitsuba reports them follow the mesh's corner order, which build_groups
    # keeps equal to the global triangle's corner order: p = (1-b1-b2) v0 + b1 v1 + b2 v2.
    b0 = 1.0 - bary[:, 0] - bary[:, 1]
    uv_c = topo.uvs[topo.tri_uvs[safe]]  # (N, 3, 2)
    uv = b0[:, None] * uv_c[:, 0] + bary[:, 0:1] * uv_c[:, 1] + bary[:, 1:2] * uv_c[:, 2]
    cfw = np.linalg.inv(np.asarray(cam.world_from_camera, np.float64))
    depth = (pos.astype(np.float64) @ cfw[2, :3] + cfw[2, 3]).astype(np.float32)

    zero3 = np.zeros_like(pos)
    out = {
        "triangle_id": tri_id.astype(np.int32),
        "barycentric": np.where(mesh_hit[:, None], bary, 0.0),
        "mesh_triangle_id": mesh_tri.astype(np.int32),
        "mesh_barycentric": mesh_bary,
        "position": np.where(hit[:, None], pos, zero3),
        "normal": np.where(hit[:, None], nrm, zero3),
        "albedo": np.where(hit[:, None], alb, zero3),
        "uv": np.where(mesh_hit[:, None], uv, 0.0).astype(np.float32),
        "depth": np.where(hit, depth, 0.0).astype(np.float32),
        "segmentation": np.where(mesh_hit, topo.tri_part[safe], label).astype(np.int32),
        "skin_mask": (mesh_hit & keep_triangles[safe]).astype(np.float32),
        "hit": hit,
    }
    return {k: v.reshape((h, w) + v.shape[1:]) for k, v in out.items()}


def _indexed(renderer) -> set:
    """Scene keys of the labelled meshes whose face list the sample's USD prim repeats face for
    face (contributors' `mesh_triangle_keys`): the shapes `mesh_triangle_id` indexes."""
    fn = getattr(renderer, "mesh_triangle_keys", None)
    return fn() if fn is not None else set()


def _offsets(renderer) -> dict:
    fn = getattr(renderer, "mesh_triangle_offsets", None)
    return fn() if fn is not None else {}


def _labelled(renderer) -> list:
    """[(shape, part id, albedo)] of the renderer's labelled non-mesh shapes (none: [])."""
    fn = getattr(renderer, "ground_truth_labels", None)
    return fn() if fn is not None else []


def landmark_visibility(renderer, points_world: np.ndarray, tol_cm: float = 0.01) -> np.ndarray:
    """True where the ray from the camera centre reaches the point unoccluded (and in frame)."""
    mi = renderer.mi
    import drjit as dr

    cam = renderer.camera
    o = np.asarray(cam.world_from_camera, np.float64)[:3, 3]
    v = np.asarray(points_world, np.float64) - o
    dist = np.linalg.norm(v, axis=1)
    d = v / dist[:, None]
    ray = mi.Ray3f(jit_array(mi.Point3f, *[jit_array(mi.Float, np.full(len(d), o[k], np.float32)) for k in range(3)]),
                   jit_array(mi.Vector3f, *[jit_array(mi.Float, d[:, k].astype(np.float32)) for k in range(3)]))
    pi = renderer.scene.ray_intersect_preliminary(ray)
    dr.eval(pi.t)
    t = np.array(pi.t, dtype=np.float64)
    xy, z = cam.project(points_world)
    in_frame = (z > 0) & (xy[:, 0] >= 0) & (xy[:, 0] < cam.width) & (xy[:, 1] >= 0) & (xy[:, 1] < cam.height)
    return (t >= dist - tol_cm) & in_frame


ALPHA_GRID = 4  # n x n sub-pixel positions of the alpha on every pixel
ALPHA_EDGE_GRID = 8  # render.alpha_edge_grid's default: 64 positions near strands and edges
ALPHA_EDGE_REACH = 1  # px around a strand pixel or a change of part/hit between pixel centres
COVERAGE_BATCH_SIZES = (1 << 14, 1 << 17)  # rays per ray_test launch on the edge pixels (fixed: a kernel each)


def sub_pixel_grid(px: np.ndarray, width: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Film positions (n * n * len(px),) of the n x n cell centres of pixels px (flat indices),
    position-major (sample k of pixel j at k * len(px) + j), row by row within a pixel."""
    f = (np.arange(n) + 0.5) / n
    gx = ((px % width)[None, None, :] + f[None, :, None]).repeat(n, axis=0).ravel()
    gy = ((px // width)[None, None, :] + f[:, None, None]).repeat(n, axis=1).ravel()
    return gx, gy


def in_fixed_batches(cast, o: np.ndarray, d: np.ndarray, batch=COVERAGE_BATCH_SIZES) -> np.ndarray:
    """cast(o, d) -> (N, ...) array over rays (o, d) (N, 3), launched in batches of fixed sizes
    (`batch`: one size or several): to Dr.Jit a batch of another size is another kernel, and the
    edge pixels' count differs from sample to sample. Each launch takes the largest size not
    above the rays left (the smallest when fewer are left), padded with copies of its first ray,
    so little of a launch is padding. A ray's result does not depend on its batch."""
    sizes = sorted({int(batch)} if np.isscalar(batch) else {int(b) for b in batch})
    out, s = [], 0
    while s < len(d):
        left = len(d) - s
        size = max([b for b in sizes if b <= left] or [sizes[0]])
        oo, dd = o[s:s + size], d[s:s + size]
        k = len(dd)
        if k < size:
            oo = np.concatenate([oo, np.broadcast_to(oo[:1], (size - k, 3))])
            dd = np.concatenate([dd, np.broadcast_to(dd[:1], (size - k, 3))])
        out.append(np.asarray(cast(oo, dd))[:k])
        s += k
    return np.concatenate(out) if out else np.zeros(0)


def _any_in_boxes(mask: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) whether any pixel of `mask` (H, W) lies in the boxes [lo, hi] (N, 2) (x, y; pixels,
    inclusive), by a summed-area table."""
    h, w = mask.shape
    sat = np.pad(np.cumsum(np.cumsum(mask, axis=0, dtype=np.int64), axis=1), ((1, 0), (1, 0)))
    x0 = np.clip(np.floor(lo[:, 0]).astype(np.int64), 0, w)
    y0 = np.clip(np.floor(lo[:, 1]).astype(np.int64), 0, h)
    x1 = np.clip(np.floor(hi[:, 0]).astype(np.int64) + 1, 0, w)
    y1 = np.clip(np.floor(hi[:, 1]).astype(np.int64) + 1, 0, h)
    return (sat[y1, x1] - sat[y0, x1] - sat[y1, x0] + sat[y0, x0]) > 0


STRAND_LINE_BATCH = 1 << 18  # centre-line sample points per batch: bounds the memory (~60 MB)
STRAND_PIECE_SAMPLES = 32  # sample points (~16 px of centre line) per piece whose hull is tested against `within`
PIECE_MARGIN_PX = 1.01  # 1 px of reach, and room for float32 rounding of the sample points (~1e-4 px)


def _bspline_basis(u: np.ndarray) -> np.ndarray:
    """(N, 4) uniform cubic B-spline basis at u (N, 1)."""
    return np.concatenate([(1 - u) ** 3, 3 * u ** 3 - 6 * u ** 2 + 4, -3 * u ** 3 + 3 * u ** 2 + 3 * u + 1, u ** 3],
                          axis=1) / 6


def _box(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (N, 2) of points xy (N, 4, 2); min/max along a 4-long axis written out (numpy's
    reductions along short axes are several times slower; NaN propagates alike)."""
    lo = np.minimum(np.minimum(xy[:, 0], xy[:, 1]), np.minimum(xy[:, 2], xy[:, 3]))
    hi = np.maximum(np.maximum(xy[:, 0], xy[:, 1]), np.maximum(xy[:, 2], xy[:, 3]))
    return lo, hi


def _window_box(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (P - 3, C) over each 4 consecutive rows xy[i:i + 4] of xy (P, C): the box of
    every segment a point starts, from each point once."""
    lo = np.minimum(np.minimum(xy[:-3], xy[1:-2]), np.minimum(xy[2:-1], xy[3:]))
    hi = np.maximum(np.maximum(xy[:-3], xy[1:-2]), np.maximum(xy[2:-1], xy[3:]))
    return lo, hi


PROJECT_RECHECK_PX = 1e-4  # fast projection vs CameraSpec.project: ~1e-12 px apart; closer to a pixel edge: recheck


def _fast_project(cam, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """CameraSpec.project of a pinhole, by einsum: equal to ~1e-12 px (another summation
    order), and several times faster than its matmul (OpenBLAS threads on a loaded machine)."""
    cw = np.asarray(cam.camera_from_world, np.float64)
    pc = np.einsum("nk,jk->nj", np.asarray(points, np.float64), cw[:3, :3]) + cw[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = np.stack([cam.fx * pc[:, 0] / pc[:, 2] + cam.cx, cam.fy * pc[:, 1] / pc[:, 2] + cam.cy], axis=1)
    return xy, pc[:, 2]


def _frame_pixels(cam, w: int, h: int, c: np.ndarray) -> np.ndarray:
    """Flat indices of the pixels that points c (N, 3) project into (points behind the camera
    or outside the frame: none), exactly as CameraSpec.project places them: from the fast
    projection, with the points closer than PROJECT_RECHECK_PX to a pixel edge, or nearer
    than 1 cm to the camera plane, projected again by CameraSpec.project."""
    if cam.lens is not None:
        q, zq = cam.project(c)
    else:
        q, zq = _fast_project(cam, c)
        with np.errstate(invalid="ignore"):
            frac = np.abs(q - np.rint(q))
            again = ~np.all(np.isfinite(q), axis=1) | (zq < 1.0) | np.any(frac < PROJECT_RECHECK_PX, axis=1)
        if again.any():
            q[again], zq[again] = cam.project(c[again])
    with np.errstate(invalid="ignore"):
        ok = (zq > 0) & np.all(np.isfinite(q), axis=1) & (q[:, 0] >= 0) & (q[:, 0] < w) & (q[:, 1] >= 0) & (q[:, 1] < h)
    return q[ok, 1].astype(np.int64) * w + q[ok, 0].astype(np.int64)


def _near_segments(cam, w: int, h: int, cp: np.ndarray, first: np.ndarray, within) -> np.ndarray:
    """(S,) bool, a superset of the segments that _line_pixels keeps, from the fast projection
    (tested with 1e-6 px to spare); the exact test follows on these only."""
    if cam.lens is not None:
        return np.ones(len(first), bool)
    xy, z = _fast_project(cam, cp)
    lo, hi = (b[first] for b in _window_box(xy))
    lo, hi = lo - 1 - 1e-6, hi + 1 + 1e-6
    finite = np.all(np.isfinite(lo) & np.isfinite(hi), axis=1)  # not finite (a point near z = 0): kept
    keep = (_window_box(z[:, None])[0][first, 0] > -1e-6)
    keep &= ~finite | ((hi[:, 0] >= 0) & (lo[:, 0] < w) & (hi[:, 1] >= 0) & (lo[:, 1] < h))
    if within is not None:
        test = keep & finite
        keep[test] = _any_in_boxes(within, lo[test], hi[test])
    return keep


def _bezier_hull(seg: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 4, 3) Bezier control points of B-spline segments seg (N, 4, 3) restricted to u in
    [a, b] (N,): the blossom of the basis at (a, a, a), (a, a, b), (a, b, b), (b, b, b). The
    restricted curve lies in their convex hull."""
    out = []
    for x, y, z in ((a, a, a), (a, a, b), (a, b, b), (b, b, b)):
        e1, e2, e3 = (x + y + z) / 3, (x * y + y * z + z * x) / 3, x * y * z
        w = np.stack([1 - 3 * e1 + 3 * e2 - e3, 3 * e3 - 6 * e2 + 4, -3 * e3 + 3 * e2 + 3 * e1 + 1, e3], axis=1) / 6
        out.append(np.einsum("nk,nkc->nc", w, seg))
    return np.stack(out, axis=1)


def _line_pixels(cam, w: int, h: int, cp: np.ndarray, first: np.ndarray, within: np.ndarray | None) -> np.ndarray:
    """(H * W,) bool: strand_line_pixels of one curve shape, control points cp (P, 3) float32,
    segment i on cp[first[i]:first[i] + 4]."""
    out = np.zeros(h * w, bool)
    if not first.size:
        return out
    first = first[_near_segments(cam, w, h, cp, first, within)]
    idx = first[:, None] + np.arange(4)
    xy, z = cam.project(cp[idx.ravel()].astype(np.float64))
    xy, z = xy.reshape(-1, 4, 2), z.reshape(-1, 4)
    lo, hi = _box(xy)
    lo, hi = lo - 1, hi + 1
    keep = (z[:, 0] > 0) & (z[:, 1] > 0) & (z[:, 2] > 0) & (z[:, 3] > 0) & np.all(np.isfinite(lo) & np.isfinite(hi), axis=1)
    keep &= (hi[:, 0] >= 0) & (lo[:, 0] < w) & (hi[:, 1] >= 0) & (lo[:, 1] < h)
    if within is not None:
        keep[keep] = _any_in_boxes(within, lo[keep], hi[keep])
    idx, xy = idx[keep], xy[keep]
    if not len(idx):
        return out
    poly = np.linalg.norm(np.diff(xy, axis=1), axis=2).sum(axis=1)
    m = np.clip(np.ceil(2 * poly) + 1, 2, 512).astype(np.int64)
    # Pieces of STRAND_PIECE_SAMPLES consecutive sample points (segment, first sample, count).
    L = STRAND_PIECE_SAMPLES
    n_pieces = -(-m // L)
    piece_seg = np.repeat(np.arange(len(idx)), n_pieces)
    i0 = (np.arange(piece_seg.size) - np.repeat(np.cumsum(n_pieces) - n_pieces, n_pieces)) * L
    count = np.minimum(m[piece_seg] - i0, L)
    if within is not None and cam.lens is None:
        # Only pieces whose hull's box (+1 px) meets `within` can put a point next to it. A pinhole
        # maps the hull of points in front of it onto the hull of their images (not so a lens).
        den = (m[piece_seg] - 1).astype(np.float64)
        hull = _bezier_hull(cp[idx[piece_seg]].astype(np.float64), i0 / den, (i0 + count - 1) / den)
        hxy, _ = _fast_project(cam, hull.reshape(-1, 3))  # a margin of 0.01 px: the fast projection will do
        hlo, hhi = _box(hxy.reshape(-1, 4, 2))
        near = ~np.all(np.isfinite(hlo) & np.isfinite(hhi), axis=1)  # kept
        near[~near] = _any_in_boxes(within, hlo[~near] - PIECE_MARGIN_PX, hhi[~near] + PIECE_MARGIN_PX)
        piece_seg, i0, count = piece_seg[near], i0[near], count[near]
    cp32 = cp.astype(np.float32)
    ends = np.cumsum(count)
    s = 0
    while s < len(count):
        # The pieces of one batch: at most STRAND_LINE_BATCH points (a piece is never split).
        e = max(int(np.searchsorted(ends, (ends[s - 1] if s else 0) + STRAND_LINE_BATCH, side="right")), s + 1)
        c_n = count[s:e]
        which = np.repeat(piece_seg[s:e], c_n)
        i = np.repeat(i0[s:e], c_n) + np.arange(which.size) - np.repeat(np.cumsum(c_n) - c_n, c_n)
        # The uniform cubic B-spline basis at u, in float32 (a pixel is ~1e4 of its ulp here).
        u = (i / np.maximum(m[which] - 1, 1)).astype(np.float32)[:, None]
        c = np.einsum("nk,nkc->nc", _bspline_basis(u), cp32[idx[which]])
        out[_frame_pixels(cam, w, h, c)] = True
        s = e
    return out


def strand_line_pixels(renderer, strand_parts, within: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: the pixels the projected centre lines of the strand parts' curves cross
    (each B-spline segment sampled at most 0.5 px apart, by its control polygon's projected
    length), occluded or not. A strand thinner than the sub-pixel grid can slip between every
    grid position of every pixel it crosses; its own centre line cannot. within (H, W) bool:
    exact only on the pixels within 1 px of it (all edge_pixels needs): only segments whose
    control points' box (+1 px) meets it are sampled (a segment lies in their convex hull),
    and with a pinhole camera only the pieces of those whose hull does too."""
    cam, w, h = renderer.camera, renderer.width, renderer.height
    out = np.zeros(h * w, bool)
    for shape, pid, _ in _labelled(renderer):
        if int(pid) not in strand_parts:
            continue
        p = renderer.mi.traverse(shape)
        if "control_points" not in p.keys():
            continue
        cp = np.array(p["control_points"], np.float32).reshape(-1, 4)[:, :3]
        out |= _line_pixels(cam, w, h, cp, np.array(p["segment_indices"], np.int64), within)
    return out.reshape(h, w)


def edge_pixels(renderer, gt: dict, strand_parts, alpha: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels whose alpha the edge grid refines. Only a pixel that may be
    partly uncovered can change: one within ALPHA_EDGE_REACH px of a pixel whose centre or
    any 4 x 4 position meets nothing (inside the head, under brows and lashes over skin, the
    4 x 4 grid's 1 stands). Of those, the ones within ALPHA_EDGE_REACH px of a strand -- a
    pixel centre on a strand part or a pixel its projected centre line crosses
    (strand_line_pixels) -- of a change of part or hit between pixel centres (guide_pixels),
    or of a pixel the 4 x 4 grid found partly covered."""
    from scipy.ndimage import binary_dilation

    r = ALPHA_EDGE_REACH
    open_ = binary_dilation((alpha < 1) | ~gt["hit"], iterations=r)
    guided = guide_pixels(gt, strand_parts, reach=r)
    seeds = (alpha > 0) & (alpha < 1)
    # The centre lines decide only the open pixels the guide test leaves out (mostly away from
    # the hair mass: a stray strand over skin or background), so they are sampled near those.
    undecided = open_ & ~guided
    if undecided.any():
        within = binary_dilation(undecided, iterations=r)
        seeds = seeds | strand_line_pixels(renderer, [int(i) for i in strand_parts], within=within)
    return open_ & (guided | binary_dilation(seeds, iterations=r))


def _ray_test(renderer, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    mi = renderer.mi
    import drjit as dr

    ray = mi.Ray3f(jit_array(mi.Point3f, *[jit_array(mi.Float, o[:, k].astype(np.float32)) for k in range(3)]),
                   jit_array(mi.Vector3f, *[jit_array(mi.Float, d[:, k].astype(np.float32)) for k in range(3)]))
    hit = renderer.scene.ray_test(ray)
    dr.eval(hit)
    return np.array(hit, dtype=bool)


def coverage_alpha(renderer, n: int = ALPHA_GRID, gt: dict | None = None, strand_parts=(),
                   edge_grid: int = 0) -> np.ndarray:
    """(H, W) fraction of an n x n grid of sub-pixel positions that hit any rendered part.

    With gt (cast_ground_truth's passes) and edge_grid > n: on edge_pixels (strands -- hair,
    brows, lashes, beard -- and silhouettes, 1 px around), the fraction of an edge_grid x
    edge_grid grid instead (8 x 8 = 64 by default: a 0.1-px strand crossing a pixel covers
    ~0.1 of it, which 16 positions read as 0 or 1/16 .. 2/16). Both grids are fixed (cell
    centres), so the alpha is deterministic and exact for its grid."""
    import dataclasses

    cam, w, h = renderer.camera, renderer.width, renderer.height
    acc = np.zeros(h * w, np.float32)
    for sy in range(n):
        for sx in range(n):
            if cam.lens is None:
                # Shifting the principal point moves every ray by the same sub-pixel offset.
                c = dataclasses.replace(cam, cx=cam.cx - ((sx + 0.5) / n - 0.5), cy=cam.cy - ((sy + 0.5) / n - 0.5))
                o, d = pixel_rays(c, w, h)
            else:  # a distorted lens: the sub-pixel position itself, undistorted
                o, d = pixel_rays(cam, w, h, offset=((sx + 0.5) / n, (sy + 0.5) / n))
            acc += _ray_test(renderer, o, d).astype(np.float32)
    alpha = acc / (n * n)
    if gt is None or edge_grid <= n:
        return alpha.reshape(h, w)
    px = np.flatnonzero(edge_pixels(renderer, gt, strand_parts, alpha.reshape(h, w)))
    if px.size:
        o, d = film_rays(cam, *sub_pixel_grid(px, w, edge_grid))
        hit = in_fixed_batches(lambda oo, dd: _ray_test(renderer, oo, dd), o, d)
        alpha[px] = hit.reshape(edge_grid * edge_grid, px.size).mean(axis=0, dtype=np.float64).astype(np.float32)
    return alpha.reshape(h, w)


PEEL_BATCH_SIZES = (1 << 10, 1 << 12, 1 << 14)  # rays per peel launch (in_fixed_batches)
# Surfaces a pixel-centre ray is peeled through, per scene (meshes; then curves, on the rays that
# can meet them). 24 before the mesh scene, when strands used up the layers: a face ray under long
# hair can cross more than 24 strands and meshes before it meets the hair behind the head.
PEEL_MAX_LAYERS = 64


def shape_uid(mi, shape) -> int:
    """The registry id a hit's `shape` pointer reinterprets to (dr.reinterpret_array(UInt32, ...)):
    reading one such array and comparing on the host replaces a Dr.Jit comparison and an array
    read per labelled shape."""
    import drjit as dr

    return int(np.array(dr.reinterpret_array(mi.UInt32, mi.ShapePtr(shape)))[0])


def _shape_tables(mi, scene, labels: list, with_triangles: bool):
    """Host tables over the scene's shapes, indexed by a hit's shape registry id: the label
    index (-1: none), whether it emits, and (with_triangles) the face_tri_id of each face of
    the meshes (offset: where a shape's faces start in the concatenated table; -1: none)."""
    shapes = list(scene.shapes())
    uid = [shape_uid(mi, sh) for sh in shapes]
    size = max(uid) + 1
    label, emits, offset = np.full(size, -1), np.zeros(size, bool), np.full(size, -1)
    of = {sh.id(): j for j, (sh, _) in enumerate(labels)}
    tri = [np.zeros(1)]  # entry 0: shapes without faces read face_tri_id 0, as eval_attribute_1 gives
    for sh, u in zip(shapes, uid):
        label[u], emits[u] = of.get(sh.id(), -1), bool(sh.is_emitter())
        if with_triangles:
            p = mi.traverse(sh)
            if "face_tri_id" in p.keys():
                offset[u] = sum(len(t) for t in tri)
                tri.append(np.array(p["face_tri_id"], np.float64))
    return label, emits, offset, np.concatenate(tri)


def _march(mi, scene, labels: list, topo: FaceTopology, o: np.ndarray, d: np.ndarray, live: np.ndarray,
           found: dict, max_layers: int, eps_cm: float, sought: np.ndarray | None = None) -> None:
    """Peel rays (o, d) (N, 3) whose `live` is set through `scene`, recording into found {part id:
    (N,) bool} the labelled shapes they cross (labels [(shape, part id)]) and, unless `sought` is
    given, the face-model parts of the unlabelled meshes. sought (N, len(labels)) bool: a ray
    looks only for those labels and ends once it has met all of them.

    Each launch is a preliminary intersection (t, face, shape): labels, emitters and the face's
    face_tri_id come from host tables. A launch's fixed cost (tracing and looking up the kernel,
    converting its outputs) is most of a small one's, and the peel makes dozens."""
    import drjit as dr

    o = np.array(o, np.float64)
    live = live.copy()
    if sought is not None:
        sought = sought.copy()
        live &= sought.any(axis=1)
    label_of, emits, tri_offset, tri_table = _shape_tables(mi, scene, labels, with_triangles=sought is None)

    def cast(oo, dd):
        """(t, face index, shape registry id) of the rays (oo, dd) (B, 3)."""
        ray = mi.Ray3f(jit_array(mi.Point3f, *[jit_array(mi.Float, oo[:, k].astype(np.float32)) for k in range(3)]),
                       jit_array(mi.Vector3f, *[jit_array(mi.Float, dd[:, k].astype(np.float32)) for k in range(3)]))
        pi = scene.ray_intersect_preliminary(ray)
        uid = dr.reinterpret_array(mi.UInt32, pi.shape)
        dr.eval(pi.t, pi.prim_index, uid)
        return np.stack([np.array(pi.t, np.float64), np.array(pi.prim_index, np.float64),
                         np.array(uid, np.float64)], axis=1)

    for _ in range(max_layers):
        idx = np.nonzero(live)[0]
        if idx.size == 0:
            break
        res = in_fixed_batches(cast, o[idx], d[idx], batch=PEEL_BATCH_SIZES)
        t = res[:, 0]
        hit = np.isfinite(t)
        uid = np.where(hit, res[:, 2], 0).astype(np.int64)
        which = np.where(hit, label_of[uid], -1)
        part_hit = hit & ~emits[uid] & (which < 0)  # light panels are passed through
        for j, (_, pid) in enumerate(labels):
            on = which == j  # labelled emitters (the set's window) are parts
            if on.any():
                found.setdefault(int(pid), np.zeros(len(d), bool))[idx[on]] = True
                if sought is not None:
                    sought[idx[on], j] = False
        if sought is None:
            at = np.where(tri_offset[uid] >= 0, tri_offset[uid] + res[:, 1].astype(np.int64), 0)
            tri_id = np.rint(tri_table[np.where(part_hit, at, 0)]).astype(np.int64)
            parts = topo.tri_part[tri_id[part_hit]]
            for pid in np.unique(parts):
                found.setdefault(int(pid), np.zeros(len(d), bool))[idx[part_hit][parts == pid]] = True
            live[idx[~hit]] = False
        else:
            live[idx[~hit | ~sought[idx].any(axis=1)]] = False
        o[idx] += d[idx] * np.where(hit, t + eps_cm, 0.0)[:, None]


def strand_reach(renderer, shape, margin_px: float = 1.0) -> np.ndarray:
    """(H * W,) bool: a superset of the pixels whose centre ray can meet curve `shape`: the boxes
    of its segments' projected control points (a B-spline segment lies in their hull, and a
    pinhole maps that hull onto the hull of their images), widened by the largest projected
    radius and margin_px. Segments wholly behind the camera plane reach nothing; the whole frame
    where the bound does not hold (a lens, a segment within 1 cm of the camera plane)."""
    cam, w, h = renderer.camera, renderer.width, renderer.height
    p = renderer.mi.traverse(shape)
    cp = np.array(p["control_points"], np.float64).reshape(-1, 4)
    first = np.array(p["segment_indices"], np.int64)
    if cam.lens is not None or not first.size:
        return np.ones(h * w, bool) if first.size else np.zeros(h * w, bool)
    xy, z = _fast_project(cam, cp[:, :3])
    lo, hi = _window_box(xy)
    zlo, zhi = _window_box(z[:, None])
    _, rhi = _window_box(cp[:, 3:])
    lo, hi, zlo, zhi, rhi = lo[first], hi[first], zlo[first, 0], zhi[first, 0], rhi[first, 0]
    ahead = zhi > 0  # a segment whose hull lies behind the camera plane meets no pixel ray
    lo, hi, zlo, rhi = lo[ahead], hi[ahead], zlo[ahead], rhi[ahead]
    if np.any(zlo < 1.0) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        return np.ones(h * w, bool)
    pad = rhi * max(cam.fx, cam.fy) / np.maximum(zlo - rhi, 0.5) + margin_px  # the tube's nearest depth
    x0 = np.clip(np.floor(lo[:, 0] - pad), 0, w).astype(np.int64)
    y0 = np.clip(np.floor(lo[:, 1] - pad), 0, h).astype(np.int64)
    x1 = np.clip(np.floor(hi[:, 0] + pad) + 1, 0, w).astype(np.int64)
    y1 = np.clip(np.floor(hi[:, 1] + pad) + 1, 0, h).astype(np.int64)
    ok = (x1 > x0) & (y1 > y0)
    acc = np.zeros((h + 1, w + 1), np.int64)
    np.add.at(acc, (y0[ok], x0[ok]), 1)
    np.add.at(acc, (y0[ok], x1[ok]), -1)
    np.add.at(acc, (y1[ok], x0[ok]), -1)
    np.add.at(acc, (y1[ok], x1[ok]), 1)
    return (np.cumsum(np.cumsum(acc, axis=0), axis=1)[:h, :w] > 0).reshape(-1)


def peel_parts(renderer, topo: FaceTopology, max_layers: int = PEEL_MAX_LAYERS, eps_cm: float = 1e-3) -> dict[int, np.ndarray]:
    """Amodal coverage per part: march each pixel-centre ray through every surface it crosses.

    Returns {part id: (H, W) bool} where the part lies anywhere along the pixel-centre ray,
    i.e. where it would be visible if nothing occluded it, found by restarting the ray just past
    each hit (eps_cm), up to max_layers surfaces. The meshes' parts are peeled in the scene
    without its curves (render/mesh_scene.py), so strands do not use up a ray's layers; a curve
    part's (hair, brows, ...) in the full scene, on the rays that can meet it (strand_reach),
    each ray ending once it has met every curve it can. Casts go in fixed-size batches of the
    live rays (to Dr.Jit a launch of another size is another kernel)."""
    mi = renderer.mi
    cam, w, h = renderer.camera, renderer.width, renderer.height
    o, d = pixel_rays(cam, w, h)
    found: dict[int, np.ndarray] = {}
    labels = [(shape, pid) for shape, pid, _ in _labelled(renderer)]
    curves = [(shape, pid) for shape, pid in labels if "control_points" in mi.traverse(shape).keys()]
    everyone = np.ones(len(d), bool)
    if not curves:  # nothing to step over: the full scene is the mesh scene
        _march(mi, renderer.scene, labels, topo, o, d, everyone, found, max_layers, eps_cm)
    else:
        meshes = renderer.mesh_only_scene()
        _march(mi, meshes.scene, meshes.labels, topo, o, d, everyone, found, max_layers, eps_cm)
        sought = np.stack([strand_reach(renderer, shape) for shape, _ in curves], axis=1)
        _march(mi, renderer.scene, curves, topo, o, d, everyone, found, max_layers, eps_cm, sought=sought)
    return {pid: m.reshape(h, w) for pid, m in found.items()}



def guide_pixels(gt: dict, strand_parts=(), reach: int = 2) -> np.ndarray:
    """(H, W) bool: the pixels whose footprint may hold more than one surface, where the
    pixel-centre passes are not a fair guide: within `reach` px of a change of part or hit
    between neighbouring pixel centres, or of a strand part (`strand_parts`: strands thinner
    than a pixel that a centre may miss next to one it hits)."""
    from scipy.ndimage import binary_dilation

    seg, hit = gt["segmentation"], gt["hit"]
    edge = np.zeros(seg.shape, bool)
    for a in (seg, hit):
        dx, dy = a[:, 1:] != a[:, :-1], a[1:, :] != a[:-1, :]
        edge[:, 1:] |= dx
        edge[:, :-1] |= dx
        edge[1:, :] |= dy
        edge[:-1, :] |= dy
    return binary_dilation(edge | np.isin(seg, list(strand_parts)), iterations=reach)


def denoise_guides(renderer, gt: dict, n: int = 4, strand_parts=(), hits: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(albedo (H, W, 3), normal (H, W, 3)) for the denoiser, averaged over a fixed n x n grid of
    sub-pixel positions where a pixel's footprint may hold several surfaces (guide_pixels); the
    pixel-centre passes elsewhere. OIDN expects its auxiliary images filtered like the beauty.

    The ground-truth passes sample each pixel at its centre only. Where a strand (0.1-0.2 px wide
    at 256^2: brows, lashes, the scalp hair's edge) crosses a pixel, the centre sees the strand
    in a few pixels and the skin or background in the rest, while the beauty shows the pixel's
    partial coverage. Given such point-sampled guides as noise-free, the denoiser rebuilds the
    guide's dot pattern (dark, off-colour specks where a centre hit a strand; the skin's colour
    elsewhere): the speckled brows and grainy hair edges. Averaged over the box the beauty is
    filtered with, each pixel's guide is its coverage-weighted albedo and normal.
    Misses get albedo 1 and normal 0, as denoise() gives the background; labelled shapes carry
    their label's albedo and light panels count as misses (as in cast_ground_truth). The grid
    is fixed: deterministic. `hits` (a dict, optional) receives the grid's first hits (pixels, grid,
    t, prim_index, prim_uv.x, per labelled shape a mask) for the orientation map to reuse."""
    mi = renderer.mi
    import drjit as dr

    cam, w, h = renderer.camera, renderer.width, renderer.height
    hit0 = gt["hit"].reshape(-1)
    alb = np.where(hit0[:, None], np.clip(gt["albedo"].reshape(-1, 3), 0.0, 1.0), 1.0).astype(np.float32)
    nrm = np.where(hit0[:, None], gt["normal"].reshape(-1, 3), 0.0).astype(np.float32)
    px = np.flatnonzero(guide_pixels(gt, strand_parts))
    if n <= 1 or px.size == 0:
        return alb.reshape(h, w, 3), nrm.reshape(h, w, 3)
    # Film positions of the grid in the guided pixels only, position-major; rays as pixel_rays makes them.
    o, d = film_rays(cam, *sub_pixel_grid(px, w, n))
    ray = mi.Ray3f(jit_array(mi.Point3f, *[jit_array(mi.Float, o[:, k].astype(np.float32)) for k in range(3)]),
                   jit_array(mi.Vector3f, *[jit_array(mi.Float, d[:, k].astype(np.float32)) for k in range(3)]))
    pi = renderer.scene.ray_intersect_preliminary(ray)  # what ray_intersect does, keeping prim_uv
    si = pi.compute_surface_interaction(ray)
    valid = si.is_valid() & ~si.shape.is_emitter()
    surface = si.is_valid()
    labels = _labelled(renderer)
    given = jit_array(mi.Bool, False)  # labelled shapes with their own colour: no BSDF call (most hair samples)
    for shape, _, rgb in labels:
        if rgb is not None:
            given |= si.shape == mi.ShapePtr(shape)
    albedo = si.bsdf().eval_diffuse_reflectance(si, surface & ~given)
    uid = dr.reinterpret_array(mi.UInt32, si.shape)  # the hit shape's registry id (0: none)
    # The orientation map's hit fields in the same launch (a later eval would trace the rays again).
    dr.eval(valid, surface, albedo, si.sh_frame.n, uid, *((pi.t, pi.prim_index, pi.prim_uv) if hits is not None else ()))
    uid = np.array(uid, np.int64)
    on_label = [uid == shape_uid(mi, shape) for shape, _, _ in labels]  # one array read, not one per label
    if hits is not None:
        hits.update(pixels=px, n=n, t=np.array(pi.t, np.float64), prim=np.array(pi.prim_index, np.int64),
                    u=np.array(pi.prim_uv[0], np.float64),
                    on={shape.id(): on for (shape, _, _), on in zip(labels, on_label)})
    hit = np.array(valid, dtype=bool)
    surface = np.array(surface, dtype=bool)
    a = np.stack([np.array(albedo[k]) for k in range(3)], axis=1).astype(np.float64)
    for (_, _, rgb), on in zip(labels, on_label):
        on = on & surface
        hit |= on
        if rgb is not None:
            a[on] = rgb
    nn = np.stack([np.array(si.sh_frame.n[k]) for k in range(3)], axis=1).astype(np.float64)
    a = np.where(hit[:, None], np.clip(a, 0.0, 1.0), 1.0).reshape(n * n, px.size, 3)
    nn = np.where(hit[:, None], nn, 0.0).reshape(n * n, px.size, 3)
    alb[px] = a.mean(axis=0)
    nrm[px] = nn.mean(axis=0)
    return alb.reshape(h, w, 3), nrm.reshape(h, w, 3)
