"""Expression wrinkles: per-identity crease templates in the skin atlas, blended per sample into
the normal map by the ICT blendshape weights that drive them.

    templates = make_wrinkle_templates(atlas, maps, rng, strength, age)   once per identity
    a = templates.activations(expression)                                  per sample, (K,)
    normal = templates.normal_map(a)                                       None when a == 0

A template is a height field (mm, negative = into the skin) of one kind of dynamic crease,
laid out from the identity's own 3D landmarks on its neutral mesh (the atlas positions):

    forehead_l/_r   horizontal furrows above the brows        browInnerUp, browOuterUp
    glabella        two vertical lines between the brows      browDown
    crows_feet_l/_r lines fanning from the outer eye corners  eyeSquint, cheekSquint, cheekRaiser, mouthSmile
    nasolabial_l/_r the fold from the nose wing to the mouth  mouthSmile, cheekSquint, cheekRaiser
                    corner deepening (groove + cheek bulge)
    bunny_l/_r      short oblique lines on the nose's sides   noseSneer

(_L is the subject's left, +x, as ICT's shapes and the 68 landmarks 42-47.) Everything lives in
one window of the atlas around the templates' support, so a sample re-derives the normals of
that window only and writes back just the texels whose normal can change (the support dilated
by the 3x3 gradient stencil); every other texel keeps the identity's bytes. A sample whose
drivers are all zero gets None: the identity's normal map, untouched, at no cost.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from .appearance import height_to_normal
from .core import EXPRESSION_NAMES

WRINKLE_KINDS = ("forehead_l", "forehead_r", "glabella", "crows_feet_l", "crows_feet_r",
                 "nasolabial_l", "nasolabial_r", "bunny_l", "bunny_r")


def _drivers() -> dict[str, dict[str, float]]:
    d = {"glabella": {"browDown_L": 0.5, "browDown_R": 0.5}}
    for s, S in (("l", "L"), ("r", "R")):
        d[f"forehead_{s}"] = {f"browInnerUp_{S}": 0.6, f"browOuterUp_{S}": 0.4}
        d[f"crows_feet_{s}"] = {f"eyeSquint_{S}": 0.5, f"cheekSquint_{S}": 0.4, f"cheekRaiser_{S}": 0.4,
                                f"mouthSmile_{S}": 0.3}
        d[f"nasolabial_{s}"] = {f"mouthSmile_{S}": 0.7, f"cheekSquint_{S}": 0.3, f"cheekRaiser_{S}": 0.3}
        d[f"bunny_{s}"] = {f"noseSneer_{S}": 1.0}
    return d


DRIVERS = _drivers()
# (K, 57): activation_k = clip(sum_e D[k, e] w_e, 0, 1)
DRIVER_MATRIX = np.zeros((len(WRINKLE_KINDS), len(EXPRESSION_NAMES)), np.float64)
for _k, _kind in enumerate(WRINKLE_KINDS):
    for _name, _w in DRIVERS[_kind].items():
        DRIVER_MATRIX[_k, EXPRESSION_NAMES.index(_name)] = _w
DRIVER_COLUMNS = np.nonzero(DRIVER_MATRIX.any(0))[0]

# Crease depth (mm) at activation 1 and strength 1, and the valley's half-width (Gaussian sigma,
# cm). Expression lines are valleys one to a few millimetres wide: narrower ones average away
# inside a pixel at 256^2 (a valley's bright and dark flanks fall in one pixel) and only alias.
DEPTH_MM = {"forehead": 0.38, "glabella": 0.40, "crows_feet": 0.30, "nasolabial": 0.70, "bunny": 0.25}
WIDTH_CM = {"forehead": 0.13, "glabella": 0.08, "crows_feet": 0.06, "nasolabial": 0.14, "bunny": 0.05}


# Static lines: with age a crease no longer goes when the face relaxes. At `resting` = 1 and age 1
# each kind keeps this share of its activation-1 depth at rest (times the identity's depth
# scale), rising from RESTING_ONSET (the proportions' age, 0..1) by a smoothstep; the nasolabial
# fold and crow's feet are the first to stay, bunny lines never do.
RESTING_SHARE = {"forehead": 0.8, "glabella": 0.6, "crows_feet": 0.9, "nasolabial": 1.0, "bunny": 0.0}
RESTING_ONSET = 0.35


def resting_activations(age: float | None, resting: float) -> np.ndarray:
    """(K,) the activation floor each crease keeps at rest for an identity of this age."""
    if age is None or resting <= 0:
        return np.zeros(len(WRINKLE_KINDS))
    ramp = float(_smoothstep(RESTING_ONSET, 1.0, float(age)))
    return np.array([resting * RESTING_SHARE[k.removesuffix("_l").removesuffix("_r")] * ramp for k in WRINKLE_KINDS])


def _smoothstep(e0, e1, x):
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _wobble(rng, x, amp_cm, wavelengths=(3.0, 1.7)):
    """A smooth seeded 1D offset (a few sinusoids) so lines are not ruler-straight."""
    out = np.zeros_like(x)
    for wl in wavelengths:
        out += amp_cm * np.sin(2 * np.pi * x / wl + rng.uniform(0, 2 * np.pi)) * rng.uniform(0.5, 1.0)
    return out


def _line_bank(rng, coord, period, sigma, n_lo, n_hi):
    """Valleys (0..1) at coord = k * period (k in [n_lo, n_hi]), each line with its own depth."""
    k = np.round(coord / period)
    amp = rng.uniform(0.35, 1.0, n_hi - n_lo + 1)
    kk = np.clip(k, n_lo, n_hi).astype(np.int64) - n_lo
    d = coord - k * period
    inside = (k >= n_lo) & (k <= n_hi)
    return np.where(inside, amp[kk] * np.exp(-0.5 * (d / sigma) ** 2), 0.0)


def _near(p, centre_xy, half_xy):
    """Indices of the points within a box around centre (x, y): each kind is evaluated there only."""
    d = np.abs(p[:, :2] - np.asarray(centre_xy))
    return np.nonzero((d[:, 0] < half_xy[0]) & (d[:, 1] < half_xy[1]))[0]


def _templates_at(p, L, rng) -> dict[str, np.ndarray]:
    """Unit-strength heights (mm, <= 0 mostly) of every kind at points p (N, 3) cm."""
    N = len(p)
    face_w = L[16, 0] - L[0, 0]
    front_all = _smoothstep(L[0, 2] - 2.5, L[0, 2] - 0.5, p[:, 2])
    out = {k: np.zeros(N) for k in WRINKLE_KINDS}
    # forehead: furrows parallel to the brows, 3-5 of them from just above the brow top
    brow_top = L[17:27, 1].max()
    i = _near(p, (0.0, brow_top + 2.8), (0.4 * face_w, 2.9))
    x, y, front = p[i, 0], p[i, 1], front_all[i]
    period = rng.uniform(0.75, 1.05)
    bow = rng.uniform(-0.02, 0.03)  # cm per cm^2: lines a little higher (or lower) at the sides
    fy = y - (brow_top + rng.uniform(0.55, 0.8)) - bow * x * x - _wobble(rng, x, 0.06)
    lines = _line_bank(rng, fy, period, WIDTH_CM["forehead"], 0, int(rng.integers(2, 5)))
    along = 0.55 + 0.45 * np.sin(2 * np.pi * x / rng.uniform(2.0, 3.5) + rng.uniform(0, 2 * np.pi))
    mask = (_smoothstep(brow_top + 0.1, brow_top + 0.7, y) * (1 - _smoothstep(brow_top + 4.0, brow_top + 5.5, y))
            * (1 - _smoothstep(0.26 * face_w, 0.38 * face_w, np.abs(x))) * front)
    fh = -DEPTH_MM["forehead"] * lines * along * mask
    side = _smoothstep(-0.8, 0.8, x)  # left (+x) / right halves, soft in the middle
    out["forehead_l"][i], out["forehead_r"][i] = fh * side, fh * (1 - side)
    # glabella: two near-vertical lines either side of the midline, fanning out upwards
    mid = 0.5 * (L[21] + L[22])
    top = mid[1] - L[27, 1]
    i = _near(p, (mid[0], 0.5 * (L[27, 1] + mid[1]) + 0.5), (1.5, 0.5 * top + 1.5))
    x, y, front = p[i, 0], p[i, 1], front_all[i]
    g = rng.uniform(0.28, 0.5)
    yl = y - L[27, 1]
    gx = np.abs(x - mid[0]) - (g + 0.12 * yl) - _wobble(rng, y, 0.03, (1.3,))
    vert = _smoothstep(-0.1, 0.35, yl) * (1 - _smoothstep(top + 0.2, top + 0.9, yl))
    out["glabella"][i] = -DEPTH_MM["glabella"] * np.exp(-0.5 * (gx / WIDTH_CM["glabella"]) ** 2) * vert * front
    for s, sgn, corner, ala, mouth in (("l", 1.0, 45, 35, 54), ("r", -1.0, 36, 31, 48)):
        # crow's feet: 3-5 lines fanning out from just lateral of the outer eye corner
        c = L[corner, :2] + np.array([sgn * 0.25, 0.0])
        i = _near(p, c + np.array([sgn * 1.05, 0.0]), (1.2, 2.2))
        d = p[i, :2] - c
        r = np.hypot(d[:, 0], d[:, 1])
        theta = np.arctan2(d[:, 1], sgn * d[:, 0])
        n = int(rng.integers(3, 6))
        angles = np.linspace(-0.65, 0.55, n) + rng.uniform(-0.08, 0.08, n)
        fan = np.zeros(len(i))
        for a0, amp in zip(angles, rng.uniform(0.5, 1.0, n)):
            arc = (theta - a0 - 0.08 * np.sin(3.0 * r)) * np.maximum(r, 0.2)  # cm across the line
            fan = np.maximum(fan, amp * np.exp(-0.5 * (arc / WIDTH_CM["crows_feet"]) ** 2))
        mask = (_smoothstep(0.15, 0.45, r) * (1 - _smoothstep(1.3, 2.1, r)) * _smoothstep(-0.1, 0.2, sgn * d[:, 0])
                * front_all[i])
        out[f"crows_feet_{s}"][i] = -DEPTH_MM["crows_feet"] * fan * mask
        # nasolabial: a curved groove from above the nose wing to beside the mouth corner, the
        # cheek bulging over it on the lateral side
        a = np.array([L[ala, 0] + sgn * 0.55, L[ala, 1] + 0.35])
        b = np.array([L[mouth, 0] + sgn * 0.45, L[mouth, 1] - 0.35])
        ctrl = 0.5 * (a + b) + np.array([sgn * rng.uniform(0.25, 0.45), 0.0])
        i = _near(p, 0.5 * (a + b), 0.5 * np.abs(a - b) + 1.4)
        t = np.linspace(0.0, 1.0, 24)[:, None]
        curve = (1 - t) ** 2 * a + 2 * (1 - t) * t * ctrl + t * t * b  # quadratic Bezier
        dd = p[i, None, :2] - curve[None]
        dist2 = np.einsum("nkd,nkd->nk", dd, dd)
        j = np.argmin(dist2, axis=1)
        k = np.arange(len(i))
        lateral = np.sign(dd[k, j, 0] * sgn) * np.sqrt(dist2[k, j])  # + towards the cheek
        tt = t[j, 0]
        ends = _smoothstep(0.0, 0.15, tt) * (1 - _smoothstep(0.8, 1.0, tt)) * (1 - _smoothstep(0.6, 1.2, np.abs(lateral)))
        wn = WIDTH_CM["nasolabial"]
        prof = -np.exp(-0.5 * (lateral / wn) ** 2) + 0.35 * np.exp(-0.5 * ((lateral - 2.5 * wn) / (1.6 * wn)) ** 2)
        out[f"nasolabial_{s}"][i] = DEPTH_MM["nasolabial"] * prof * ends * front_all[i]
        # bunny lines: 2-3 short parallel lines running down and out over the side of the nose
        c = np.array([L[28, 0] + sgn * rng.uniform(0.55, 0.75), L[28, 1] + 0.1])
        ang = np.radians(rng.uniform(-50, -30))
        i = _near(p, c, (1.0, 1.0))
        e_u = np.array([sgn * np.cos(ang), np.sin(ang)])
        e_v = np.array([-e_u[1], e_u[0]])
        u = (p[i, :2] - c) @ e_u
        v = (p[i, :2] - c) @ e_v
        lines = _line_bank(rng, v, 0.22, WIDTH_CM["bunny"], -1, 1)
        mask = (1 - _smoothstep(0.25, 0.55, np.abs(u))) * front_all[i]
        out[f"bunny_{s}"][i] = -DEPTH_MM["bunny"] * lines * mask
    return out


@dataclass
class WrinkleTemplates:
    """One identity's templates in one atlas window (rows r0:r1, columns c0:c1)."""

    window: tuple  # (r0, r1, c0, c1)
    heights: np.ndarray  # (K, h, w) float32 mm at activation 1 and scale 1
    reach: np.ndarray  # (K, h, w) bool: texels whose normal a template can change (support dilated)
    base_disp: np.ndarray  # (h, w) float64: the identity's displacement in the window
    texel_mm: np.ndarray  # (h, w, 2) float64
    base_normal: np.ndarray  # (R, 2R, 3) float32: the identity's normal map
    scale: float  # strength x age factor of this identity
    params: dict  # what was drawn (strength, age, scale, resting), for the record
    build_s: float = 0.0  # what building them cost (timings only, never in a record)
    resting: np.ndarray | None = None  # (K,) activation floor at rest (static lines of age)

    def activations(self, expression) -> np.ndarray:
        """(K,) crease activations in [0, 1] from the 57 ICT weights, never under the identity's
        resting floor (an aged face keeps its lines when it relaxes)."""
        e = np.asarray(expression, np.float64)
        rest = np.zeros(len(WRINKLE_KINDS)) if self.resting is None else self.resting
        if not e[DRIVER_COLUMNS].any():
            return rest.copy()
        return np.maximum(np.clip(DRIVER_MATRIX @ e, 0.0, 1.0), rest)

    def normal_map(self, act) -> np.ndarray | None:
        """(R, 2R, 3) float32 normal map with the active creases, or None when none is active."""
        act = np.asarray(act, np.float64) * self.scale
        on = np.nonzero(act > 0)[0]
        if not len(on):
            return None
        r0, r1, c0, c1 = self.window
        delta = np.tensordot(act[on], self.heights[on].astype(np.float64), axes=1)
        n = height_to_normal(self.base_disp + delta, self.texel_mm)
        reach = self.reach[on].any(0)
        out = self.base_normal.copy()
        win = out[r0:r1, c0:c1]
        win[reach] = n[reach]
        return out


