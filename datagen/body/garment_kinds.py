"""Garment kinds beyond the T-shirt: a collared shirt, a hoodie (hood down), a crew sweater and an
open jacket over the T-shirt (its shell, collar and lapels: jacket.py).

Each kind is the T-shirt's offset body (garment.garment_grid, its fabric tile and colour draws)
plus trims of its own, closed meshes with real thickness over the torso (shapes.py), all of them
part `garment`:

  collared_shirt  a fold-over collar (a stand rising from the neckline to the base of the neck,
                  a rounded fold, a fall lying back down over it onto the shoulders, its points
                  spread at the front), a placket down the front with 2-3 buttons; pique knit.
  hoodie          a thick fleece body; the hood down: a bunched roll of fabric lying on the
                  shoulders and upper back around the base of the neck, tapering into the
                  neckline at the front; optional drawstrings hanging down the chest.
  sweater         a thick chunky knit (cable columns) body and a thick ribbed neck band.
  jacket          the T-shirt as it is (the inner layer) under an open shell, a bomber's rib
                  collar or a blazer's collar and lapels; denim, wool or leather (jacket.py).

Every trim point is built at a torso point (fractional column s, parameter t) pushed out along
the torso's normal by more than the garment's own thickness, and carries that t: it is posed with
the torso's pose blend (torso.pose_body) exactly as the garment under it, so it stays on it (and
off the neck) as the head turns. Draws: STAGE_GARMENT_EXTRA (the T-shirt's STAGE_GARMENT stream is
drawn as before, so every other draw of an identity is unchanged).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from . import jacket, shapes
from .garment import GarmentParams, TEXTURE_RES, TILE_CM, dyed, neckline_t
from .names import TRIM_ORDER  # noqa: F401  (re-exported: the trims' numbering order)
from .torso import TorsoFrame

# Trim slots (one scene mesh each, fixed size; names = USD prims /World/Body/Garment<Name>).
TRIMS = {"collared_shirt": ("Yoke", "Collar", "Buttons"), "hoodie": ("Yoke", "Hood", "Cords"), "sweater": ("Yoke", "Band"),
         "jacket": ("Jacket", "JacketCollar")}
KIND_FABRIC = {"collared_shirt": "pique", "hoodie": "fleece", "sweater": "cable"}
COLLAR_U, COLLAR_V = 72, 14  # around the neck, across the profile (stand, fold, fall)
PLACKET_U, PLACKET_V = 4, 8
MAX_BUTTONS, BUTTON_RING = 3, 12
HOOD_U, HOOD_RING = 56, 18
CORD_L, CORD_RING = 14, 6
BAND_U, BAND_V = 96, 8
YOKE_U, YOKE_V = 96, 8
NECK_MARGIN_CM = 1.6  # a collar or band sits where the neck is this much wider than higher up
BUTTON_COLOURS = {"white": (0.75, 0.74, 0.70), "ivory": (0.62, 0.56, 0.44), "black": (0.02, 0.02, 0.02),
                  "brown": (0.12, 0.06, 0.03)}


@dataclass(frozen=True)
class GarmentStyle:
    """A garment kind's own draws (None on an identity's BodyAssets for a T-shirt)."""

    kind: str
    extra_thickness_cm: float  # added to the T-shirt thickness draw (knits are thicker)
    collar_width_cm: float = 0.0  # fall at the back; the points are longer
    collar_tip_cm: float = 0.0
    buttons: int = 0
    button_colour: str = ""
    hood_size_cm: float = 0.0  # half-height of the roll at the back
    drawstrings: bool = False
    cord_length_cm: float = 0.0
    band_width_cm: float = 0.0
    knit_phase: float = 0.0
    # The jacket's (jacket.sample_jacket): sub-style, shell fabric and colour, the opening's shape.
    jacket_style: str = ""
    jacket_fabric: str = ""
    jacket_colour: str = ""
    jacket_rgb: tuple = ()
    top_deg: float = 0.0
    opening_deg: float = 0.0
    break_cm: float = 0.0
    gap_cm: float = 0.0
    collar_height_cm: float = 0.0
    lapel_width_cm: float = 0.0

    def to_dict(self) -> dict:
        out = {k: v for k, v in dataclasses.asdict(self).items()
               if (v != () if isinstance(v, tuple) else v not in (0.0, 0, "", False)) or k == "kind"}
        if "jacket_rgb" in out:
            out["jacket_rgb"] = [float(c) for c in out["jacket_rgb"]]
        return out


def sample_style(section, rng: np.random.Generator) -> GarmentStyle | None:
    """The kind (clothing.kinds) and its draws; None for a T-shirt. One draw order for every kind."""
    names = list(section.kinds)
    probs = np.array([section.kinds[n] for n in names], np.float64)
    kind = names[int(rng.choice(len(names), p=probs / probs.sum()))]
    u = rng.uniform(size=8)
    if kind == "tshirt":
        return None
    if kind == "collared_shirt":
        return GarmentStyle(kind, extra_thickness_cm=0.05, collar_width_cm=3.6 + 1.0 * u[0],
                            collar_tip_cm=6.0 + 1.5 * u[1], buttons=2 + int(u[2] < 0.5),
                            button_colour=sorted(BUTTON_COLOURS)[int(u[3] * len(BUTTON_COLOURS))])
    if kind == "jacket":
        return GarmentStyle(kind, extra_thickness_cm=0.0, **jacket.sample_jacket(u, rng))
    if kind == "hoodie":
        return GarmentStyle(kind, extra_thickness_cm=0.35 + 0.3 * u[0], hood_size_cm=2.2 + 0.9 * u[1],
                            drawstrings=bool(u[2] < 0.7), cord_length_cm=13.0 + 7.0 * u[3], knit_phase=u[4])
    return GarmentStyle(kind, extra_thickness_cm=0.45 + 0.35 * u[0], band_width_cm=2.0 + 1.0 * u[1], knit_phase=u[4])


def styled_params(g: GarmentParams, style: GarmentStyle) -> GarmentParams:
    """The T-shirt draws adapted to the kind: its fabric, thicker knits, a round neckline (under a
    jacket the T-shirt is worn as drawn)."""
    if style.kind == "jacket":
        return g
    drop = g.neck_drop * (0.5 if style.kind == "collared_shirt" else 1.0)
    return dataclasses.replace(g, neckline="crew", fabric=KIND_FABRIC[style.kind], neck_drop=drop,
                               thickness_cm=g.thickness_cm + style.extra_thickness_cm,
                               stripes=g.stripes and style.kind == "collared_shirt")


@dataclass(frozen=True)
class Trim:
    """One closed trim mesh in model space (a USD prim /World/Body/Garment<name>)."""

    name: str
    points: np.ndarray  # (V, 3) float32
    t: np.ndarray  # (V,) torso parameter of each point's anchor (pose blend)
    faces: np.ndarray  # (F, 3) uint32
    uv: np.ndarray  # (V, 2) float32, in texture tiles
    rgb: tuple  # base colour (buttons, cords) or the dye (fabric trims: the texture carries it)


def slot_sizes(name: str) -> tuple[int, int]:
    """(vertices, faces) of a trim's fixed scene slot (the largest that trim can be)."""
    if name == "Collar":
        return _add(_slab_size(COLLAR_U, COLLAR_V), _slab_size(PLACKET_U, PLACKET_V))
    if name == "Band":
        return _slab_size(BAND_U, BAND_V, closed_u=True)
    if name == "Yoke":
        return _slab_size(YOKE_U, YOKE_V, closed_u=True)
    if name == "Jacket":
        return _slab_size(jacket.JACKET_U, jacket.JACKET_V)
    if name == "JacketCollar":  # the larger of the bomber's rib collar and the blazer's collar + 2 lapels
        lapel = _slab_size(jacket.LAPEL_L, jacket.LAPEL_W)
        blazer = _add(_add(_slab_size(jacket.JCOLLAR_U, jacket.BLAZER_COLLAR_V), lapel), lapel)
        bomber = _slab_size(jacket.JCOLLAR_U, jacket.JCOLLAR_V)
        return max(blazer[0], bomber[0]), max(blazer[1], bomber[1])
    rings = {"Buttons": (MAX_BUTTONS, 2, BUTTON_RING), "Hood": (1, HOOD_U, HOOD_RING), "Cords": (2, CORD_L, CORD_RING)}
    k, n_l, n_r = rings[name]
    return k * (n_l * n_r + 2), k * 2 * n_l * n_r  # shapes.tube: sides, closing seam and two caps


