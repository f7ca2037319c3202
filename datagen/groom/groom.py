"""A procedural scalp groom per identity: a pure function of (job seed, identity index).

    make_groom(hair_section, job_seed, identity_index, identity_mesh, topology, neutral) -> Groom
    pose_groom(groom, rotation, translation) -> (N, K, 3) world control points

Every draw comes from `sampling.stage_rng(job_seed, STAGE_HAIR, identity_index)`, in a fixed
order, so a groom is the same bytes on any worker. Pure numpy (+ scipy's KD-tree): no renderer.

Model space (cm, +Y up, the face looks along +Z). The steps:

1. Scalp. Candidates are the skin triangles (`face` and `head_neck`: ICT's face part reaches up
   the forehead to the hairline, head_neck covers the cranium and neck). Which of them grow hair
   is decided on the generic neutral mesh, so the region is the same vertices for every identity:
   a hairline height as a function of the azimuth around the head (front, temples, sideburns,
   above the ears, nape; `HAIRLINE_ANCHORS`), a soft ramp above it, the ears cut out, and the
   identity's baldness pattern (receding temples, thinning crown, bald with a horseshoe fringe).
2. Roots. The strand count of a full head (hair.strands) scaled by the pattern's share of the
   scalp, sampled by area x density on the identity's own mesh.
3. Guides (the first `hair.guides` roots) are walked from the root: off the scalp along the normal
   and the comb direction (away from a side parting, backwards at the front), bending under
   gravity, pushed out of the head at every step.
4. Children (every root) blend the 3 nearest guides' shapes on their own side of the parting,
   clump towards their nearest guide towards the tip, then get curls (helix) or waves (planar
   sine), frizz and a per-strand lift. Their radius is the level of detail (lod_radius_cm).
   With hair.tuck_behind_ears, points that would lie over an ear move back behind it
   (tuck_behind_ears).
5. Every control point is pushed out of the head: `head_clearance` >= 0 for all of them (the
   signed distance along the normal of the nearest head sample point: vertices and triangle
   centroids of the skin parts of the identity's neutral mesh). With hair.drape_on_body the
   collider of steps 3-5 is the head and the identity's torso, garment and trims (drape.py):
   long hair rests on the shoulders and falls over them.
6. Level of detail (hair.lod, per job: the job's nominal pixel footprint): where the strands stay
   narrower than hair.lod_width_px (the width floor's real-head cap binds), a prefix of a fixed
   per-identity order is kept, each strand widened so the summed width stays (lod_strand_count);
   where even the job's longest strand has segments under hair.lod_segment_px, strands are
   refitted with fewer control points (lod_points, refit_matrix). A groom the LOD keeps whole
   is the same bytes as without it.

Strands are cubic B-splines with K control points; the root is repeated (the curve starts a
sixth of the first, short segment off the root, never below it). Control points are spaced
more densely near the root (s_k ~ (k / (K - 2)) ** SPACING_POWER) where strands bend over the head.
The groom is rigid in the head's frame: a sample poses it with the head's rotation and
translation (expressions do not move it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..facemodel import PART_ID, pose_points
from ..sampling import STAGE_HAIR, stage_rng
from . import families

SCALP_PARTS = ("face", "head_neck")
# Segmentation id of scalp hair: the first part kind beyond the face model's (registry).
HAIR_PART_ID = 64
# Hairline on the generic neutral mesh: (|azimuth| deg around HAIRLINE_CENTRE, 0 = front) -> height (cm).
HAIRLINE_CENTRE = np.array([0.0, 5.0, 0.5])
HAIRLINE_ANCHORS = ((0.0, 11.3), (25.0, 11.0), (45.0, 10.0), (60.0, 8.0), (72.0, 5.0), (80.0, 5.6), (95.0, 6.4),
                    (115.0, 5.0), (130.0, 1.5), (155.0, -1.5), (180.0, -2.5))
HAIRLINE_RAMP_CM = 0.8
# The ears on the generic neutral mesh (grow no hair): |x| beyond the skull, below the ear's top.
EAR_MIN_ABS_X, EAR_MAX_Y, EAR_Z = 8.05, 5.5, (-3.5, 2.0)
CROWN_POINT = np.array([0.0, 13.2, -4.5])
SPACING_POWER = 1.6
TIP_TAPER = 0.6  # the radius falls to (1 - TIP_TAPER) of the root's at the tip
CURL_MIN_POINTS_PER_TURN = 3.5  # a curl is never tighter than the control points can carry
# Level of detail (hair.min_width_px): a groom has 10-20k strands where a scalp has ~100k-150k
# hairs of 50-100 um diameter (Robbins, "Chemical and Physical Behavior of Human Hair", ch. 1), so
# at the drawn radius the hair hanging at the sides covers a third of what real hair covers and the
# background shows between strands, as light streaks through dark hair. Strands are widened to
# hair.min_width_px at the job's pixel footprint, capped at the width that gives the groom the
# summed width of REAL_HAIR_COUNT hairs of REAL_HAIR_RADIUS_CM (one strand stands for several hairs).
REAL_HAIR_COUNT = 100_000
REAL_HAIR_RADIUS_CM = 0.0035
PUSH_ITERATIONS = 32
# Tucking behind the ears (tuck_behind_ears): hair passes TUCK_CLEARANCE_CM behind the ear's back
# edge; the displacement ramps in over TUCK_RAMP_CM above the ear's top, and holds only within
# TUCK_REACH_CM outside the ear's outer edge (hair further out does not touch the ear).
TUCK_CLEARANCE_CM = 0.4
EAR_HEIGHT_CM = 7.0  # an ear is ~6 cm tall: ear vertices further below its top are the neck's
TUCK_RAMP_CM = 2.5
# For strands that hang past the ear (their lowest point TUCK_HANG_CM or more below its top), the
# tuck holds fully this far above the ear's top before it ramps out: such hair crossing the helix's
# upper back edge at the top's height still cut it into a point (quickstart samples 4-7, stop 29).
# Shorter hair above the ear keeps the ramp from the top (it never covers the ear's side, and a
# buzz cut pulled back there would bend off the scalp).
TUCK_ABOVE_TOP_CM = 1.0
TUCK_HANG_CM = 2.0
TUCK_REACH_CM = 4.0
PUSH_MARGIN_CM = 2e-4  # pushed points clear the gap by 2 um, so float32 storage keeps them outside


@dataclass(frozen=True)
class Groom:
    """One identity's hair in model space: N strands of K B-spline control points."""

    identity_index: int
    points: np.ndarray  # (N, K, 3) float32 cm, model space
    radius: np.ndarray  # (N, K) float32 cm
    eumelanin: float
    pheomelanin: float
    n_guides: int
    params: dict = field(default_factory=dict)  # JSON-ready draws (style, length, pattern, colour, ...)
    # Face-bound strands (datagen.groom.facial): {part: FaceStrands}, deforming with the face.
    face: dict = field(default_factory=dict)

    @property
    def n_strands(self) -> int:
        return len(self.points)

    def to_bytes(self) -> bytes:
        return self.points.tobytes() + self.radius.tobytes() + np.float64([self.eumelanin, self.pheomelanin]).tobytes()