def draw_wrinkle_params(rng: np.random.Generator, section, age: float | None) -> dict:
    """The identity's depth scale: strength ~ U(section.strength), times the age factor when the
    identity has an age (identity.proportions): 1 - age_depth/2 + age_depth * age."""
    strength = float(rng.uniform(*section.strength))
    age_f = 1.0 if age is None else 1.0 - 0.5 * section.age_depth + section.age_depth * float(age)
    out = {"strength": strength, "age": age, "scale": strength * age_f}
    rest = resting_activations(age, getattr(section, "resting", 0.0))
    if rest.any():  # no draw: a pure function of the age, so no stream moves
        out["resting"] = {k: float(v) for k, v in zip(WRINKLE_KINDS, rest) if v > 0}
    return out


def make_wrinkle_templates(atlas, maps, rng: np.random.Generator, section, age: float | None = None) -> WrinkleTemplates:
    """Templates of one identity (atlas: appearance.UVAtlas of its neutral mesh; maps: its
    AppearanceMaps). Draw order fixed: the depth scale, then the templates' shapes."""
    params = draw_wrinkle_params(rng, section, age)
    H, W = atlas.shape
    front = maps.regions.get("front")
    cand = (front > 1e-3) & atlas.padded if front is not None else atlas.padded
    idx = np.flatnonzero(cand.reshape(-1))
    p = atlas.position.reshape(-1, 3)[idx].astype(np.float64)
    L = atlas.landmarks.astype(np.float64)
    t = _templates_at(p, L, rng)
    K = len(WRINKLE_KINDS)
    vals = np.stack([t[k] for k in WRINKLE_KINDS])  # (K, N)
    vals[np.abs(vals) < 1e-6] = 0.0
    rows, cols = np.divmod(idx, W)
    live = np.abs(vals).max(0) > 0
    pad = 2  # one texel of stencil + one of context, so the window's edge texels are never written
    if live.any():
        r0, r1 = max(int(rows[live].min()) - pad, 0), min(int(rows[live].max()) + pad + 1, H)
        c0, c1 = max(int(cols[live].min()) - pad, 0), min(int(cols[live].max()) + pad + 1, W)
    else:
        r0 = r1 = c0 = c1 = 0
    h, w = r1 - r0, c1 - c0
    heights = np.zeros((K, h, w), np.float32)
    sel = live & (rows >= r0) & (rows < r1) & (cols >= c0) & (cols < c1)
    heights[:, rows[sel] - r0, cols[sel] - c0] = vals[:, sel]
    st = np.ones((3, 3), bool)
    reach = np.stack([ndimage.binary_dilation(heights[k] != 0, structure=st) for k in range(K)]) if h and w \
        else np.zeros((K, 0, 0), bool)
    return WrinkleTemplates(window=(r0, r1, c0, c1), heights=heights, reach=reach,
                            base_disp=maps.displacement[r0:r1, c0:c1].astype(np.float64),
                            texel_mm=atlas.texel_mm[r0:r1, c0:c1].astype(np.float64),
                            base_normal=np.ascontiguousarray(maps.normal, np.float32), scale=params["scale"],
                            params=params, resting=resting_activations(age, getattr(section, "resting", 0.0)))


