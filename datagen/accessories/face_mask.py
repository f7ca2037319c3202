"""Face masks (surgical, cloth) over the nose, mouth and chin, rebuilt from each sample's posed face.

A mask is taut fabric: it spans the nose's ridge, the cheeks and the chin and bridges every
concavity between them (the lips, the nostrils' wings, the open mouth, the hollow under the
chin). So its surface is not an offset of the skin but of the skin's convex hull, seen from a
centre behind the mouth (MASK_CENTRE, in the head's frame): a grid of directions (azimuth
theta x elevation phi) spans the mask's outline; along each direction the mask lies
CLEARANCE_CM beyond where the ray leaves the hull of the face and neck vertices in that window
(every skin vertex of the window is inside the hull, so behind the mask), then the radii are
smoothed (fabric has no creases) and never brought closer than MIN_CLEARANCE_CM to the hull.

The outline follows landmarks of the posed face: the top edge from the nose bridge (between
Multi-PIE 28 and 29) to the cheekbones below the eyes, the bottom edge under the chin (landmark
8, moved down and back to the throat), the sides at the jaw's landmarks 2 / 14. Recomputed per
sample from the posed mesh in the head's frame, the mask follows the jaw and expressions as
stretched fabric would (it does not slide on the skin: it is re-fitted).

Kinds (MASK_KINDS): `surgical` with three horizontal pleats in the geometry (outward folds, so
they never reach the skin) and a flat top band; `cloth`, fitted (less clearance) with a vertical
centre seam. Ear loops, as worn: on each side the upper loop runs from the mask's upper corner
along the cheek to in front of the ear's top, over the ear's root (under the helix's top) and
down into the groove behind the ear; the lower loop from the lower corner along the jaw under the
lobe and up behind the ear, where the two meet half-way up the ear. The ear is measured on each
posed head (ear_frame: the skin within EAR_DEPTH_CM of the outermost point beside the jaw, as
datagen.accessories.earrings finds the lobes; the skull's side behind it). Each loop's centre
line is a polyline through those waypoints, resampled by arc length, then kept LOOP_GAP_CM
outside the skin (signed distance to the nearest skin triangle, pushed along its gradient, with
a light smoothing between pushes). Colour: a seeded choice of PALETTE by kind; cloth masks may
carry a striped or dotted print (a fixed-size texture).

Geometry has fixed sizes (grid_sizes), whatever the draw, so the scene never rebuilds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .earrings import EAR_Y, EAR_Z  # where an ear is looked for (head frame, cm)
from .skin_distance import clear_of_skin

N_THETA, N_PHI = 41, 37  # grid columns (cheek to cheek), rows (top to bottom)
LOOP_POINTS, LOOP_SIDES = 12, 5
CLEARANCE_CM = {"surgical": 0.35, "cloth": 0.22}
MIN_CLEARANCE_CM = 0.08
PLEATS, PLEAT_DEPTH_CM = 3, 0.22
LOOP_RADIUS_CM = 0.05
LOOP_GAP_CM = 0.03  # the loop's surface off the skin
EAR_DEPTH_CM = 1.2  # the ear: skin within this of the outermost point beside the jaw (the lobes' search
# keeps 2.2 cm, which reaches onto the skull's side; the ear's own extent wants the tighter band)
LOOP_PUSHES = 6
TEXTURE_RES = 64
SMOOTH_ITERATIONS = 12
# Linear base colours (plausible dyes, not measured) per kind.
PALETTE = {"surgical": {"light_blue": (0.30, 0.52, 0.70), "white": (0.72, 0.73, 0.72), "mint": (0.38, 0.62, 0.52)},
           "cloth": {"black": (0.018, 0.018, 0.02), "white": (0.68, 0.68, 0.66), "navy": (0.02, 0.03, 0.10),
                     "grey": (0.22, 0.22, 0.23), "patterned": (0.45, 0.10, 0.10)}}
PRINT_RGB = (0.70, 0.66, 0.55)


@dataclass(frozen=True)
class FaceMaskParams:
    kind: str  # MASK_KINDS
    colour: str  # a PALETTE[kind] name
    rgb: tuple
    print: str  # "none", "stripes", "dots" (cloth "patterned" only)

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["rgb"] = list(map(float, self.rgb))
        return d


@dataclass(frozen=True)
class FaceMaskGeometry:
    points: np.ndarray  # (N_THETA * N_PHI + loop points, 3) float32, the frame given to fit_face_mask
    faces: np.ndarray  # (F, 3) uint32, the sheet first (grid_faces), then the loops
    uv: np.ndarray  # (P, 2) float32
    sheet_vertices: int  # the first sheet_vertices points are the sheet's grid (column-major)


def grid_sizes() -> tuple[int, int]:
    """(points, faces) of every mask: the scene's fixed slot sizes."""
    sheet_v = N_THETA * N_PHI
    sheet_f = 2 * (N_THETA - 1) * (N_PHI - 1)
    loop_v = 4 * LOOP_POINTS * LOOP_SIDES
    loop_f = 4 * (LOOP_POINTS - 1) * LOOP_SIDES * 2
    return sheet_v + loop_v, sheet_f + loop_f


