"""A parametric upper body joined to the ICT neck (no body model is shipped: built from scratch).

Model space is the face model's (cm, +Y up, the face looks along +Z). The torso is a grid of
`len(loop)` columns by rows, one column per vertex of the ICT mesh's neck boundary loop:

  row 0        the loop vertices themselves (the posed head's own points each sample, so the
               torso shares the neck's edge exactly: no crack, no seam in geometry),
  yoke rows    a cubic Bezier per column in its (radial, height) plane, leaving the loop along
               the neck surface's own tangent and arriving vertically at the shoulder/chest edge,
  wall rows    straight down from that edge to BOTTOM_Y_CM (far below any portrait frame).

The edge lies on a superellipse cross-section of half-width shoulder_width / 2 and front/back
half-depths from chest_depth; its height drops from the loop by shoulder_slope over the radial
run, plus neck_length (a longer neck = a lower shoulder line).

A column's surface is a function of one parameter t in [0, 2]: [0, 1] along the Bezier, [1, 2]
down the wall. The garment (garment.py) samples the same function, so it sits exactly on the
torso at any row spacing.

Pose (`pose_body`): the head's rigid transform applies at the loop; the shoulders follow only
`torso_share` of the head's rotation, about the neck's base; the yoke blends between the two
with a smoothstep in t, so the neck bends instead of the whole bust turning rigidly.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from ..core import euler_yxz_deg
from ..facemodel import PART_ID

NECK_PARTS = ("face", "head_neck")
BOTTOM_Y_CM = -75.0  # the torso's open bottom: below every portrait frame
YOKE_ROWS = 16
WALL_ROWS = 8
SUPERELLIPSE_N = 2.6  # cross-section exponent: 2 = ellipse, larger = squarer shoulders


@dataclass(frozen=True)
class BodyParams:
    """One identity's upper body (drawn by body.params.sample_body_params)."""

    shoulder_width_cm: float
    shoulder_slope_deg: float
    chest_depth_cm: float
    neck_length_cm: float
    build: float  # -1 slim .. 1 heavy: widens the wall below the shoulders
    torso_share: float  # fraction of the head's rotation the shoulders follow

    def to_dict(self) -> dict:
        return {k: float(v) for k, v in self.__dict__.items()}


def neck_loop(topology) -> tuple[np.ndarray, np.ndarray]:
    """(loops, adjacency): every boundary loop of the skin parts, each an ordered vertex list,
    and the skin's vertex adjacency."""
    tris = topology.triangles[np.isin(topology.tri_part, [PART_ID[p] for p in NECK_PARTS])]
    edges = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    uniq, count = np.unique(edges, axis=0, return_counts=True)
    boundary = uniq[count == 1]
    adj = defaultdict(list)
    for a, b in boundary:
        adj[int(a)].append(int(b))
        adj[int(b)].append(int(a))
    all_adj = defaultdict(set)
    for a, b in uniq:
        all_adj[int(a)].add(int(b))
        all_adj[int(b)].add(int(a))
    loops, seen = [], set()
    for v in sorted(adj):
        if v in seen:
            continue
        order, prev = [v], None
        while True:
            nxt = [x for x in adj[order[-1]] if x != prev][0]
            if nxt == order[0]:
                break
            prev = order[-1]
            order.append(nxt)
        seen.update(order)
        loops.append(order)
    return loops, all_adj


def neck_loop_size(topology) -> int:
    """Vertices of the neck's cut from the topology alone (the loop whose vertices all belong to
    head_neck and none to the face): the scene sizes the torso from this before any identity."""
    loops, _ = neck_loop(topology)
    face = set(np.unique(topology.triangles[topology.tri_part == PART_ID["face"]]).tolist())
    neck = [lp for lp in loops if not face & set(lp)]
    if len(neck) != 1:
        raise ValueError(f"expected one boundary loop of the neck alone, found {len(neck)}")
    return len(neck[0])


