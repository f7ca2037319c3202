"""Procedural garments as offset surfaces over the torso (torso.py), and their fabric textures.

A garment is a grid over the torso's columns (plus one duplicated column, so its texture wraps
without a seam in u) from a neckline parameter t_n(column) down to the torso's bottom, pushed
out along the torso's normal by the fabric's thickness (a ribbed band at the neckline stands a
little prouder). It samples the torso's own surface function, so it follows any body shape.

Kinds (NECKLINES): crew (a round neck close to the base of the neck), vneck (a V at the front).
Fabric (FABRICS): a tiling texture, jersey (knit loops), rib (vertical knit ribs) or twill
(diagonal weave), times a seeded colour from PALETTE, with an optional striped print. The
material is Mitsuba's `principled` with sheen (render/contributors/body.py): Mitsuba 3 has no
cloth BSDF; sheen gives the grazing-angle brightening of fibres, a high roughness the matte body.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .torso import TorsoFrame, surface
# Linear Rec.709 base colours of common garment dyes (plausible, not measured).
PALETTE = {
    "black": (0.02, 0.02, 0.022), "white": (0.70, 0.70, 0.68), "heather_grey": (0.25, 0.25, 0.25),
    "navy": (0.02, 0.03, 0.09), "red": (0.40, 0.03, 0.03), "olive": (0.12, 0.13, 0.04),
    "burgundy": (0.16, 0.02, 0.04), "sky_blue": (0.20, 0.35, 0.55), "mustard": (0.50, 0.32, 0.04),
    "forest": (0.02, 0.09, 0.04), "beige": (0.45, 0.36, 0.25), "pink": (0.60, 0.25, 0.30),
}
GARMENT_ROWS = 20
TEXTURE_RES = 128  # texels per tile (fixed: the scene's bitmap keeps its size, no rebuild)
TILE_CM = 6.0  # one texture tile spans this many cm of fabric
RIB_BAND_CM = 0.15  # extra thickness of the neckline's ribbed band


@dataclass(frozen=True)
class GarmentParams:
    neckline: str
    fabric: str
    colour: str
    rgb: tuple  # linear base colour after the identity's jitter
    stripes: bool
    stripe_rgb: tuple
    stripe_period_cm: float
    thickness_cm: float
    neck_drop: float  # how far below the neck the neckline sits (torso parameter units)

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["rgb"], d["stripe_rgb"] = list(map(float, self.rgb)), list(map(float, self.stripe_rgb))
        return d


def neckline_t(frame: TorsoFrame, g: GarmentParams) -> np.ndarray:
    """(N,) the torso parameter where the garment starts, per column: lower at the front."""
    e = frame.p3 - frame.pivot
    ang = np.arctan2(e[:, 0], e[:, 2])  # 0 = straight ahead
    front = np.clip(np.cos(ang), 0.0, 1.0)
    t = g.neck_drop + 0.10 * front ** 2
    if g.neckline == "vneck":
        t = t + 0.55 * np.clip(1.0 - np.abs(ang) / np.radians(38.0), 0.0, 1.0) ** 1.3
    return t


def garment_grid(frame: TorsoFrame, g: GarmentParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(points (M, 3), t (M,), uv (M, 2), faces (F, 3)) of the garment in model space, column-major
    over N + 1 columns (the last repeats the first with u = 1)."""
    n = len(frame.p0)
    t0 = neckline_t(frame, g)
    s = np.linspace(0.0, 1.0, GARMENT_ROWS) ** 1.6
    t = t0[:, None] + (2.0 - t0[:, None]) * s[None, :]  # (N, K)
    p = surface(frame, t)
    nrm = _normals(frame, t)
    # Thickness plus a ribbed band over the first centimetre below the neckline.
    arc = np.concatenate([np.zeros((n, 1)), np.cumsum(np.linalg.norm(np.diff(p, axis=1), axis=2), axis=1)], axis=1)
    off = g.thickness_cm + RIB_BAND_CM * (arc < 1.0)
    p = p + nrm * off[..., None]
    cols = np.r_[np.arange(n), 0]
    p, t, arc = p[cols], t[cols], arc[cols]
    circ = float(np.sum(np.linalg.norm(frame.p3 - np.roll(frame.p3, -1, 0), axis=1)))
    u = np.repeat(np.linspace(0.0, 1.0, n + 1), GARMENT_ROWS) * (circ / TILE_CM)
    v = arc.ravel() / TILE_CM
    faces = open_grid_faces(n + 1, GARMENT_ROWS)
    return (p.reshape(-1, 3).astype(np.float32), t.ravel(), np.stack([u, v], axis=1).astype(np.float32), faces)


