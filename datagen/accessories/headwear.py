"""Headwear (a knit beanie, a baseball cap) fitted to the identity's neutral head, rigid with the head.

Frame: the head frame of the identity's neutral mesh (cm, +Y up, the face looks along +Z). The
hat is built in spherical coordinates around the cranium's centre C (the mean of the skin above
the brows, lowered to the ear tops): a direction's azimuth is atan2(x, z) (0 = front) and its
elevation is measured from the horizontal plane through C.

Rim. A plane tilted front-to-back, as hats are worn: through the forehead RIM_FRONT_CM above the
brows' mean height and, at the back, RIM_BACK_CM below it (the beanie's back reaches the occiput,
the cap's sits above it). For each of N_U azimuths, the rim point is where that plane meets the
skin (marching from C's horizontal down-and-up, by the head's radius along each direction);
its direction from C is the rim direction d_rim(azimuth).

Crown. Rows of directions from d_rim up to the pole (spherical interpolation, t = 0 at the rim,
1 at the pole), each at the head's radius along it (HeadRadius: the skin seen from C) plus the
hat's ease (the compressed hair and the fabric: drawn per identity). The beanie adds a folded cuff
band (thicker from the rim to CUFF_T, a rounded step at its top) and a little slouch towards the
crown; the cap has six panels (seams pressed in along six azimuths) and a button at the pole.
The rim's lower edge turns in to GAP_CM off the skin (row 0), so the hat closes on the head.

Brim (cap only): a visor from the front rim (azimuths within +-BRIM_HALF_ANGLE_DEG), reaching
forward along each rim point's horizontal outward direction, BRIM_DEPTH_CM at the front,
tapering to the sides as a half-ellipse, tilted down and bent down at its sides; a closed slab
(top, rounded edge, bottom) of BRIM_THICK_CM.

One vertex layout for both kinds (crown grid, brim grid, button grid), so the scene's slot never
changes: the beanie collapses its brim and button onto the crown's pole (their triangles are
degenerate and never hit).

Hair (tuck_hair): the hidden volume is the set of points whose direction from C is above the rim
direction of its azimuth and whose distance from C is below the crown's radius + HAIR_SQUEEZE_CM:
everything of the scalp hair above the rim goes under the hat (compressed by it). Each strand
with control points in that volume keeps only its part after its last hidden control point,
starting where the control polygon crosses out of the volume (bisection), resampled to the
groom's K points (root repeated, as datagen.groom writes strands); its first TUCK_BLEND_CM are
pulled in to the rim's inner band and pushed back out of the head (HeadCollider), so long hair
emerges from under the rim and hangs below it. Strands entirely inside are dropped. Brows,
lashes and beard (Groom.face) are untouched. The trimmed groom replaces the identity's groom,
so what is rendered is what the USD holds.

Material: principled with sheen (knit: rib texture, high roughness; cap: twill, diagonal
texture, panel seams), colours from a seeded palette.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

N_U = 96  # azimuths around the crown
N_ROWS = 26  # crown rows: inner rim, outer rim, cuff/body rows up to the pole
N_BU, N_BV = 33, 12  # brim: across (left to right), around its cross-section (top, edge, bottom)
N_KU, N_KV = 12, 6  # button: longitudes, pole to pole
GAP_CM = 0.08  # the rim's inner edge off the skin
RIM_FRONT_CM = {"beanie": (1.4, 2.2), "cap": (2.0, 2.8)}  # above the brows' mean height
RIM_BACK_CM = {"beanie": (2.8, 3.8), "cap": (1.8, 2.6)}  # below the brows' mean height, at the back
EASE_CM = {"beanie": (0.8, 1.1), "cap": (0.6, 0.85)}  # compressed hair + fabric over the skin
CUFF_T = 0.16  # the beanie's cuff: the first CUFF_T of t (rim to pole)
CUFF_EXTRA_CM = 0.3
SLOUCH_CM = (0.0, 0.6)  # the beanie's extra height at the crown
PANELS = 6
SEAM_DEPTH_CM = 0.06
BRIM_HALF_ANGLE_DEG = 68.0
BRIM_DEPTH_CM = (6.2, 7.4)
BRIM_THICK_CM = 0.25
BRIM_TILT_DEG = (8.0, 16.0)  # down from horizontal
BRIM_BEND_CM = (0.6, 1.4)  # the sides bent down by this much
BUTTON_RADIUS_CM = 0.55
HAIR_SQUEEZE_CM = 6.0
TUCK_BLEND_CM = 3.0
TUCK_INSET_CM = 0.25  # tucked hair passes this far inside the rim's outer surface
TEXTURE_RES = 512
EAR_CLEARANCE_CM = {"beanie": 0.3, "cap": 1.1}  # the rim passes this far above the ears' top
RIM_AZIMUTHS = np.linspace(-np.pi, np.pi, N_U, endpoint=False) + np.pi / N_U
# Linear-RGB palettes (knit yarns, cap cotton twill).
PALETTE = {"beanie": {"black": (0.025, 0.025, 0.028), "charcoal": (0.06, 0.06, 0.065), "navy": (0.02, 0.03, 0.09),
                      "red": (0.32, 0.03, 0.03), "mustard": (0.45, 0.28, 0.04), "forest": (0.03, 0.12, 0.05),
                      "cream": (0.62, 0.57, 0.46), "grey": (0.22, 0.22, 0.22)},
           "cap": {"black": (0.03, 0.03, 0.03), "navy": (0.025, 0.035, 0.10), "red": (0.40, 0.04, 0.04),
                   "white": (0.72, 0.72, 0.70), "khaki": (0.34, 0.27, 0.15), "royal": (0.04, 0.08, 0.32),
                   "olive": (0.12, 0.13, 0.05)}}


@dataclass(frozen=True)
class HeadwearParams:
    kind: str  # HEADWEAR_KINDS
    colour: str  # PALETTE[kind]
    rgb: tuple  # linear
    rim_front_cm: float
    rim_back_cm: float
    ease_cm: float
    slouch_cm: float
    brim_depth_cm: float
    brim_tilt_deg: float
    brim_bend_cm: float

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Headwear:
    params: HeadwearParams
    points: np.ndarray  # (V, 3) float32, head frame
    faces: np.ndarray  # (F, 3) uint32
    uv: np.ndarray  # (V, 2) float32
    texture: np.ndarray  # (TEXTURE_RES, TEXTURE_RES, 3) linear albedo
    centre: np.ndarray  # (3,) C
    rim_dirs: np.ndarray  # (N_U, 3) unit d_rim per azimuth
    crown_radius: np.ndarray  # (N_U, N_T) outer shell radius from C on the t grid
    head_radius: np.ndarray  # (N_U, N_T) skin radius from C on the t grid

    def to_dict(self) -> dict:
        return self.params.to_dict()


T_GRID = np.linspace(0.0, 1.0, N_ROWS - 2)  # t of the outer rows (rows 2..)


def sizes() -> tuple[int, int]:
    nv = N_U * N_ROWS + N_BU * N_BV + N_KU * N_KV
    return nv, len(grid_faces())


def _grid(nu: int, nv: int, wrap_u: bool, wrap_v: bool, first: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(nu if wrap_u else nu - 1), np.arange(nv if wrap_v else nv - 1), indexing="ij")
    a = u * nv + v
    b = u * nv + (v + 1) % nv
    c = ((u + 1) % nu) * nv + v
    d = ((u + 1) % nu) * nv + (v + 1) % nv
    return first + np.concatenate([np.stack([a.ravel(), c.ravel(), b.ravel()], 1),
                                   np.stack([b.ravel(), c.ravel(), d.ravel()], 1)])


def grid_faces() -> np.ndarray:
    """Faces of the crown (wrapped round), brim (wrapped round its cross-section) and button."""
    crown = _grid(N_U, N_ROWS, True, False, 0)
    brim = _grid(N_BU, N_BV, False, True, N_U * N_ROWS)[:, ::-1]  # their grids run the other way round
    button = _grid(N_KU, N_KV, True, False, N_U * N_ROWS + N_BU * N_BV)[:, ::-1]
    return np.concatenate([crown, brim, button]).astype(np.uint32)


def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


class HeadRadius:
    """The skin's distance from C along unit directions: the head seen from inside (a few
    Newton steps on the signed distance of datagen.groom's HeadCollider along the ray)."""

    def __init__(self, mesh: np.ndarray, triangles: np.ndarray, centre: np.ndarray):
        from ..groom.groom import HeadCollider

        self.col = HeadCollider(mesh, triangles)
        self.c = np.asarray(centre, np.float64)

    def __call__(self, dirs: np.ndarray) -> np.ndarray:
        d = np.asarray(dirs, np.float64).reshape(-1, 3)
        r = np.full(len(d), 9.0)
        for _ in range(24):
            dist, n = self.col.clearance(self.c + r[:, None] * d)
            r = np.clip(r - dist / np.maximum(np.einsum("ij,ij->i", n, d), 0.3), 3.0, 20.0)
        return r.reshape(np.shape(dirs)[:-1])


