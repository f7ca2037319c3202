"""The jacket (clothing.kinds `jacket`): an open outer shell worn over the T-shirt.

The inner layer is the T-shirt itself (garment.garment_grid with the T-shirt's own draws and
fabric tile: what the identity would wear as a T-shirt). Over it, three-part trims of the kind
(garment_kinds.TRIMS["jacket"]), all closed meshes with thickness (shapes.slab):

  Jacket        the shell: lifted past the T-shirt and its neckline band by a gap, from the
                base of the neck down to the torso's bottom, open down the front. The opening's
                half-angle narrows linearly from `top_deg` (where the collar ends, at the base of
                the neck) to `opening_deg` at `break_cm` below it and stays that wide below (worn
                open, unbuttoned), so the T-shirt shows in a V.
  JacketCollar  bomber: a ribbed stand collar around the neck, open where the shell opens;
                blazer: a fold-over collar (a stand up the neck, a fall lying back down on the
                shell's shoulders) ending above two lapels, the shell's front edges turned back
                and lying on it, widest just below the collar's end (the notch between the two)
                and narrowing to nothing at the break.

Fabrics (JACKET_FABRICS by sub-style): denim (a 2/1 twill of indigo warp and ecru weft with
slubs), wool (a fine twill melange) or leather (smooth with a faint pebble grain); seeded colours
from JACKET_PALETTE. Material: Mitsuba's `principled` (no cloth or leather BSDF in Mitsuba 3),
roughness / specular / sheen per fabric (JACKET_LOOK: sheen for the fibres of wool and denim, a
lower roughness and no sheen for leather's soft gloss), set per identity.

Draws: the garment-kind stream (STAGE_GARMENT_EXTRA): the 8 uniforms every kind draws, then the
colour jitter, drawn only for a jacket, after every other kind's draws (other kinds' draws and
the T-shirt's stream do not move).
"""

from __future__ import annotations

import numpy as np

from . import shapes
from .garment import RIB_BAND_CM, TEXTURE_RES

JACKET_U, JACKET_V = 120, 36  # around the body (open at the front), down it
JCOLLAR_U, JCOLLAR_V = 72, 10  # the bomber's rib collar: around the neck, across it
BLAZER_COLLAR_V = 14  # the blazer's collar profile (stand, fold, fall)
LAPEL_L, LAPEL_W = 22, 6  # along the opening's edge, across the lapel
JACKET_STYLES = {"bomber": 0.5, "blazer": 0.5}
JACKET_FABRICS = {"bomber": {"leather": 0.45, "denim": 0.35, "wool": 0.2}, "blazer": {"wool": 0.75, "denim": 0.25}}
# Linear Rec.709 base colours (plausible, not measured).
JACKET_PALETTE = {
    "denim": {"indigo": (0.025, 0.045, 0.12), "mid_blue": (0.07, 0.12, 0.24), "black_denim": (0.03, 0.03, 0.035)},
    "wool": {"charcoal": (0.04, 0.04, 0.045), "navy": (0.015, 0.02, 0.06), "camel": (0.30, 0.19, 0.09),
             "olive": (0.07, 0.08, 0.03), "burgundy": (0.12, 0.02, 0.03), "grey": (0.14, 0.14, 0.14)},
    "leather": {"black": (0.015, 0.014, 0.014), "dark_brown": (0.05, 0.025, 0.012), "cognac": (0.09, 0.032, 0.011)},
}
JACKET_LOOK = {"denim": {"roughness": 0.8, "specular": 0.25, "sheen": 0.35, "sheen_tint": 0.3},
               "wool": {"roughness": 0.9, "specular": 0.15, "sheen": 0.8, "sheen_tint": 0.5},
               "leather": {"roughness": 0.42, "specular": 0.35, "sheen": 0.0, "sheen_tint": 0.0}}
RIB_LOOK = {"roughness": 0.85, "specular": 0.2, "sheen": 0.7, "sheen_tint": 0.4}  # the bomber's knit collar
SHELL_CM = {"denim": 0.25, "wool": 0.35, "leather": 0.18}
LAPEL_CM = 0.2