def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


def _smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _choice(rng, names: list):
    return names[int(rng.integers(len(names)))]


def _length_range(section, style: str) -> tuple[float, float]:
    st = families.STYLES[style]
    return max(st["length_cm"][0], section.length_cm[0]), min(st["length_cm"][1], section.length_cm[1])


def draw_params(section, rng: np.random.Generator, sex_axis: float | None = None, coupling: float = 0.0,
                refine_u: float = 0.5, ageing: dict | None = None) -> dict:
    """The identity's groom parameters, drawn in a fixed order (JSON-ready).

    With coupling (datagen.sex_coupling) the style, the length within it and the baldness
    pattern lean with the identity's structure axis: the same draws read through tilted weights.
    The style's draw is an integer (uniform over section.styles); refine_u (a uniform of its own
    stream, sampling.STAGE_SEX_COUPLING) places it inside its cell, u = (k + refine_u) / n, so the
    tilted inverse CDF reads one continuous uniform whose untilted reading is k. ageing (the
    identity's datagen.ageing record) greys the drawn colour with the age (datagen.ageing.aged_colour)."""
    from ..sex_coupling import LENGTH_MASCULINITY, PATTERN_MASCULINITY, SCALP_STYLE_MASCULINITY, pick, shift, warp_uniform

    a = shift(coupling, sex_axis)
    styles = list(section.styles)
    k = int(rng.integers(len(styles)))
    drawn = styles[k]
    style = pick(dict.fromkeys(styles, 1.0), (k + refine_u) / len(styles), a, SCALP_STYLE_MASCULINITY) if a else drawn
    texture = _choice(rng, list(section.textures))
    tx = families.TEXTURES[texture]
    st = families.STYLES[style]
    lo, hi = _length_range(section, style)
    dlo, dhi = _length_range(section, drawn)
    # The length's draw is made when the *drawn* style has a range, so the later draws never
    # shift with the tilt; the coupled style reads it (warped towards its short end when masculine).
    v = float(rng.uniform(dlo, dhi)) if dhi > dlo else None
    if v is None or not hi > lo:
        length = float(lo)
    elif a:
        length = float(lo + (hi - lo) * warp_uniform((v - dlo) / (dhi - dlo), a, LENGTH_MASCULINITY))
    else:
        length = v
    pattern = pick(section.pattern_probabilities, rng.uniform(), a, PATTERN_MASCULINITY)
    colour = pick(section.colour_probabilities, rng.uniform())
    if ageing:
        from ..ageing import aged_colour

        colour = aged_colour(colour, section.colour_probabilities, ageing)
    c = families.COLOURS[colour]
    u = rng.uniform(size=16)  # one block of draws, whatever the choices above

    def lerp(r, x):
        return float(r[0] + (r[1] - r[0]) * x)

    return {
        "style": style, "texture": texture, "length_cm": length, "pattern": pattern, "colour": colour,
        "eumelanin": lerp(c["eumelanin"], u[0]), "pheomelanin": lerp(c["pheomelanin"], u[1]),
        "hairline_offset_cm": lerp((-0.8, 0.8), u[2]),
        "receding_cm": lerp((1.5, 4.0), u[3]) if pattern == "receding" else 0.0,
        "crown_radius_cm": lerp((3.0, 5.5), u[4]) if pattern == "crown_thinning" else 0.0,
        "crown_density": lerp((0.03, 0.3), u[5]),
        "fringe_top_cm": lerp((7.0, 9.0), u[6]) if pattern == "bald" else None,
        "parting_x_cm": 0.0 if u[7] < 0.3 else lerp((-3.5, 3.5), u[8]),
        "curl_radius_cm": lerp(tx["radius_cm"], u[9]), "curl_pitch_cm": lerp(tx["pitch_cm"], u[10]),
        "frizz_cm": lerp(tx["frizz_cm"], u[11]), "clumping": lerp((0.1, 0.6), u[12]),
        "gravity": st["gravity"] * lerp((0.7, 1.3), u[13]), "lift": st["lift"],
        "volume_cm": lerp(st["volume_cm"], u[14]), "radius_cm": lerp(section.radius_cm, u[15]),
        "strands_full": int(rng.integers(section.strands[0], section.strands[1] + 1)),
    }