def _slab_size(nu: int, nv: int, closed_u: bool = False) -> tuple[int, int]:
    """shapes.slab's (vertices, faces): two sheets and the border strips."""
    cu = nu if closed_u else nu - 1
    faces = 4 * cu * (nv - 1) + 4 * cu + (0 if closed_u else 4 * (nv - 1))
    return 2 * nu * nv, faces


def _add(a: tuple[int, int], b: tuple[int, int]) -> tuple[int, int]:
    return a[0] + b[0], a[1] + b[1]


def build_trims(frame: TorsoFrame, g: GarmentParams, style: GarmentStyle, neck: shapes.NeckProfile) -> list[Trim]:
    """The kind's trims in model space (g: the styled garment params; neck: the identity's neck
    above the cut, which collars and bands climb)."""
    t0_cols = neckline_t(frame, g)
    n = len(t0_cols)

    def t0(s):  # the neckline at fractional columns
        ext = np.r_[t0_cols, t0_cols[0]]
        return np.interp(np.mod(s, n), np.arange(n + 1), ext)

    lift = g.thickness_cm  # the garment body's offset from the torso
    body = _Body(frame, neck, t0)
    if style.kind == "collared_shirt":
        return [_yoke(body, lift, g, 0.0), _collar(body, lift, g, style), _buttons(frame, t0, lift, style)]
    if style.kind == "jacket":
        rgb = style.jacket_rgb
        collar = jacket.blazer_collar if style.jacket_style == "blazer" else jacket.bomber_collar
        return [_trim("Jacket", jacket.shell(body, g, style), rgb), _trim("JacketCollar", collar(body, g, style), rgb)]
    if style.kind == "hoodie":
        out = [_yoke(body, lift, g, -1.2), _hood(body, lift, g, style)]
        if style.drawstrings:
            out.append(_cords(frame, t0, lift, g, style))
        return out
    return [_yoke(body, lift, g, -style.band_width_cm + 0.6), _band(body, lift, g, style)]