def _azimuth(v: np.ndarray) -> np.ndarray:
    return np.arctan2(v[..., 0], v[..., 2])


def head_centre(mesh: np.ndarray, skin: np.ndarray, brow_y: float) -> np.ndarray:
    """C: the cranium's centre (x, z of the skin above the brows' box centre), at the ear tops' height."""
    p = np.asarray(mesh, np.float64)[skin]
    top = p[p[:, 1] > brow_y]
    lo, hi = top.min(axis=0), top.max(axis=0)
    return np.array([0.5 * (lo[0] + hi[0]), brow_y - 1.5, 0.5 * (lo[2] + hi[2])])


def rim_heights(params: HeadwearParams, brow_y: float, ear_top_y: float) -> np.ndarray:
    """(N_U,) the rim's height per azimuth (RIM_AZIMUTHS): forehead, temples, above the ears, back."""
    f, b = brow_y + params.rim_front_cm, brow_y - params.rim_back_cm
    side = ear_top_y + EAR_CLEARANCE_CM[params.kind]
    anchors = np.array([[0.0, f], [40.0, f - 0.3], [72.0, side], [128.0, side], [180.0, b]])
    a = np.degrees(np.abs(RIM_AZIMUTHS))
    y = np.interp(a, anchors[:, 0], anchors[:, 1])
    k = np.ones(9) / 9.0  # a circular moving average: no kinks at the anchors
    return np.convolve(np.concatenate([y[-4:], y, y[:4]]), k, mode="valid")


