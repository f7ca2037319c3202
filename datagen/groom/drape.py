"""Long hair resting on the shoulders, back and garment (hair.drape_on_body).

    BodyCollider(head_collider, body) -> a HeadCollider whose surface is head + torso + garment + trims
    body_meshes(body) -> [(name, model points, torso parameter t, faces)]   the surfaces hair rests on
    posed_penetration(groom_points, body, spec) -> (M,) signed clearance of posed hair from the posed body

Without it the groom only knows the head: strands longer than the neck hang through the shoulders,
the T-shirt and its trims (hood roll, collar, sweater band), and strands passing the neck's cut
were pushed sideways along the half-space of the cut's last head samples (their normals point out
and up the trapezius), so their ends stuck out as stiff horizontal flyaways at shoulder height.

With it, the groom's own walk (groom._walk_guides, then every child's push-out) runs against one
collider for head and body: the body's surface samples (vertices and triangle centroids with their
outward normals) join the head's in one nearest-sample cloud, so below the cut the torso is the
nearest surface and a strand reaching it is pushed out along its normal and keeps falling along
it (gravity minus the normal's share): over the shoulder to the front or down the back. The
garment replaces the torso under it (its offset surface is what hair touches), and every trim is
a closed mesh of its own whose signed distance is taken with a min (a strand clears all of them).

The drape is per identity, at the neutral pose, in head (model) space: the groom stays one file
per identity (identities/<id>/groom.usdc) that validate re-casts. Per sample the head turns the
hair rigidly while the shoulders follow only body.torso_share of the rotation (torso.pose_body),
so hair lying on the body moves against it by (1 - torso_share) of the head's rotation about the
base of the neck, scaled by the pose blend weight of the surface it lies on (0 at the neck's cut,
1 on the shoulders). The body's samples are pushed out by CLEARANCE_CM times that weight: a small
air gap where the relative motion is largest. What still penetrates at the extremes of the pose
range is measured (posed_penetration; README "Measured").
"""

from __future__ import annotations

import numpy as np

from ..body.garment import neckline_t
from ..body.torso import blend_weight, grid_faces, pose_body, surface
from .groom import PUSH_MARGIN_CM, HeadCollider, _normalize

# Air gap between hair and the body where the body moves against the head (blend weight 1): covers
# the relative motion of (1 - torso_share) of the head-pose range at a few cm from the neck's base.
CLEARANCE_CM = 0.6
# Sample rows of the torso's surface function (torso.surface) for the collider: the yoke is where
# hair rests, so it is sampled densely (about 0.5-1 cm apart); the wall more coarsely.
YOKE_ROWS = 40
WALL_ROWS = 16
# A part's sample this deep inside another part is hidden (not on the envelope hair rests on).
HIDDEN_TOLERANCE_CM = 0.05
PUSH_ROUNDS = 48
# A trim's face whose normal reaches into the head within this distance (the hood roll's and the
# collar's inner faces around the neck) is no surface hair rests on: dropped, so a strand in the
# gap is never pushed towards the neck by it.
CREVICE_CM = 2.0
CURVE_ROUNDS = 12
RELAX_ROUNDS = 4
RELAX_REACH_CM = 3.0
CURVE_STEP_CM = 0.5


def torso_drape_rows() -> np.ndarray:
    yoke = np.linspace(0.0, 1.0, YOKE_ROWS + 1)
    wall = 1.0 + np.linspace(0.0, 1.0, WALL_ROWS + 1)[1:] ** 1.5
    return np.concatenate([yoke, wall])


def _mesh_samples(points: np.ndarray, faces: np.ndarray, t: np.ndarray):
    """(sample points, outward normals, torso parameter) of a mesh: its vertices and its triangle
    centroids (as HeadCollider samples the head). Faces are counter-clockwise from outside."""
    p = np.asarray(points, np.float64)
    f = np.asarray(faces, np.int64)
    v0, v1, v2 = p[f[:, 0]], p[f[:, 1]], p[f[:, 2]]
    fn = np.cross(v1 - v0, v2 - v0)
    vn = np.zeros_like(p)
    for k in range(3):
        np.add.at(vn, f[:, k], fn)
    used = np.unique(f)
    pts = np.concatenate([p[used], (v0 + v1 + v2) / 3.0])
    nrm = np.concatenate([vn[used], fn])
    tt = np.asarray(t, np.float64)
    tt = np.concatenate([tt[used], tt[f].mean(axis=1)])
    ok = np.linalg.norm(nrm, axis=1) > 1e-9  # collapsed rows and triangles carry no direction
    return pts[ok], _normalize(nrm[ok]), tt[ok]


