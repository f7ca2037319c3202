"""Earrings (studs, hoops), a pair on the ear lobes of the identity's neutral head, rigid with the head.

The lobe: on the ICT topology the ear is the part of the face/neck skin that stands out from the
side of the head (|x| within EAR_DEPTH_CM of the ear's outermost point, between the jaw and the
temple, z in EAR_Z); the lobe's bottom is the ear's lowest vertex, the piercing the outer-facing
(|n_x| > 0.5) vertices LOBE_BAND_CM above it: the vertex nearest their mean is the anchor, their
mean normal the lobe's outward normal N (the lobe faces outward and a little forward).

Kinds (EARRING_KINDS): `stud`, a sphere flattened along N, sitting on the lobe's outer face,
GAP_CM off the skin: after placing, it is pushed out along N until every vertex is GAP_CM outside
the nearest skin triangle (SkinDistance), so it touches the lobe and never enters it. `hoop`, a
torus of 0.6-1.5 cm radius through the lobe, as a pierced hoop is worn: its wire passes through
the lobe's mid-plane at the piercing (half the lobe's thickness behind the anchor, measured along
-N by the skin distance) along N, so the ring hangs in the plane of N and the lobe's downward
tangent (seen face-on from the front, edge-on from the side). Where a vertical ring would enter
the neck or jaw below the lobe, it swings out about the lobe's forward axis through the piercing
(SWING_STEP_DEG steps, up to MAX_SWING_DEG) until the wire is GAP_CM outside the skin everywhere
but in one stretch of at most MAX_THROUGH_ARC_CM through the piercing (the lobe): it rests
against the neck as a heavy hoop does. Only the wire inside the lobe is inside the skin. Both
ears alike.

One vertex grid (N_U x N_V, wrapped both ways) for both kinds, so the scene's slot never changes:
the stud's pole rows collapse to the poles (their triangles are degenerate and never hit).
Material: `roughconductor` gold (Au) or silver (Ag), a seeded roughness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .skin_distance import SkinDistance

N_U, N_V = 32, 10  # around the ring (stud: longitudes), around the tube (stud: pole to pole)
EAR_DEPTH_CM = 2.2
EAR_Y, EAR_Z = (-3.0, 4.0), (-3.5, 2.0)
LOBE_BAND_CM = (0.25, 0.75)
GAP_CM = 0.02
STUD_FLATTEN = 0.7
METALS = ("Au", "Ag")
LOBE_HALF_THICKNESS_CM = 0.2  # the piercing's depth when the lobe's back face is not found within MAX_LOBE_CM
MAX_LOBE_CM = 1.2
MAX_THROUGH_ARC_CM = 1.6  # the wire's one stretch inside the skin, through the (thick ICT) lobe
CHECK_POINTS = 96  # centre-line samples of the clearance check
SWING_STEP_DEG, MAX_SWING_DEG = 5.0, 75.0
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


def piercing(lobe: Lobe, dist: "SkinDistance") -> np.ndarray:
    """The piercing on the lobe's mid-plane: half-way from the anchor (outer face) to where a
    march along -N leaves the lobe's back face; LOBE_HALF_THICKNESS_CM deep where it does not
    within MAX_LOBE_CM (a lobe joined to the cheek)."""
    s = np.linspace(0.02, MAX_LOBE_CM, 60)
    d = dist(lobe.anchor[None, :] - s[:, None] * lobe.normal[None, :])
    out = np.flatnonzero(d > 0)
    depth = 0.5 * float(s[out[0]]) if len(out) and out[0] > 0 else LOBE_HALF_THICKNESS_CM
    return lobe.anchor - depth * lobe.normal


def _hoop(params: EarringParams, lobe: Lobe, top: np.ndarray, swing_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(points, normals) of a hoop whose wire passes through `top` along the lobe's normal, its
    plane swung out by `swing_deg` about the lobe's forward axis."""
    a = np.radians(swing_deg)
    fwd = np.cross(lobe.down, lobe.normal)
    down = np.cos(a) * lobe.down + np.sin(a) * lobe.normal  # the bottom swings outward
    through = np.cos(a) * lobe.normal - np.sin(a) * lobe.down
    r_ring, r_wire = params.hoop_radius_cm, params.wire_radius_cm
    centre = top + down * r_ring
    u = np.linspace(0.0, 2 * np.pi, N_U, endpoint=False)[:, None]  # u = 0 at the piercing
    v = np.linspace(0.0, 2 * np.pi, N_V, endpoint=False)[None, :]
    radial = (-np.cos(u))[..., None] * down + np.sin(u)[..., None] * through  # (N_U, 1, 3)
    tube = np.cos(v)[..., None] * radial + np.sin(v)[..., None] * fwd
    pts = centre + r_ring * radial + r_wire * tube
    return pts.reshape(-1, 3), np.broadcast_to(tube, pts.shape).reshape(-1, 3)