def _pick(table: dict, u: float) -> str:
    names = list(table)
    cdf = np.cumsum([table[n] for n in names])
    return names[min(int(np.searchsorted(cdf / cdf[-1], u, side="right")), len(names) - 1)]


def sample_jacket(u: np.ndarray, rng: np.random.Generator) -> dict:
    """The jacket's own fields of GarmentStyle from the kind stream's 8 uniforms u, then the
    colour jitter from rng (drawn for a jacket only)."""
    style = _pick(JACKET_STYLES, u[0])
    fabric = _pick(JACKET_FABRICS[style], u[1])
    colours = sorted(JACKET_PALETTE[fabric])
    colour = colours[min(int(u[2] * len(colours)), len(colours) - 1)]
    rgb = np.clip(np.asarray(JACKET_PALETTE[fabric][colour]) * rng.uniform(0.85, 1.15, 3), 0.0, 0.9)
    blazer = style == "blazer"
    u = [float(x) for x in u]
    return dict(jacket_style=style, jacket_fabric=fabric, jacket_colour=colour, jacket_rgb=tuple(rgb.tolist()),
                top_deg=(44.0 if blazer else 34.0) + 6.0 * u[3], opening_deg=12.0 + 10.0 * u[4],
                break_cm=(24.0 if blazer else 30.0) + 8.0 * u[5], gap_cm=0.35 + 0.35 * u[6],
                collar_height_cm=0.0 if blazer else 2.8 + 1.4 * u[7],
                collar_width_cm=3.4 + 1.0 * u[7] if blazer else 0.0,
                lapel_width_cm=6.5 + 2.0 * u[5] if blazer else 0.0)


def shell_lift(g, style) -> float:
    """The shell's mid-surface offset from the torso: past the T-shirt (and its neckline band) by the gap."""
    return g.thickness_cm + RIB_BAND_CM + style.gap_cm + 0.5 * SHELL_CM[style.jacket_fabric]


def _top_q(body, theta):
    return body.base_q(theta) - 0.4  # the shell's top edge: at the base of the neck, under the collar


def _bottom_q(body, theta):
    s = shapes.column_of_angle(body.frame, np.asarray(theta, np.float64))
    return -shapes.arc_from_loop(body.frame, s, np.full(np.shape(s), 1.98))


def _edge(body, style, v):
    """The opening's edge at shell rows v (JACKET_V,): (theta (V,), q (V,)) on the right side (theta > 0)."""
    th_top, th_low = np.radians(style.top_deg), np.radians(style.opening_deg)
    q0, qb0 = _top_q(body, th_top), _bottom_q(body, th_top)
    depth = (q0 - (q0 + (qb0 - q0) * v))  # cm below the opening's top (rows as at the top's angle)
    theta = th_low + (th_top - th_low) * (1.0 - np.clip(depth / style.break_cm, 0.0, 1.0))
    qt, qb = _top_q(body, theta), _bottom_q(body, theta)
    return theta, qt + (qb - qt) * v


def shell_rows() -> np.ndarray:
    return np.linspace(0.0, 1.0, JACKET_V) ** 1.8  # dense near the neck, where it is seen and curved


def shell(body, g, style):
    """(points, t, faces, uv) of the jacket's shell."""
    v = shell_rows()
    th_e, _ = _edge(body, style, v)
    u = np.linspace(0.0, 1.0, JACKET_U)[:, None]
    theta = th_e[None, :] + u * (2 * np.pi - 2 * th_e[None, :])
    qt, qb = _top_q(body, theta), _bottom_q(body, theta)
    q = qt + (qb - qt) * v[None, :]
    h = np.full(q.shape, shell_lift(g, style))
    return body.slab(theta, q, h, SHELL_CM[style.jacket_fabric])


