"""Parametric eyeglasses fitted to one identity's face (model space, rigid with the head).

Fitted to the identity's neutral mesh: each lens is centred on its eye (the mean of the six eye
landmarks, raised a little), sized by the draw (lens width/height, rim shape), and sits in a
plane in front of the face at the depth where nothing of the face inside its outline comes
closer than CLEARANCE_CM (so brows, cheeks and the nose never poke through). The bridge arches
between the two inner rims over the nose; each temple runs from the outer rim (the hinge) back
along the side of the head, CLEARANCE_CM off its surface, to the ear, and drops behind it.

Geometry (fixed sizes, whatever the draw, so the scene never rebuilds):
  frame   tubes of FRAME_SIDES sides around the two rims (RIM_POINTS each), the bridge
          (BRIDGE_POINTS) and the two temples (TEMPLE_POINTS): one triangle mesh
  lenses  two flat fans (RIM_POINTS + centre) inside the rims: one sheet rendered as a thin
          dielectric (Mitsuba `thindielectric`, tinted through its transmittance)

Hair (issue 13) is pressed under the temples: `temple_paths` gives each temple's centre line
(model space) and radius, which datagen.accessories.temple_press presses the scalp hair under
(the geometry stage's hair_under_glasses).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

RIM_POINTS = 48
FRAME_SIDES = 6
BRIDGE_POINTS = 10
TEMPLE_POINTS = 14
CLEARANCE_CM = 0.35
TEMPLE_REST_CM = 0.03  # a temple's surface over the skin where it rests on the head by the ear
TEMPLE_EAR_Z_CM = 2.0  # model z in front of the ear (earrings.EAR_Z's front): the arm's straight run ends here
TEMPLE_END_Z_CM = -1.5  # model z of the arm's end, behind the ear
TEMPLE_BEND_CM = 2.5  # skull points this close behind the hinge splay the arm no further
NOSE_HALF_WIDTH_CM = 1.2
RIM_EXPONENT = {"round": 2.0, "soft_square": 3.2, "rectangle": 5.0}
RIGHT_EYE, LEFT_EYE = range(36, 42), range(42, 48)  # Multi-PIE 68 (the subject's right, left)


@dataclass(frozen=True)
class GlassesParams:
    rim: str  # RIM_SHAPES
    lens_width_cm: float
    lens_height_cm: float
    frame_radius_cm: float  # tube radius of rims, bridge, temples
    frame_rgb: tuple
    frame_roughness: float
    sunglasses: bool
    tint_rgb: tuple  # lens transmittance (1 = clear)

    def to_dict(self) -> dict:
        d = dict(self.__dict__)
        d["frame_rgb"], d["tint_rgb"] = list(map(float, self.frame_rgb)), list(map(float, self.tint_rgb))
        return d


@dataclass(frozen=True)
class Glasses:
    params: GlassesParams
    frame_points: np.ndarray  # (F, 3) model space
    frame_faces: np.ndarray  # (Ff, 3)
    lens_points: np.ndarray  # (L, 3)
    lens_faces: np.ndarray  # (Lf, 3)
    temples: tuple  # two (TEMPLE_POINTS, 3) centre lines

    def temple_paths(self) -> list[tuple[np.ndarray, float]]:
        """[(centre line (K, 3) model space, radius cm)] per temple: where hair must part."""
        return [(t, self.params.frame_radius_cm) for t in self.temples]


def rim_curve(centre: np.ndarray, w: float, h: float, exponent: float, z: float) -> np.ndarray:
    """(RIM_POINTS, 3) a superellipse outline in the plane z, counter-clockwise seen from the front."""
    a = np.linspace(0.0, 2 * np.pi, RIM_POINTS, endpoint=False)
    c, s = np.cos(a), np.sin(a)
    x = np.sign(c) * np.abs(c) ** (2.0 / exponent) * w / 2
    y = np.sign(s) * np.abs(s) ** (2.0 / exponent) * h / 2
    return np.stack([centre[0] + x, centre[1] + y, np.full_like(x, z)], axis=1)


def tube(path: np.ndarray, radius: float, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """(points (P * FRAME_SIDES, 3), faces) of a tube along a polyline, faces outward."""
    p = np.asarray(path, np.float64)
    n = len(p)
    tang = (np.roll(p, -1, 0) - np.roll(p, 1, 0)) if closed else np.gradient(p, axis=0)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-9)
    ref = np.where(np.abs(tang[:, 2:3]) < 0.9, np.array([0.0, 0.0, 1.0]), np.array([0.0, 1.0, 0.0]))
    u = np.cross(tang, ref)
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v = np.cross(tang, u)
    ang = np.linspace(0.0, 2 * np.pi, FRAME_SIDES, endpoint=False)
    ring = np.cos(ang)[None, :, None] * u[:, None, :] + np.sin(ang)[None, :, None] * v[:, None, :]
    pts = (p[:, None, :] + radius * ring).reshape(-1, 3)
    faces = []
    segs = n if closed else n - 1
    for i in range(segs):
        i2 = (i + 1) % n
        for k in range(FRAME_SIDES):
            k2 = (k + 1) % FRAME_SIDES
            a, b, c, d = i * FRAME_SIDES + k, i * FRAME_SIDES + k2, i2 * FRAME_SIDES + k, i2 * FRAME_SIDES + k2
            faces += [(a, c, b), (b, c, d)]
    f = np.asarray(faces, np.int64)
    # Outward: the first face's normal points away from its ring's centre line.
    tri = pts[f[0]]
    nrm = np.cross(tri[1] - tri[0], tri[2] - tri[0])
    if nrm @ (tri.mean(0) - p[0]) < 0:
        f = f[:, [0, 2, 1]]
    return pts, f


def fit_glasses(params: GlassesParams, mesh: np.ndarray, landmarks68: np.ndarray, head_vertices: np.ndarray,
                skin_triangles: np.ndarray | None = None) -> Glasses:
    """The glasses of `params` on the identity's neutral mesh (see the module docstring).
    `skin_triangles`: the skin's triangles, to keep the temples out of the skin (_rest_on_skin);
    None leaves them as drawn."""
    p = np.asarray(mesh, np.float64)
    lm = p[landmarks68]
    head = p[head_vertices]
    w, h = params.lens_width_cm, params.lens_height_cm
    ex = RIM_EXPONENT[params.rim]
    centres = [lm[list(RIGHT_EYE)].mean(0) + [0.0, 0.08 * h, 0.0], lm[list(LEFT_EYE)].mean(0) + [0.0, 0.08 * h, 0.0]]
    # Keep the lenses apart over the nose: at least the bridge's width between the inner rims.
    gap = 1.4
    half = max(abs(centres[1][0] - centres[0][0]) / 2, w / 2 + gap / 2)
    mid_y = 0.5 * (centres[0][1] + centres[1][1])
    centres = [np.array([-half, mid_y, 0.0]), np.array([half, mid_y, 0.0])]
    # The frame plane: in front of every head vertex inside the two outlines (grown by the
    # tube), the nose aside (the lenses sit beside it; the bridge clears it on its own).
    inside = np.zeros(len(head), bool)
    for c in centres:
        inside |= ((np.abs(head[:, 0] - c[0]) / (w / 2 + params.frame_radius_cm)) ** ex
                   + (np.abs(head[:, 1] - c[1]) / (h / 2 + params.frame_radius_cm)) ** ex) <= 1.0
    inside &= np.abs(head[:, 0]) > NOSE_HALF_WIDTH_CM
    z = float(head[inside, 2].max()) + CLEARANCE_CM + params.frame_radius_cm
    # The nose rises through that plane: move the lenses apart until their inner rims clear it.
    r_out = params.frame_radius_cm + CLEARANCE_CM
    proud = head[(head[:, 2] > z - r_out) & (np.abs(head[:, 1] - mid_y) < h / 2 + r_out) & (np.abs(head[:, 0]) < half)]
    if len(proud):
        half = max(half, float(np.abs(proud[:, 0]).max()) + r_out + w / 2)
        centres = [np.array([-half, mid_y, 0.0]), np.array([half, mid_y, 0.0])]
    rims = [rim_curve(c, w, h, ex, z) for c in centres]
    # Bridge: from the right rim's inner top to the left rim's, arched up and over the nose.
    a_pt = rims[0][np.argmax(rims[0][:, 0] + 0.3 * rims[0][:, 1])]
    b_pt = rims[1][np.argmin(rims[1][:, 0] - 0.3 * rims[1][:, 1])]
    nose = head[(np.abs(head[:, 0]) < 0.6) & (np.abs(head[:, 1] - a_pt[1]) < 0.6)]
    bz = max(z, float(nose[:, 2].max()) + CLEARANCE_CM + params.frame_radius_cm) if len(nose) else z
    s = np.linspace(0.0, 1.0, BRIDGE_POINTS)
    bridge = (1 - s)[:, None] * a_pt + s[:, None] * b_pt
    bridge[:, 1] += 0.25 * np.sin(np.pi * s)
    bridge[:, 2] = z + (bz - z) * np.sin(np.pi * s)
    # Temples: hinge at the outer rim, then straight back along the side of the head to the ear
    # and down behind it.
    temples = []
    clear = CLEARANCE_CM + params.frame_radius_cm
    for side, rim in ((-1, rims[0]), (1, rims[1])):
        hinge = rim[np.argmax(side * rim[:, 0])].copy()
        k = np.linspace(0.0, 1.0, TEMPLE_POINTS)
        zz = hinge[2] + (TEMPLE_END_Z_CM - hinge[2]) * k
        ax = abs(hinge[0]) + (_temple_splay(head, hinge, side, clear) - abs(hinge[0])) * np.clip(
            (hinge[2] - zz) / (hinge[2] - TEMPLE_EAR_Z_CM), 0.0, 1.0)
        yy = hinge[1] - 1.6 * np.clip((k - 0.8) / 0.2, 0, 1) ** 2  # drops behind the ear
        temples.append(np.stack([side * ax, yy, zz], axis=1))
    if skin_triangles is not None:
        temples = _rest_on_skin(temples, p, skin_triangles, params.frame_radius_cm)
    parts = [tube(r, params.frame_radius_cm, True) for r in rims]
    parts += [tube(bridge, params.frame_radius_cm, False)] + [tube(t, params.frame_radius_cm, False) for t in temples]
    pts, faces, off = [], [], 0
    for pp, ff in parts:
        pts.append(pp)
        faces.append(ff + off)
        off += len(pp)
    # Lenses: fans just inside the rims, in the rim plane.
    lpts, lfaces = [], []
    for k, (c, r) in enumerate(zip(centres, rims)):
        ring = c + (r - c) * 0.985
        ring[:, 2] = z
        base = k * (RIM_POINTS + 1)
        lpts.append(np.vstack([[c[0], c[1], z], ring]))
        i = np.arange(RIM_POINTS)
        lfaces.append(np.stack([np.full(RIM_POINTS, base), base + 1 + i, base + 1 + (i + 1) % RIM_POINTS], axis=1))
    return Glasses(params=params, frame_points=np.vstack(pts).astype(np.float32),
                   frame_faces=np.vstack(faces).astype(np.uint32), lens_points=np.vstack(lpts).astype(np.float32),
                   lens_faces=np.vstack(lfaces).astype(np.uint32), temples=tuple(temples))


def _temple_splay(head: np.ndarray, hinge: np.ndarray, side: int, clear: float) -> float:
    """|x| of a temple where it reaches the ear (z = TEMPLE_EAR_Z_CM): the least splay of a
    straight arm from the hinge that passes the side of the skull between them by `clear`.

    The ear is left out: its helix stands 1-2 cm off the skull, and an arm splayed to clear it
    (as before) turned out sideways within 3 cm of the hinge and then ran straight back, a kink
    that showed as a "<" beyond the far cheek at three-quarter views. A real arm runs straight
    from the hinge and rests in the groove at the ear's root, which _rest_on_skin then finds.
    Skull points within TEMPLE_BEND_CM of the hinge (a head wider than the frame right behind
    it) are met by the bend at the hinge, not by splaying the whole arm."""
    slab = head[(np.abs(head[:, 1] - hinge[1]) < 0.8) & (head[:, 2] < hinge[2]) & (head[:, 2] > TEMPLE_EAR_Z_CM)
                & (side * head[:, 0] > 0)]
    x0, run = abs(float(hinge[0])), float(hinge[2]) - TEMPLE_EAR_Z_CM
    splay = x0 - 0.5  # an arm may angle inwards a little, towards a narrow head
    if len(slab) and run > 0:
        share = np.maximum((hinge[2] - slab[:, 2]) / run, min(1.0, TEMPLE_BEND_CM / run))
        splay = max(splay, float((x0 + (np.abs(slab[:, 0]) + clear - x0) / share).max()))
    return splay


def _rest_on_skin(temples: list, points: np.ndarray, triangles: np.ndarray, radius: float) -> list:
    """The temples' centre lines with every point past the hinge at least TEMPLE_REST_CM outside
    the skin (its tube's surface then touches, never enters it): the straight arm drawn from the
    hinge to behind the ear cuts into the head on some faces by the ear, where a real arm rests on
    the ear's root. Points already clear do not move (but for the smoothing's small share)."""
    from .skin_distance import SkinDistance, clear_of_skin

    dist = SkinDistance(points, triangles)
    paths = np.stack(temples).astype(np.float64)
    if float(dist(paths[:, 1:].reshape(-1, 3)).min()) >= radius + TEMPLE_REST_CM:
        return temples
    return list(clear_of_skin(paths, dist, radius + TEMPLE_REST_CM, smooth_passes=2))


def frame_sizes() -> tuple[int, int, int, int]:
    """(frame points, frame faces, lens points, lens faces): the scene's fixed slot sizes."""
    pts = (2 * RIM_POINTS + BRIDGE_POINTS + 2 * TEMPLE_POINTS) * FRAME_SIDES
    faces = (2 * RIM_POINTS + (BRIDGE_POINTS - 1) + 2 * (TEMPLE_POINTS - 1)) * FRAME_SIDES * 2
    return pts, faces, 2 * (RIM_POINTS + 1), 2 * RIM_POINTS