def _through_lobe_shortfall(params: EarringParams, lobe: Lobe, top: np.ndarray, swing_deg: float,
                            dist: "SkinDistance") -> float:
    """How far (cm) the hoop's wire enters the skin anywhere but in the lobe it pierces: its
    centre line (CHECK_POINTS samples from the piercing round the ring) may run inside the skin
    only in one stretch through the piercing of at most MAX_THROUGH_ARC_CM; everywhere else the
    wire's surface must stay GAP_CM outside. 0 when it does."""
    a = np.radians(swing_deg)
    down = np.cos(a) * lobe.down + np.sin(a) * lobe.normal
    through = np.cos(a) * lobe.normal - np.sin(a) * lobe.down
    r = params.hoop_radius_cm
    u = np.linspace(0.0, 2 * np.pi, CHECK_POINTS, endpoint=False)[:, None]
    line = top + down * r + r * ((-np.cos(u)) * down + np.sin(u) * through)
    short = GAP_CM - (dist(line) - params.wire_radius_cm)  # > 0: the wire is too close or inside
    inside = short > 0
    fwd = int(np.argmin(inside)) if not inside.all() else CHECK_POINTS  # the stretch from the piercing on
    back = int(np.argmin(inside[::-1])) if not inside.all() else CHECK_POINTS
    run = np.zeros(CHECK_POINTS, bool)
    run[:fwd] = True
    if back:
        run[CHECK_POINTS - back:] = True
    arc = run.sum() * 2 * np.pi * r / CHECK_POINTS
    rest = float(short[~run].max()) if (~run).any() else 0.0
    return max(rest, 0.0) + max(arc - MAX_THROUGH_ARC_CM, 0.0)


def _fit_hoop(params: EarringParams, lobe: Lobe, dist: "SkinDistance") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points, normals, piercing) of a hoop through the lobe, swung out as little as lets it
    clear the skin away from the lobe; the least-bad swing when none does."""
    top = piercing(lobe, dist)
    swings = np.arange(0.0, MAX_SWING_DEG + 1e-9, SWING_STEP_DEG)
    worst = []
    for swing in swings:
        worst.append(_through_lobe_shortfall(params, lobe, top, float(swing), dist))
        if worst[-1] <= 0.0:
            break
    p, nr = _hoop(params, lobe, top, float(swings[int(np.argmin(worst))]))
    return p, nr, top


def _one(params: EarringParams, lobe: Lobe) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points, normals) of a stud's grid and its attachment point, before the push-out."""
    nrm, down = lobe.normal, lobe.down
    fwd = np.cross(down, nrm)
    u = np.linspace(0.0, 2 * np.pi, N_U, endpoint=False)[:, None]
    r = params.stud_radius_cm
    centre = lobe.anchor + nrm * (STUD_FLATTEN * r + GAP_CM)
    th = np.linspace(0.0, np.pi, N_V)[None, :]  # pole (outward) to pole (on the lobe)
    e = np.sin(th)[..., None] * (np.cos(u)[..., None] * fwd + np.sin(u)[..., None] * down) + np.cos(th)[..., None] * nrm
    pts = centre + r * (e - (1 - STUD_FLATTEN) * np.cos(th)[..., None] * nrm)  # an ellipsoid, flat along N
    nr = e + ((1 / STUD_FLATTEN) - 1) * np.cos(th)[..., None] * nrm  # the ellipsoid's normal direction
    nr /= np.linalg.norm(nr, axis=-1, keepdims=True)
    return pts.reshape(-1, 3), nr.reshape(-1, 3), centre - nrm * STUD_FLATTEN * r


def fit_earrings(params: EarringParams, points: np.ndarray, normals: np.ndarray, triangles: np.ndarray) -> Earrings:
    """The pair on one head (head frame; `triangles` the skin's): studs pushed clear of the skin
    along each lobe's normal until every vertex is at least GAP_CM outside the nearest skin
    triangle, hoops through the lobe (see the module docstring)."""
    lobes = find_lobes(points, normals, np.unique(triangles))
    dist = SkinDistance(points, triangles)
    pts, nrs, att = [], [], []
    for lobe in lobes:
        if params.kind == "hoop":
            p, nr, a = _fit_hoop(params, lobe, dist)
            pts.append(p)
            nrs.append(nr)
            att.append(a)
            continue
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
