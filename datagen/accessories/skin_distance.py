"""Signed distance to a skin mesh and paths kept clear of it: what accessories that rest on the
head (earrings, a mask's ear loops, glasses temples) use to touch the skin without entering it."""

from __future__ import annotations

import numpy as np


def _segment_closest(p, a, b):
    ab = b - a
    t = np.clip(np.einsum("...j,...j->...", p - a, ab) / np.maximum(np.einsum("...j,...j->...", ab, ab), 1e-18), 0, 1)
    return a + t[..., None] * ab


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest points of (..., 3) `p` on triangles (a, b, c) of the same shape: the projection
    onto the plane where it falls inside, else the nearest of the three edges' closest points."""
    n = np.cross(b - a, c - a)
    nn = np.maximum(np.einsum("...j,...j->...", n, n), 1e-18)
    q = p - (np.einsum("...j,...j->...", p - a, n) / nn)[..., None] * n
    w_a = np.einsum("...j,...j->...", np.cross(c - b, q - b), n) / nn
    w_b = np.einsum("...j,...j->...", np.cross(a - c, q - c), n) / nn
    inside = (w_a >= 0) & (w_b >= 0) & (w_a + w_b <= 1)
    edges = np.stack([_segment_closest(p, a, b), _segment_closest(p, b, c), _segment_closest(p, c, a)], axis=-2)
    d = np.linalg.norm(edges - p[..., None, :], axis=-1)
    e = np.take_along_axis(edges, np.argmin(d, axis=-1)[..., None, None], axis=-2)[..., 0, :]
    return np.where(inside[..., None], q, e)


class SkinDistance:
    """Signed distance of points to the nearest skin triangle (positive on the outer side), over
    the K_NEAR triangles whose centroids are nearest: exact where the skin is locally smooth."""

    K_NEAR = 12

    def __init__(self, points: np.ndarray, triangles: np.ndarray):
        from scipy.spatial import cKDTree

        p = np.asarray(points, np.float64)
        self.a, self.b, self.c = p[triangles[:, 0]], p[triangles[:, 1]], p[triangles[:, 2]]
        n = np.cross(self.b - self.a, self.c - self.a)
        self.n = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
        self.tree = cKDTree((self.a + self.b + self.c) / 3.0)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, np.float64)
        _, j = self.tree.query(q, k=self.K_NEAR)
        cp = _closest_on_triangles(np.repeat(q[:, None, :], self.K_NEAR, 1), self.a[j], self.b[j], self.c[j])
        d = np.linalg.norm(cp - q[:, None, :], axis=-1)
        k = np.argmin(d, axis=1)
        rows = np.arange(len(q))
        side = np.sign(np.einsum("ij,ij->i", q - cp[rows, k], self.n[j[rows, k]]))
        return np.where(side == 0, 1.0, side) * d[rows, k]



def clear_of_skin(paths: np.ndarray, dist, clearance: float, smooth_passes: int = 5, pushes: int = 6) -> np.ndarray:
    """The paths (L, P, 3) with every point but each one's first (where the path is held: a
    mask's corner, a glasses hinge) at least `clearance` outside the skin (`dist`: a
    SkinDistance): pushed along the signed distance's gradient (central differences; one distance
    query per pass for all paths and offsets), with a light smoothing after each of the first
    `smooth_passes` pushes so each line stays smooth, not a zigzag; at most 2 * `pushes` passes."""
    p = paths.copy()
    h = 0.02
    offsets = np.concatenate([np.zeros((1, 3)), h * np.eye(3), -h * np.eye(3)])  # (7, 3)
    for k in range(2 * pushes):
        q = (p.reshape(1, -1, 3) + offsets[:, None, :]).reshape(-1, 3)
        d = dist(q).reshape(7, *p.shape[:2])
        short = np.maximum(clearance - d[0], 0.0)
        short[:, 0] = 0.0
        if k >= pushes and not short.any():
            break
        grad = np.stack([(d[1 + j] - d[4 + j]) / (2 * h) for j in range(3)], axis=-1)
        grad /= np.maximum(np.linalg.norm(grad, axis=-1, keepdims=True), 1e-9)
        p = p + grad * (short + 1e-3 * (short > 0))[..., None]
        if k < smooth_passes:  # smooth while shaping, then only push (the last passes keep the gap)
            p[:, 1:-1] = 0.5 * p[:, 1:-1] + 0.25 * (p[:, :-2] + p[:, 2:])
    return p