def open_grid_faces(n_cols: int, n_rows: int) -> np.ndarray:
    c, r = np.meshgrid(np.arange(n_cols - 1), np.arange(n_rows - 1), indexing="ij")
    a = (c * n_rows + r).ravel()
    b, d = a + 1, a + n_rows
    e = d + 1
    return np.concatenate([np.stack([a, b, d], 1), np.stack([b, e, d], 1)]).astype(np.uint32)  # CCW from outside


def _normals(frame: TorsoFrame, t: np.ndarray, h: float = 1e-3) -> np.ndarray:
    """Outward unit normals of the torso surface at per-column parameters t (N, K)."""
    dt = surface(frame, t + h) - surface(frame, t - h)
    dc = _column_neighbour(frame, t, +1) - _column_neighbour(frame, t, -1)
    n = np.cross(dc, dt)
    radial = surface(frame, t) - frame.pivot
    radial[..., 1] = 0.0
    if np.sum(np.einsum("nkj,nkj->nk", n, radial)) < 0:
        n = -n
    return n / np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-9)


def _column_neighbour(frame: TorsoFrame, t: np.ndarray, step: int) -> np.ndarray:
    """Points of column c + step evaluated at column c's parameters (wrapping)."""
    shifted = np.roll(t, step, axis=0)  # row c + step of `shifted` holds column c's t
    return np.roll(surface(frame, shifted), -step, axis=0)


def fabric_texture(g: GarmentParams, rng: np.random.Generator) -> np.ndarray:
    """(TEXTURE_RES, TEXTURE_RES, 3) float32 linear albedo of one tile of the garment's fabric."""
    r = TEXTURE_RES
    y, x = np.meshgrid(np.arange(r) + 0.5, np.arange(r) + 0.5, indexing="ij")
    period = r / 32.0  # 32 stitches per tile (~2 mm each)
    if g.fabric == "jersey":  # rows of V-shaped knit loops
        k = np.abs(((x / period) % 1.0) - 0.5) * 2.0
        h = 0.5 + 0.5 * np.cos(2 * np.pi * (y / period + 0.5 * k))
    elif g.fabric == "rib":  # vertical ribs: alternate raised and sunken wales
        h = 0.5 + 0.5 * np.cos(2 * np.pi * x / (1.5 * period)) ** 3
    else:  # twill: diagonal wales
        h = 0.5 + 0.5 * np.cos(2 * np.pi * (x + y) / period)
    # Yarn irregularity: per-stitch noise (melange), tiled so the texture wraps.
    cells = rng.uniform(-1.0, 1.0, size=(32, 32))
    noise = cells[(y / period).astype(int) % 32, (x / period).astype(int) % 32]
    shade = 0.82 + 0.18 * h + 0.05 * noise
    return dyed(g, shade)


def dyed(g: GarmentParams, shade: np.ndarray) -> np.ndarray:
    """The garment's colour (and stripe print) times a (TEXTURE_RES, TEXTURE_RES) weave shade."""
    r = shade.shape[0]
    base = np.broadcast_to(np.asarray(g.rgb, np.float32), (r, r, 3))
    if g.stripes:
        # A print repeating every stripe_period_cm; the tile must hold whole periods.
        y = (np.arange(r) + 0.5)[:, None]  # texel rows: stripes run across the tile
        per = TILE_CM / max(1, round(TILE_CM / g.stripe_period_cm))
        band = ((y / r * TILE_CM) % per) < 0.45 * per
        base = np.where(band[..., None], np.asarray(g.stripe_rgb, np.float32), base)
    return np.clip(base * shade[..., None], 0.0, 1.0).astype(np.float32)
