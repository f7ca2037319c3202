"""Earrings (studs, hoops), a pair on the ear lobes of the identity's neutral head, rigid with the head.

The lobe: on the ICT topology the ear is the part of the face/neck skin that stands out from the
side of the head (|x| within EAR_DEPTH_CM of the ear's outermost point, between the jaw and the
temple, z in EAR_Z); the lobe's bottom is the ear's lowest vertex, the piercing the outer-facing
(|n_x| > 0.5) vertices LOBE_BAND_CM above it: the vertex nearest their mean is the anchor, their
mean normal the lobe's outward normal N (the lobe faces outward and a little forward).

Kinds (EARRING_KINDS): `stud`, a sphere flattened along N, sitting on the lobe's outer face;
`hoop`, a torus of 0.6-1.5 cm radius in the lobe's plane (spanned by the lobe's downward and
forward tangents), its top at the piercing, in front of the lobe's outer face. Both lie GAP_CM
off the skin: after placing, each is pushed out along N until every vertex is GAP_CM outside the
nearest skin triangle (SkinDistance), so it touches the lobe and never enters it. Both ears alike.

One vertex grid (N_U x N_V, wrapped both ways) for both kinds, so the scene's slot never changes:
the stud's pole rows collapse to the poles (their triangles are degenerate and never hit).
Material: `roughconductor` gold (Au) or silver (Ag), a seeded roughness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_U, N_V = 32, 10  # around the ring (stud: longitudes), around the tube (stud: pole to pole)
EAR_DEPTH_CM = 2.2
EAR_Y, EAR_Z = (-3.0, 4.0), (-3.5, 2.0)
LOBE_BAND_CM = (0.25, 0.75)
GAP_CM = 0.02
STUD_FLATTEN = 0.7
METALS = ("Au", "Ag")
# (eta, k) per RGB channel: Mitsuba's tabulated Au / Ag as its RGB variants give them
# (`roughconductor` with `material`; tests/test_earrings.py keeps them equal).
METAL_ETA_K = {"Au": ((0.143036, 0.375307, 1.44205), (3.983, 2.38556, 1.60336)),
               "Ag": ((0.155276, 0.116728, 0.138388), (4.82835, 3.12222, 2.1469))}


def metal_f0(metal: str) -> tuple:
    """Normal-incidence Fresnel reflectance of the metal per channel: its albedo in the ground
    truth and its colour in the USD (a conductor has no diffuse albedo)."""
    eta, k = (np.asarray(x, np.float64) for x in METAL_ETA_K[metal])
    return tuple(float(x) for x in ((eta - 1) ** 2 + k ** 2) / ((eta + 1) ** 2 + k ** 2))


@dataclass(frozen=True)
class EarringParams:
    kind: str  # EARRING_KINDS
    metal: str  # METALS
    roughness: float  # roughconductor alpha
    stud_radius_cm: float
    hoop_radius_cm: float
    wire_radius_cm: float

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Lobe:
    anchor: np.ndarray  # (3,) the piercing on the lobe's outer face (head frame)
    normal: np.ndarray  # (3,) outward
    down: np.ndarray  # (3,) the lobe's downward tangent


@dataclass(frozen=True)
class Earrings:
    params: EarringParams
    points: np.ndarray  # (2 * N_U * N_V, 3) float32, head frame (right ear then left)
    normals: np.ndarray  # (2 * N_U * N_V, 3) float32
    faces: np.ndarray  # (F, 3) uint32
    attach: np.ndarray  # (2, 3) where each earring meets its lobe (head frame)
    lobes: tuple  # (Lobe, Lobe)


def sizes() -> tuple[int, int]:
    return 2 * N_U * N_V, 2 * 2 * N_U * N_V


def grid_faces() -> np.ndarray:
    """Faces of the two (N_U x N_V) grids, wrapped both ways, outward for both kinds."""
    u, v = np.meshgrid(np.arange(N_U), np.arange(N_V), indexing="ij")
    a = u * N_V + v
    b = u * N_V + (v + 1) % N_V
    c = ((u + 1) % N_U) * N_V + v
    d = ((u + 1) % N_U) * N_V + (v + 1) % N_V
    one = np.concatenate([np.stack([a.ravel(), b.ravel(), c.ravel()], 1), np.stack([b.ravel(), d.ravel(), c.ravel()], 1)])
    return np.concatenate([one, one + N_U * N_V]).astype(np.uint32)


def find_lobes(points: np.ndarray, normals: np.ndarray, skin: np.ndarray) -> tuple[Lobe, Lobe]:
    """The two lobes (x > 0 side first) on one head, `skin` the face/neck vertex ids."""
    p, n = np.asarray(points, np.float64)[skin], np.asarray(normals, np.float64)[skin]
    out = []
    for side in (1.0, -1.0):
        band = (p[:, 1] > EAR_Y[0]) & (p[:, 1] < EAR_Y[1]) & (p[:, 2] > EAR_Z[0]) & (p[:, 2] < EAR_Z[1]) \
            & (side * p[:, 0] > 0)
        xmax = float((side * p[band, 0]).max())
        ear = band & (side * p[:, 0] > xmax - EAR_DEPTH_CM)
        y_b = float(p[ear, 1].min())
        face = ear & (p[:, 1] > y_b + LOBE_BAND_CM[0]) & (p[:, 1] < y_b + LOBE_BAND_CM[1]) & (side * n[:, 0] > 0.5)
        mean = p[face].mean(axis=0)
        anchor = p[face][int(np.argmin(np.linalg.norm(p[face] - mean, axis=1)))]
        nrm = n[face].mean(axis=0)
        nrm /= np.linalg.norm(nrm)
        down = np.array([0.0, -1.0, 0.0]) - nrm * (-nrm[1])
        down /= np.linalg.norm(down)
        out.append(Lobe(anchor=anchor, normal=nrm, down=down))
    return out[0], out[1]


def _one(params: EarringParams, lobe: Lobe) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points, normals) of one earring's grid and its attachment point, before the push-out."""
    nrm, down = lobe.normal, lobe.down
    fwd = np.cross(down, nrm)
    u = np.linspace(0.0, 2 * np.pi, N_U, endpoint=False)[:, None]
    if params.kind == "hoop":
        r_ring, r_wire = params.hoop_radius_cm, params.wire_radius_cm
        top = lobe.anchor + nrm * (r_wire + GAP_CM)
        centre = top + down * r_ring
        v = np.linspace(0.0, 2 * np.pi, N_V, endpoint=False)[None, :]
        radial = np.cos(u)[..., None] * fwd + (-np.sin(u))[..., None] * down  # (N_U, 1, 3); u = pi/2 at the top
        tube = np.cos(v)[..., None] * radial + np.sin(v)[..., None] * nrm
        pts = centre + r_ring * radial + r_wire * tube
        return pts.reshape(-1, 3), np.broadcast_to(tube, pts.shape).reshape(-1, 3), top - nrm * r_wire
    r = params.stud_radius_cm
    centre = lobe.anchor + nrm * (STUD_FLATTEN * r + GAP_CM)
    th = np.linspace(0.0, np.pi, N_V)[None, :]  # pole (outward) to pole (on the lobe)
    e = np.sin(th)[..., None] * (np.cos(u)[..., None] * fwd + np.sin(u)[..., None] * down) + np.cos(th)[..., None] * nrm
    pts = centre + r * (e - (1 - STUD_FLATTEN) * np.cos(th)[..., None] * nrm)  # an ellipsoid, flat along N
    nr = e + ((1 / STUD_FLATTEN) - 1) * np.cos(th)[..., None] * nrm  # the ellipsoid's normal direction
    nr /= np.linalg.norm(nr, axis=-1, keepdims=True)
    return pts.reshape(-1, 3), nr.reshape(-1, 3), centre - nrm * STUD_FLATTEN * r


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


