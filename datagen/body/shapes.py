"""Closed shapes over the torso for the garment kinds' trims (garment_kinds.py): where a point on
the torso is at a fractional column, and closed meshes (slabs with thickness, swept tubes).

The torso's columns (torso.py) are one per vertex of the neck loop, column 0 at the front,
running towards +X. `at(frame, s, t)` takes a fractional column s (wrapping) and a torso
parameter t: the column's curve data are interpolated linearly between its two neighbours, so
a trim can be as fine along the neck as it needs, independent of the loop's vertex count.
Every closed mesh here is wound counter-clockwise seen from outside (`orient`), so the scene's
vertex normals point out of it and a one-sided BSDF shades every face that can be seen.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .torso import TorsoFrame, surface


def column_angles(frame: TorsoFrame) -> np.ndarray:
    """(N,) each column's angle about the neck, 0 straight ahead, increasing towards +X, unwrapped
    to [0, 2 pi)."""
    e = frame.p3 - frame.pivot
    ang = np.unwrap(np.arctan2(e[:, 0], e[:, 2]))
    return ang - ang[0]


def column_of_angle(frame: TorsoFrame, theta: np.ndarray) -> np.ndarray:
    """Fractional column of angles theta (radians from the front, towards +X), wrapping."""
    ang = column_angles(frame)
    n = len(ang)
    ext = np.r_[ang, 2 * np.pi]
    return np.interp(np.mod(theta, 2 * np.pi), ext, np.arange(n + 1)) % n


def _lerp_frame(frame: TorsoFrame, s: np.ndarray) -> TorsoFrame:
    """A frame whose k-th column is fractional column s[k] of `frame`."""
    n = len(frame.p0)
    s = np.mod(np.asarray(s, np.float64), n)
    c0 = np.floor(s).astype(int) % n
    c1 = (c0 + 1) % n
    w = (s - np.floor(s))[:, None]

    def mix(a):
        return (1 - w) * a[c0] + w * a[c1]

    return TorsoFrame(p0=mix(frame.p0), p1=mix(frame.p1), p2=mix(frame.p2), p3=mix(frame.p3),
                      bottom=mix(frame.bottom), pivot=frame.pivot)


def at(frame: TorsoFrame, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(K, 3) torso points at fractional columns s (K,) and parameters t (K,)."""
    f = _lerp_frame(frame, s)
    return surface(f, np.asarray(t, np.float64)[:, None])[:, 0]


def normal_at(frame: TorsoFrame, s: np.ndarray, t: np.ndarray, h: float = 1e-3) -> np.ndarray:
    """(K, 3) outward unit normals of the torso at (s, t)."""
    s, t = np.asarray(s, np.float64), np.asarray(t, np.float64)
    lo, hi = np.clip(t - h, 0.0, 2.0), np.clip(t + h, 0.0, 2.0)
    dt = at(frame, s, hi) - at(frame, s, lo)
    ds = at(frame, s + 0.05, t) - at(frame, s - 0.05, t)
    n = np.cross(ds, dt)
    radial = at(frame, s, t) - frame.pivot
    radial[:, 1] = 0.0
    n = np.where((np.einsum("kj,kj->k", n, radial) < 0)[:, None], -n, n)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)


T_GRID = np.linspace(0.0, 2.0, 801)


_ARC_CACHE: list = []  # [(frame, (N, len(T_GRID)) arc of every column from t = 0)]: the last frame's


def _column_arcs(frame: TorsoFrame) -> np.ndarray:
    """(N, len(T_GRID)) surface arc (cm) from the loop along each whole column, once per frame."""
    if _ARC_CACHE and _ARC_CACHE[0][0] is frame:
        return _ARC_CACHE[0][1]
    pts = surface(frame, np.broadcast_to(T_GRID, (len(frame.p0), len(T_GRID))))
    arcs = np.concatenate([np.zeros((len(pts), 1)), np.cumsum(np.linalg.norm(np.diff(pts, axis=1), axis=2), 1)], 1)
    _ARC_CACHE[:] = [(frame, arcs)]
    return arcs