def bomber_collar(body, g, style):
    """A ribbed stand collar around the neck, from inside the shell's top edge up the neck, open at
    the front where the shell opens."""
    outer = shell_lift(g, style) + 0.5 * SHELL_CM[style.jacket_fabric]
    th0 = np.radians(style.top_deg + 1.0)
    u = np.linspace(0.0, 1.0, JCOLLAR_U)[:, None]
    v = np.linspace(0.0, 1.0, JCOLLAR_V)[None, :]
    theta = th0 + u * (2 * np.pi - 2 * th0)
    front = np.clip(np.cos(theta), 0.0, 1.0)
    base = body.base_q(theta)
    # A little lower at the front, its top corners rounded into the ends (not cut square).
    end = np.clip(np.minimum(u, 1.0 - u) / 0.08, 0.0, 1.0)
    corner = 0.45 + 0.55 * np.sqrt(1.0 - (1.0 - end) ** 2)
    top = base + style.collar_height_cm * (1.0 - 0.3 * front) * corner
    q = top - v * (top - (base - 1.0))
    # Close to the neck at the top edge, out over the shell's top at the bottom, rounded at the top.
    h = 0.32 + (outer - 0.1) * v ** 1.5 + 0.25 * np.sin(np.pi * np.clip(v * 1.1, 0, 1)) ** 0.5
    return body.slab(np.broadcast_to(theta, q.shape), q, h, 0.36)


def blazer_collar(body, g, style):
    """The blazer's collar (stand, fold, fall onto the shell) and its two lapels, one mesh."""
    outer = shell_lift(g, style) + 0.5 * SHELL_CM[style.jacket_fabric]
    cp, ct, cf, cuv = _fold_collar(body, outer + LAPEL_CM, style)
    parts = [(cp, ct, cf, cuv)] + [_lapel(body, outer, style, side) for side in (1.0, -1.0)]
    firsts = np.cumsum([0] + [len(p) for p, _, _, _ in parts[:-1]])  # each part's first vertex
    return (np.concatenate([p for p, _, _, _ in parts]), np.concatenate([t for _, t, _, _ in parts]),
            np.concatenate([f + k for (_, _, f, _), k in zip(parts, firsts)]).astype(np.uint32),
            np.concatenate([uv for _, _, _, uv in parts]))


def _fold_collar(body, lift, style):
    """A fold-over collar like the collared shirt's, its fall lying on the shell (lift: the height
    it lies at), its front ends above the lapels' tops."""
    u = np.linspace(0.0, 1.0, JCOLLAR_U)[:, None]
    v = np.linspace(0.0, 1.0, BLAZER_COLLAR_V)[None, :]
    stand_end, fold_end = 0.35, 0.5
    fall_v = np.clip((v - fold_end) / (1 - fold_end), 0.0, 1.0)
    # The stand ends where the shell opens; the fall's end slants back (the notch's upper edge).
    theta_end = np.radians(style.top_deg + 1.0) + np.radians(6.0) * fall_v
    theta = theta_end + u * (2 * np.pi - 2 * theta_end)
    front = np.clip(np.cos(theta), 0.0, 1.0)
    q_base = body.base_q(theta) - 0.8  # inside the shell's top edge
    q_fold = q_base + 3.2 - 1.0 * front ** 2
    q_edge = q_fold - np.maximum(style.collar_width_cm + 1.0 * front, q_fold - q_base + 1.2)
    q, h = shapes.fold_over_profile(v, q_base, q_fold, q_edge, lift, stand_end, fold_end,
                             base_h=0.2, fall_lift=0.25, fall_power=0.7)  # base: on the shell
    return body.slab(theta, q, h, 0.2)