class _Body:
    """Points on the body by angle and up-coordinate q (cm of surface arc from the neck's cut: q < 0
    down the torso, q > 0 up the neck), lifted along its normal."""

    def __init__(self, frame, neck, t0):
        self.frame, self.neck, self.t0 = frame, neck, t0

    def base_q(self, theta):
        """Where a collar or band meets the neck proper (up-coordinate): lower at the throat."""
        front = np.clip(np.cos(theta), 0.0, 1.0)
        return shapes.neck_level(self.neck, theta, NECK_MARGIN_CM) * (1.0 - 0.5 * front ** 1.2)  # a round front

    def neckline_q(self, theta):
        s = shapes.column_of_angle(self.frame, theta)
        return -shapes.arc_from_loop(self.frame, s, self.t0(s))

    def sheet(self, theta, q, h):
        """(points, normals, t) of shape theta's: t is the pose blend's parameter (0 on the neck)."""
        shp = np.broadcast_shapes(np.shape(theta), np.shape(q), np.shape(h))
        theta, q, h = (np.broadcast_to(np.asarray(x, np.float64), shp).ravel() for x in (theta, q, h))
        s = shapes.column_of_angle(self.frame, theta)
        below = q <= 0
        t = np.where(below, shapes.t_shift(self.frame, s, 0.0, np.maximum(-q, 0.0)), 0.0)
        p = shapes.at(self.frame, s, t)
        n = shapes.normal_at(self.frame, s, t)
        if np.any(~below):
            pn, nn = shapes.neck_at(self.neck, theta[~below], q[~below])
            p[~below], n[~below] = pn, nn
        p = p + n * h[:, None]
        return p.reshape(shp + (3,)), n.reshape(shp + (3,)), t.reshape(shp)

    def slab(self, theta, q, h, thickness, closed_u=False):
        mid, nrm, t = self.sheet(theta, q, h)
        sn = _sheet_normals(mid, nrm)
        pts, faces, _ = shapes.slab(mid, sn, thickness, closed_u=closed_u)
        return pts, np.tile(t.ravel(), 2), faces, np.tile(_uv(mid), (2, 1))