def neck_loop_ids(topology, neutral: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(loop (N,), inner (N, 4)): the neck's boundary loop, ordered front -> +X -> back -> -X,
    starting at the front-most vertex, and for each loop vertex its off-loop neighbours (their
    mean gives the neck's direction there: the tangent the torso leaves along)."""
    loops, adj = neck_loop(topology)
    p = np.asarray(neutral, np.float64)
    loop = min(loops, key=lambda lp: p[lp, 1].mean())  # the neck's cut is the lowest loop
    loop = np.asarray(loop)
    start = int(np.argmax(p[loop, 2] - 0.01 * np.abs(p[loop, 0])))
    loop = np.roll(loop, -start)
    if p[loop[1], 0] < p[loop[0], 0]:  # run towards +X first
        loop = np.concatenate([loop[:1], loop[1:][::-1]])
    on_loop = set(loop.tolist())
    # Up to 4 off-loop neighbours per vertex (padded by repeating): their mean lies up the neck.
    inner = []
    for v in loop:
        cands = sorted(u for u in adj[int(v)] if u not in on_loop)[:4]
        inner.append((cands * 4)[:4])
    return loop.astype(np.int32), np.asarray(inner, np.int32)


@dataclass(frozen=True)
class TorsoFrame:
    """Per-column curve data of one identity's torso (model space)."""

    p0: np.ndarray  # (N, 3) loop points
    p1: np.ndarray  # (N, 3) Bezier control points
    p2: np.ndarray
    p3: np.ndarray  # (N, 3) shoulder/chest edge
    bottom: np.ndarray  # (N, 3) wall bottom
    pivot: np.ndarray  # (3,) base of the neck: the torso's pose pivot


def torso_frame(params: BodyParams, loop_pts: np.ndarray, inner_pts: np.ndarray) -> TorsoFrame:
    """The curve data of every column from the identity's loop and the body parameters."""
    a = np.asarray(loop_pts, np.float64)
    tang = a - np.asarray(inner_pts, np.float64).mean(axis=1)
    # Smooth along the loop and drop the along-loop part: the mesh's diagonals skew each one.
    tang = (np.roll(tang, 1, 0) + 2 * tang + np.roll(tang, -1, 0)) / 4
    along = np.roll(a, -1, 0) - np.roll(a, 1, 0)
    along /= np.linalg.norm(along, axis=1, keepdims=True)
    tang -= np.einsum("ij,ij->i", tang, along)[:, None] * along
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    cx, cz = 0.0, float(0.5 * (a[:, 2].max() + a[:, 2].min()))
    radial = np.stack([a[:, 0] - cx, np.zeros(len(a)), a[:, 2] - cz], axis=1)
    r0 = np.linalg.norm(radial, axis=1)
    e = radial / np.maximum(r0, 1e-6)[:, None]
    half_w = params.shoulder_width_cm / 2.0
    front, back = 0.55 * params.chest_depth_cm, 0.45 * params.chest_depth_cm
    depth = np.where(e[:, 2] > 0, front, back)
    n = SUPERELLIPSE_N
    big_r = (np.abs(e[:, 0] / half_w) ** n + np.abs(e[:, 2] / depth) ** n) ** (-1.0 / n)
    big_r = np.maximum(big_r, r0 + 1.5)  # the edge is always outside the neck
    run = big_r - r0
    drop = run * np.tan(np.radians(params.shoulder_slope_deg)) + 1.5 + params.neck_length_cm
    p3 = np.stack([cx + e[:, 0] * big_r, a[:, 1] - drop, cz + e[:, 2] * big_r], axis=1)
    # Leave along the neck's tangent, but never upwards or inwards (the ICT cut is uneven).
    t_r = np.maximum(np.einsum("ij,ij->i", tang, e), 0.15)
    t_y = np.minimum(tang[:, 1], -0.25)
    t2 = np.stack([t_r, t_y], axis=1)
    t2 /= np.linalg.norm(t2, axis=1, keepdims=True)
    chord = np.hypot(run, drop)
    p1 = a + (e * t2[:, :1] + np.array([0.0, 1.0, 0.0]) * t2[:, 1:]) * (0.45 * chord)[:, None]
    p2 = p3 + np.array([0.0, 1.0, 0.0]) * (0.5 * drop)[:, None]
    # Below the edge the wall widens a little with build (chest and belly) and runs straight down.
    grow = 1.0 + 0.06 * params.build
    bottom = np.stack([cx + e[:, 0] * big_r * grow, np.full(len(a), BOTTOM_Y_CM), cz + e[:, 2] * big_r * grow], axis=1)
    pivot = np.array([cx, float(a[:, 1].mean()), cz])
    return TorsoFrame(p0=a, p1=p1, p2=p2, p3=p3, bottom=bottom, pivot=pivot)


def surface(f: TorsoFrame, t: np.ndarray) -> np.ndarray:
    """(N, K, 3) points of every column at parameters t (N, K) or (K,) in [0, 2]."""
    t = np.broadcast_to(np.asarray(t, np.float64), (len(f.p0),) + np.shape(t)[-1:])
    u = np.clip(t, 0.0, 1.0)[..., None]
    v = np.clip(t - 1.0, 0.0, 1.0)[..., None]
    p0, p1, p2, p3 = (x[:, None, :] for x in (f.p0, f.p1, f.p2, f.p3))
    bez = (1 - u) ** 3 * p0 + 3 * (1 - u) ** 2 * u * p1 + 3 * (1 - u) * u ** 2 * p2 + u ** 3 * p3
    wall = (1 - v) * p3 + v * f.bottom[:, None, :]
    return np.where(t[..., None] <= 1.0, bez, wall)


def torso_rows() -> np.ndarray:
    """Row parameters of the torso grid: dense near the neck, where the curvature is."""
    yoke = np.linspace(0.0, 1.0, YOKE_ROWS + 1) ** 1.3
    wall = 1.0 + np.linspace(0.0, 1.0, WALL_ROWS + 1)[1:] ** 1.5
    return np.concatenate([yoke, wall])


def grid_faces(n_cols: int, n_rows: int, closed: bool = True) -> np.ndarray:
    """(F, 3) triangles of a column-major grid (vertex = col * n_rows + row), wrapping columns."""
    faces = []
    cols = n_cols if closed else n_cols - 1
    for c in range(cols):
        c2 = (c + 1) % n_cols
        for r in range(n_rows - 1):
            a, b = c * n_rows + r, c * n_rows + r + 1
            d, e = c2 * n_rows + r, c2 * n_rows + r + 1
            faces.append((a, b, d))  # counter-clockwise seen from outside
            faces.append((b, e, d))
    return np.asarray(faces, np.uint32)


def blend_weight(t: np.ndarray) -> np.ndarray:
    """0 at the neck (head transform) -> 1 at the shoulder edge (torso transform)."""
    u = np.clip(np.asarray(t, np.float64), 0.0, 1.0)
    return u * u * (3 - 2 * u)


def pose_body(model_pts: np.ndarray, t: np.ndarray, pivot: np.ndarray, head_euler_deg, head_rotation,
              head_translation, torso_share: float) -> np.ndarray:
    """World points of body vertices (model_pts (M, 3), their surface parameters t (M,)): the head's
    transform at t = 0, `torso_share` of its rotation about `pivot` at t >= 1, blended between."""
    p = np.asarray(model_pts, np.float64)
    r_head = np.asarray(head_rotation, np.float64)
    tr = np.asarray(head_translation, np.float64)
    r_body = euler_yxz_deg(*[float(a) * torso_share for a in head_euler_deg])
    c = np.asarray(pivot, np.float64)
    head = np.einsum("vj,ij->vi", p, r_head, optimize=False) + tr
    body = np.einsum("vj,ij->vi", p - c, r_body, optimize=False) + (r_head @ c + tr)
    w = blend_weight(t)[:, None]
    return ((1 - w) * head + w * body).astype(np.float32)