def _lapel(body, outer, style, side: float):
    """One lapel (side +1: theta > 0) lying on the shell along its front edge, from the opening's
    top down to the break: widest (lapel_width_cm) just below the collar's end, then narrowing."""
    a = np.linspace(0.0, 1.0, LAPEL_L)
    q0 = _top_q(body, np.radians(style.top_deg))
    qb0 = _bottom_q(body, np.radians(style.top_deg))
    v = a * min(style.break_cm / max(q0 - qb0, 1e-6), 1.0)
    th_e, q_e = _edge(body, style, v)
    peak = 0.14
    w = np.where(a < peak, 2.5 + (style.lapel_width_cm - 2.5) * (a / peak) ** 0.6,
                 style.lapel_width_cm * np.clip(1.0 - (a - peak) / (1.0 - peak), 0.0, 1.0) ** 0.9 + 0.4)
    # cm -> radians at the edge (the body's own circumference there).
    p0, _, _ = body.sheet(th_e, q_e, np.full(len(a), outer))
    p1, _, _ = body.sheet(th_e + 0.05, q_e, np.full(len(a), outer))
    cm_per_rad = np.linalg.norm(p1 - p0, axis=1) / 0.05
    across = np.linspace(0.0, 1.0, LAPEL_W)[None, :]
    theta = th_e[:, None] - 0.15 / cm_per_rad[:, None] + across * ((w + 0.15) / cm_per_rad)[:, None]
    q = np.broadcast_to(q_e[:, None], theta.shape)
    h = np.full(theta.shape, outer + 0.5 * LAPEL_CM + 0.08)
    return body.slab(theta if side > 0 else 2 * np.pi - theta, q, h, LAPEL_CM)


# ------------------------------------------------------------------------------------ fabrics
def jacket_texture(style, rng: np.random.Generator) -> np.ndarray:
    """(TEXTURE_RES, TEXTURE_RES, 3) linear albedo of one tile of the jacket's fabric."""
    r = TEXTURE_RES
    y, x = np.meshgrid(np.arange(r) + 0.5, np.arange(r) + 0.5, indexing="ij")
    rgb = np.asarray(style.jacket_rgb, np.float32)
    if style.jacket_fabric == "denim":
        period = r / 42.0  # ~1.4 mm per twill line
        twill = 0.5 + 0.5 * np.cos(2 * np.pi * (x + 0.5 * y) / period)  # steep 2/1 diagonal
        slub = rng.uniform(-1.0, 1.0, size=r)[x.astype(int)]  # uneven warp yarns: vertical streaks
        ecru = np.array([0.55, 0.52, 0.45], np.float32)
        # The ecru weft shows between the indigo floats; low contrast: the ~1.4 mm lines are finer
        # than a portrait's pixels and the bitmap has no mip levels (stronger lines alias into moire).
        weft = 0.08 * (1.0 - twill) ** 2
        out = rgb * (0.93 + 0.06 * twill + 0.06 * slub)[..., None] * (1 - weft[..., None]) + ecru * weft[..., None] * 0.35
        return np.clip(out, 0.0, 1.0).astype(np.float32)
    if style.jacket_fabric == "wool":
        period = r / 64.0
        twill = 0.5 + 0.5 * np.cos(2 * np.pi * (x + y) / period)
        cells = rng.uniform(-1.0, 1.0, size=(64, 64))[(y / r * 64).astype(int) % 64, (x / r * 64).astype(int) % 64]
        shade = 0.9 + 0.04 * twill + 0.06 * cells
        return np.clip(rgb * shade[..., None], 0.0, 1.0).astype(np.float32)
    # Leather: a faint pebble grain (cells) over soft blotches (whole periods: the tile wraps).
    cells = rng.uniform(-1.0, 1.0, size=(48, 48))[(y / r * 48).astype(int) % 48, (x / r * 48).astype(int) % 48]
    ph = rng.uniform(0.0, 2 * np.pi, size=3)
    blotch = sum(np.sin(2 * np.pi * (fx * x + fy * y) / r + p) for (fx, fy), p in zip(((1, 1), (2, -1), (1, 3)), ph)) / 3.0
    shade = 0.92 + 0.04 * cells + 0.06 * blotch
    return np.clip(rgb * shade[..., None], 0.0, 1.0).astype(np.float32)


def look(style, trim: str) -> dict:
    """The principled BSDF's scalars of a jacket trim."""
    if trim == "JacketCollar" and style.jacket_style == "bomber":
        return RIB_LOOK
    return JACKET_LOOK[style.jacket_fabric]