def rim_directions(radius: HeadRadius, centre: np.ndarray, heights: np.ndarray) -> np.ndarray:
    """(N_U, 3) d_rim: per azimuth, the direction from C to the skin point at the rim's height."""
    az = RIM_AZIMUTHS
    el = np.linspace(np.radians(-60.0), np.radians(80.0), 281)
    dirs = np.stack([np.cos(el)[None, :] * np.sin(az)[:, None], np.broadcast_to(np.sin(el), (N_U, len(el))),
                     np.cos(el)[None, :] * np.cos(az)[:, None]], -1)
    pts = centre + radius(dirs)[..., None] * dirs
    above = pts[..., 1] - heights[:, None]  # rising with elevation
    k = np.clip(np.argmax(above > 0, axis=1), 1, len(el) - 1)  # first elevation above the rim
    a0, a1 = above[np.arange(N_U), k - 1], above[np.arange(N_U), k]
    f = np.clip(-a0 / np.where(a1 - a0 > 1e-9, a1 - a0, 1.0), 0.0, 1.0)
    e = el[k - 1] + f * (el[k] - el[k - 1])
    return np.stack([np.cos(e) * np.sin(az), np.sin(e), np.cos(e) * np.cos(az)], -1)


def ear_top(mesh: np.ndarray, skin: np.ndarray) -> float:
    """The ears' highest point (datagen.groom's ear box: beyond the skull's |x|, z in EAR_Z)."""
    from ..groom.groom import EAR_MIN_ABS_X, EAR_Z

    p = np.asarray(mesh, np.float64)[skin]
    ear = (np.abs(p[:, 0]) > EAR_MIN_ABS_X) & (p[:, 2] > EAR_Z[0]) & (p[:, 2] < EAR_Z[1]) & (p[:, 1] > 0.0) \
        & (p[:, 1] < 9.0)
    return float(p[ear, 1].max()) if ear.any() else 5.5


