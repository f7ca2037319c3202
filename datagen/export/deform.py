"""Δ3DMM, the analytic deformation RigNeRF adds to every sample point (reference implementation).

RigNeRF (Athar et al. 2022) maps a point x of frame i towards its canonical space with

    Δ3DMM(x) = (M_can(x̂) − M_i(x̂)) · w(d(x)),    w(d) = exp(−d / falloff)

where x̂ is the point of the frame's posed mesh M_i closest to x, d(x) = |x − x̂|, and M_can is
the same mesh in the canonical space (the subject's own neutral expression at head pose R = I,
t = 0). The paper divides by exp(DistToMesh(x)) in its scene units: falloff = 1 scene unit.
Here x̂ is the exact closest point on the triangles (not the nearest vertex), and the canonical
point at x̂ uses x̂'s barycentric coordinates, so on the posed surface x + Δ3DMM(x) is the
canonical point of the same surface point, exactly (w(0) = 1).

    field = Delta3DMM(posed, canonical, triangles, falloff=0.01)   # vertices in metres
    delta, dist = field(points)                                      # (N, 3), (N,)

Plain numpy + scipy; works on any arrays, so a user can sample the field anywhere in the volume.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def closest_points_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray):
    """Closest point of triangle (a, b, c) to p, row-wise: (N, 3) points and (N, 3) barycentrics.

    The region tests of Ericson, Real-Time Collision Detection §5.1.5, vectorised."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    n = len(p)
    bary = np.zeros((n, 3))
    done = np.zeros(n, bool)

    def assign(mask, w0, w1, w2):
        m = mask & ~done
        bary[m, 0], bary[m, 1], bary[m, 2] = w0[m], w1[m], w2[m]
        done[m] = True

    one, zero = np.ones(n), np.zeros(n)
    with np.errstate(divide="ignore", invalid="ignore"):
        assign((d1 <= 0) & (d2 <= 0), one, zero, zero)  # vertex a
        assign((d3 >= 0) & (d4 <= d3), zero, one, zero)  # vertex b
        t = d1 / (d1 - d3)
        assign((vc <= 0) & (d1 >= 0) & (d3 <= 0), 1 - t, t, zero)  # edge ab
        assign((d6 >= 0) & (d5 <= d6), zero, zero, one)  # vertex c
        t = d2 / (d2 - d6)
        assign((vb <= 0) & (d2 >= 0) & (d6 <= 0), 1 - t, zero, t)  # edge ac
        t = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        assign((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), zero, 1 - t, t)  # edge bc
        denom = va + vb + vc
        v, w = vb / denom, vc / denom
        assign(np.ones(n, bool), 1 - v - w, v, w)  # inside the face
    bary = np.nan_to_num(bary)  # degenerate (zero-area) triangles: the first vertex
    bad = ~np.isfinite(bary).all(axis=1) | (np.abs(bary.sum(axis=1) - 1) > 1e-6)
    bary[bad] = (1.0, 0.0, 0.0)
    q = bary[:, :1] * a + bary[:, 1:2] * b + bary[:, 2:] * c
    return q, bary


class Delta3DMM:
    """The Δ3DMM field of one frame: posed and canonical vertices (V, 3) of one topology."""

    def __init__(self, posed: np.ndarray, canonical: np.ndarray, triangles: np.ndarray,
                 falloff: float = 0.01, candidates: int = 24):
        self.posed = np.asarray(posed, np.float64)
        self.canonical = np.asarray(canonical, np.float64)
        if self.posed.shape != self.canonical.shape:
            raise ValueError(f"posed {self.posed.shape} and canonical {self.canonical.shape} differ")
        self.triangles = np.asarray(triangles, np.int64)
        self.falloff = float(falloff)
        self.k = int(candidates)
        # Candidate triangles of a query: those around its k nearest vertices. The closest point
        # lies on a triangle touching one of them unless triangles are far larger than their
        # neighbours' spacing (not the case on the ICT head).
        used = np.unique(self.triangles)
        self._verts = used
        self._tree = cKDTree(self.posed[used])
        order = np.argsort(self.triangles.ravel(), kind="stable")
        tri_of = order // 3
        counts = np.bincount(self.triangles.ravel(), minlength=len(self.posed))
        self._start = np.concatenate([[0], np.cumsum(counts)])
        self._tri_of = tri_of

    def closest(self, x: np.ndarray):
        """Closest posed-surface point of each query: (points, triangle index, barycentrics, distance)."""
        x = np.asarray(x, np.float64).reshape(-1, 3)
        k = min(self.k, len(self._verts))
        _, nn = self._tree.query(x, k=k)
        nn = self._verts[np.asarray(nn).reshape(len(x), k)]
        best_d = np.full(len(x), np.inf)
        best_q = np.zeros((len(x), 3))
        best_b = np.zeros((len(x), 3))
        best_t = np.zeros(len(x), np.int64)
        # Pairs (query, candidate triangle), deduplicated per query.
        qi, tris = [], []
        for j in range(k):
            v = nn[:, j]
            s, e = self._start[v], self._start[v + 1]
            lens = e - s
            rep = np.repeat(np.arange(len(x)), lens)
            offs = np.arange(lens.sum()) - np.repeat(np.cumsum(lens) - lens, lens)
            qi.append(rep)
            tris.append(self._tri_of[np.repeat(s, lens) + offs])
        qi, tris = np.concatenate(qi), np.concatenate(tris)
        pair = np.unique(qi * (len(self.triangles) + 1) + tris)
        qi, tris = pair // (len(self.triangles) + 1), pair % (len(self.triangles) + 1)
        T = self.triangles[tris]
        q, b = closest_points_on_triangles(x[qi], self.posed[T[:, 0]], self.posed[T[:, 1]], self.posed[T[:, 2]])
        d = np.linalg.norm(x[qi] - q, axis=1)
        # Per query, the minimum over its pairs (ties: the first pair, a fixed order).
        order = np.lexsort((d, qi))
        first = np.ones(len(order), bool)
        first[1:] = qi[order][1:] != qi[order][:-1]
        sel = order[first]
        best_d[qi[sel]] = d[sel]
        best_q[qi[sel]] = q[sel]
        best_b[qi[sel]] = b[sel]
        best_t[qi[sel]] = tris[sel]
        return best_q, best_t, best_b, best_d

    def canonical_of(self, triangles: np.ndarray, bary: np.ndarray) -> np.ndarray:
        T = self.triangles[np.asarray(triangles, np.int64)]
        return np.einsum("nk,nkd->nd", np.asarray(bary, np.float64), self.canonical[T])

    def __call__(self, x: np.ndarray):
        """(N, 3) points -> Δ3DMM (N, 3) and the distance to the posed mesh (N,)."""
        q, t, b, d = self.closest(x)
        delta = (self.canonical_of(t, b) - q) * np.exp(-d / self.falloff)[:, None]
        return delta, d