def fit_earrings(params: EarringParams, points: np.ndarray, normals: np.ndarray, triangles: np.ndarray) -> Earrings:
    """The pair on one head (head frame; `triangles` the skin's), pushed clear of the skin along
    each lobe's normal until every vertex is at least GAP_CM outside the nearest skin triangle."""
    lobes = find_lobes(points, normals, np.unique(triangles))
    dist = SkinDistance(points, triangles)
    pts, nrs, att = [], [], []
    for lobe in lobes:
        p, nr, a = _one(params, lobe)
        for _ in range(8):  # the nearest triangle changes as the earring moves: a few steps
            short = GAP_CM - dist(p)
            if float(short.max()) <= 1e-4:
                break
            step = lobe.normal * (float(short.max()) + 1e-3)
            p, a = p + step, a + step
        pts.append(p)
        nrs.append(nr)
        att.append(a)
    return Earrings(params=params, points=np.vstack(pts).astype(np.float32), normals=np.vstack(nrs).astype(np.float32),
                    faces=grid_faces(), attach=np.array(att), lobes=lobes)


def sample_earrings(rng: np.random.Generator, probability: float, kinds: list) -> EarringParams | None:
    """Whether the identity wears earrings, their kind, metal and sizes (draws in a fixed order)."""
    wears = rng.uniform() < probability
    kind = kinds[int(rng.integers(len(kinds)))]
    metal = METALS[int(rng.integers(len(METALS)))]
    p = EarringParams(kind=kind, metal=metal, roughness=float(rng.uniform(0.05, 0.2)),
                      stud_radius_cm=float(rng.uniform(0.18, 0.3)), hoop_radius_cm=float(rng.uniform(0.6, 1.5)),
                      wire_radius_cm=float(rng.uniform(0.05, 0.09)))
    return p if wears else None