def _crown_offsets(params: HeadwearParams, t: np.ndarray, az: np.ndarray) -> np.ndarray:
    """(N_U, len(t)) the shell's height over the skin per azimuth and t."""
    off = np.full((len(az), len(t)), params.ease_cm)
    if params.kind == "beanie":
        cuff = 1.0 / (1.0 + np.exp((t - CUFF_T) / 0.012))  # a rounded step at the cuff's top
        off = off + CUFF_EXTRA_CM * cuff[None, :] + params.slouch_cm * np.clip((t - 0.4) / 0.6, 0, 1)[None, :] ** 2
    else:
        phase = (az[:, None] * PANELS / (2 * np.pi)) % 1.0
        seam = np.exp(-0.5 * ((np.minimum(phase, 1 - phase)) / 0.035) ** 2)
        off = off - SEAM_DEPTH_CM * seam * np.clip(t / 0.1, 0, 1)[None, :] * np.clip((1 - t) / 0.1, 0, 1)[None, :]
        off = off + 0.25 * np.sin(np.pi * np.clip(t, 0, 1))[None, :]  # the crown's panels stand a little off
    return off


def fit_headwear(params: HeadwearParams, texture: np.ndarray, mesh: np.ndarray, triangles: np.ndarray,
                 landmarks68) -> Headwear:
    """The hat on one head (head frame; `triangles` the skin's, landmarks68 the model's vertex ids)."""
    p = np.asarray(mesh, np.float64)
    skin = np.unique(triangles)
    brows = p[np.asarray(landmarks68)[17:27]]
    brow_y = float(brows[:, 1].mean())
    c = head_centre(p, skin, brow_y)
    radius = HeadRadius(p, triangles, c)
    rim = rim_directions(radius, c, rim_heights(params, brow_y, ear_top(p, skin)))
    up = np.array([0.0, 1.0, 0.0])
    az = _azimuth(rim)
    dirs = np.stack([_slerp_one(rim, up, t) for t in T_GRID], axis=1)  # (N_U, N_T, 3)
    r_head = radius(dirs)
    r_out = r_head + _crown_offsets(params, T_GRID, az)
    rows = np.empty((N_U, N_ROWS, 3))
    rows[:, 0] = c + (r_head[:, 0] + GAP_CM)[:, None] * rim
    rows[:, 1] = c + (r_head[:, 0] + 0.55 * (r_out[:, 0] - r_head[:, 0]))[:, None] * rim  # the rounded lower edge
    rows[:, 2:] = c + r_out[..., None] * dirs
    rows[:, 1] -= 0.12 * np.array([0.0, 1.0, 0.0])
    crown_uv = np.stack(np.meshgrid((az + np.pi) / (2 * np.pi), np.concatenate([[0.0, 0.0], T_GRID]) * 0.88,
                                    indexing="ij"), -1)
    pole = rows[0, -1]
    if params.kind == "cap":
        brim, brim_uv = _brim(params, c, rim, r_out[:, 0], az)
        button, button_uv = _button(pole, _normalize(pole - c))
    else:
        brim, brim_uv = np.broadcast_to(pole, (N_BU * N_BV, 3)), np.zeros((N_BU * N_BV, 2))
        button, button_uv = np.broadcast_to(pole, (N_KU * N_KV, 3)), np.zeros((N_KU * N_KV, 2))
    pts = np.concatenate([rows.reshape(-1, 3), brim, button])
    uv = np.concatenate([crown_uv.reshape(-1, 2), brim_uv, button_uv])
    return Headwear(params=params, points=pts.astype(np.float32), faces=grid_faces(), uv=uv.astype(np.float32),
                    texture=texture, centre=c, rim_dirs=rim, crown_radius=r_out, head_radius=r_head)