class Scalp:
    """The skin triangles that may grow hair, and the hairline geometry on the generic mesh."""

    def __init__(self, topology, neutral: np.ndarray):
        mask = np.isin(topology.tri_part, [PART_ID[p] for p in SCALP_PARTS])
        self.triangles = topology.triangles[mask].astype(np.int64)
        self.vertices = np.unique(self.triangles)
        g = np.asarray(neutral, np.float64)
        d = g - HAIRLINE_CENTRE
        self.azimuth_deg = np.abs(np.degrees(np.arctan2(d[:, 0], d[:, 2])))
        self.height = g[:, 1]
        self.ear = ((np.abs(g[:, 0]) > EAR_MIN_ABS_X) & (g[:, 1] < EAR_MAX_Y)
                    & (g[:, 2] > EAR_Z[0]) & (g[:, 2] < EAR_Z[1]))
        self.crown_dist = np.linalg.norm(g - CROWN_POINT, axis=1)
        self.generic = g

    def density(self, p: dict | None) -> np.ndarray:
        """(V,) hair density in [0, 1] per vertex (0 off the scalp); p = None: a full head."""
        a = np.array([x for x, _ in HAIRLINE_ANCHORS])
        h = np.array([y for _, y in HAIRLINE_ANCHORS])
        if p is not None:
            h = h + p["hairline_offset_cm"] * (a < 70)  # the front hairline moves, the nape does not
            # Receding: the temples go back most, the front centre less.
            h = h + p["receding_cm"] * np.interp(a, [0, 20, 40, 60, 75], [0.35, 0.8, 1.0, 0.6, 0.0])
        line = np.interp(self.azimuth_deg, a, h)
        d = _smoothstep(line, line + HAIRLINE_RAMP_CM, self.height)
        if p is not None and p["crown_radius_cm"] > 0:
            thin = np.exp(-0.5 * (self.crown_dist / (0.5 * p["crown_radius_cm"])) ** 2)
            d = d * (1.0 - (1.0 - p["crown_density"]) * thin)
        if p is not None and p["fringe_top_cm"] is not None:
            d = d * (1.0 - _smoothstep(p["fringe_top_cm"], p["fringe_top_cm"] + 1.0, self.height))
        d[self.ear] = 0.0
        out = np.zeros_like(d)
        out[self.vertices] = d[self.vertices]
        return out