def body_meshes(body) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """The surfaces hair rests on, in model space: (name, points (M, 3), torso parameter t (M,),
    faces (F, 3) counter-clockwise from outside). "torso" is the torso's surface above the
    garment's neckline (all of it without a garment), "garment" the garment's offset surface,
    then one closed mesh per trim."""
    frame = body.frame
    n = len(frame.p0)
    rows = torso_drape_rows()
    t = np.broadcast_to(rows, (n, len(rows))).copy()
    if body.garment is not None:  # the torso only where the garment leaves it bare (plus one row)
        t0 = neckline_t(frame, body.garment)
        t = np.minimum(rows[None, :], t0[:, None])  # rows past a column's neckline collapse onto it
        keep = int(np.searchsorted(rows, float(t0.max())) + 1)
        t = t[:, :keep]
    pts = surface(frame, t)
    out = [("torso", pts.reshape(-1, 3), t.ravel(), grid_faces(n, t.shape[1]))]
    if body.garment_points is not None:
        out.append(("garment", body.garment_points, body.garment_t, body.garment_faces))
    out += [(tr.name, tr.points, tr.t, tr.faces) for tr in body.trims]
    return out


class _Cloud:
    """Nearest-sample signed distance to one surface (vertices and centroids with normals), minus
    a per-sample offset (the air gap)."""

    def __init__(self, points, normals, offset):
        from scipy.spatial import cKDTree

        self.points, self.normals, self.offset = points, normals, offset
        self.tree = cKDTree(points)

    def clearance(self, q):
        _, i = self.tree.query(q, workers=-1)  # exact nearest: the same answer on any core count
        n = self.normals[i]
        return np.einsum("ij,ij->i", q - self.points[i], n) - self.offset[i], n