def guide_normals(normal, gt: dict, points_world, topology, wrinkled, base) -> np.ndarray:
    """The denoiser's normal guide (H, W, 3) with the creases in it: on skin pixels, the world
    normal tilted by the change the wrinkled normal map makes there (nearest texel of the hit's
    UV), in the tangent frame Mitsuba's normalmap uses (s along dP/du, t = n x s). Without this
    the guide (geometry only) tells the denoiser the creases are noise and it smooths them away.
    Pixels whose texel the wrinkles leave alone keep their guide exactly."""
    from .facemodel import PART_ID, SKIN_PARTS

    H, W = normal.shape[:2]
    R = wrinkled.shape[0]
    tri = gt["triangle_id"].reshape(-1)
    skin = np.isin(gt["segmentation"].reshape(-1), [PART_ID[p] for p in SKIN_PARTS]) & (tri >= 0)
    px = np.flatnonzero(skin)
    out = np.array(normal, np.float32, copy=True).reshape(-1, 3)
    if not px.size:
        return out.reshape(H, W, 3)
    uv = gt["uv"].reshape(-1, 2)[px].astype(np.float64)
    row = np.clip(np.floor((1.0 - uv[:, 1]) * R).astype(np.int64), 0, R - 1)
    col = np.clip(np.floor(uv[:, 0] * R).astype(np.int64), 0, 2 * R - 1)
    d = wrinkled[row, col].astype(np.float64) - base[row, col]
    moved = np.abs(d).max(1) > 0
    px, d, t_ids = px[moved], d[moved], tri[px[moved]]
    if not px.size:
        return out.reshape(H, W, 3)
    P = np.asarray(points_world, np.float64)[topology.triangles[t_ids]]
    UV = topology.uvs[topology.tri_uvs[t_ids]].astype(np.float64)
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    d1, d2 = UV[:, 1] - UV[:, 0], UV[:, 2] - UV[:, 0]
    det = d1[:, 0] * d2[:, 1] - d2[:, 0] * d1[:, 1]
    det = np.where(np.abs(det) > 1e-14, det, 1e-14)
    dpdu = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) / det[:, None]
    n = out[px].astype(np.float64)
    s = dpdu - n * np.einsum("nk,nk->n", n, dpdu)[:, None]
    s /= np.maximum(np.linalg.norm(s, axis=1, keepdims=True), 1e-12)
    t = np.cross(n, s)
    g = n + d[:, :1] * s + d[:, 1:2] * t + d[:, 2:3] * n
    out[px] = (g / np.maximum(np.linalg.norm(g, axis=1, keepdims=True), 1e-12)).astype(np.float32)
    return out.reshape(H, W, 3)