def mask_centre(lm: np.ndarray) -> np.ndarray:
    """The projection centre behind the mouth (head frame): between the jaw's side landmarks, at
    the height of the nose's base."""
    side = 0.5 * (lm[2] + lm[14])
    return np.array([0.0, float(lm[33][1]) - 0.6, float(side[2]) - 2.0])


def _angles(v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(theta, phi, r) of vectors from the centre: azimuth from +Z towards +X, elevation."""
    r = np.linalg.norm(v, axis=-1)
    theta = np.arctan2(v[..., 0], v[..., 2])
    phi = np.arcsin(np.clip(v[..., 1] / np.maximum(r, 1e-9), -1.0, 1.0))
    return theta, phi, r


def _dirs(theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(phi) * np.sin(theta), np.sin(phi), np.cos(phi) * np.cos(theta)], axis=-1)


def outline(lm: np.ndarray, c: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(theta_max, phi_top(theta), phi_bottom(theta)) as functions sampled on the grid's columns."""
    th_side = 0.5 * (abs(_angles(lm[2] - c)[0]) + abs(_angles(lm[14] - c)[0]))
    bridge = 0.45 * lm[28] + 0.55 * lm[29]
    ph_top_c = float(_angles(bridge - c)[1])
    ph_top_s = float(0.5 * (_angles(lm[1] - c)[1] + _angles(lm[15] - c)[1])) - np.radians(3.0)
    # Never above the lower lids: 2.5 degrees below the lowest of them.
    lids = np.array([lm[i] for i in (40, 41, 46, 47)])
    ph_lid = float(_angles(lids - c)[1].min()) - np.radians(2.5)
    chin = lm[8] + np.array([0.0, -1.6, -2.6])
    ph_bot_c = float(_angles(chin - c)[1])
    ph_bot_s = float(0.5 * (_angles(lm[4] - c)[1] + _angles(lm[12] - c)[1])) - np.radians(8.0)
    s = np.linspace(-1.0, 1.0, N_THETA)
    a = np.abs(s)
    top = np.minimum(ph_top_c + (ph_top_s - ph_top_c) * a ** 1.5, np.where(a > 0.18, ph_lid, np.inf))
    top = np.minimum(top, ph_top_c)
    bot = ph_bot_c + (ph_bot_s - ph_bot_c) * a ** 1.6
    return float(th_side), top, bot


def hull_exit(points: np.ndarray, origin: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Distance along each unit direction from `origin` to where it leaves the convex hull of
    `points` (origin must be inside)."""
    from scipy.spatial import ConvexHull

    eq = ConvexHull(points).equations  # n . x + d <= 0 inside
    n, d = eq[:, :3], eq[:, 3]
    nd = np.einsum("gj,fj->gf", dirs.reshape(-1, 3), n, optimize=False)  # (G, F); einsum: no BLAS threads
    lim = -(np.einsum("j,fj->f", origin, n, optimize=False) + d)  # >= 0 inside
    t = np.where(nd > 1e-9, lim[None, :] / np.where(nd > 1e-9, nd, 1.0), np.inf)
    return t.min(axis=1).reshape(dirs.shape[:-1])


def _smooth(r: np.ndarray, iterations: int) -> np.ndarray:
    """Laplacian smoothing of a (N_THETA, N_PHI) grid with its border held (Jacobi steps)."""
    r = r.copy()
    for _ in range(iterations):
        inner = 0.25 * (r[:-2, 1:-1] + r[2:, 1:-1] + r[1:-1, :-2] + r[1:-1, 2:])
        r[1:-1, 1:-1] = 0.5 * r[1:-1, 1:-1] + 0.5 * inner
    return r


def _lift_over(r: np.ndarray, v: np.ndarray, th_max: float, top: np.ndarray, bot: np.ndarray) -> np.ndarray:
    """Raise grid radii so that every vertex `v` (from the centre) inside the outline lies at
    least MIN_CLEARANCE_CM behind the grid's interpolated surface: between grid rays a sharp peak
    (the nose tip) can rise above the chords. Each cell's four corners go up by the largest
    shortfall of a vertex in it, so the interpolation rises by at least that everywhere in it."""
    th, ph, rv = _angles(v)
    col = (th / th_max + 1.0) * 0.5 * (N_THETA - 1)
    ok = (col >= 0) & (col <= N_THETA - 1)
    c0 = np.clip(np.floor(col).astype(int), 0, N_THETA - 2)
    fc = np.clip(col - c0, 0.0, 1.0)
    t_, b_ = top[c0] + (top[c0 + 1] - top[c0]) * fc, bot[c0] + (bot[c0 + 1] - bot[c0]) * fc
    row = (ph - t_) / (b_ - t_) * (N_PHI - 1)
    ok &= (row >= 0) & (row <= N_PHI - 1)
    r0 = np.clip(np.floor(row).astype(int), 0, N_PHI - 2)
    fr = np.clip(row - r0, 0.0, 1.0)
    interp = ((1 - fc) * (1 - fr) * r[c0, r0] + fc * (1 - fr) * r[c0 + 1, r0]
              + (1 - fc) * fr * r[c0, r0 + 1] + fc * fr * r[c0 + 1, r0 + 1])
    short = np.where(ok, rv + MIN_CLEARANCE_CM - interp, 0.0)
    lift = np.zeros_like(r)
    for dc in (0, 1):
        for dr in (0, 1):
            np.maximum.at(lift, (c0 + dc, r0 + dr), np.maximum(short, 0.0))
    return r + lift


def _grid_faces(n_cols: int, n_rows: int) -> np.ndarray:
    c, r = np.meshgrid(np.arange(n_cols - 1), np.arange(n_rows - 1), indexing="ij")
    a = (c * n_rows + r).ravel()
    b, d = a + 1, a + n_rows
    e = d + 1
    # Columns run -theta -> +theta (subject's right to left), rows top -> bottom: CCW seen from outside.
    return np.concatenate([np.stack([a, d, b], 1), np.stack([b, d, e], 1)]).astype(np.int64)


def _loop_tube(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(points, faces) of a thin tube of LOOP_SIDES sides along an open polyline, faces outward."""
    p = np.asarray(path, np.float64)
    tang = np.gradient(p, axis=0)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-9)
    ref = np.where(np.abs(tang[:, 1:2]) < 0.9, np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
    u = np.cross(tang, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(tang, u)
    ang = np.linspace(0.0, 2 * np.pi, LOOP_SIDES, endpoint=False)
    ring = np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * v[:, None, :]
    pts = (p[:, None, :] + LOOP_RADIUS_CM * ring).reshape(-1, 3)
    faces = []
    for i in range(len(p) - 1):
        for k in range(LOOP_SIDES):
            k2 = (k + 1) % LOOP_SIDES
            a, b, c, d = i * LOOP_SIDES + k, i * LOOP_SIDES + k2, (i + 1) * LOOP_SIDES + k, (i + 1) * LOOP_SIDES + k2
            faces += [(a, c, b), (b, c, d)]
    f = np.asarray(faces, np.int64)
    tri = pts[f[0]]
    if np.cross(tri[1] - tri[0], tri[2] - tri[0]) @ (tri.mean(0) - p[0]) < 0:
        f = f[:, [0, 2, 1]]
    return pts, f


def ear_frame(skin: np.ndarray, side: float) -> dict:
    """The ear on one side of a head (`skin` (N, 3) head frame): its top, bottom, front and back
    (y, z extremes of the skin within EAR_DEPTH_CM of the outermost point), the outermost x, and
    the skull's side behind it (the outermost x of the skin 0.4-1.2 cm behind the ear's back, at
    the ear's mid-height)."""
    x = side * skin[:, 0]
    band = (skin[:, 1] > EAR_Y[0]) & (skin[:, 1] < EAR_Y[1]) & (skin[:, 2] > EAR_Z[0]) & (skin[:, 2] < EAR_Z[1]) & (x > 0)
    xmax = float(x[band].max())
    ear = skin[band & (x > xmax - EAR_DEPTH_CM)]
    top, bottom = float(ear[:, 1].max()), float(ear[:, 1].min())
    back, front = float(ear[:, 2].min()), float(ear[:, 2].max())
    mid = 0.5 * (top + bottom)
    behind = (np.abs(skin[:, 1] - mid) < 0.6) & (skin[:, 2] < back - 0.4) & (skin[:, 2] > back - 1.2) & (x > 0)
    skull = float(x[behind].max()) if behind.any() else xmax - 2.0
    return {"top": top, "bottom": bottom, "back": back, "front": front, "mid": mid, "xmax": xmax, "skull": skull}


def _resample(poly: np.ndarray, n: int) -> np.ndarray:
    """n points evenly spaced by arc length along a polyline."""
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(t, s, poly[:, k]) for k in range(3)], axis=1)


def _ear_loops(corners: list[np.ndarray], skin: np.ndarray, dist) -> list[np.ndarray]:
    """Four centre lines (LOOP_POINTS, 3), corners [right upper, right lower, left upper, left
    lower] (the grid's first column is the subject's right, x < 0): see the module docstring."""
    out = []
    clearance = LOOP_RADIUS_CM + LOOP_GAP_CM
    for k, a in enumerate(corners):
        side = float(np.sign(a[0]))
        f = ear_frame(skin, side)
        upper = k % 2 == 0
        root_x = side * (f["skull"] + clearance)
        behind = np.array([root_x, f["mid"], f["back"] - 0.25])  # where the two loops meet
        if upper:
            way = [a, np.array([side * (f["skull"] + 0.6), f["top"] - 0.5, f["front"] + 0.5]),
                   np.array([side * (f["skull"] + 0.5), f["top"] - 0.1, 0.5 * (f["front"] + f["back"])]),
                   np.array([root_x, f["top"] - 0.6, f["back"] - 0.1]), behind]
        else:
            way = [a, np.array([side * (f["xmax"] - 0.6), f["bottom"] - 0.35, f["front"] - 0.3]),
                   np.array([root_x, f["bottom"] + 0.3, f["back"] - 0.1]), behind]
        out.append(_resample(np.array(way, np.float64), LOOP_POINTS))
    return list(clear_of_skin(np.stack(out), dist, clearance, smooth_passes=LOOP_PUSHES - 1, pushes=LOOP_PUSHES))


def fit_face_mask(params: FaceMaskParams, points: np.ndarray, landmarks68: np.ndarray,
                  skin_vertices: np.ndarray, skin_triangles: np.ndarray) -> FaceMaskGeometry:
    """The mask on one posed face, `points` in the head's frame (see the module docstring)."""
    from .skin_distance import SkinDistance

    p = np.asarray(points, np.float64)
    lm = p[landmarks68]
    c = mask_centre(lm)
    th_max, top, bot = outline(lm, c)
    skin = p[skin_vertices]
    th, ph, _ = _angles(skin - c)
    margin = np.radians(6.0)
    win = (np.abs(th) < th_max + margin) & (ph < top.max() + margin) & (ph > bot.min() - margin) \
        & (skin[:, 2] - c[2] > -1.0)
    region = skin[win]
    # Back points make the hull hold the centre strictly inside.
    back = c + np.array([[0, 0, -2.0], [3, 0, -2.0], [-3, 0, -2.0], [0, 3, -2.0], [0, -3, -2.0]])
    s = np.linspace(-1.0, 1.0, N_THETA)
    theta = s * th_max
    v = np.linspace(0.0, 1.0, N_PHI)
    phi = top[:, None] + (bot - top)[:, None] * v[None, :]  # (N_THETA, N_PHI)
    dirs = _dirs(np.repeat(theta[:, None], N_PHI, 1), phi)
    r_hull = hull_exit(np.vstack([region, back]), c, dirs)
    r = _smooth(r_hull + CLEARANCE_CM[params.kind], SMOOTH_ITERATIONS)
    if params.kind == "surgical":
        # Pleats: outward folds across the middle band, flat at the sides (sewn) and the top band.
        band = np.clip((v - 0.22) / 0.66, 0.0, 1.0)
        fold = (band * PLEATS) % 1.0
        inside = (v > 0.22) & (v < 0.88)
        pleat = np.where(inside, PLEAT_DEPTH_CM * fold ** 2, 0.0)
        taper = np.clip((1.0 - np.abs(s)) / 0.15, 0.0, 1.0)
        r = r + taper[:, None] * pleat[None, :]
    else:
        # The centre seam: a slight ridge down the middle.
        r = r + 0.12 * np.exp(-(s / 0.05) ** 2)[:, None]
    r = np.maximum(r, r_hull + MIN_CLEARANCE_CM)
    r = _lift_over(r, region - c, th_max, top, bot)
    sheet = (c + dirs * r[..., None]).reshape(-1, 3)
    faces = [_grid_faces(N_THETA, N_PHI)]
    pts = [sheet]
    grid = sheet.reshape(N_THETA, N_PHI, 3)
    corners = [grid[0, 1], grid[0, -2], grid[-1, 1], grid[-1, -2]]
    off = len(sheet)
    for path in _ear_loops(corners, skin, SkinDistance(p, skin_triangles)):
        lp, lf = _loop_tube(path)
        pts.append(lp)
        faces.append(lf + off)
        off += len(lp)
    uv_sheet = np.stack([np.repeat(s * 0.5 + 0.5, N_PHI), np.tile(1.0 - v, N_THETA)], axis=1)
    uv = np.vstack([uv_sheet, np.zeros((off - len(sheet), 2))])
    return FaceMaskGeometry(points=np.vstack(pts).astype(np.float32), faces=np.vstack(faces).astype(np.uint32),
                            uv=uv.astype(np.float32), sheet_vertices=len(sheet))


def mask_texture(params: FaceMaskParams, rng: np.random.Generator) -> np.ndarray:
    """(TEXTURE_RES, TEXTURE_RES, 3) linear albedo over the sheet (u cheek to cheek, v bottom up):
    the dye, a faint non-woven / woven grain, the cloth print."""
    r = TEXTURE_RES
    y, x = np.meshgrid(np.arange(r) + 0.5, np.arange(r) + 0.5, indexing="ij")
    grain = 0.94 + 0.06 * rng.uniform(0.0, 1.0, size=(r, r))
    base = np.broadcast_to(np.asarray(params.rgb, np.float32), (r, r, 3)).copy()
    if params.print == "stripes":
        band = ((y / r * 9.0) % 1.0) < 0.35
        base[band] = PRINT_RGB
    elif params.print == "dots":
        cx, cy = (x / r * 10.0) % 1.0 - 0.5, (y / r * 8.0) % 1.0 - 0.5
        base[(cx ** 2 + cy ** 2) < 0.06] = PRINT_RGB
    return np.clip(base * grain[..., None], 0.0, 1.0).astype(np.float32)


def sample_face_mask(rng: np.random.Generator, probability: float, kinds: list) -> FaceMaskParams | None:
    """Whether the identity wears a mask, its kind, colour and print (draws in a fixed order)."""
    wears = rng.uniform() < probability
    kind = kinds[int(rng.integers(len(kinds)))]
    names = sorted(PALETTE[kind])
    colour = names[int(rng.integers(len(names)))]
    jitter = rng.uniform(0.9, 1.1, 3)
    rgb = tuple(np.clip(np.asarray(PALETTE[kind][colour]) * jitter, 0.0, 1.0).tolist())
    prt = ("stripes", "dots")[int(rng.integers(2))] if colour == "patterned" else "none"
    return FaceMaskParams(kind=kind, colour=colour, rgb=rgb, print=prt) if wears else None
