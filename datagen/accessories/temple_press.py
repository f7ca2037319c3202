"""Scalp hair pressed under the eyeglass temples (issues 13 and 17), rigid with the head like the glasses.

Rule: press under, not drape over. Glasses are put on over the hair: each temple (the arm from the
hinge to the ear, `Glasses.temple_paths`: its centre line and tube radius R in the head frame)
rests on the hair at the side of the head and pushes it flat beneath it, so the arm is seen on top
of the hair with a shallow groove pressed into the hair along it. (Draping the hair over the arm
would hide the arm in long hair and needs the hair's weight to decide; pressing it under is what
the eye expects at the temple and keeps the frame's segmentation whole.)

The press acts on the drawn curve, not only on the control points: a strand's cubic B-spline
(the renderer's) is sampled SAMPLES_PER_SPAN times per span, and a sample is pressed when it lies
  - within the temple's lateral band: its distance from the centre line across the head (the
    offset with its part along the head's normal at the temple removed) is below R + BAND_CM in
    full, fading out (smoothstep) over FALLOFF_CM beyond, so the strands form a groove, not a kink;
  - farther from the skin (HeadCollider's signed distance) than the temple's underside less
    GAP_CM (the temple's own clearance over the skin less R, less GAP_CM).
The excess (times the band's weight) is the sample's wanted move, towards the skin along the head's
normal at the sample. Each control point after the repeated root moves by the mean wanted move of
the pressed samples its basis reaches (weighted by the basis; the root never moves), then is
pushed back out of the head (HeadCollider.push_out, as tuck_hair does): a few PRESS_ROUNDS, then the
pressed strands respaced along their length (headwear._respace_pressed: the groom's spacing, so no
control points pile up), then pressed again, up to PRESS_PASSES times, until no sample of the curve
lies inside a temple's tube. Brows, lashes and beard (Groom.face) are untouched; the strand count
and roots never change. The pressed groom replaces the identity's groom, so what is rendered is
what the USD holds. No random draws: the result depends only on the groom and the glasses.
"""

from __future__ import annotations

import dataclasses

import numpy as np

BAND_CM = 0.15  # beyond the tube's radius, pressed in full (the arm's footprint and a little)
FALLOFF_CM = 1.0  # then fading out over this: a groove in the hair, not a kink
GAP_CM = 0.04  # pressed hair lies this far under the temple's underside
PUSH_GAP_CM = 0.02  # and at least this far off the skin (the collider's push_out)
SAMPLES_PER_SPAN = 12  # curve samples per B-spline span the press tests (spans reach ~5 cm at long tips)
PRESS_ROUNDS = 3  # press rounds per pass (the curve follows its control points only in part)
PRESS_PASSES = 3  # respace + press again (3 x 3 rounds + 1: no strand through or over an arm in the tests; the straight temples of 2026-12-17 left 2 curve samples over an arm after 2)
FAR_CM = 2.0  # samples farther than the band's reach + this from the centre line are left alone
ROOM_FADE_CM = 0.1  # the press fades out where the arm's underside comes within this of the pushed hair's gap
OVERPRESS = 1.5  # (a groove a little deeper than the arm's underside, by at most half the excess)
SETTLED_CM = 2e-3  # a strand whose control points would move less than this is pressed


def _basis(u: np.ndarray) -> np.ndarray:
    """(S, 4) uniform cubic B-spline basis at u (S,)."""
    u = u[:, None]
    return np.concatenate([(1 - u) ** 3, 3 * u ** 3 - 6 * u ** 2 + 4, -3 * u ** 3 + 3 * u ** 2 + 3 * u + 1, u ** 3],
                          axis=1) / 6.0