class HeadCollider:
    """Signed distance to the head along the normal of the nearest sample point (vertices and
    triangle centroids of the skin parts): what "outside the head" means for a control point."""

    def __init__(self, mesh: np.ndarray, triangles: np.ndarray):
        from scipy.spatial import cKDTree

        p = np.asarray(mesh, np.float64)
        v0, v1, v2 = p[triangles[:, 0]], p[triangles[:, 1]], p[triangles[:, 2]]
        fn = np.cross(v1 - v0, v2 - v0)
        vn = np.zeros_like(p)
        for k in range(3):
            np.add.at(vn, triangles[:, k], fn)
        verts = np.unique(triangles)
        self.points = np.concatenate([p[verts], (v0 + v1 + v2) / 3.0])
        self.normals = _normalize(np.concatenate([vn[verts], fn]))
        self.vertex_normals = _normalize(vn)
        self.tree = cKDTree(self.points)

    def clearance(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(signed distance (M,), normal (M, 3)) of points q (M, 3)."""
        _, i = self.tree.query(q)
        n = self.normals[i]
        return np.einsum("ij,ij->i", q - self.points[i], n), n

    def push_out(self, q: np.ndarray, gap: np.ndarray) -> np.ndarray:
        """Move points whose clearance is below `gap` out along the nearest normal."""
        q = np.array(q, np.float64)
        idx = np.arange(len(q))
        for it in range(PUSH_ITERATIONS):
            d, n = self.clearance(q[idx])
            bad = d < gap[idx] + 0.5 * PUSH_MARGIN_CM  # clear by a margin float32 storage keeps
            if not bad.any():
                break
            idx, d, n = idx[bad], d[bad], n[bad]
            # A point between two sample points of different normals (a concave spot) can
            # swap its nearest one: each round pushes a little further, so it settles.
            q[idx] += (gap[idx] - d + PUSH_MARGIN_CM * (1 + it))[:, None] * n
        return q


def ear_boxes(mesh: np.ndarray, scalp: "Scalp") -> list[dict]:
    """Per ear (the generic mesh's ear vertices, on this identity's mesh): its side (+1 / -1 in x),
    the |x| where it leaves the skull and its outer |x|, its top, and its front and back z."""
    p = np.asarray(mesh, np.float64)[scalp.ear]
    out = []
    for side in (1.0, -1.0):
        e = p[np.sign(p[:, 0]) == side]
        if len(e) < 8:
            continue
        e = e[e[:, 1] > e[:, 1].max() - EAR_HEIGHT_CM]  # the ear alone (the mask also holds the neck's flare)
        ax = np.abs(e[:, 0])
        out.append({"side": side, "x_in": float(ax.min()), "x_out": float(ax.max()), "y_top": float(e[:, 1].max()),
                    "z_front": float(e[:, 2].max()), "z_back": float(e[:, 2].min())})
    return out


def tuck_behind_ears(pts: np.ndarray, ears: list[dict]) -> np.ndarray:
    """(N, W, 3) strands with the points that would lie over an ear moved back behind it.

    A strand hanging past the ear otherwise hugs the side of the head over the ear (the collider
    keeps it outside the ear, but on it): in front of the camera its edge cuts the helix
    diagonally and the rounded ear top reads as a pointed one. A point beside the ear (|x| between
    the skull and TUCK_REACH_CM beyond the ear) and below its top (on strands that hang past the
    ear, below TUCK_ABOVE_TOP_CM over it), ramping in over TUCK_RAMP_CM above that, is moved back
    in z to TUCK_CLEARANCE_CM behind the ear's back edge, if it is in front of that. The root
    (index 0) never moves; a smooth weight keeps the strand smooth, and the caller's push-out keeps
    every point outside the head."""
    q = np.array(pts, np.float64)
    for ear in ears:
        x, y, z = q[..., 0] * ear["side"], q[..., 1], q[..., 2]
        wx = (_smoothstep(ear["x_in"] - 1.0, ear["x_in"] - 0.3, x)
              * (1.0 - _smoothstep(ear["x_out"] + 0.5 * TUCK_REACH_CM, ear["x_out"] + TUCK_REACH_CM, x)))
        hangs = y.min(axis=1, keepdims=True) < ear["y_top"] - TUCK_HANG_CM
        top = ear["y_top"] + np.where(hangs, TUCK_ABOVE_TOP_CM, 0.0)
        wy = 1.0 - _smoothstep(top, top + TUCK_RAMP_CM, y)
        dz = np.minimum(0.0, ear["z_back"] - TUCK_CLEARANCE_CM - z)
        w = wx * wy
        w[:, 0] = 0.0
        q[..., 2] = z + w * dz
    return q


def head_clearance(groom_points: np.ndarray, identity_mesh: np.ndarray, topology) -> np.ndarray:
    """(N, K) signed clearance of model-space control points from the identity's head."""
    col = HeadCollider(identity_mesh, _skin_triangles(topology))
    d, _ = col.clearance(np.asarray(groom_points, np.float64).reshape(-1, 3))
    return d.reshape(groom_points.shape[:-1])


def _skin_triangles(topology) -> np.ndarray:
    return topology.triangles[np.isin(topology.tri_part, [PART_ID[p] for p in SCALP_PARTS])].astype(np.int64)


def pixel_footprint_cm(camera) -> float:
    """cm per pixel at the subject for a camera section's mid-range distance and field of view
    (horizontal, or from the focal length on a 36 mm wide sensor)."""
    import math

    d = 0.5 * (camera.distance_cm[0] + camera.distance_cm[1])
    if camera.focal_length_mm:
        f = 0.5 * (camera.focal_length_mm[0] + camera.focal_length_mm[1])
        half = math.atan(18.0 / f)
    else:
        half = math.radians(0.25 * (camera.fov_deg[0] + camera.fov_deg[1]))
    return 2.0 * d * math.tan(half) / float(camera.resolution[0])


def lod_radius_cm(radius_cm: float, strands_full: int, min_width_px: float, footprint_cm: float) -> float:
    """The strand radius the groom renders with (see REAL_HAIR_COUNT): the drawn radius, raised to
    half of min_width_px pixels, but never beyond a real head's summed width over strands_full."""
    if min_width_px <= 0 or footprint_cm <= 0:
        return float(radius_cm)
    cap = REAL_HAIR_COUNT * REAL_HAIR_RADIUS_CM / max(int(strands_full), 1)
    return float(max(radius_cm, min(0.5 * min_width_px * footprint_cm, cap)))


def lod_strand_count(n: int, radius_cm: float, footprint_cm: float, width_px: float) -> tuple[int, float]:
    """(strands traced, their radius) for n strands of radius_cm (after min_width_px and its cap) at
    the job's footprint: strands narrower than width_px pixels are thinned to n * (their width /
    width_px) strands of width_px each, so the summed width (the hair's coverage: for strands
    placed at random, 1 - exp(-summed width per area)) stays. Wide enough: all n, as drawn."""
    if n <= 0 or footprint_cm <= 0 or width_px <= 0:
        return n, float(radius_cm)
    keep = 2.0 * radius_cm / (width_px * footprint_cm)
    if keep >= 1.0 - 1e-6:
        return n, float(radius_cm)
    kept = max(1, int(np.ceil(n * keep)))
    return kept, float(radius_cm * n / kept)


def lod_slots(section, footprint_cm: float) -> int:
    """Strand slots a job's scene needs: the most strands any identity traces after the
    strand-count LOD (n * r is largest at the upper strand count and radius; see lod_radius_cm)."""
    full = int(section.strands[1])
    if not getattr(section, "lod", False) or footprint_cm <= 0:
        return full
    r = lod_radius_cm(section.radius_cm[1], full, section.min_width_px, footprint_cm)
    kept, _ = lod_strand_count(full, r, footprint_cm, section.lod_width_px)
    return min(full, kept + 1)  # + 1: the ceil of a smaller n * r never exceeds it; float slack


def longest_strand_cm(section) -> float:
    """The longest strand a job can grow: its length range within the longest allowed style."""
    return float(min(section.length_cm[1], max(families.STYLES[s]["length_cm"][1] for s in section.styles)))


def _max_step(length: float, k: int) -> float:
    s = _arc_lengths(length, k - 1)  # the walked points (the root is repeated once)
    return float(np.diff(s).max())


def lod_points(section, footprint_cm: float) -> int:
    """Control points per strand for a job (the scene's k): points_per_strand, or fewer where even
    the job's longest strand has segments under lod_segment_px pixels (curls lengthen the control
    polygon: its steps are scaled by the steepest helix the textures allow), down to the fewest
    whose longest segment stays within lod_segment_px pixels (6 at least)."""
    k = int(section.points_per_strand)
    seg = float(getattr(section, "lod_segment_px", 0.0)) * footprint_cm
    if not getattr(section, "lod", False) or seg <= 0:
        return k
    curl = max(np.hypot(1.0, 2 * np.pi * families.TEXTURES[t]["radius_cm"][1] / families.TEXTURES[t]["pitch_cm"][0])
               for t in section.textures)
    length = longest_strand_cm(section) * curl
    if _max_step(length, k) > seg:
        return k
    fewer = k
    while fewer > 6 and _max_step(length, fewer - 1) <= seg:
        fewer -= 1
    return fewer


def _bspline_basis(k: int, u: np.ndarray) -> np.ndarray:
    """(M, k) uniform cubic B-spline weights of k control points at curve parameters u in [0, 1]."""
    segs = k - 3
    x = np.clip(u, 0.0, 1.0) * segs
    j = np.minimum(x.astype(np.int64), segs - 1)
    t = x - j
    w = np.stack([(1 - t) ** 3, 3 * t ** 3 - 6 * t ** 2 + 4, -3 * t ** 3 + 3 * t ** 2 + 3 * t + 1, t ** 3], 1) / 6.0
    out = np.zeros((len(u), k))
    for c in range(4):
        out[np.arange(len(u)), j + c] = w[:, c]
    return out


def refit_matrix(k: int, fewer: int, samples_per_segment: int = 8) -> np.ndarray:
    """(fewer, k) matrix T: T @ P are `fewer` control points whose B-spline is the least-squares fit
    of P's B-spline (over a dense set of curve parameters), with the root repeated as in make_groom."""
    u = np.linspace(0.0, 1.0, samples_per_segment * (k - 3) + 1)
    a = _bspline_basis(k, u)
    b = _bspline_basis(fewer, u)
    root = np.zeros((1, k))
    root[0, 0] = 1.0
    rest = np.linalg.pinv(b[:, 2:]) @ (a - (b[:, :2].sum(1, keepdims=True) @ root))
    return np.concatenate([root, root, rest])


def refit_error_cm(points: np.ndarray, fewer_points: np.ndarray, samples_per_segment: int = 8) -> np.ndarray:
    """(N,) largest distance between the two B-splines at matching curve parameters."""
    k, f = points.shape[1], fewer_points.shape[1]
    u = np.linspace(0.0, 1.0, samples_per_segment * (k - 3) + 1)
    a = np.einsum("mk,nkc->nmc", _bspline_basis(k, u), points)
    b = np.einsum("mk,nkc->nmc", _bspline_basis(f, u), fewer_points)
    return np.linalg.norm(a - b, axis=-1).max(axis=1)


def _apply_lod(section, job_seed: int, identity_index: int, pts: np.ndarray, radius_root: float,
               footprint_cm: float, p: dict):
    """(points, root radius) after the strand-count and control-point LOD (params gain what it did;
    nothing when it does nothing, so a groom the LOD keeps whole is the same bytes as without it)."""
    from ..sampling import STAGE_HAIR_LOD

    n, k = pts.shape[:2]
    kept, radius = lod_strand_count(n, radius_root, footprint_cm, section.lod_width_px)
    kept = min(kept, lod_slots(section, footprint_cm))
    if kept < n:
        order = stage_rng(job_seed, STAGE_HAIR_LOD, identity_index).permutation(n)
        pts = pts[np.sort(order[:kept])]  # a prefix of one fixed order: a coarser job keeps a subset
        radius = float(radius_root * n / kept)
        p["lod_strands"] = kept
        p["lod_radius_cm"] = radius
    fewer = lod_points(section, footprint_cm)
    if fewer < k:
        refit = np.einsum("fk,nkc->nfc", refit_matrix(k, fewer), np.asarray(pts, np.float64))
        err = refit_error_cm(pts, refit)
        p["lod_points"] = fewer
        p["lod_refit_max_px"] = float(err.max() / footprint_cm) if len(err) else 0.0
        pts = refit
    return pts, radius


def _sample_roots(rng, scalp: Scalp, mesh: np.ndarray, density: np.ndarray, n: int):
    """n points on the scalp by area x density: (triangle index into scalp.triangles, barycentrics)."""
    tri = scalp.triangles
    p = np.asarray(mesh, np.float64)
    area = 0.5 * np.linalg.norm(np.cross(p[tri[:, 1]] - p[tri[:, 0]], p[tri[:, 2]] - p[tri[:, 0]]), axis=1)
    dmax = density[tri].max(axis=1)
    w = area * dmax
    cdf = np.cumsum(w / w.sum())
    got_t, got_b = [], []
    have = 0
    while have < n:
        m = 2 * (n - have) + 64
        t = np.searchsorted(cdf, rng.uniform(size=m), side="right").clip(0, len(tri) - 1)
        r1, r2 = rng.uniform(size=m), rng.uniform(size=m)
        s = np.sqrt(r1)
        b = np.stack([1 - s, s * (1 - r2), s * r2], axis=1)
        d = np.einsum("ij,ij->i", b, density[tri[t]])
        keep = rng.uniform(size=m) * dmax[t] < d
        got_t.append(t[keep])
        got_b.append(b[keep])
        have += int(keep.sum())
    return np.concatenate(got_t)[:n], np.concatenate(got_b)[:n]


def _arc_lengths(length: float, k: int) -> np.ndarray:
    return length * (np.arange(k) / (k - 1)) ** SPACING_POWER


def _comb(generic_root: np.ndarray, parting_x: float) -> np.ndarray:
    """Comb direction at roots (model space, not yet tangent): away from the parting, down, and
    backwards at the front of the head."""
    x, z = generic_root[:, 0], generic_root[:, 2]
    side = np.where(x >= parting_x, 1.0, -1.0)
    back = 0.5 + 0.7 * np.clip(z / 8.0, 0.0, 1.0)
    return _normalize(np.stack([0.6 * side, np.full_like(x, -0.5), -back], axis=1))


def _walk_guides(col: HeadCollider, roots, normals, comb, p: dict, k: int) -> np.ndarray:
    """(G, k, 3) guide strands walked from the root, pushed out of the head at every step."""
    s = _arc_lengths(p["length_cm"], k)
    down = np.array([0.0, -1.0, 0.0])
    d = _normalize(p["lift"] * normals + (1 - p["lift"]) * comb)
    out = np.zeros((len(roots), k, 3))
    out[:, 0] = roots
    gap_scale = min(p["volume_cm"], 0.5 * p["length_cm"])
    for j in range(1, k):
        step = s[j] - s[j - 1]
        _, n = col.clearance(out[:, j - 1])
        ct = _normalize(comb - np.einsum("ij,ij->i", comb, n)[:, None] * n)
        d = _normalize(d + step * (p["gravity"] * down + 0.1 * ct))
        q = out[:, j - 1] + step * d
        gap = np.full(len(q), gap_scale * 0.5 * _smoothstep(0.0, 1.0, s[j]))
        q = col.push_out(q, gap)
        d = _normalize(q - out[:, j - 1])
        out[:, j] = out[:, j - 1] + step * d
    return out


def make_groom(section, job_seed: int, identity_index: int, identity_mesh: np.ndarray, topology,
               neutral: np.ndarray, scalp: Scalp | None = None, footprint_cm: float = 0.0,
               sex_axis: float | None = None, coupling: float = 0.0, ageing: dict | None = None,
               body=None) -> Groom:
    """The identity's groom (see the module docstring); footprint_cm: the job's pixel footprint
    (pixel_footprint_cm), which sets the strand width's level of detail (0: the drawn radius);
    sex_axis, coupling: the identity's structure axis and identity.sex_coupling (draw_params);
    ageing: the identity's datagen.ageing record (greying, draw_params);
    body: the identity's BodyAssets to drape the hair on (datagen.groom.drape), None: the head alone."""
    rng = stage_rng(job_seed, STAGE_HAIR, identity_index)
    refine = 0.5
    if coupling and sex_axis is not None:
        from ..sampling import STAGE_SEX_COUPLING

        refine = float(stage_rng(job_seed, STAGE_SEX_COUPLING, identity_index).uniform())
    p = draw_params(section, rng, sex_axis, coupling, refine, ageing)
    p["radius_lod_cm"] = lod_radius_cm(p["radius_cm"], p["strands_full"], getattr(section, "min_width_px", 0.0),
                                       footprint_cm)
    k = int(section.points_per_strand)
    scalp = scalp or Scalp(topology, neutral)
    dens = scalp.density(p)
    full = scalp.density(None)
    tri = scalp.triangles
    mesh = np.asarray(identity_mesh, np.float64)
    area = 0.5 * np.linalg.norm(np.cross(mesh[tri[:, 1]] - mesh[tri[:, 0]], mesh[tri[:, 2]] - mesh[tri[:, 0]]), axis=1)
    share = float((area * dens[tri].mean(1)).sum() / (area * full[tri].mean(1)).sum())
    n = int(min(round(p["strands_full"] * share), section.strands[1]))
    p["strands"] = n
    p["scalp_share"] = share
    melanin = (p["eumelanin"], p["pheomelanin"])
    if n == 0:
        k = lod_points(section, footprint_cm) if getattr(section, "lod", False) else k
        return Groom(identity_index, np.zeros((0, k, 3), np.float32), np.zeros((0, k), np.float32),
                     *melanin, 0, p)
    col = HeadCollider(mesh, tri)
    if body is not None:  # hair rests on the shoulders, back and garment (drape.py)
        from .drape import BodyCollider

        col = BodyCollider(col, body)
    t_idx, bary = _sample_roots(rng, scalp, mesh, dens, n)
    corners = tri[t_idx]
    roots = np.einsum("ij,ijk->ik", bary, mesh[corners])
    normals = _normalize(np.einsum("ij,ijk->ik", bary, col.vertex_normals[corners]))
    generic = np.einsum("ij,ijk->ik", bary, scalp.generic[corners])
    comb = _comb(generic, p["parting_x_cm"])

    # Guides, then children blending the 3 nearest guides (strand shape relative to its root).
    g = max(1, min(int(section.guides), n))
    walk = k - 1  # distinct points; the root is repeated once below
    guides = _walk_guides(col, roots[:g], normals[:g], comb[:g], p, walk)
    from scipy.spatial import cKDTree

    # Guides from the child's own side of the parting only: a child at the parting blending guides
    # combed left and right lost its sideways comb and hung straight down across the face.
    nn = min(3, g)
    dist, gi = np.zeros((n, nn)), np.zeros((n, nn), np.int64)
    right = generic[:, 0] >= p["parting_x_cm"]
    for side in (False, True):
        pool = np.nonzero(right[:g] == side)[0]
        if len(pool) < nn:
            pool = np.arange(g)
        kids = np.nonzero(right == side)[0]
        if len(kids):
            d, j = cKDTree(roots[pool]).query(roots[kids], k=nn)
            dist[kids], gi[kids] = d.reshape(-1, nn), pool[j.reshape(-1, nn)]
    w = 1.0 / (dist + 0.05) ** 2
    w /= w.sum(axis=1, keepdims=True)
    shape = guides - guides[:, :1]
    child = roots[:, None, :] + np.einsum("nj,njkc->nkc", w, shape[gi])
    t = (np.arange(walk) / (walk - 1))[None, :, None]
    clump = guides[gi[:, 0]]
    child = child + p["clumping"] * t ** 1.2 * (clump - child)

    # Curls (helix) or waves (planar sine) about the strand, phases shared within a clump.
    s = _arc_lengths(p["length_cm"], walk)
    if p["curl_radius_cm"] > 0:
        steps = np.diff(s, prepend=0.0)
        pitch = np.maximum(p["curl_pitch_cm"], CURL_MIN_POINTS_PER_TURN * steps)
        theta = 2 * np.pi * np.cumsum(steps / pitch)
        phase = rng.uniform(0, 2 * np.pi, size=g)[gi[:, 0]] + rng.normal(0, 0.3, size=n)
        tang = _normalize(np.gradient(child, axis=1))
        b1 = _normalize(np.cross(tang, normals[:, None, :]))
        b2 = np.cross(tang, b1)
        ang = theta[None, :] + phase[:, None]
        amp = (p["curl_radius_cm"] * _smoothstep(0.0, 1.5, s))[None, :, None]
        if p["texture"] == "curly":
            off = np.cos(ang)[..., None] * b1 + np.sin(ang)[..., None] * b2
        else:
            off = np.sin(ang)[..., None] * b1
        child = child + amp * off
    else:
        rng.uniform(size=g), rng.normal(size=n)  # keep later draws independent of the texture
    child = child + p["frizz_cm"] * t ** 2 * rng.normal(size=child.shape)
    child[:, 0] = roots
    if getattr(section, "tuck_behind_ears", False):
        child = tuck_behind_ears(child, ear_boxes(mesh, scalp))

    # Every control point outside the head: the root on it, the rest lifted per strand.
    lift = rng.uniform(0.02, max(0.03, min(p["volume_cm"], 0.5 * p["length_cm"])), size=n)
    gap = lift[:, None] * _smoothstep(0.0, 1.0, s)[None, :]
    pts = col.push_out(child.reshape(-1, 3), gap.reshape(-1)).reshape(n, walk, 3)
    pts = np.concatenate([pts[:, :1], pts], axis=1)  # the repeated root
    if body is not None:  # hooks where neighbouring points left the body along different normals
        from .drape import relax

        pts = relax(pts, col, np.concatenate([gap[:, :1], gap], axis=1))
    r_root = p["radius_lod_cm"]
    if getattr(section, "lod", False):
        pts, r_root = _apply_lod(section, job_seed, identity_index, pts, r_root, footprint_cm, p)
        if pts.shape[1] < k:  # a refit moves points: back outside the head (the roots stay)
            pts[:, 2:] = col.push_out(pts[:, 2:].reshape(-1, 3), np.zeros(pts[:, 2:, 0].size)).reshape(pts[:, 2:].shape)
        n, k = pts.shape[:2]
    if body is not None:  # the rendered curve, not only its control points, off the body
        from .drape import push_curves_out

        pts = push_curves_out(pts, col)
    r = r_root * (1.0 - TIP_TAPER * (np.arange(k) / (k - 1)) ** 3)
    radius = np.broadcast_to(r, (n, k))
    return Groom(identity_index, pts.astype(np.float32), np.ascontiguousarray(radius, np.float32),
                 *melanin, g, p)


def pose_groom(groom: Groom, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(N, K, 3) float32 world control points: p_world = R p + t, as the head mesh is posed."""
    flat = groom.points.reshape(-1, 3)
    return pose_points(flat, rotation, translation).reshape(groom.points.shape)


def hair_colour(eumelanin: float, pheomelanin: float, azimuthal_roughness: float = 0.3) -> np.ndarray:
    """Linear RGB colour a fibre of this melanin reads as (the inverse of Chiang et al. 2016's
    colour -> absorption mapping): the ground-truth `albedo` of hair pixels."""
    sigma = eumelanin * np.array([0.419, 0.697, 1.37]) + pheomelanin * np.array([0.187, 0.4, 1.05])
    b = azimuthal_roughness
    f = 5.969 - 0.215 * b + 2.532 * b**2 - 10.73 * b**3 + 5.574 * b**4 + 0.245 * b**5
    return np.exp(-np.sqrt(sigma) * f).astype(np.float32)