def _arcs_at(frame: TorsoFrame, s: np.ndarray) -> np.ndarray:
    """(K, len(T_GRID)) arc tables at fractional columns (blended between the two neighbours)."""
    arcs = _column_arcs(frame)
    n = len(arcs)
    s = np.mod(s, n)
    c0 = np.floor(s).astype(int) % n
    w = (s - np.floor(s))[:, None]
    return (1 - w) * arcs[c0] + w * arcs[(c0 + 1) % n]


def _interp_rows(x: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """np.interp of x[k] on the increasing row xp[k] (fp shared or per row), clamped, vectorised."""
    j = np.clip(np.sum(xp <= x[:, None], axis=1) - 1, 0, xp.shape[1] - 2)
    k = np.arange(len(x))
    x0, x1 = xp[k, j], xp[k, j + 1]
    f = fp if fp.ndim == 2 else np.broadcast_to(fp, xp.shape)
    w = np.clip((x - x0) / np.maximum(x1 - x0, 1e-12), 0.0, 1.0)
    return f[k, j] + w * (f[k, j + 1] - f[k, j])


def t_shift(frame: TorsoFrame, s, t, d_cm) -> np.ndarray:
    """The torso parameter d_cm of surface arc below t (above for d_cm < 0) along fractional
    column s, clamped to [0, 2]; s, t, d_cm broadcast together."""
    s, t, d = np.broadcast_arrays(*(np.asarray(x, np.float64) for x in (s, t, d_cm)))
    rows = _arcs_at(frame, s.ravel())
    grid = np.broadcast_to(T_GRID, rows.shape)
    start = _interp_rows(t.ravel(), grid, rows)
    return _interp_rows(start + d.ravel(), rows, T_GRID).reshape(s.shape)


def arc_from_loop(frame: TorsoFrame, s, t) -> np.ndarray:
    """cm of torso surface from the neck loop (t = 0) down to t along fractional column s."""
    s, t = np.broadcast_arrays(np.asarray(s, np.float64), np.asarray(t, np.float64))
    rows = _arcs_at(frame, s.ravel())
    return _interp_rows(t.ravel(), np.broadcast_to(T_GRID, rows.shape), rows).reshape(s.shape)


def cm_per_column(frame: TorsoFrame, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(K,) cm of torso surface between neighbouring columns at (s, t)."""
    s, t = np.asarray(s, np.float64), np.asarray(t, np.float64)
    return np.linalg.norm(at(frame, s + 0.5, t) - at(frame, s - 0.5, t), axis=1)


def grid_quads(n_u: int, n_v: int, closed_u: bool = False) -> np.ndarray:
    """(F, 3) triangles of a (n_u, n_v) row-major grid (vertex u * n_v + v)."""
    us = np.arange(n_u if closed_u else n_u - 1)
    u, v = np.meshgrid(us, np.arange(n_v - 1), indexing="ij")
    a = (u * n_v + v).ravel()
    d = (((u + 1) % n_u) * n_v + v).ravel()
    return np.concatenate([np.stack([a, a + 1, d], 1), np.stack([a + 1, d + 1, d], 1)])


def orient(points: np.ndarray, faces: np.ndarray, outward: np.ndarray) -> np.ndarray:
    """Faces flipped where their normal disagrees with `outward` (F, 3): wound outward."""
    p = np.asarray(points, np.float64)
    n = np.cross(p[faces[:, 1]] - p[faces[:, 0]], p[faces[:, 2]] - p[faces[:, 0]])
    flip = np.einsum("fj,fj->f", n, outward) < 0
    out = faces.copy()
    out[flip] = out[flip][:, [0, 2, 1]]
    return out


def slab(mid: np.ndarray, normal: np.ndarray, thickness, closed_u: bool = False):
    """A closed sheet of fabric with thickness: mid (U, V, 3) mid-surface, normal (U, V, 3) its
    unit normals, thickness (scalar or (U, V)). Returns (points (2UV, 3), faces, outer (2UV,) bool):
    the outer face, the inner face and strips closing the borders (v = 0 and v = V-1 always,
    u = 0 and u = U-1 unless closed_u)."""
    nu, nv = mid.shape[:2]
    half = 0.5 * np.broadcast_to(np.asarray(thickness, np.float64), (nu, nv))[..., None]
    outer, inner = mid + normal * half, mid - normal * half
    pts = np.concatenate([outer.reshape(-1, 3), inner.reshape(-1, 3)])
    m = nu * nv
    g = grid_quads(nu, nv, closed_u)
    faces, refs = [g, g + m], [None, None]
    centre = mid.reshape(-1, 3)
    nrm = normal.reshape(-1, 3)
    ref_outer = nrm[g].mean(axis=1)
    refs = [ref_outer, -ref_outer]

    def strip(ids: np.ndarray) -> None:  # ids: a border's vertex ids (outer sheet) in order
        a, b = ids[:-1], ids[1:]
        f = np.concatenate([np.stack([a, b, a + m], 1), np.stack([b, b + m, a + m], 1)])
        faces.append(f)
        # Out of the sheet at its border: away from the sheet's interior neighbour.
        refs.append(centre[f % m].mean(axis=1) - border_inside[f % m].mean(axis=1))

    idx = np.arange(m).reshape(nu, nv)
    border_inside = np.empty_like(centre)
    inside = mid.copy()
    inside[:, 0], inside[:, -1] = mid[:, min(1, nv - 1)], mid[:, max(nv - 2, 0)]
    if not closed_u:
        inside[0, 1:-1], inside[-1, 1:-1] = mid[min(1, nu - 1), 1:-1], mid[max(nu - 2, 0), 1:-1]
    border_inside[:] = inside.reshape(-1, 3)
    rows = [idx[:, 0], idx[:, -1]]
    if closed_u:
        rows = [np.r_[r, r[0]] for r in rows]
    else:
        rows += [idx[0], idx[-1]]
    for r in rows:
        strip(r)
    f = np.concatenate(faces)
    f = orient(pts, f, np.concatenate(refs))
    return pts, f.astype(np.uint32), np.r_[np.ones(m, bool), np.zeros(m, bool)]


def tube(rings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed tube through cross-section rings (L, R, 3) (each ring a closed loop), capped at
    both ends by a fan to the ring's centre. Returns (points (L*R + 2, 3), faces)."""
    n_l, n_r = rings.shape[:2]
    pts = np.concatenate([rings.reshape(-1, 3), rings[0].mean(0)[None], rings[-1].mean(0)[None]])
    side = grid_quads(n_l, n_r)  # along the tube (u = ring index), around it (v)
    # Close each ring: connect its last point to its first.
    u = np.arange(n_l - 1)
    a, b = u * n_r + (n_r - 1), u * n_r
    close = np.concatenate([np.stack([a, b, a + n_r], 1), np.stack([b, b + n_r, a + n_r], 1)])
    c0, c1 = n_l * n_r, n_l * n_r + 1
    r = np.arange(n_r)
    cap0 = np.stack([np.full(n_r, c0), (r + 1) % n_r, r], 1)
    cap1 = np.stack([np.full(n_r, c1), (n_l - 1) * n_r + r, (n_l - 1) * n_r + (r + 1) % n_r], 1)
    faces = np.concatenate([side, close, cap0, cap1])
    centres = np.concatenate([np.repeat(rings.mean(axis=1), n_r, axis=0), pts[c0:c0 + 1], pts[c1:c1 + 1]])
    p = pts[faces].mean(axis=1)
    ref = p - centres[faces[:, 0]]
    axis = rings[-1].mean(0) - rings[0].mean(0)
    is_cap0, is_cap1 = faces[:, 0] == c0, faces[:, 0] == c1
    ref[is_cap0], ref[is_cap1] = -axis, axis
    return pts, orient(pts, faces, ref).astype(np.uint32)


# ------------------------------------------------------------------------------ up the neck
NECK_RINGS = 12  # vertex rings of the ICT neck above its cut (~0.5 cm apart): ~5 cm of neck
_RING_CACHE: dict = {}


def neck_rings(topology, loop: np.ndarray) -> list[np.ndarray]:
    """Vertex ids of the NECK_RINGS rings of the face model's neck above its cut (breadth-first
    from the loop over the skin's edges), once per topology."""
    key = (id(topology), int(loop[0]), len(loop))
    if key not in _RING_CACHE:
        from .torso import neck_loop

        _, adj = neck_loop(topology)
        seen, ring, out = set(loop.tolist()), set(loop.tolist()), []
        for _ in range(NECK_RINGS):
            nxt = set().union(*(adj[v] for v in ring)) - seen
            seen |= nxt
            ring = nxt
            out.append(np.array(sorted(ring), np.int64))
        _RING_CACHE[key] = out
    return _RING_CACHE[key]


@dataclass(frozen=True)
class NeckProfile:
    """The neck above the cut as (radius, height) per angle and ring level, about the torso's
    vertical axis through (cx, cz): level 0 is the loop, level k the k-th ring up."""

    theta: np.ndarray  # (A,) angles, 0 ahead, towards +X, [0, 2 pi)
    radius: np.ndarray  # (L + 1, A)
    height: np.ndarray  # (L + 1, A)
    arc: np.ndarray  # (L + 1, A) surface arc from the loop up to each level (cm)
    cx: float
    cz: float


def neck_profile(mesh: np.ndarray, loop: np.ndarray, rings: list[np.ndarray], n_angles: int = 90) -> NeckProfile:
    """The identity's neck above the cut, from its own mesh (model space)."""
    p = np.asarray(mesh, np.float64)
    lp = p[loop]
    cx, cz = 0.0, float(0.5 * (lp[:, 2].max() + lp[:, 2].min()))  # torso.torso_frame's axis
    theta = np.linspace(0.0, 2 * np.pi, n_angles, endpoint=False)
    rad, hgt = [], []
    for ids in [loop] + list(rings):
        q = p[ids]
        ang = np.mod(np.arctan2(q[:, 0] - cx, q[:, 2] - cz), 2 * np.pi)
        order = np.argsort(ang)
        a, q = ang[order], q[order]
        r = np.hypot(q[:, 0] - cx, q[:, 2] - cz)
        a_ext = np.r_[a[-1] - 2 * np.pi, a, a[0] + 2 * np.pi]
        rad.append(np.interp(theta, a_ext, np.r_[r[-1], r, r[0]]))
        hgt.append(np.interp(theta, a_ext, np.r_[q[-1, 1], q[:, 1], q[0, 1]]))
    rad, hgt = np.array(rad), np.array(hgt)
    # Rings wander in height around the neck: keep each level above the one below.
    hgt = np.maximum.accumulate(hgt, axis=0)
    arc = np.vstack([np.zeros((1, n_angles)), np.cumsum(np.hypot(np.diff(rad, axis=0), np.diff(hgt, axis=0)), 0)])
    return NeckProfile(theta=theta, radius=rad, height=hgt, arc=arc, cx=cx, cz=cz)


def neck_at(prof: NeckProfile, theta: np.ndarray, up_cm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) points on the neck up_cm of arc above the loop at angles theta, and (K, 3) outward
    normals (in the profile's radial-vertical plane)."""
    theta = np.mod(np.asarray(theta, np.float64).ravel(), 2 * np.pi)
    up = np.asarray(up_cm, np.float64).ravel()
    a_ext = np.r_[prof.theta, 2 * np.pi]

    def per_angle(field):
        f = np.hstack([field, field[:, :1]])
        return np.stack([np.interp(theta, a_ext, row) for row in f])  # (L + 1, K)

    arc, rad, hgt = per_angle(prof.arc), per_angle(prof.radius), per_angle(prof.height)
    r, y, dr, dy = (np.empty(len(theta)) for _ in range(4))
    for k in range(len(theta)):
        u = np.clip(up[k], 0.0, arc[-1, k])
        r[k], y[k] = np.interp(u, arc[:, k], rad[:, k]), np.interp(u, arc[:, k], hgt[:, k])
        j = int(np.clip(np.searchsorted(arc[:, k], u) - 1, 0, len(arc) - 2))
        dr[k], dy[k] = rad[j + 1, k] - rad[j, k], hgt[j + 1, k] - hgt[j, k]
    e = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=1)
    pts = np.stack([prof.cx + r * e[:, 0], y, prof.cz + r * e[:, 2]], axis=1)
    # Outward normal: the profile's tangent (dr, dy) turned a quarter towards +r.
    n2 = np.stack([dy, -dr], axis=1)
    n2 /= np.maximum(np.linalg.norm(n2, axis=1, keepdims=True), 1e-9)
    n2 = np.where((n2[:, :1] < 0), -n2, n2)
    nrm = e * n2[:, :1] + np.array([0.0, 1.0, 0.0]) * n2[:, 1:]
    return pts, nrm


def neck_level(prof: NeckProfile, theta: np.ndarray, margin_cm: float) -> np.ndarray:
    """Arc up the neck (cm) where its radius first comes within margin_cm of the neck's radius at
    the top ring: the base of the neck proper, above the cut's flare (per angle; found on the
    profile's own angles, interpolated between them)."""
    target = prof.radius[-1] + margin_cm
    level = np.empty(len(prof.theta))
    for k in range(len(prof.theta)):
        rad, arc = prof.radius[:, k], prof.arc[:, k]
        below = np.nonzero(rad <= target[k])[0]
        j = int(below[0]) if len(below) else len(rad) - 1
        if j == 0:
            level[k] = 0.0
            continue
        w = (rad[j - 1] - target[k]) / max(rad[j - 1] - rad[j], 1e-9)
        level[k] = arc[j - 1] + np.clip(w, 0.0, 1.0) * (arc[j] - arc[j - 1])
    theta = np.mod(np.asarray(theta, np.float64), 2 * np.pi)
    return np.interp(theta, np.r_[prof.theta, 2 * np.pi], np.r_[level, level[0]])


def fold_over_profile(v, q_base, q_fold, q_edge, lift, stand_end, fold_end, *, base_h, fall_lift, fall_power,
                      rho=0.3):
    """(q, h) of a fold-over collar over its profile coordinate v in [0, 1] (arrays broadcast):
    the stand (v up to stand_end) rises from q_base to the fold at q_fold, from base_h off the
    garment to `lift` (close to the neck); the fold (to fold_end) is a half turn of radius rho
    outwards; the fall comes back down to q_edge, lying over the stand and never inside it.
    Used by the collared shirt and the blazer's collar."""
    fall_v = np.clip((v - fold_end) / (1 - fold_end), 0.0, 1.0)

    def h_stand(q):
        return base_h + (lift - base_h) * np.clip((q_fold - q) / np.maximum(q_fold - q_base, 0.1), 0.0, 1.0)

    q = q_base + (q_fold - q_base) * np.clip(v / stand_end, 0.0, 1.0)
    h = h_stand(q)
    phi = np.pi * np.clip((v - stand_end) / (fold_end - stand_end), 0.0, 1.0)
    in_fold = (v > stand_end) & (v <= fold_end)
    q = np.where(in_fold, q_fold + rho * np.sin(phi), q)
    h = np.where(in_fold, base_h + rho * (1 - np.cos(phi)), h)
    in_fall = v > fold_end
    q = np.where(in_fall, q_fold + (q_edge - q_fold) * fall_v, q)
    h_top = base_h + 2 * rho
    h_fall = h_top + (lift + fall_lift - h_top) * fall_v ** fall_power
    return q, np.where(in_fall, np.maximum(h_fall, np.where(q > q_base, h_stand(q), lift) + 0.25), h)
