"""Headwear (a knit beanie, a baseball cap, a tied headscarf) fitted to the identity's neutral head, rigid with the head.

Frame: the head frame of the identity's neutral mesh (cm, +Y up, the face looks along +Z). The
hat is built in spherical coordinates around the cranium's centre C (the centre of the skin's box
above the brows, 1.5 cm below the brows' height): a direction's azimuth is atan2(x, z) (0 = front) and its
elevation is measured from the horizontal plane through C.

Rim. A height per azimuth (rim_heights), as hats are worn: the forehead RIM_FRONT_CM above the
brows' mean height, EAR_CLEARANCE_CM above the ears' top at the sides, RIM_BACK_CM below the
brows at the back (the beanie's back reaches the occiput, the cap's sits above it), smoothed
round the head. For each of N_U azimuths, the rim point is where the skin (the head's radius
along directions from C, marching up in elevation) reaches that height; its direction from C is
the rim direction d_rim(azimuth).

Crown. Rows of directions from d_rim up to the pole (spherical interpolation, t = 0 at the rim,
1 at the pole), each at the head's radius along it (HeadRadius: the skin seen from C) plus the
hat's ease (the compressed hair and the fabric: drawn per identity). The beanie adds a folded cuff
band (thicker from the rim to CUFF_T, a rolled ridge and a rounded step at its top, its ribs
stretched open in the texture) and a slouch towards the crown; the cap has six panels (each
puffed out between seams pressed in along six azimuths, top-stitched beside them) and a button.
The rim's lower edge turns in to GAP_CM off the skin (row 0), so the hat closes on the head.

Brim (cap only): a visor from the crown's front (azimuths within +-BRIM_HALF_ANGLE_DEG), its
base a near-level line on the crown at the front rim's height (the rim itself drops steeply to
the ears on the ICT head, a visor along it would rise to the front), reaching forward (its sides
splayed by BRIM_SPLAY), BRIM_DEPTH_CM at the front, tapering to the sides as a half-ellipse,
tilted down and bent down at its sides; a closed slab (top, rounded edge, bottom) of BRIM_THICK_CM.

Headscarf: a thin woven kerchief (bandana style) tied at the nape. Its rim runs across the
forehead near the hairline (RIM_FRONT_CM, a little above the beanie's), SCARF_EAR_CLEARANCE
above the ears (the ears stay free) and down to the nape at the back (RIM_BACK_CM): the crown
follows the head closely (0.3-0.6 cm of ease: thin cloth over compressed hair), no cuff, no
slouch, a few soft folds fanning out from the knot (SCARF_FOLD_CM). The knot is the button grid
(a squashed, lumpy blob on the nape, KNOT_RADII_CM), the two tails are the brim grid (one ribbon
from one tail's tip through the knot to the other's: tapering triangles hanging down and back,
pushed off the skin). Printed: solid, polka dots, stripes or a paisley-like motif with a border,
cotton or silk (SCARF_PRINTS, SCARF_FABRICS): its extra draws come after every draw the other
kinds make, so theirs are unchanged.

One vertex layout for all kinds (crown grid, brim grid, button grid), so the scene's slot never
changes: the beanie collapses its brim and button onto the crown's pole (their triangles are
degenerate and never hit); the headscarf uses them for its tails and knot.

Hair (tuck_hair): the hidden volume is the set of points whose direction from C is above the rim
direction of its azimuth and whose distance from C is below the crown's radius + HAIR_SQUEEZE_CM:
everything of the scalp hair above the rim goes under the hat (compressed by it). Each strand
with control points in that volume keeps only its part after its last hidden control point,
starting where the control polygon crosses out of the volume (bisection), resampled to the
groom's K points (root repeated, as datagen.groom writes strands); tails shorter than
MIN_EMERGING_CM and strands entirely inside are dropped (repeated up to TUCK_PASSES times until
no control point is inside). Then the hair around the rim is pressed to the head (_press, PRESS_PASSES
times: the clearance over the skin at most TUCK_BAND_CM at the rim, + TUCK_FLARE per cm below it,
pushed back out of the head by HeadCollider; a point the press would move under the hat is pressed
lower down the head instead), so long hair emerges from under the rim close to the head and hangs
below it, and short side hair lies flat under the band instead of standing out in tufts. Brows,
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
RIM_FRONT_CM = {"beanie": (0.6, 1.2), "cap": (1.6, 2.3), "headscarf": (2.2, 3.0)}  # above the brows' mean height (a beanie's cuff
# covers most of the forehead, as worn; the cap's band sits a little higher)
RIM_BACK_CM = {"beanie": (3.6, 4.6), "cap": (1.8, 2.6), "headscarf": (5.0, 6.0)}  # the scarf to the nape  # below the brows' mean height, at the back
EASE_CM = {"beanie": (0.8, 1.1), "cap": (0.5, 0.75), "headscarf": (0.3, 0.6)}  # compressed hair + fabric over the skin
CUFF_T = 0.24  # the beanie's cuff: the first CUFF_T of t (rim to pole)
CUFF_EXTRA_CM = 0.4  # the folded cuff's two extra layers
CUFF_ROLL_CM = 0.18  # the fold's rounded top stands out a little more (a ridge that casts a shadow line)
SLOUCH_CM = (0.6, 1.5)  # the beanie's extra height at the crown (knit stands off the compressed hair)
PANELS = 6
CAP_CROWN_RISE_CM = 0.45  # the structured panels stand off the head between band and button
SEAM_DEPTH_CM = 0.16  # seams pressed in between the panels
PANEL_PUFF_CM = 0.15  # each panel bulges between its seams (six lobes, not a smooth helmet)
BRIM_HALF_ANGLE_DEG = 68.0
BRIM_DEPTH_CM = (6.2, 7.4)
BRIM_THICK_CM = 0.5  # a visor's board and its fabric (thinner reads as a paper edge at 256²)
BRIM_BASE_DROP_CM = 0.8
BRIM_SPLAY = 0.35  # how much the visor's sides open outward (0: straight forward)
BRIM_TILT_DEG = (8.0, 16.0)  # down from horizontal
BRIM_BEND_CM = (0.6, 1.4)  # the sides bent down by this much
BUTTON_RADIUS_CM = 0.55
BRIM_TOP_V = (0.9, 0.945)  # the visor's top in the texture, base to edge
BRIM_UNDER_V = (0.95, 0.995)  # its underside, base to edge
BRIM_TOP_SHADE = 0.7  # the visor's top a little darker: its grazing sheen reads lighter than the crown
BRIM_UNDER_SHADE = 0.6  # the underside's lining
HAIR_SQUEEZE_CM = 6.0
TUCK_BLEND_CM = 9.0  # pressed in full down to half of this below the rim (short side hair lies flat), then fading
TUCK_FLARE = 0.1  # how fast tucked hair may leave the skin below the rim (cm per cm of strand)
MIN_EMERGING_CM = 3.5  # shorter tails under the rim are hidden (short hair stays under the hat)
TUCK_INSET_CM = 0.25  # pressed hair stands at most the ease less this off the skin at the rim ...
TUCK_BAND_CM = 0.3  # ... and at most this: the band presses hair flat (no tufts at the temples)
TEXTURE_RES = 512
EAR_CLEARANCE_CM = {"beanie": 0.15, "cap": 1.1, "headscarf": 0.6}  # the rim passes this far above the ears' top
RIM_AZIMUTHS = np.linspace(-np.pi, np.pi, N_U, endpoint=False) + np.pi / N_U
# Linear-RGB palettes (knit yarns, cap cotton twill).
PALETTE = {"beanie": {"black": (0.025, 0.025, 0.028), "charcoal": (0.06, 0.06, 0.065), "navy": (0.02, 0.03, 0.09),
                      "red": (0.32, 0.03, 0.03), "mustard": (0.45, 0.28, 0.04), "forest": (0.03, 0.12, 0.05),
                      "cream": (0.62, 0.57, 0.46), "grey": (0.22, 0.22, 0.22)},
           "cap": {"black": (0.03, 0.03, 0.03), "navy": (0.025, 0.035, 0.10), "red": (0.40, 0.04, 0.04),
                   "white": (0.72, 0.72, 0.70), "khaki": (0.34, 0.27, 0.15), "royal": (0.04, 0.08, 0.32),
                   "olive": (0.12, 0.13, 0.05)},
           # Printed cotton / silk: the ground colour (the print's colour is drawn after, SCARF_INKS).
           "headscarf": {"red": (0.42, 0.03, 0.03), "navy": (0.02, 0.03, 0.11), "black": (0.025, 0.025, 0.025),
                         "teal": (0.02, 0.18, 0.17), "mustard": (0.50, 0.30, 0.04), "olive": (0.12, 0.13, 0.04),
                         "rose": (0.55, 0.18, 0.22), "sky": (0.18, 0.35, 0.60), "cream": (0.66, 0.60, 0.48)}}
# The headscarf's print and cloth (drawn after every draw of the other kinds).
SCARF_PRINTS = ("solid", "dots", "stripes", "paisley")
SCARF_INKS = {"white": (0.75, 0.74, 0.70), "black": (0.02, 0.02, 0.02), "gold": (0.55, 0.38, 0.08),
              "cream": (0.66, 0.60, 0.48)}  # the print's colour (one far enough from the ground is picked)
SCARF_FABRICS = ("cotton", "silk")
SCARF_FOLD_CM = 0.18  # soft folds fanning out from the knot
SCARF_FOLDS = 7  # across the back of the head
KNOT_RADII_CM = (1.5, 1.1, 0.75)  # across, up, out: a squashed blob
TAIL_LENGTH_CM = (5.5, 8.0)
TAIL_WIDTH_CM = (2.6, 3.4)  # at the knot, tapering to a corner
TAIL_THICK_CM = 0.12
TAIL_SPREAD_DEG = (14.0, 28.0)  # each tail out from straight down
TAIL_CLEARANCE_CM = 0.5  # the tails off the skin (over the hair at the nape)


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
    scarf: dict | None = None  # the headscarf's print, fabric, knot and tails (None for the other kinds)

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        if d["scarf"] is None:  # the other kinds' records as before
            del d["scarf"]
        return d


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
        live = np.arange(len(d))
        for _ in range(32):
            dist, n = self.col.clearance(self.c + r[live, None] * d[live])
            r[live] = np.clip(r[live] - dist / np.maximum(np.einsum("ij,ij->i", n, d[live]), 0.3), 3.0, 20.0)
            live = live[np.abs(dist) > 1e-4]
            if not len(live):
                break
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
    el = np.linspace(np.radians(-60.0), np.radians(80.0), 71)  # 2 degree steps, interpolated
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
        roll = np.exp(-0.5 * ((t - (CUFF_T - 0.03)) / 0.025) ** 2)  # the fold's rounded top, just under the step
        off = off + CUFF_EXTRA_CM * cuff[None, :] + CUFF_ROLL_CM * roll[None, :] \
            + params.slouch_cm * np.clip((t - 0.35) / 0.65, 0, 1)[None, :] ** 1.5
    elif params.kind == "headscarf":
        off = off + _scarf_folds(params, t, az)
    else:
        phase = (az[:, None] * PANELS / (2 * np.pi)) % 1.0
        seam = np.exp(-0.5 * ((np.minimum(phase, 1 - phase)) / 0.05) ** 2)
        inner = np.clip(t / 0.1, 0, 1)[None, :] * np.clip((1 - t) / 0.1, 0, 1)[None, :]  # none at the band, the button
        off = off - SEAM_DEPTH_CM * seam * inner + PANEL_PUFF_CM * np.sin(np.pi * phase) * inner
        off = off + CAP_CROWN_RISE_CM * np.sin(np.pi * np.clip(t, 0, 1))[None, :]  # the panels stand a little off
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
    if params.kind == "headscarf":  # u mirrored (0 at the front, 1 at the back): no texture seam where the grid
        crown_uv[..., 0] = (np.abs(az) / np.pi)[:, None]  # wraps at the back, on the print's most seen side
    pole = rows[0, -1]
    if params.kind == "cap":
        brim, brim_uv = _brim(params, rows[:, 2:], az)
        button, button_uv = _button(pole, _normalize(pole - c))
    elif params.kind == "headscarf":
        button, button_uv, knot, axes = _knot(params, rows[:, 2:], az, c)
        brim, brim_uv = _tails(params, knot, axes, radius.col)
    else:
        brim, brim_uv = np.broadcast_to(pole, (N_BU * N_BV, 3)), np.zeros((N_BU * N_BV, 2))
        button, button_uv = np.broadcast_to(pole, (N_KU * N_KV, 3)), np.zeros((N_KU * N_KV, 2))
    pts = np.concatenate([rows.reshape(-1, 3), brim, button])
    uv = np.concatenate([crown_uv.reshape(-1, 2), brim_uv, button_uv])
    return Headwear(params=params, points=pts.astype(np.float32), faces=grid_faces(), uv=uv.astype(np.float32),
                    texture=texture, centre=c, rim_dirs=rim, crown_radius=r_out, head_radius=r_head)


def _scarf_folds(params: HeadwearParams, t: np.ndarray, az: np.ndarray) -> np.ndarray:
    """(N_U, len(t)) soft folds fanning out from the knot (at the back, t = 0): ridges along the
    directions from the knot, fading with the distance from it (cm, roughly: 9 cm of radius
    across, 14 cm of arc from the nape to the pole), none under the knot itself."""
    across = ((az + 2 * np.pi) % (2 * np.pi) - np.pi)[:, None] * 9.0  # 0 at the back
    up = t[None, :] * 14.0
    rho = np.hypot(across, up)
    theta = np.arctan2(across, up) + params.scarf["fold_phase"]
    ridge = (0.5 - 0.5 * np.cos(SCARF_FOLDS * theta)) ** 2  # a valley straight up from the knot, ridges beside it
    fade = np.exp(-rho / 4.5) * np.clip((rho - 1.0) / 1.5, 0.0, 1.0)
    return SCARF_FOLD_CM * ridge * fade


def _knot(params: HeadwearParams, shell: np.ndarray, az: np.ndarray, c: np.ndarray):
    """The headscarf's knot on the button grid: a squashed, lumpy ellipsoid sitting on the shell
    at the nape (just above the rim at the back). Returns its points, uv, centre and axes
    (across, up, out) for the tails."""
    order = np.argsort(az)
    j = 1  # just above the rim
    at = np.array([np.interp(np.pi, az[order], shell[order, j, k], period=2 * np.pi) for k in range(3)])
    out = _normalize(at - c)
    across = _normalize(np.array([1.0, 0.0, 0.0]) - out[0] * out)
    up = np.cross(out, across)
    up = up if up[1] > 0 else -up
    ra, ru, ro = KNOT_RADII_CM
    centre = at + 0.55 * ro * out
    lon = np.linspace(0.0, 2 * np.pi, N_KU, endpoint=False)[:, None]
    th = np.linspace(0.0, np.pi, N_KV)[None, :]  # outermost point to the innermost
    lump = 1.0 + 0.12 * np.cos(2 * lon + params.scarf["knot_phase"]) * np.sin(th) \
        + 0.08 * np.cos(3 * lon - params.scarf["knot_phase"]) * np.sin(th)
    pts = centre + lump[..., None] * (ra * np.sin(th)[..., None] * np.cos(lon)[..., None] * across
                                      + ru * np.sin(th)[..., None] * np.sin(lon)[..., None] * up
                                      + ro * np.cos(th)[..., None] * out)
    uv = np.stack(np.broadcast_arrays(0.42 * lon / (2 * np.pi), 0.905 + 0.08 * th / np.pi), -1)  # the print at
    # about its size on the tails (the strip's 18 x 4 cm; the knot's 7.5 cm round, 3 cm across)
    return pts.reshape(-1, 3), uv.reshape(-1, 2), centre, (across, up, out)


def _tails(params: HeadwearParams, knot: np.ndarray, axes, col) -> tuple[np.ndarray, np.ndarray]:
    """The two tails on the brim grid: one ribbon from the left tail's tip (column 0) into the knot
    (the middle column) and out to the right tail's tip, each tail hanging down and back from the
    knot, spread sideways, curling down with its weight, tapering to a corner; its centre line
    kept TAIL_CLEARANCE_CM off the skin, its flat side along the skin."""
    across, up_axis, out = axes
    down = np.array([0.0, -1.0, 0.0])
    half = N_BU // 2
    f = np.abs(np.arange(N_BU) - half) / half  # 0 at the knot, 1 at the tips
    side = np.sign(np.arange(N_BU) - half)
    sc = params.scarf
    spread = np.radians(sc["tail_spread_deg"])
    length = sc["tail_length_cm"] * np.where(side < 0, 1.0, sc["tail_ratio"])
    d = _normalize(np.cos(spread) * down[None, :] + (side * np.sin(spread))[:, None] * across[None, :]
                   + 0.3 * out[None, :])
    line = knot + (length * f)[:, None] * d + (0.12 * length * f ** 2)[:, None] * down
    line = col.push_out(line, np.full(N_BU, TAIL_CLEARANCE_CM))  # off the skin (hair lies under them)
    _, n = col.clearance(line)
    tangent = _normalize(np.gradient(line, axis=0) * np.where(side < 0, -1.0, 1.0)[:, None])
    tangent[half] = down
    width_dir = _normalize(np.cross(n, tangent))
    face = _normalize(np.cross(tangent, width_dir))
    width = sc["tail_width_cm"] * np.clip(0.55 + 2.0 * f, 0.0, 1.0) * (1.0 - f) + 0.12
    phi = np.linspace(0.0, 2 * np.pi, N_BV, endpoint=False)[None, :]
    # Cloth, not a board: the edges curl away from the skin (a cupped section) and the tail ripples
    # gently along its length (outward only: the clearance holds).
    cup = 0.22 * width[:, None] * np.cos(phi) ** 2
    ripple = (0.25 * f * (0.5 + 0.5 * np.sin(3 * np.pi * f + sc["knot_phase"])))[:, None]
    loop = line[:, None, :] + (0.5 * width[:, None] * np.cos(phi))[..., None] * width_dir[:, None, :] \
        + (0.5 * TAIL_THICK_CM * np.sin(phi))[..., None] * face[:, None, :] \
        + (cup + ripple)[..., None] * face[:, None, :]  # face: the skin's normal across the tail, outward
    uv = np.stack(np.meshgrid(np.arange(N_BU) / (N_BU - 1), 0.905 + 0.09 * np.arange(N_BV) / (N_BV - 1),
                              indexing="ij"), -1)
    return loop.reshape(-1, 3), uv.reshape(-1, 2)


def _slerp_one(a: np.ndarray, b: np.ndarray, t: float) -> np.ndarray:
    cos = np.clip(a @ b, -1.0, 1.0)
    om = np.arccos(cos)[:, None]
    s = np.maximum(np.sin(om), 1e-9)
    return _normalize((np.sin((1 - t) * om) * a + np.sin(t * om) * b[None, :]) / s)


def _brim(params: HeadwearParams, shell: np.ndarray, az: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N_BU * N_BV, 3) the visor slab and its uv. Its base is a near-level line on the crown's
    outer shell (`shell`, (N_U, N_T, 3)) at the front rim's height, dropping BRIM_BASE_DROP_CM
    towards its ends (the crown's sides reach lower, under it); from there it reaches forward."""
    half = np.radians(BRIM_HALF_ANGLE_DEG)
    a = np.linspace(-half, half, N_BU)
    order = np.argsort(az)
    col = np.stack([np.stack([np.interp(a, az[order], shell[order, j, k], period=2 * np.pi) for k in range(3)], -1)
                    for j in range(shell.shape[1])], 1)  # (N_BU, N_T, 3) the crown at these azimuths
    y_front = float(np.interp(0.0, az[order], shell[order, 0, 1], period=2 * np.pi))
    y_base = y_front - BRIM_BASE_DROP_CM * (a / half) ** 2
    base = np.empty((N_BU, 3))
    for i in range(N_BU):  # the first crown row at or above the base height (the crown rises with t)
        y = col[i, :, 1]
        j = int(np.clip(np.argmax(y >= y_base[i]), 1, len(y) - 1))
        f = float(np.clip((y_base[i] - y[j - 1]) / max(y[j] - y[j - 1], 1e-9), 0.0, 1.0)) if y[0] < y_base[i] else 0.0
        base[i] = col[i, j - 1] + f * (col[i, j] - col[i, j - 1]) if y[0] < y_base[i] else col[i, 0]
    out = _normalize(np.stack([BRIM_SPLAY * np.sin(a), np.zeros_like(a), np.ones_like(a)], -1))  # a visor points forward
    depth = params.brim_depth_cm * np.sqrt(np.clip(1 - (a / half) ** 2, 0, 1))
    tilt = np.radians(params.brim_tilt_deg)
    v = np.linspace(0.0, 1.0, N_BV // 2)  # along the visor from the base to its edge
    s = depth[:, None] * v[None, :]
    drop = s * np.tan(tilt) + params.brim_bend_cm * (a / half)[:, None] ** 2 * v[None, :] ** 2
    up = np.array([0.0, 1.0, 0.0])
    top = base[:, None, :] + s[..., None] * out[:, None, :] - drop[..., None] * up
    th = BRIM_THICK_CM * np.sqrt(np.clip(1 - (a / half) ** 6, 0.05, 1))[:, None]
    # Cross-section: top from the base outward, then the bottom back in (the edge rounded by the taper).
    taper = np.sqrt(np.clip(1 - v ** 8, 0.0, 1.0))
    bottom = top - (th * taper[None, :])[..., None] * up
    top = top + 0.02 * up
    loop = np.concatenate([top, bottom[:, ::-1]], axis=1)  # (N_BU, N_BV, 3)
    uvv = np.concatenate([BRIM_TOP_V[0] + (BRIM_TOP_V[1] - BRIM_TOP_V[0]) * v,
                          BRIM_UNDER_V[0] + (BRIM_UNDER_V[1] - BRIM_UNDER_V[0]) * v[::-1]])
    uv = np.stack(np.meshgrid((a + half) / (2 * half), uvv, indexing="ij"), -1)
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
    if params.kind == "headscarf":
        return _scarf_texture(params, x, y, noise)
    if params.kind == "beanie":
        ribs = 128
        col = (x * ribs) % 1.0
        rib = 0.72 + 0.28 * np.sin(np.pi * np.clip(col / 0.66, 0, 1)) * (col < 0.66)  # knit wale, purl valley
        rows = ((y / 0.88) * 90.0) % 1.0
        stitch = 0.9 + 0.1 * np.abs(np.sin(np.pi * (rows + 0.5 * np.abs(2 * col - 1))))
        cuff = y < CUFF_T * 0.88
        shade = np.where(cuff, 0.55 + 0.45 * (rib - 0.72) / 0.28, rib) * stitch  # the cuff's ribs stretched open
        cuff_line = np.exp(-0.5 * ((y - CUFF_T * 0.88) / 0.006) ** 2)  # the fold's shadowed crease
        shade = shade * (1 - 0.45 * cuff_line)
    else:
        twill = 0.88 + 0.12 * np.sin(2 * np.pi * (x * 220 + y * 220))
        phase = (x * PANELS) % 1.0
        dist = np.minimum(phase, 1 - phase)
        seam = np.exp(-0.5 * (dist / 0.008) ** 2) * (y < 0.89)
        stitches = 0.8 + 0.2 * (np.sin(2 * np.pi * y * 160) > 0)
        topstitch = np.exp(-0.5 * ((dist - 0.03) / 0.004) ** 2) * (y < 0.89) * stitches  # rows beside each seam
        shade = twill * (1 - 0.55 * seam * stitches) * (1 - 0.25 * topstitch)
        top = (y > 0.9) & (y < 0.9475)
        under = y >= 0.9475
        s = np.where(top, (y - BRIM_TOP_V[0]) / (BRIM_TOP_V[1] - BRIM_TOP_V[0]),
                     (y - BRIM_UNDER_V[0]) / (BRIM_UNDER_V[1] - BRIM_UNDER_V[0]))  # base (0) to edge (1)
        rows = sum(np.exp(-0.5 * ((s - c) / 0.012) ** 2) for c in (0.62, 0.72, 0.82, 0.92))  # the visor's stitch rows
        brim = twill * (1 - 0.25 * rows * stitches) * np.where(top, BRIM_TOP_SHADE, BRIM_UNDER_SHADE)
        shade = np.where(y > 0.9, brim, shade)
    return np.clip(base[None, None, :] * (shade * noise)[..., None], 0.0, 1.0).astype(np.float32)


SCARF_RIM_EL = -0.35  # a typical rim elevation (rad): the print laid flat round the crown's pole


def _print_plane(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(X, Y) cm on the flat cloth for texels (u = x, v = y): the crown laid out round its pole
    (u = |azimuth| / pi, mirrored about the face's mid-plane; distance from the pole = arc length
    on a 9 cm head, so the print keeps its size up to the crown); the tails' and knot's strip
    (v > 0.9) laid out along its length."""
    az = np.pi * x
    el = SCARF_RIM_EL + np.clip(y / 0.88, 0, 1) * (np.pi / 2 - SCARF_RIM_EL)
    rho = (np.pi / 2 - el) * 9.0
    strip = y > 0.9
    return np.where(strip, x * 18.0, rho * np.sin(az)), np.where(strip, (y - 0.9) * 40.0, rho * np.cos(az))


def _soft(d: np.ndarray, edge_cm: float = 0.06) -> np.ndarray:
    """1 inside (d < 0), 0 outside, a soft edge (a printed edge, not aliased)."""
    return np.clip(0.5 - d / edge_cm, 0.0, 1.0)


def _scarf_print(kind: str, X: np.ndarray, Y: np.ndarray, border: np.ndarray) -> np.ndarray:
    """(H, W) the ink's coverage, 0-1."""
    if kind == "solid":
        return np.zeros_like(X)
    if kind == "dots":  # a staggered lattice of dots
        s = 1.9
        row = np.floor(Y / s)
        gx = X / s + 0.5 * (row % 2)
        d = np.hypot((gx - np.round(gx)) * s, (Y / s - row - 0.5) * s)
        return _soft(d - 0.42)
    if kind == "stripes":  # bands of two widths
        ph = (X / 2.4) % 1.0
        return np.maximum(_soft(np.abs(ph - 0.25) - 0.14, 0.05 / 2.4), _soft(np.abs(ph - 0.62) - 0.04, 0.05 / 2.4))
    # Paisley-like: teardrops (a round body, a curled tapering tail) on a staggered lattice, turned
    # per cell, each with an eye in the ground colour and a ring of small dots; a border near the rim.
    s = 4.2
    row = np.floor(Y / s)
    colm = np.floor(X / s + 0.5 * (row % 2))
    cx = (colm + 0.5 - 0.5 * (row % 2)) * s
    cy = (row + 0.5) * s
    ang = 1.7 * np.sin(3.1 * colm + 1.3 * row)  # turned per cell, repeatable
    a, b = X - cx, Y - cy
    p, q = np.cos(ang) * a + np.sin(ang) * b, -np.sin(ang) * a + np.cos(ang) * b
    body = np.hypot(p, q + 0.3) - 0.85
    along = np.clip((q - 0.3) / 1.4, 0.0, 1.0)  # the tail above the body, curling sideways
    tail = np.abs(p - 0.5 * along ** 2) - 0.75 * (1.0 - along) ** 1.3 + (q < 0.3) * 9.0 + (q > 1.7) * 9.0
    tear = _soft(np.minimum(body, tail))
    eye = _soft(np.hypot(p, q + 0.3) - 0.3)
    ring = np.hypot(p, q + 0.3)
    dot_ring = _soft(np.hypot(ring - 1.3, 0.0) - 0.09) * _soft(np.abs(np.sin(7 * np.arctan2(q + 0.3, p))) - 0.35, 0.2)
    ink = np.clip(tear * (1 - eye) + dot_ring * (tail > 0.2), 0.0, 1.0)
    lines = np.maximum(_soft(np.abs(border - 0.6) - 0.12), _soft(np.abs(border - 1.3) - 0.06))
    return np.where(border < 1.8, lines, ink)


def _scarf_texture(params: HeadwearParams, x: np.ndarray, y: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """The printed cloth: the ground colour, the ink where the print covers it, a fine plain weave
    (a little finer and flatter for silk)."""
    sc = params.scarf
    X, Y = _print_plane(x, y)
    border = np.where(y <= 0.9, np.clip(y / 0.88, 0, 1) * (np.pi / 2 - SCARF_RIM_EL) * 9.0, 9.0)  # cm above the rim
    cover = _scarf_print(sc["print"], X, Y, border)
    ground, ink = np.asarray(params.rgb, np.float64), np.asarray(sc["ink_rgb"], np.float64)
    albedo = ground[None, None, :] * (1 - cover[..., None]) + ink[None, None, :] * cover[..., None]
    n = 260 if sc["fabric"] == "silk" else 180
    depth = 0.03 if sc["fabric"] == "silk" else 0.07
    weave = 1.0 - depth * (0.5 + 0.5 * np.sin(2 * np.pi * x * n) * np.sin(2 * np.pi * y * n))
    return np.clip(albedo * (weave * noise)[..., None], 0.0, 1.0).astype(np.float32)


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
    if kind == "headscarf":  # after every draw the other kinds make: theirs stay as they were
        p = dataclasses.replace(p, scarf=_sample_scarf(rng, np.asarray(rgb)))
    return p if wears else None


def _luminance(rgb) -> float:
    return float(np.dot(np.asarray(rgb, np.float64), [0.2126, 0.7152, 0.0722]))


def _sample_scarf(rng: np.random.Generator, ground: np.ndarray) -> dict:
    """The headscarf's print (its ink one of SCARF_INKS at least 2.5 times lighter or darker than
    the ground), its cloth, the knot's lumps, the folds' phase and the tails (draws in a fixed order)."""
    print_ = SCARF_PRINTS[int(rng.integers(len(SCARF_PRINTS)))]
    lg = _luminance(ground)
    inks = [n for n in sorted(SCARF_INKS) if max(_luminance(SCARF_INKS[n]), lg) > 2.5 * min(_luminance(SCARF_INKS[n]), lg)]
    ink = inks[int(rng.integers(len(inks)))]
    fabric = SCARF_FABRICS[int(rng.integers(len(SCARF_FABRICS)))]
    v = rng.uniform(size=6)
    return {"print": print_, "ink": ink, "ink_rgb": list(SCARF_INKS[ink]), "fabric": fabric,
            "tail_length_cm": float(TAIL_LENGTH_CM[0] + v[0] * (TAIL_LENGTH_CM[1] - TAIL_LENGTH_CM[0])),
            "tail_ratio": float(0.75 + 0.3 * v[1]),  # the two tails a little unequal, as tied
            "tail_width_cm": float(TAIL_WIDTH_CM[0] + v[2] * (TAIL_WIDTH_CM[1] - TAIL_WIDTH_CM[0])),
            "tail_spread_deg": float(TAIL_SPREAD_DEG[0] + v[3] * (TAIL_SPREAD_DEG[1] - TAIL_SPREAD_DEG[0])),
            "knot_phase": float(2 * np.pi * v[4]), "fold_phase": float(0.4 * (v[5] - 0.5))}


# --- the hidden volume and the hair under it -------------------------------------------------


def _t_of(h: Headwear, q: np.ndarray, pad_cm: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(azimuth, t, radius from C) of points q (M, 3) in the crown's coordinates; t < 0 below the
    rim. pad_cm lowers the rim by that arc length (a margin for float32 storage)."""
    v = np.asarray(q, np.float64) - h.centre
    r = np.linalg.norm(v, axis=1)
    d = v / np.maximum(r, 1e-9)[:, None]
    az_rim = _azimuth(h.rim_dirs)
    order = np.argsort(az_rim)
    az = _azimuth(d)
    el_rim = np.interp(az, az_rim[order], np.arcsin(np.clip(h.rim_dirs[order, 1], -1, 1)), period=2 * np.pi)
    el_rim = el_rim - pad_cm / np.maximum(r, 1.0)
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


def hidden(h: Headwear, q: np.ndarray, pad_cm: float = 0.0) -> np.ndarray:
    """(M,) bool: points under the hat (above its rim, within the crown + HAIR_SQUEEZE_CM), the
    volume grown by pad_cm."""
    az, t, r = _t_of(h, q, pad_cm)
    out = t > 0.0
    if out.any():
        out[out] = r[out] < _crown_at(h, az[out], t[out], h.crown_radius) + HAIR_SQUEEZE_CM + pad_cm
    return out


def _resample(poly: np.ndarray, rad: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Polylines (M, P, 3) with radii (M, P) as k - 1 points each, spaced like datagen.groom's
    (denser at the root), the root repeated: (M, k, 3), (M, k). Rows may repeat their last
    point (padding): zero-length segments change nothing."""
    from ..groom.groom import SPACING_POWER

    seg = np.linalg.norm(np.diff(poly, axis=1), axis=2)
    s = np.concatenate([np.zeros((len(poly), 1)), np.cumsum(seg, axis=1)], axis=1)
    want = s[:, -1:] * ((np.arange(k - 1) / (k - 2)) ** SPACING_POWER)[None, :]
    # Per row: the segment each wanted arc length falls in, and the fraction along it.
    j = np.array([np.searchsorted(s[m], want[m], side="right") for m in range(len(s))], np.int64).reshape(want.shape)
    j = np.clip(j - 1, 0, poly.shape[1] - 2)
    s0 = np.take_along_axis(s, j, 1)
    s1 = np.take_along_axis(s, j + 1, 1)
    f = np.where(s1 - s0 > 1e-12, (want - s0) / np.where(s1 - s0 > 1e-12, s1 - s0, 1.0), 0.0)
    p0 = np.take_along_axis(poly, j[..., None], 1)
    p1 = np.take_along_axis(poly, (j + 1)[..., None], 1)
    pts = p0 + f[..., None] * (p1 - p0)
    r0, r1 = np.take_along_axis(rad, j, 1), np.take_along_axis(rad, j + 1, 1)
    rr = r0 + f * (r1 - r0)
    return np.concatenate([pts[:, :1], pts], 1), np.concatenate([rr[:, :1], rr], 1)


TUCK_PASSES = 4
PRESS_PASSES = 3  # the press repeated: moving a point changes its nearest skin vertex and that vertex's normal
PRESS_DROP_CM = 0.15  # a pressed point that lands under the hat goes this much lower per step ...
RIM_LIP_CM = 0.2  # the rim's rounded lower edge reaches this far below the rim's line (row 1)
PRESS_DROP_STEPS = 24  # ... at most this many steps (long hair stands up to ~3 cm off the temple)
TRIM_PAD_CM = 0.01  # trimmed against the volume grown by this: float32 storage keeps points outside


def tuck_hair(groom, h: Headwear, mesh: np.ndarray, triangles: np.ndarray):
    """The groom with the hair under the hat taken out (see the module's docstring), or the same
    groom when no strand reaches under it. A resampled tail can cut a corner of the hidden volume
    (a chord between two points outside it, the pull under the rim): it is trimmed again, up to
    TUCK_PASSES times; a strand still reaching under the hat after that is dropped."""
    from ..groom.groom import HeadCollider

    col = HeadCollider(mesh, triangles)
    pts = np.asarray(groom.points, np.float64)
    rad = np.asarray(groom.radius, np.float64)
    n0 = len(pts)
    touched_any = False
    for _ in range(TUCK_PASSES):
        pts, rad, touched = _trim_once(h, pts, rad, col)
        touched_any |= touched
        if not touched:
            break
    if not touched_any:
        return groom
    before = pts
    for _ in range(PRESS_PASSES):  # the skin's distance is to the nearest vertex: one press lands it only near
        pts = _press(h, pts, col)
    pts, rad = _respace_pressed(before, pts, rad)
    for _ in range(PRESS_PASSES):  # the respaced points back on the band (they moved a little along the strand)
        pts = _press(h, pts, col)
    pts = _unkink(h, pts, col)
    still = hidden(h, pts.reshape(-1, 3), TRIM_PAD_CM).reshape(pts.shape[:2]).any(axis=1)
    pts, rad = pts[~still], rad[~still]
    kept_untouched = int((~hidden(h, np.asarray(groom.points, np.float64).reshape(-1, 3), TRIM_PAD_CM)
                          .reshape(groom.points.shape[:2]).any(axis=1)).sum())  # as _trim_once tells them
    params = {**groom.params, "under_headwear": {"hidden_strands": int(n0 - len(pts)),
                                                 "emerging_strands": int(len(pts) - kept_untouched)}}
    return dataclasses.replace(groom, points=pts.astype(np.float32), radius=rad.astype(np.float32), params=params)


def _respace_pressed(before: np.ndarray, pts: np.ndarray, rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Strands the press moved, resampled along their length (the groom's spacing, root kept and
    repeated): pressing can pile control points up on the same bit of skin, and a cubic segment
    between nearly coincident points has a tangent float32 storage cannot pin down (the
    validator's hair_orientation re-derivation)."""
    moved = np.nonzero((np.abs(pts - before) > 1e-9).any(axis=(1, 2)))[0]
    if not len(moved):
        return pts, rad
    k = pts.shape[1]
    new_p, new_r = _resample(pts[moved, 1:], rad[moved, 1:], k)
    pts, rad = pts.copy(), rad.copy()
    pts[moved], rad[moved] = new_p, new_r
    return pts, rad


UNKINK_PASSES = 4


def _below_rim(h: Headwear, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, delta) of points q (M, 3): t as _t_of gives it (<= 0 below the rim) and how far below
    the rim each lies, as arc length from C (0 at or above the rim)."""
    az, t, r = _t_of(h, q)
    az_rim = _azimuth(h.rim_dirs)
    order = np.argsort(az_rim)
    el_rim = np.interp(az, az_rim[order], np.arcsin(np.clip(h.rim_dirs[order, 1], -1, 1)), period=2 * np.pi)
    el = np.arcsin(np.clip((q[:, 1] - h.centre[1]) / np.maximum(r, 1e-9), -1, 1))
    return t, np.maximum(el_rim - el, 0.0) * r


def _band_limit(h: Headwear, q: np.ndarray) -> np.ndarray:
    """(M,) how far off the skin points q may stand and keep the press's bound (_press's allowed
    clearance where it presses in full; no bound above the rim or below the blend)."""
    t, delta = _below_rim(h, q)
    allowed = min(max(h.params.ease_cm - TUCK_INSET_CM, 0.1), TUCK_BAND_CM) + TUCK_FLARE * delta
    return np.where((t <= 0) & (delta < 0.5 * TUCK_BLEND_CM), allowed, np.inf)


def _unkink(h: Headwear, pts: np.ndarray, col) -> np.ndarray:
    """Control points where a strand turns back on itself (over 90 degrees: the press folded it)
    moved to the midpoint of their neighbours, pushed out of the head, up to UNKINK_PASSES times;
    a cubic B-spline through a fold has a cusp whose tangent the validator cannot re-derive."""
    pts = pts.copy()
    for _ in range(UNKINK_PASSES):
        d = np.diff(pts[:, 1:], axis=1)
        d = d / np.maximum(np.linalg.norm(d, axis=2, keepdims=True), 1e-12)
        s, j = np.nonzero((d[:, 1:] * d[:, :-1]).sum(-1) < 0.0)  # a fold at pts[s, j + 2]
        if not len(s):
            break
        mid = 0.5 * (pts[s, j + 1] + pts[s, j + 3])
        mid = col.push_out(mid, np.full(len(s), 0.02))
        ok = ~hidden(h, mid, RIM_LIP_CM) & (col.clearance(mid)[0] <= _band_limit(h, mid) + 0.05)  # the press (about) holds
        if not ok.any():
            break
        pts[s[ok], j[ok] + 2] = mid[ok]
    return pts


def _trim_once(h: Headwear, pts: np.ndarray, rad: np.ndarray, col) -> tuple[np.ndarray, np.ndarray, bool]:
    """One pass: strands with points in the hidden volume cut after their last hidden point,
    resampled and tucked; untouched strands first, in their order, then the trimmed ones."""
    n, k, _ = pts.shape
    hid = hidden(h, pts.reshape(-1, 3), TRIM_PAD_CM).reshape(n, k)
    touched = hid.any(axis=1)
    if not touched.any():
        return pts, rad, False
    idx = np.nonzero(touched)[0]
    last = (k - 1) - np.argmax(hid[idx, ::-1], axis=1)  # each touched strand's last hidden point
    out = idx[last < k - 2]  # at least two points after it
    last = last[last < k - 2]
    a, b = pts[out, last], pts[out, last + 1]
    lo, hi = np.zeros(len(out)), np.ones(len(out))
    for _ in range(20):  # where the control polygon leaves the hidden volume (bisection)
        mid = 0.5 * (lo + hi)
        inside = hidden(h, a + mid[:, None] * (b - a), TRIM_PAD_CM)
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    start = a + hi[:, None] * (b - a)
    # The remaining polyline, padded with its tip to k points (the tail is at most k - 1 long).
    cols = np.clip(last[:, None] + 1 + np.arange(k - 1)[None, :], 0, k - 1)
    poly = np.concatenate([start[:, None], pts[out[:, None], cols]], 1)
    prad = np.concatenate([rad[out, last][:, None], rad[out[:, None], cols]], 1)
    long_enough = np.linalg.norm(np.diff(poly, axis=1), axis=2).sum(axis=1) >= MIN_EMERGING_CM  # no stubs
    out, poly, prad = out[long_enough], poly[long_enough], prad[long_enough]
    new_p, new_r = _resample(poly, prad, k)
    keep = ~touched
    return np.concatenate([pts[keep], new_p]), np.concatenate([rad[keep], new_r]), True


def _press(h: Headwear, p: np.ndarray, col) -> np.ndarray:
    """Strands (M, k, 3) pressed to the head under and just below the hat's band: a point
    delta cm below the rim (arc length from C) may stand at most the rim's inner band
    (ease - TUCK_INSET_CM) + TUCK_FLARE * delta off the skin (HeadCollider), in full down to half
    of TUCK_BLEND_CM below the rim and fading out (smoothstep) to TUCK_BLEND_CM, then is pushed back out of the head; a point that would land in
    the hidden volume keeps its place. Long hair then leaves the rim close to the head and hangs,
    short hair around the rim lies flat instead of standing out from under the hat."""
    flat = p.reshape(-1, 3)
    t, delta = _below_rim(h, flat)
    f = np.clip((delta - 0.5 * TUCK_BLEND_CM) / (0.5 * TUCK_BLEND_CM), 0.0, 1.0)
    w = 1.0 - f * f * (3 - 2 * f)  # full press down to half the blend, then fading out
    # The skin's distance only where the press can act (below the rim, within the blend): most of
    # a long groom hangs below it, and the nearest-sample queries were most of the hat's cost.
    reach = np.nonzero((w > 0) & (t <= 0))[0]
    d, n = col.clearance(flat[reach])
    allowed = min(max(h.params.ease_cm - TUCK_INSET_CM, 0.1), TUCK_BAND_CM) + TUCK_FLARE * delta[reach]
    excess = np.maximum(d - allowed, 0.0) * w[reach]
    moved = excess > 1e-6
    if not moved.any():
        return p
    sel = reach[moved]
    q = flat.copy()
    q[sel] = col.push_out(flat[sel] - excess[moved, None] * n[moved], np.full(len(sel), 0.02))
    moved = np.zeros(len(flat), bool)
    moved[sel] = True
    # Pressed in along the normal, a point just under the rim rises in elevation and can land in the
    # hidden volume: it is pressed lower instead (in steps down the head), not left standing out.
    # Checked against the volume grown by the rim's lower lip (RIM_LIP_CM): a pressed point lands below it.
    bad = np.nonzero(moved & hidden(h, q, RIM_LIP_CM))[0]
    for _ in range(PRESS_DROP_STEPS):
        if not len(bad):
            break
        lower = col.push_out(q[bad] - [0.0, PRESS_DROP_CM, 0.0], np.full(len(bad), 0.02))
        ok = ~hidden(h, lower, RIM_LIP_CM)
        q[bad] = lower
        bad = bad[~ok]
    q[bad] = flat[bad]  # still under the hat (rare): kept where it was
    return q.reshape(p.shape)