def _slerp_one(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    cos = np.clip(a @ b, -1.0, 1.0)
    om = np.arccos(cos)[:, None]
    s = np.maximum(np.sin(om), 1e-9)
    return _normalize((np.sin((1 - t) * om) * a + np.sin(t * om) * b[None, :]) / s)


def _brim(params: HeadwearParams, c, rim, r_rim, az) -> tuple[np.ndarray, np.ndarray]:
    """(N_BU * N_BV, 3) the visor slab and its uv, from the front rim forward."""
    half = np.radians(BRIM_HALF_ANGLE_DEG)
    a = np.linspace(-half, half, N_BU)
    # The rim (outer, at the bottom of the crown) at these azimuths, interpolated round the crown.
    order = np.argsort(az)
    base_pts = c + r_rim[:, None] * rim
    base = np.stack([np.interp(a, az[order], base_pts[order, k], period=2 * np.pi) for k in range(3)], -1)
    out = _normalize(np.stack([np.sin(a), np.zeros_like(a), np.cos(a)], -1))
    depth = params.brim_depth_cm * np.sqrt(np.clip(1 - (a / half) ** 2, 0, 1))
    tilt = np.radians(params.brim_tilt_deg)
    v = np.linspace(0.0, 1.0, N_BV // 2)  # along the visor from the rim to its edge
    s = depth[:, None] * v[None, :]
    drop = s * np.tan(tilt) + params.brim_bend_cm * (a / half)[:, None] ** 2 * v[None, :] ** 2
    top = base[:, None, :] + s[..., None] * out[:, None, :] - drop[..., None] * np.array([0.0, 1.0, 0.0])
    th = BRIM_THICK_CM * np.sqrt(np.clip(1 - (a / half) ** 6, 0.05, 1))[:, None]
    # Cross-section: top from the rim outward, then the bottom back in (the edge rounded by the taper).
    taper = np.sqrt(np.clip(1 - v ** 8, 0.0, 1.0))
    bottom = top - (th * taper[None, :])[..., None] * np.array([0.0, 1.0, 0.0])
    top = top + 0.02 * np.array([0.0, 1.0, 0.0])
    loop = np.concatenate([top, bottom[:, ::-1]], axis=1)  # (N_BU, N_BV, 3)
    uvv = np.concatenate([v, v[::-1]])
    uv = np.stack(np.meshgrid((a + half) / (2 * half), 0.9 + 0.1 * uvv, indexing="ij"), -1)
    return loop.reshape(-1, 3), uv.reshape(-1, 2)


def _button(pole: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The cap's button: a flattened dome on the crown's pole."""
    e1 = _normalize(np.cross(up, [1.0, 0.0, 0.0]))
    e2 = np.cross(up, e1)
    u = np.linspace(0.0, 2 * np.pi, N_KU, endpoint=False)[:, None]
    th = np.linspace(0.0, np.pi / 2, N_KV)[None, :]  # top to the rim of the dome
    r = BUTTON_RADIUS_CM
    pts = (pole - 0.05 * up) + r * np.sin(th)[..., None] * (np.cos(u)[..., None] * e1 + np.sin(u)[..., None] * e2) \
        + 0.45 * r * np.cos(th)[..., None] * up
    uv = np.zeros((N_KU * N_KV, 2)) + [0.5, 0.95]
    return pts.reshape(-1, 3), uv


def headwear_texture(params: HeadwearParams, rng: np.random.Generator) -> np.ndarray:
    """(TEXTURE_RES, TEXTURE_RES, 3) linear albedo; u round the crown, v rim (0) to pole (0.88),
    v above 0.9 the brim. Knit: ribs along v (2 x 1 rib, stitch rows as small V's); twill:
    diagonal wales, the cap's panel seams as darker stitch lines."""
    r = TEXTURE_RES
    y, x = np.meshgrid((np.arange(r) + 0.5) / r, (np.arange(r) + 0.5) / r, indexing="ij")  # y = v, x = u
    base = np.asarray(params.rgb, np.float64)
    noise = 0.92 + 0.08 * rng.uniform(0.0, 1.0, size=(r, r))
    if params.kind == "beanie":
        ribs = 128
        col = (x * ribs) % 1.0
        rib = 0.72 + 0.28 * np.sin(np.pi * np.clip(col / 0.66, 0, 1)) * (col < 0.66)  # knit wale, purl valley
        rows = ((y / 0.88) * 90.0) % 1.0
        stitch = 0.9 + 0.1 * np.abs(np.sin(np.pi * (rows + 0.5 * np.abs(2 * col - 1))))
        shade = rib * stitch
        cuff_line = np.exp(-0.5 * ((y - CUFF_T * 0.88) / 0.004) ** 2)  # the fold's shadowed crease
        shade = shade * (1 - 0.3 * cuff_line)
    else:
        twill = 0.88 + 0.12 * np.sin(2 * np.pi * (x * 220 + y * 220))
        phase = (x * PANELS) % 1.0
        seam = np.exp(-0.5 * ((np.minimum(phase, 1 - phase)) / 0.006) ** 2) * (y < 0.89)
        stitches = 0.8 + 0.2 * (np.sin(2 * np.pi * y * 160) > 0)
        shade = twill * (1 - 0.35 * seam * stitches)
        shade = np.where(y > 0.9, twill * (1 - 0.2 * np.exp(-0.5 * (((y - 0.9) / 0.1 - 0.97) / 0.01) ** 2)), shade)
    return np.clip(base[None, None, :] * (shade * noise)[..., None], 0.0, 1.0).astype(np.float32)


def sample_headwear(rng: np.random.Generator, probability: float, kinds: list) -> HeadwearParams | None:
    """Whether the identity wears headwear, its kind, colour and shape (draws in a fixed order)."""
    wears = rng.uniform() < probability
    kind = kinds[int(rng.integers(len(kinds)))]
    names = sorted(PALETTE[kind])
    colour = names[int(rng.integers(len(names)))]
    rgb = tuple(np.clip(np.asarray(PALETTE[kind][colour]) * rng.uniform(0.9, 1.1, 3), 0.0, 1.0).tolist())
    u = rng.uniform(size=7)

    def lerp(rng_, x):
        return float(rng_[0] + x * (rng_[1] - rng_[0]))

    p = HeadwearParams(kind=kind, colour=colour, rgb=rgb, rim_front_cm=lerp(RIM_FRONT_CM[kind], u[0]),
                       rim_back_cm=lerp(RIM_BACK_CM[kind], u[1]), ease_cm=lerp(EASE_CM[kind], u[2]),
                       slouch_cm=lerp(SLOUCH_CM, u[3]) if kind == "beanie" else 0.0,
                       brim_depth_cm=lerp(BRIM_DEPTH_CM, u[4]) if kind == "cap" else 0.0,
                       brim_tilt_deg=lerp(BRIM_TILT_DEG, u[5]) if kind == "cap" else 0.0,
                       brim_bend_cm=lerp(BRIM_BEND_CM, u[6]) if kind == "cap" else 0.0)
    return p if wears else None


# --- the hidden volume and the hair under it -------------------------------------------------


def _t_of(h: Headwear, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(azimuth, t, radius from C) of points q (M, 3) in the crown's coordinates;
    t < 0 below the rim."""
    v = np.asarray(q, np.float64) - h.centre
    r = np.linalg.norm(v, axis=1)
    d = v / np.maximum(r, 1e-9)[:, None]
    az_rim = _azimuth(h.rim_dirs)
    order = np.argsort(az_rim)
    az = _azimuth(d)
    el_rim = np.interp(az, az_rim[order], np.arcsin(np.clip(h.rim_dirs[order, 1], -1, 1)), period=2 * np.pi)
    el = np.arcsin(np.clip(d[:, 1], -1, 1))
    t = (el - el_rim) / np.maximum(np.pi / 2 - el_rim, 1e-6)
    return az, t, r


def _crown_at(h: Headwear, az: np.ndarray, t: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Bilinear lookup of a (N_U, N_T) table at azimuths az and t in [0, 1]."""
    az_rim = _azimuth(h.rim_dirs)
    order = np.argsort(az_rim)
    a_sorted = az_rim[order]
    tab = table[order]
    tt = np.clip(t, 0.0, 1.0) * (len(T_GRID) - 1)
    j0 = np.clip(np.floor(tt).astype(int), 0, len(T_GRID) - 2)
    f = tt - j0
    # Interpolate each needed column along azimuth, then along t.
    lo = np.empty(len(az))
    hi = np.empty(len(az))
    for j in np.unique(j0):
        m = j0 == j
        lo[m] = np.interp(az[m], a_sorted, tab[:, j], period=2 * np.pi)
        hi[m] = np.interp(az[m], a_sorted, tab[:, j + 1], period=2 * np.pi)
    return lo + f * (hi - lo)


def hidden(h: Headwear, q: np.ndarray) -> np.ndarray:
    """(M,) bool: points under the hat (above its rim, within the crown + HAIR_SQUEEZE_CM)."""
    az, t, r = _t_of(h, q)
    out = t > 0.0
    if out.any():
        out[out] = r[out] < _crown_at(h, az[out], t[out], h.crown_radius) + HAIR_SQUEEZE_CM
    return out


def inside_shell(h: Headwear, q: np.ndarray, margin_cm: float = 0.0) -> np.ndarray:
    """(M,) bool: points above the rim and inside the crown's outer surface (less margin_cm)."""
    az, t, r = _t_of(h, q)
    out = t > 0.0
    if out.any():
        out[out] = r[out] < _crown_at(h, az[out], t[out], h.crown_radius) - margin_cm
    return out


def _resample(poly: np.ndarray, rad: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """A polyline (M, 3) with radii (M,) as k - 1 points spaced like datagen.groom's (denser at the
    root), the root repeated: (k, 3), (k,)."""
    from ..groom.groom import SPACING_POWER

    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    want = s[-1] * (np.arange(k - 1) / (k - 2)) ** SPACING_POWER
    pts = np.stack([np.interp(want, s, poly[:, j]) for j in range(3)], -1)
    rr = np.interp(want, s, rad)
    return np.concatenate([pts[:1], pts]), np.concatenate([rr[:1], rr])


def tuck_hair(groom, h: Headwear, mesh: np.ndarray, triangles: np.ndarray):
    """The groom with the hair under the hat taken out (see the module's docstring), or the same
    groom when no strand reaches under it."""
    from ..groom.groom import HeadCollider

    pts = np.asarray(groom.points, np.float64)
    n, k, _ = pts.shape
    hid = hidden(h, pts.reshape(-1, 3)).reshape(n, k)
    touched = hid.any(axis=1)
    if not touched.any():
        return groom
    col = HeadCollider(mesh, triangles)
    keep = ~touched
    new_p, new_r = [pts[keep]], [np.asarray(groom.radius, np.float64)[keep]]
    emerged = 0
    for i in np.nonzero(touched)[0]:
        last = int(np.nonzero(hid[i])[0].max())
        if last >= k - 2:  # nothing (or a single point) outside: the strand is under the hat
            continue
        a, b = pts[i, last], pts[i, last + 1]
        lo, hi = 0.0, 1.0
        for _ in range(20):  # where the control polygon leaves the hidden volume
            mid = 0.5 * (lo + hi)
            if hidden(h, (a + mid * (b - a))[None])[0]:
                lo = mid
            else:
                hi = mid
        start = a + hi * (b - a)
        poly = np.concatenate([start[None], pts[i, last + 1:]])
        rad = np.concatenate([[groom.radius[i, last]], groom.radius[i, last + 1:]]).astype(np.float64)
        if float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum()) < 0.3:
            continue  # a stub at the rim
        p, r = _resample(poly, rad, k)
        p = _tuck(h, p, col)
        new_p.append(p[None])
        new_r.append(r[None])
        emerged += 1
    points = np.concatenate(new_p).astype(np.float32)
    radius = np.concatenate(new_r).astype(np.float32)
    params = {**groom.params, "under_headwear": {"hidden_strands": int(touched.sum() - emerged),
                                                 "emerging_strands": emerged}}
    return dataclasses.replace(groom, points=points, radius=radius, params=params)


def _tuck(h: Headwear, p: np.ndarray, col) -> np.ndarray:
    """The first TUCK_BLEND_CM of an emerging strand pulled in towards C to inside the rim's outer
    surface (hair pressed by the hat's band), then pushed back out of the head."""
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    w = np.clip(1.0 - s / TUCK_BLEND_CM, 0.0, 1.0) ** 2
    if not (w > 0).any():
        return p
    az, _, r = _t_of(h, p)
    rim_r = _crown_at(h, az, np.zeros(len(p)), h.crown_radius) - TUCK_INSET_CM
    head_r = _crown_at(h, az, np.zeros(len(p)), h.head_radius)
    target = np.maximum(np.minimum(r, rim_r), head_r + 0.05)
    r_new = r + w * (target - r)
    v = p - h.centre
    q = h.centre + v / np.maximum(r, 1e-9)[:, None] * r_new[:, None]
    q = col.push_out(q, np.full(len(q), 0.02))
    q = np.where(hidden(h, q)[:, None], p, q)  # never pulled back into the hat
    return q