def curve_samples(pts: np.ndarray, per_span: int = SAMPLES_PER_SPAN) -> np.ndarray:
    """(N, (K - 3) * per_span + 1, 3) points along each strand's cubic B-spline (the renderer's curve)."""
    u = np.arange(per_span) / per_span
    b = _basis(u)
    spans = np.stack([pts[:, j:j + 4] for j in range(pts.shape[1] - 3)], 1)  # (N, S, 4, 3)
    c = np.einsum("uk,nskj->nsuj", b, spans).reshape(len(pts), -1, 3)
    end = np.einsum("k,nkj->nj", _basis(np.ones(1))[0], pts[:, -4:])[:, None]
    return np.concatenate([c, end], 1)


DENSE_CM = 0.05  # the path's sampling for the nearest-segment search


def _nearest_on_path(q: np.ndarray, path: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(distance (M,), nearest point (M, 3), its position along the path (M,): segment index +
    fraction) of points q (M, 3) to the polyline path (P, 3). The path sampled every DENSE_CM
    gives each point its nearest sample's segment (a k-d tree); the exact projection onto that
    segment and its two neighbours picks the nearest (exact but where two far parts of the path
    are within DENSE_CM / 2 of the same distance, as for points far from a temple)."""
    from scipy.spatial import cKDTree

    q = np.asarray(q, np.float64)
    a, b = path[:-1], path[1:]
    ab = b - a
    n_seg = len(ab)
    steps = np.maximum(np.ceil(np.linalg.norm(ab, axis=1) / DENSE_CM).astype(int), 1)
    seg_of = np.repeat(np.arange(n_seg), steps)
    frac = np.concatenate([np.arange(k) / k for k in steps])
    dense = a[seg_of] + frac[:, None] * ab[seg_of]
    _, k = cKDTree(np.vstack([dense, path[-1:]])).query(q)
    seg = np.append(seg_of, n_seg - 1)[k]
    cands = np.clip(seg[:, None] + np.array([-1, 0, 1])[None, :], 0, n_seg - 1)  # (M, 3)
    a_c, ab_c = a[cands], ab[cands]
    f = np.clip(np.einsum("mcj,mcj->mc", q[:, None, :] - a_c, ab_c)
                / np.maximum(np.einsum("mcj,mcj->mc", ab_c, ab_c), 1e-12), 0.0, 1.0)
    c = a_c + f[..., None] * ab_c
    d = np.linalg.norm(q[:, None, :] - c, axis=2)
    pick = np.argmin(d, axis=1)
    rows = np.arange(len(q))
    return d[rows, pick], c[rows, pick], cands[rows, pick] + f[rows, pick]


def inside_temples(points: np.ndarray, temples: list, margin_cm: float = 0.0) -> np.ndarray:
    """(M,) bool: points (M, 3) closer to a temple's centre line than its radius + margin_cm."""
    q = np.asarray(points, np.float64)
    out = np.zeros(len(q), bool)
    for path, radius in temples:
        out |= _nearest_on_path(q, np.asarray(path, np.float64))[0] < radius + margin_cm
    return out


class _Temple:
    """One temple's centre line with the skin's clearance and normal along it (for the band)."""

    def __init__(self, path: np.ndarray, radius: float):
        self.path = np.asarray(path, np.float64)
        self.radius = float(radius)
        self.reach = self.radius + BAND_CM + FALLOFF_CM
        self.lo = self.path.min(axis=0) - self.reach - FAR_CM
        self.hi = self.path.max(axis=0) + self.reach + FAR_CM
        self.col = None

    def on_head(self, col) -> None:
        self.col = col
        self.clear, self.normal = col.clearance(self.path)  # at the centre line's points, interpolated between

    def _along(self, where: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        j = np.minimum(np.floor(where).astype(int), len(self.path) - 2)
        f = (where - j)[:, None]
        n = (1 - f) * self.normal[j] + f * self.normal[j + 1]
        return (1 - f[:, 0]) * self.clear[j] + f[:, 0] * self.clear[j + 1], n / np.linalg.norm(n, axis=1, keepdims=True)

    def wanted(self, q: np.ndarray) -> np.ndarray:
        """(M, 3) the move that presses samples q (M, 3) under this temple (zero where none)."""
        move = np.zeros_like(q)
        near = np.nonzero(((q > self.lo) & (q < self.hi)).all(axis=1))[0]
        if not len(near):
            return move
        dist, cn, where = _nearest_on_path(q[near], self.path)
        keep = dist < self.reach + FAR_CM
        near, cn, where = near[keep], cn[keep], where[keep]
        if not len(near):
            return move
        d_c, n_c = self._along(where)
        v = q[near] - cn
        h = np.einsum("ij,ij->i", v, n_c)
        lateral = np.sqrt(np.maximum(np.einsum("ij,ij->i", v, v) - h * h, 0.0))
        f = np.clip((lateral - self.radius - BAND_CM) / FALLOFF_CM, 0.0, 1.0)
        w = 1.0 - f * f * (3 - 2 * f)
        # No room under the arm (it sits on the skin there, by the ear): the hair is left as it is.
        g = np.clip((d_c - self.radius - GAP_CM - PUSH_GAP_CM) / ROOM_FADE_CM, 0.0, 1.0)
        w = w * g * g * (3 - 2 * g)
        # Only what stands above the underside along the temple's normal can be over it.
        cand = np.nonzero((w > 0) & (h > -self.radius - GAP_CM - 0.5))[0]
        if not len(cand):
            return move
        d_q, n_q = self.col.clearance(q[near[cand]])
        excess = np.maximum(d_q - (d_c[cand] - self.radius - GAP_CM), 0.0) * w[cand]
        move[near[cand]] = -excess[:, None] * n_q
        return move


def _press_round(pts: np.ndarray, temples: list, col, per_span: int) -> tuple[np.ndarray, np.ndarray]:
    """One round: every control point after the root moved by the mean wanted move of the curve
    samples its basis reaches (basis-weighted, over the samples that want one), pushed out of the head."""
    n, k, _ = pts.shape
    s = curve_samples(pts, per_span)  # (n, m, 3)
    m = s.shape[1]
    want = np.zeros((n * m, 3))
    for t in temples:
        mv = t.wanted(s.reshape(-1, 3))
        deeper = np.einsum("ij,ij->i", mv, mv) > np.einsum("ij,ij->i", want, want)
        want[deeper] = mv[deeper]
    want = want.reshape(n, m, 3)
    active = np.einsum("nmj,nmj->nm", want, want) > 1e-12
    if not active.any():
        return pts, np.zeros(n, bool)
    # Sample i of span j is B(u_i) over control points j..j+3; the end sample is span K - 4 at u = 1.
    u = np.arange(per_span) / per_span
    b = _basis(u)  # (per_span, 4)
    wa = want * active[..., None]
    body = wa[:, :-1].reshape(n, k - 3, per_span, 3)
    act = active[:, :-1].reshape(n, k - 3, per_span).astype(np.float64)
    part = np.einsum("ic,njid->njcd", b, body)  # (n, spans, 4, 3)
    wpart = np.einsum("ic,nji->njc", b, act)
    end_b = _basis(np.ones(1))[0]
    part[:, -1] += end_b[None, :, None] * wa[:, -1, None, :]
    wpart[:, -1] += end_b[None, :] * active[:, -1, None]
    acc = np.zeros((n, k, 3))
    wsum = np.zeros((n, k))
    for c in range(4):
        acc[:, c:c + k - 3] += part[:, :, c]
        wsum[:, c:c + k - 3] += wpart[:, :, c]
    # Moving a sample's few control points by its wanted move moves it only in part: OVERPRESS speeds it up.
    delta = OVERPRESS * np.where(wsum[..., None] > 1e-9, acc / np.maximum(wsum, 1e-9)[..., None], 0.0)
    delta[:, :2] = 0.0  # the root (repeated) stays
    moving = np.abs(delta).max(axis=2) > SETTLED_CM
    moved = np.nonzero(moving)
    out = pts.copy()
    if len(moved[0]):
        q = pts[moved] + delta[moved]
        out[moved] = col.push_out(q, np.full(len(q), PUSH_GAP_CM))
    return out, moving.any(axis=1)


def press_under_temples(groom, glasses, mesh: np.ndarray, triangles: np.ndarray):
    """The groom with its scalp hair pressed under the glasses' temples (see the module's
    docstring), or the same groom when no strand reaches a temple."""
    from ..groom.groom import HeadCollider
    from .headwear import _respace_pressed

    pts0 = np.asarray(groom.points, np.float64)
    if not len(pts0) or pts0.shape[1] < 4:
        return groom
    temples = [_Temple(p, r) for p, r in glasses.temple_paths()]
    # Strands whose curve enters a temple's box (grown by the band's reach): the only ones pressed.
    c = curve_samples(pts0, SAMPLES_PER_SPAN)
    near = np.zeros(len(pts0), bool)
    for t in temples:
        near |= ((c > t.lo) & (c < t.hi)).all(axis=2).any(axis=1)
    idx = np.nonzero(near)[0]
    if not len(idx):
        return groom
    col = HeadCollider(mesh, triangles)
    for t in temples:
        t.on_head(col)
    pts, rad = pts0[idx], np.asarray(groom.radius, np.float64)[idx]
    start = pts
    live0 = np.ones(len(pts), bool)
    for p in range(PRESS_PASSES + 1):
        before = pts
        live = live0.copy()
        for _ in range(PRESS_ROUNDS):
            sub = np.nonzero(live)[0]
            new, moving = _press_round(pts[sub], temples, col, SAMPLES_PER_SPAN)
            pts = pts.copy()
            pts[sub] = new
            live[sub] = moving
            if not live.any():
                break
        if p == PRESS_PASSES or np.array_equal(pts, before):
            break
        # A strand this pass left alone is left alone by the respacing too, and so by every pass after.
        live0 = (np.abs(pts - before) > 1e-9).any(axis=(1, 2))
        pts, rad = _respace_pressed(before, pts, rad)  # then pressed again: respacing slides points along
    changed = np.abs(pts - start).max(axis=(1, 2)) > 1e-9
    if not changed.any():
        return groom
    all_pts = np.array(groom.points)
    all_rad = np.array(groom.radius)
    all_pts[idx[changed]] = pts[changed].astype(np.float32)
    all_rad[idx[changed]] = rad[changed].astype(np.float32)
    params = {**groom.params, "under_glasses": {"pressed_strands": int(changed.sum())}}
    return dataclasses.replace(groom, points=all_pts, radius=all_rad, params=params)


def arm_hits(points: np.ndarray, glasses, col, room_cm: float = 0.2) -> tuple[int, int]:
    """(inside, over): samples of the strands' B-splines `points` (N, K, 3) (16 per span) inside
    a temple's tube, and over it (within its width across the head, outside its centre line,
    within 3 cm), counted only where the arm clears the skin by more than `room_cm` (`col`: the
    head's HeadCollider). The measure of tests/test_hair_temples.py and
    scripts/hair_temples_measure.py."""
    c = curve_samples(np.asarray(points, np.float64), 16).reshape(-1, 3)
    inside = over = 0
    for path, radius in glasses.temple_paths():
        dist, centre, _ = _nearest_on_path(c, path)
        clear, n = col.clearance(centre)
        room = clear - radius > room_cm
        v = c - centre
        h = np.einsum("ij,ij->i", v, n)
        across = np.sqrt(np.maximum(np.einsum("ij,ij->i", v, v) - h * h, 0.0))
        inside += int(((dist < radius) & room).sum())
        over += int(((across < radius) & (h > 0) & (dist < 3.0) & room).sum())
    return inside, over