def _signed_volume(points: np.ndarray, faces: np.ndarray) -> float:
    """A closed mesh's volume, > 0 when its faces are counter-clockwise from outside."""
    p = np.asarray(points, np.float64)
    v0, v1, v2 = (p[np.asarray(faces, np.int64)[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6.0)


class BodyCollider(HeadCollider):
    """The head's collider with the body added. Its surface is the outer envelope of head + torso +
    garment (one surface, continuous at the neck's cut) and the closed trims: every part's samples
    that lie inside another part (a trim's underside in the garment, the neck inside a collar, the
    yoke under the hood roll) are dropped, and the rest form one nearest-sample cloud (a point in
    the crease between a trim and the garment then sees one surface, not two pushing it back and
    forth). Body samples stand off by CLEARANCE_CM x the pose blend weight of their torso
    parameter (see the module docstring). clearance and push_out are the head collider's."""

    def __init__(self, head: HeadCollider, body, clearance_cm: float = CLEARANCE_CM, meshes=None, pivot=None):
        from scipy.spatial import cKDTree

        self.vertex_normals = head.vertex_normals
        meshes = body_meshes(body) if meshes is None else meshes
        pivot = body.frame.pivot if pivot is None else pivot
        axis = np.array([pivot[0], 0.0, pivot[2]])
        sheet_p, sheet_n, sheet_o = [head.points], [head.normals], [np.zeros(len(head.points))]
        parts = []
        for name, p, t, f in meshes:
            sp, sn, st = _mesh_samples(p, f, t)
            off = clearance_cm * blend_weight(st)
            if name in ("torso", "garment"):  # open tubes around the vertical axis: away from it
                radial = sp - axis
                radial[:, 1] = 0.0
                sn = sn if np.sum(np.einsum("ij,ij->i", radial, sn)) >= 0 else -sn
                sheet_p.append(sp), sheet_n.append(sn), sheet_o.append(off)
            else:  # a closed trim: outward by its signed volume
                sn = sn if _signed_volume(p, f) >= 0 else -sn
                if len(head.points):  # not the faces looking into the neck across a narrow gap
                    d, _ = head.clearance(sp + CREVICE_CM * sn)
                    sp, sn, off = sp[d > 0], sn[d > 0], off[d > 0]
                parts.append(_Cloud(sp, sn, off))
        parts.insert(0, _Cloud(np.concatenate(sheet_p), np.concatenate(sheet_n), np.concatenate(sheet_o)))
        keep_p, keep_n, keep_o = [], [], []
        for a, part in enumerate(parts):
            visible = np.ones(len(part.points), bool)
            for b, other in enumerate(parts):
                if a != b and len(part.points):
                    d, _ = other.clearance(part.points)
                    visible &= d + other.offset[other.tree.query(part.points, workers=-1)[1]] > -HIDDEN_TOLERANCE_CM
            keep_p.append(part.points[visible]), keep_n.append(part.normals[visible]), keep_o.append(part.offset[visible])
            if a == 0:
                self._visible0 = visible
        self.points, self.normals = np.concatenate(keep_p), np.concatenate(keep_n)
        self.offset = np.concatenate(keep_o)
        # The head's own samples come first (the first part's leading len(head.points)): hair on the head
        # is the groom's business; curves are pushed off the body only (push_curves_out).
        self.on_body = np.ones(len(self.points), bool)
        self.on_body[:len(keep_p[0])] = np.arange(len(parts[0].points))[self._visible0] >= len(head.points)
        self.tree = cKDTree(self.points)

    def nearest(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(signed clearance, normal, sample index) of points q."""
        q = np.asarray(q, np.float64)
        _, i = self.tree.query(q, workers=-1)  # exact nearest: the same answer on any core count
        n = self.normals[i]
        return np.einsum("ij,ij->i", q - self.points[i], n) - self.offset[i], n, i

    def clearance(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d, n, _ = self.nearest(q)
        return d, n

    def push_out(self, q: np.ndarray, gap: np.ndarray) -> np.ndarray:
        """HeadCollider.push_out, over-relaxed: in a crease (a trim on the garment, the hood roll
        against the neck) the nearest sample swaps between two faces whose normals disagree, and a
        plain push zig-zags between them; pushing a growing share further gets the point out."""
        q = np.array(q, np.float64)
        idx = np.arange(len(q))
        for it in range(PUSH_ROUNDS):
            d, n = self.clearance(q[idx])
            bad = d < gap[idx] + 0.5 * PUSH_MARGIN_CM
            if not bad.any():
                break
            idx, d, n = idx[bad], d[bad], n[bad]
            q[idx] += ((gap[idx] - d) * (1.0 + 0.25 * it) + PUSH_MARGIN_CM * (1 + it))[:, None] * n
        return q


def relax(points: np.ndarray, col: BodyCollider, gap: np.ndarray, rounds: int = RELAX_ROUNDS) -> np.ndarray:
    """(N, K, 3) strands near the body smoothed along their length and pushed back out, a few
    rounds: a strand pushed out of the hood roll or the shoulder point by point gets hooks where
    neighbouring points went out along different normals. Strands that never come within
    RELAX_REACH_CM of the body are returned as they are; the repeated root never moves."""
    pts = np.array(points, np.float64)
    n, k = pts.shape[:2]
    if n == 0 or k < 5:
        return pts
    d, _, i = col.nearest(pts[:, 2:].reshape(-1, 3))
    near = ((d < RELAX_REACH_CM) & col.on_body[i]).reshape(n, -1).any(axis=1)
    idx = np.nonzero(near)[0]
    if not len(idx):
        return pts
    sub = pts[idx]
    g = np.asarray(gap, np.float64)[idx]
    for _ in range(rounds):
        mid = sub[:, 2:-1]
        sub[:, 2:-1] = mid + 0.5 * (0.5 * (sub[:, 1:-2] + sub[:, 3:]) - mid)
        tail = sub[:, 2:].reshape(-1, 3)
        sub[:, 2:] = col.push_out(tail, g[:, 2:].reshape(-1)).reshape(sub[:, 2:].shape)
    pts[idx] = sub
    return pts


def push_curves_out(points: np.ndarray, col: BodyCollider, samples_per_segment: int = 3,
                    rounds: int = CURVE_ROUNDS) -> np.ndarray:
    """(N, K, 3) control points whose B-splines clear the body, not only their control points: a
    cubic B-spline cuts the corners of its control polygon, so a strand over a convex part (the
    hood roll, a shoulder) dipped into it by up to a few cm with every control point outside.
    Each round evaluates the curves densely, and every control point under curve samples inside
    the body moves by the basis-weighted mean of the pushes they need (at most CURVE_STEP_CM);
    the repeated root (points 0 and 1) never moves."""
    from .groom import _bspline_basis

    pts = np.array(points, np.float64)
    n, k = pts.shape[:2]
    if n == 0 or k < 4:
        return pts
    basis = _bspline_basis(k, np.linspace(0.0, 1.0, samples_per_segment * (k - 3) + 1))  # (M, K)
    d, _, i = col.nearest(pts[:, 2:].reshape(-1, 3))  # strands that never come near the body are left
    active = np.nonzero(((d < RELAX_REACH_CM) & col.on_body[i]).reshape(n, -1).any(axis=1))[0]
    for _ in range(rounds):
        if not len(active):
            break
        curve = np.einsum("mk,nkc->nmc", basis, pts[active])
        d, nrm, i = col.nearest(curve.reshape(-1, 3))
        need = (d < 0.5 * PUSH_MARGIN_CM) & col.on_body[i]
        if not need.any():
            break
        push = np.where(need, PUSH_MARGIN_CM - d, 0.0)[:, None] * nrm
        push = push.reshape(len(active), -1, 3)
        # Per control point: the basis-weighted mean of the pushes the samples it carries need
        # (a mean, not the largest, so neighbouring points move alike and no hook forms).
        needing = need.reshape(len(active), -1).astype(np.float64)
        den = np.einsum("mk,am->ak", basis, needing)
        delta = np.einsum("mk,amc->akc", basis, push) / np.maximum(den, 1e-12)[..., None]
        delta[:, :2] = 0.0
        # At most CURVE_STEP_CM a round: a sample in a narrow gap (between the hood roll and the
        # neck) may see normals that disagree, and an unbounded push would fling the point away.
        size = np.linalg.norm(delta, axis=-1, keepdims=True)
        pts[active] += delta * np.minimum(1.0, CURVE_STEP_CM / np.maximum(size, 1e-12))
        active = active[need.reshape(len(active), -1).any(axis=1)]
    return pts


def settle(groom, collider: HeadCollider):
    """The groom with every control point after the repeated root pushed out of the collider (a
    groom edited after the drape, e.g. tucked under a hat, may have points back in the body)."""
    import dataclasses

    pts = np.asarray(groom.points, np.float64)
    if pts.shape[1] < 3 or not len(pts):
        return groom
    tail = pts[:, 2:].reshape(-1, 3)
    d, _ = collider.clearance(tail)
    if d.min() >= 0:
        return groom
    pts[:, 2:] = collider.push_out(tail, np.zeros(len(tail))).reshape(pts[:, 2:].shape)
    return dataclasses.replace(groom, points=pts.astype(np.float32))


def posed_body_collider(body, spec, clearance_cm: float = 0.0) -> BodyCollider:
    """The body (torso + garment + trims, no head) posed for a sample, in world space, with no air
    gap by default: what "inside the body" means for a rendered sample."""

    def pose(p, t):
        return pose_body(p, t, body.frame.pivot, spec.head_euler_deg, spec.head_rotation, spec.head_translation,
                         body.params.torso_share).astype(np.float64)

    meshes = [(name, pose(p, t), t, f) for name, p, t, f in body_meshes(body)]
    pivot = np.asarray(spec.head_rotation, np.float64) @ body.frame.pivot + np.asarray(spec.head_translation)
    return BodyCollider(_NoHead(), body, clearance_cm, meshes=meshes, pivot=pivot)


class _NoHead:
    """An empty head collider: the posed body alone."""

    points = np.zeros((0, 3))
    normals = np.zeros((0, 3))
    vertex_normals = np.zeros((0, 3))


def posed_penetration(world_points: np.ndarray, body, spec) -> np.ndarray:
    """(M,) signed clearance of world-space hair points from the sample's posed body (< 0: inside
    the torso, the garment or a trim)."""
    col = posed_body_collider(body, spec)
    return col.clearance(np.asarray(world_points, np.float64).reshape(-1, 3))[0]