def _trim(name, built, rgb) -> Trim:
    pts, tt, faces, uv = built
    return Trim(name, pts.astype(np.float32), tt, faces.astype(np.uint32), uv.astype(np.float32), tuple(rgb))


def _sheet(frame, s, t, h):
    """Points (shape of s) at torso (s, t) pushed out by h along the normal, and those normals."""
    shp = np.shape(s)
    s, t, h = (np.broadcast_to(np.asarray(x, np.float64), shp).ravel() for x in (s, t, h))
    nrm = shapes.normal_at(frame, s, t)
    p = shapes.at(frame, s, t) + nrm * h[:, None]
    return p.reshape(shp + (3,)), nrm.reshape(shp + (3,))


def _sheet_normals(mid: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Unit normals of a (U, V, 3) sheet from its own tangents, turned to agree with ref."""
    du = np.gradient(mid, axis=0)
    dv = np.gradient(mid, axis=1)
    n = np.cross(du, dv)
    n = np.where((np.einsum("uvj,uvj->uv", n, ref) < 0)[..., None], -n, n)
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-9)


def _uv(mid: np.ndarray) -> np.ndarray:
    """(U*V, 2) texture coordinates: arc length along u and along v, in tiles."""
    au = np.concatenate([np.zeros((1, mid.shape[1])), np.cumsum(np.linalg.norm(np.diff(mid, axis=0), axis=2), 0)])
    av = np.concatenate([np.zeros((mid.shape[0], 1)), np.cumsum(np.linalg.norm(np.diff(mid, axis=1), axis=2), 1)], 1)
    return np.stack([au, av], axis=-1).reshape(-1, 2) / TILE_CM


def _slab_trim(frame, s, t, h, thickness, closed_u=False):
    """(points, t, faces, uv) of a slab whose mid-surface is torso (s, t) lifted by h."""
    mid, nrm = _sheet(frame, s, t, h)
    sn = _sheet_normals(mid, nrm)
    pts, faces, _ = shapes.slab(mid, sn, thickness, closed_u=closed_u)
    tt = np.tile(np.asarray(t, np.float64).ravel(), 2)
    uv = np.tile(_uv(mid), (2, 1))
    return pts, tt, faces, uv


def _yoke(body: _Body, lift, g, top_offset_cm: float) -> Trim:
    """The body's fabric carried from its neckline up over the neck's flare to where the collar
    or band starts (base_q + top_offset_cm): a closed ring lying on the skin at the body's offset."""
    theta = np.linspace(0.0, 2 * np.pi, YOKE_U, endpoint=False)[:, None]
    v = np.linspace(0.0, 1.0, YOKE_V)[None, :]
    qn = body.neckline_q(theta) - 0.6  # under the body's own edge
    top = np.maximum(body.base_q(theta) + top_offset_cm, qn + 0.8)
    q = qn + v * (top - qn)
    h = np.full(q.shape, lift - 0.02)
    pts, tt, faces, uv = body.slab(np.broadcast_to(theta, q.shape), q, h, 0.12, closed_u=True)
    return Trim("Yoke", pts.astype(np.float32), tt, faces, uv.astype(np.float32), g.rgb)


def _collar(body: _Body, lift, g, style) -> Trim:
    """A fold-over collar (stand, fold, fall) and the placket, one mesh."""
    u = np.linspace(0.0, 1.0, COLLAR_U)[:, None]
    v = np.linspace(0.0, 1.0, COLLAR_V)[None, :]
    # The profile: v in [0, 0.35] the stand (from the yoke's top up the neck), [0.35, 0.5] the
    # fold (a half turn outwards), [0.5, 1] the fall (from the fold back down past the stand).
    stand_end, fold_end = 0.35, 0.5
    # Where the collar ends at the front: the stand closes at the centre, the fall's points spread.
    fall_v = np.clip((v - fold_end) / (1 - fold_end), 0.0, 1.0)
    theta_end = np.radians(4.0) + np.radians(4.0) * (v > stand_end) + np.radians(16.0) * fall_v ** 1.2
    theta = theta_end + u * (2 * np.pi - 2 * theta_end)
    front = np.clip(np.cos(theta), 0.0, 1.0)
    q_base = body.base_q(theta) - 0.3  # overlaps the yoke's top
    q_fold = q_base + 3.0 - 1.2 * front ** 2  # the stand: ~3 cm at the back, lower at the throat
    width = np.maximum(style.collar_width_cm + (style.collar_tip_cm - style.collar_width_cm) * front ** 1.5,
                       q_fold - q_base + 1.0)
    q_edge = q_fold - width
    q, h = shapes.fold_over_profile(v, q_base, q_fold, q_edge, lift, stand_end, fold_end,
                             base_h=0.18, fall_lift=0.3, fall_power=0.8)  # base: the yoke's offset
    cp, ct, cf, cuv = body.slab(theta, q, h, 0.16)
    pp, pt, pf, puv = _placket(body.frame, body.t0, lift)
    pts = np.concatenate([cp, pp])
    faces = np.concatenate([cf, pf + len(cp)])
    return Trim("Collar", pts.astype(np.float32), np.r_[ct, pt], faces.astype(np.uint32),
                np.concatenate([cuv, puv]).astype(np.float32), g.rgb)


PLACKET_HALF_CM, PLACKET_CM = 1.5, 13.0


def _placket_top(frame, t0):
    """(t of the placket's top at the centre front, cm between columns there)."""
    s0 = np.zeros(1)
    tn = float(t0(s0)[0]) + 0.02
    return tn, float(shapes.cm_per_column(frame, s0, np.array([tn + 0.2]))[0])


def _placket(frame, t0, lift):
    tn, col = _placket_top(frame, t0)
    u = np.linspace(-1.0, 1.0, PLACKET_U)[:, None]
    v = np.linspace(0.0, 1.0, PLACKET_V)[None, :]
    s = np.broadcast_to(u * PLACKET_HALF_CM / col, (PLACKET_U, PLACKET_V))
    t = shapes.t_shift(frame, s, tn, v * PLACKET_CM)
    h = np.full((PLACKET_U, PLACKET_V), lift + 0.08)
    return _slab_trim(frame, s, t, h, 0.1)


def _buttons(frame, t0, lift, style) -> Trim:
    """2-3 discs on the placket (the slot holds MAX_BUTTONS; unused ones are left out)."""
    tn, _ = _placket_top(frame, t0)
    pts, ts, faces = [], [], []
    r, thick = 0.55, 0.22
    for k in range(style.buttons):
        tb = float(shapes.t_shift(frame, 0.0, tn, 2.2 + 3.6 * k))
        c, n = _sheet(frame, np.zeros(1), np.array([tb]), np.array([lift + 0.14]))
        c, n = c[0], n[0]
        a = np.cross(n, [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        ang = np.linspace(0.0, 2 * np.pi, BUTTON_RING, endpoint=False)
        ring = np.cos(ang)[:, None] * a + np.sin(ang)[:, None] * b
        rings = np.stack([c + r * ring, c + r * ring + thick * n])
        p, f = shapes.tube(rings)
        faces.append(f + sum(len(x) for x in pts))
        pts.append(p)
        ts.append(np.full(len(p), tb))
    pts = np.concatenate(pts)
    return Trim("Buttons", pts.astype(np.float32), np.concatenate(ts), np.concatenate(faces).astype(np.uint32),
                np.zeros((len(pts), 2), np.float32), BUTTON_COLOURS[style.button_colour])


def _hood(body: _Body, lift, g, style) -> Trim:
    """The hood, down: a bunched roll around the back of the neck, tapering into the neckline."""
    theta_end = np.radians(24.0)
    u = np.linspace(0.0, 1.0, HOOD_U)
    theta = theta_end + u * (2 * np.pi - 2 * theta_end)
    back = 0.5 - 0.5 * np.cos(theta)  # 0 at the front, 1 at the back
    taper = np.clip(np.sin(np.pi * u) * 3.0, 0.15, 1.0) ** 0.7  # narrows to both front ends
    size = style.hood_size_cm
    ph = 2 * np.pi * style.knit_phase
    bunch = 1.0 + 0.13 * np.sin(7 * theta + ph) + 0.07 * np.sin(13 * theta + 2.1 * ph)
    a = (1.6 + (2.4 + 1.2 * size) * back ** 0.8) * taper  # half-width along the body (cm)
    b = (0.7 + size * back ** 0.9) * taper * bunch  # half-height off it (cm)
    q_in = body.base_q(theta) - 0.6  # its neck-side edge: at the base of the neck
    qc = q_in - a
    phi = np.linspace(0.0, 2 * np.pi, HOOD_RING, endpoint=False)
    lump = 1.0 + 0.06 * np.sin(3 * phi[None, :] + 5 * theta[:, None] + ph)
    qq = qc[:, None] + a[:, None] * np.cos(phi)[None, :] * lump
    hh = lift + 0.06 + b[:, None] * (1 + np.sin(phi)[None, :]) * lump
    rings, _, tt = body.sheet(np.broadcast_to(theta[:, None], qq.shape), qq, hh)
    pts, faces = shapes.tube(rings)
    t_all = np.r_[tt.ravel(), tt[0].mean(), tt[-1].mean()]
    uv = np.concatenate([_uv(rings), np.zeros((2, 2))])
    return Trim("Hood", pts.astype(np.float32), t_all, faces, uv.astype(np.float32), g.rgb)


def _cords(frame, t0, lift, g, style) -> Trim:
    """Two drawstrings hanging from the front neckline down the chest."""
    pts, ts, faces = [], [], []
    r = 0.22
    for side in (-1.0, 1.0):
        theta = side * np.radians(13.0)
        s = np.full(CORD_L, shapes.column_of_angle(frame, np.array([theta]))[0])
        tn = float(t0(s[:1])[0])
        t = shapes.t_shift(frame, s, tn + 0.01, np.linspace(0.0, 1.0, CORD_L) * style.cord_length_cm)
        c, n = _sheet(frame, s, t, np.full(CORD_L, lift + r + 0.05))
        tan = np.gradient(c, axis=0)
        tan /= np.linalg.norm(tan, axis=1, keepdims=True)
        a = np.cross(tan, n)
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        ang = np.linspace(0.0, 2 * np.pi, CORD_RING, endpoint=False)
        rad = r * (1.0 + 0.35 * (np.linspace(0, 1, CORD_L) > 0.9))[:, None, None]  # the aglet
        rings = c[:, None] + rad * (np.cos(ang)[None, :, None] * a[:, None] + np.sin(ang)[None, :, None] * n[:, None])
        p, f = shapes.tube(rings)
        faces.append(f + sum(len(x) for x in pts))
        pts.append(p)
        ts.append(np.r_[t.repeat(CORD_RING), t[0], t[-1]])
    pts = np.concatenate(pts)
    rgb = tuple(float(x) for x in np.clip(np.asarray(g.rgb) * 0.7 + 0.25, 0, 0.85))  # a paler cord
    return Trim("Cords", pts.astype(np.float32), np.concatenate(ts), np.concatenate(faces).astype(np.uint32),
                np.zeros((len(pts), 2), np.float32), rgb)


def _band(body: _Body, lift, g, style) -> Trim:
    """The sweater's ribbed neck band: a thick closed ring around the base of the neck, over the
    yoke's top, rounded at its top edge and settling onto the yoke at the bottom."""
    theta = np.linspace(0.0, 2 * np.pi, BAND_U, endpoint=False)[:, None]
    v = np.linspace(0.0, 1.0, BAND_V)[None, :]
    top = body.base_q(theta) + 0.6 + 0.4 * np.clip(np.cos(theta), 0.0, 1.0)  # crew: no dip at the throat
    q = top - v * style.band_width_cm
    h = 0.3 + (lift - 0.15) * v + 0.36 * np.sin(np.pi * np.clip(v * 1.1, 0, 1)) ** 0.5
    pts, tt, faces, uv = body.slab(np.broadcast_to(theta, q.shape), q, h, 0.22, closed_u=True)
    return Trim("Band", pts.astype(np.float32), tt, faces, uv.astype(np.float32), g.rgb)


# ------------------------------------------------------------------------------------ fabrics
def kind_texture(g: GarmentParams, style: GarmentStyle, rng: np.random.Generator) -> np.ndarray:
    """(TEXTURE_RES, TEXTURE_RES, 3) linear albedo of one tile of the kind's fabric: pique (a fine
    honeycomb of raised cells), fleece (fine knit loops, heathered) or cable (rope columns on a
    purl ground)."""
    r = TEXTURE_RES
    y, x = np.meshgrid(np.arange(r) + 0.5, np.arange(r) + 0.5, indexing="ij")
    if g.fabric == "pique":
        period = r / 40.0
        cx, cy = (x / period) % 1.0, (y / period + 0.5 * (np.floor(x / period) % 2)) % 1.0
        h = np.clip(1.0 - 2.2 * np.hypot(cx - 0.5, cy - 0.5), 0.0, 1.0) ** 0.6
        shade = 0.80 + 0.20 * h
        cells = rng.uniform(-1.0, 1.0, size=(40, 40))
        shade += 0.03 * cells[(y / period).astype(int) % 40, (x / period).astype(int) % 40]
    elif g.fabric == "fleece":
        period = r / 48.0
        k = np.abs(((x / period) % 1.0) - 0.5) * 2.0
        h = 0.5 + 0.5 * np.cos(2 * np.pi * (y / period + 0.5 * k))
        melange = rng.uniform(-1.0, 1.0, size=(96, 96))[(y / r * 96).astype(int) % 96, (x / r * 96).astype(int) % 96]
        shade = 0.86 + 0.08 * h + 0.08 * melange
    else:
        shade = _cable(x / r, y / r)
    return dyed(g, shade)


def _cable(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Shading of a cable knit over a tile (x, y in [0, 1)): two cable columns of two crossing
    ropes each, knit stitches along the ropes, a darker purl ground between the columns."""
    cols = 2
    cx = (x * cols) % 1.0  # across a cable column
    cy = (y * 2.0) % 1.0  # two twists per tile
    inside = np.abs(cx - 0.5) < 0.34
    off = 0.16 * np.sin(2 * np.pi * cy)
    d1, d2 = np.abs(cx - (0.5 + off)), np.abs(cx - (0.5 - off))
    over = np.cos(2 * np.pi * cy) > 0  # which rope lies on top at this height
    rope = np.where(over, np.clip(1 - d1 / 0.13, 0, 1), np.clip(1 - d2 / 0.13, 0, 1))
    under = np.where(over, np.clip(1 - d2 / 0.13, 0, 1), np.clip(1 - d1 / 0.13, 0, 1))
    rope = np.maximum(rope, 0.75 * under * (rope < 0.05))
    stitch = 0.5 + 0.5 * np.cos(2 * np.pi * (y * 24 + 0.5 * np.abs(((x * 48) % 1.0) - 0.5) * 2))
    purl = 0.5 + 0.5 * np.cos(2 * np.pi * x * 48) * np.cos(2 * np.pi * y * 36)
    ground = 0.62 + 0.12 * purl
    ropes = 0.70 + 0.22 * rope ** 0.7 + 0.08 * stitch * (rope > 0)
    edge = np.abs(np.abs(cx - 0.5) - 0.37) < 0.025  # a sunken purl line beside each column
    out = np.where(inside, np.maximum(ropes * (rope > 0.02) + ground * (rope <= 0.02), ground), ground)
    return np.where(edge, 0.5, out)


def band_texture(g: GarmentParams) -> np.ndarray:
    """The neck band's rib: raised and sunken wales running across the band (along v)."""
    r = TEXTURE_RES
    y, x = np.meshgrid(np.arange(r) + 0.5, np.arange(r) + 0.5, indexing="ij")
    wale = 0.5 + 0.5 * np.cos(2 * np.pi * x / (r / 28.0))
    shade = 0.66 + 0.30 * wale ** 1.5
    return np.clip(np.asarray(g.rgb, np.float32) * shade[..., None], 0.0, 1.0).astype(np.float32)
