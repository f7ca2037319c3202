"""Per-identity proportions: smooth, bounded deformations of an identity's neutral shape.

The ICT identity modes span a space fitted to a few hundred scans; real people differ further
in how their features are proportioned. Each identity draws (STAGE_PROPORTIONS, by identity
index) one value per lever in LEVERS, in standard deviations, plus a sex-correlated structure
axis (masculine +: brow ridge, wide square jaw, tall chin, bigger nose, thinner lips) and an
age draw (soft-tissue sag: jowls, a lower nose tip, thinner lips). `deform` turns them into a
displacement field on the identity's neutral mesh, applied before any expression, so every
ground truth (computed from the mesh) stays exact.

The field is a sum of handles: a translation or a one-axis scaling about a landmark-anchored
centre, weighted by a C2 bump that is flat inside `core` and falls to 0 on an ellipsoid:

    d(x) = sum_h w_h(x) (t_h + k_h ((x - c_h) . e_h) e_h),   w = 1 - smootherstep((s - core) / (1 - core))

then made rigid where the anatomy is rigid and cut off at the neck:

    eyes    d is blended to its value at each eyeball's centre within EYE_RIGID_CM of it (flat
            out to EYE_RIGID_CM[0], which holds the whole eyeball and the lids on it): the eyeball
            translates rigidly with its socket, lids and lash roots
    mouth   teeth, gums and tongue move as one affine piece, the field's least-squares affine fit
            over the teeth (no tooth bends; the arch follows the jaw)
    neck    d is faded to exactly 0 below the neck cut's top (plus a margin): the boundary loop
            the torso (datagen.body) is built on does not move

Plausibility: the map x -> x + d(x) is one-to-one (no self-intersection it could create) when
d is L-Lipschitz with L < 1. `check` measures the spectral norm of d's Jacobian at every
vertex (central differences of the field) and how close the teeth come to the skin of the lips
(the teeth's affine piece may slip against the field); a draw past MAX_JACOBIAN or nearer than
MIN_TEETH_CLEARANCE of the identity's own clearance is halved until it passes
(`deform` records the factor), so no sampled face can fold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# Lever -> its loading on the sex-correlated axis (masculine +). The 1-sigma amplitudes and the
# anchors are in `_handles`.
LEVERS: dict[str, float] = {
    "face_width": 0.2,  # cheeks and jaw scaled in x
    "face_length": 0.35,  # chin and lower face moved down
    "eye_spacing": 0.0,  # both eye assemblies moved apart
    "eye_height": 0.0,  # both eye assemblies moved up
    "nose_length": 0.3,  # tip and alae moved down
    "nose_projection": 0.3,  # tip moved forward
    "nose_width": 0.35,  # alae scaled in x
    "nose_bridge": 0.4,  # mid-bridge moved forward
    "mouth_width": 0.15,  # lips scaled in x
    "lip_thickness": -0.35,  # lips scaled in y about the mouth line
    "chin_width": 0.45,  # chin scaled in x
    "chin_projection": 0.25,  # chin moved forward
    "jaw_width": 0.5,  # the jaw's angles moved out
    "cheekbones": -0.2,  # zygomas moved out and forward
    "brow_ridge": 0.7,  # brow ridge and glabella moved forward
    "forehead": -0.5,  # the forehead's bulge moved forward
}
# Eye assembly: rigid within r0 of the eyeball's centre (its vertices reach 1.87 cm: the
# cornea), blended into the field by r1 (a little past half the eye spacing: the two blends
# overlap only in their tails, at the bridge of the nose).
EYE_RIGID_CM = (1.95, 3.6)
# Margin above the neck cut's highest vertex where the field starts, and the fade's length.
NECK_MARGIN_CM, NECK_FADE_CM = 0.3, 3.5
MAX_JACOBIAN = 0.5
# The teeth may come no nearer the lips than this share of the identity's own clearance (the
# mean ICT head's: 0.083 cm, vertex to vertex).
MIN_TEETH_CLEARANCE = 0.6
MAX_HALVINGS = 4
# The identity look's eye similarity is given up first, in these steps, before the proportions
# are halved (the look is the smaller, later lever).
LOOK_SCALES = (1.0, 0.5, 0.25, 0.0)


@dataclass(frozen=True)
class ProportionsRig:
    """What `deform` needs from the topology, once per model."""

    landmarks: np.ndarray  # (68,) vertex ids
    eyes: tuple  # ((eyeball vertex ids), ...) left, right
    rigid_mouth: np.ndarray  # teeth + gums/tongue vertex ids
    teeth: np.ndarray  # teeth vertex ids (the affine fit runs over them)
    lips: np.ndarray  # skin vertices near the teeth (the clearance check's other side)
    neck_top_y: float  # highest y of the neck cut on the generic neutral
    check_ids: np.ndarray  # vertices whose Jacobian `check` measures (skin and sockets)


def make_rig(topology, neutral: np.ndarray) -> ProportionsRig:
    from .body.torso import neck_loop_ids
    from .facemodel import PART_ID

    def part(name):
        return np.unique(topology.triangles[topology.tri_part == PART_ID[name]])

    eyes = tuple(topology.eye_rims[n][0] for n in ("M_IrisLeft", "M_IrisRight"))
    teeth = part("teeth")
    mouth = np.union1d(teeth, part("gums_tongue"))
    loop = neck_loop_ids(topology, neutral)[0]
    # The skin and the sockets: the eyes and lashes sit in the rigid eye blend, the shells are
    # never rendered, the mouth's rigid parts are checked by their clearance.
    check = np.unique(np.concatenate([part(n) for n in ("face", "head_neck", "mouth_socket", "eye_socket")]))
    face = part("face")
    p = np.asarray(neutral, np.float64)
    lo, hi = p[teeth].min(axis=0) - 1.0, p[teeth].max(axis=0) + 1.0
    lips = face[((p[face] > lo) & (p[face] < hi)).all(axis=1)]
    return ProportionsRig(landmarks=np.asarray(topology.landmarks68), eyes=eyes, rigid_mouth=mouth, teeth=teeth, lips=lips,
                          neck_top_y=float(np.asarray(neutral)[loop, 1].max()), check_ids=check)


def draw(rng: np.random.Generator, section) -> dict:
    """One identity's proportions (a plain record): lever values in sigma, the structure axis,
    the age draw. The draw order is fixed: z per lever, the sex axis, the age."""
    z = rng.standard_normal(len(LEVERS))
    sex = float(rng.standard_normal())
    age = float(rng.uniform())
    rho_scale = section.structure
    out = {}
    for (name, rho), zk in zip(LEVERS.items(), z):
        r = rho * rho_scale
        v = math.sqrt(1.0 - r * r) * zk + r * sex
        out[name] = float(np.clip(v, -section.max_sigma, section.max_sigma) * section.spread)
    return {"levers": out, "sex_axis": sex, "age": age, "sag": float(age * section.age_sag * section.spread)}


def _bump(x: np.ndarray, c, r, core: float) -> np.ndarray:
    s = np.sqrt((((x - np.asarray(c, np.float64)) / np.asarray(r, np.float64)) ** 2).sum(axis=1))
    u = np.clip((s - core) / (1.0 - core), 0.0, 1.0)
    return 1.0 - u * u * u * (u * (6.0 * u - 15.0) + 10.0)


def _handles(L: np.ndarray, eyes_c: tuple, lv: dict, sag: float) -> list:
    """(centre, radii, core, translation (3,), scale k, scale axis) per handle, amplitudes at
    the drawn lever values. L: the identity's 68 landmarks (model space, cm)."""
    X, Y, Z = np.eye(3)
    el, er = eyes_c
    mouth_c = np.array([0.0, 0.5 * (L[62, 1] + L[66, 1]), L[62, 2] - 0.4])
    nose_c = np.array([0.0, L[33, 1] + 0.4, L[33, 2] - 0.8])
    chin = L[8]
    jaw_l, jaw_r = L[3] + np.array([-0.3, -0.4, -0.6]), L[13] + np.array([0.3, -0.4, -0.6])
    cheek = lambda side, eye_corner: np.array([side * 5.6, eye_corner[1] - 2.6, eye_corner[2] - 1.0])  # noqa: E731
    zero = np.zeros(3)
    h = [
        ((0.0, L[30, 1] - 1.5, L[30, 2] - 5.5), (10.5, 9.0, 8.0), 0.25, zero, 0.045 * lv["face_width"], X),
        (chin, (8.0, 8.0, 8.0), 0.0, -0.36 * lv["face_length"] * Y, 0.0, X),
        (el, (5.0, 5.0, 5.0), 0.4, 0.16 * lv["eye_spacing"] * np.sign(el[0]) * X + 0.14 * lv["eye_height"] * Y, 0.0, X),
        (er, (5.0, 5.0, 5.0), 0.4, 0.16 * lv["eye_spacing"] * np.sign(er[0]) * X + 0.14 * lv["eye_height"] * Y, 0.0, X),
        (L[30] + (0.0, -0.6, -1.0), (3.0, 3.0, 3.2), 0.0, -(0.20 * lv["nose_length"] + 0.06 * sag) * Y, 0.0, X),
        (L[30], (2.6, 2.6, 3.0), 0.0, 0.17 * lv["nose_projection"] * Z, 0.0, X),
        (nose_c, (3.2, 2.6, 3.0), 0.0, zero, 0.08 * lv["nose_width"], X),
        (L[28], (2.2, 3.0, 2.6), 0.0, 0.10 * lv["nose_bridge"] * Z, 0.0, X),
        (mouth_c, (4.4, 2.8, 3.2), 0.0, zero, 0.07 * lv["mouth_width"], X),
        (mouth_c, (3.8, 2.6, 3.0), 0.2, zero, 0.13 * lv["lip_thickness"] - 0.06 * sag, Y),
        (chin + (0.0, 0.4, -0.9), (4.6, 3.8, 4.4), 0.0, zero, 0.08 * lv["chin_width"], X),
        (chin, (4.0, 3.6, 4.0), 0.0, 0.20 * lv["chin_projection"] * Z, 0.0, X),
        (jaw_l, (4.5, 5.0, 5.5), 0.0, -0.30 * lv["jaw_width"] * X, 0.0, X),
        (jaw_r, (4.5, 5.0, 5.5), 0.0, 0.30 * lv["jaw_width"] * X, 0.0, X),
        (cheek(np.sign(L[45, 0]), L[45]), (3.2, 3.2, 3.4), 0.0,
         (0.11 * np.sign(L[45, 0]) * X + 0.08 * Z) * lv["cheekbones"], 0.0, X),
        (cheek(np.sign(L[36, 0]), L[36]), (3.2, 3.2, 3.4), 0.0,
         (0.11 * np.sign(L[36, 0]) * X + 0.08 * Z) * lv["cheekbones"], 0.0, X),
        ((0.0, L[21, 1] + 0.7, L[21, 2] - 0.3), (6.5, 2.4, 3.4), 0.0, 0.12 * lv["brow_ridge"] * Z, 0.0, X),
        ((0.0, L[21, 1] + 4.5, L[21, 2] - 1.8), (8.0, 5.0, 5.0), 0.0, 0.20 * lv["forehead"] * Z, 0.0, X),
    ]
    for side in (1.0, -1.0):  # jowls: the soft tissue over the jaw line sags with age
        h.append(((side * 4.5, L[5, 1] + 0.8, L[5, 2] + 1.0), (3.0, 3.0, 3.2), 0.0,
                  (0.04 * side * X - 0.15 * Y) * sag, 0.0, X))
    return h


class Field:
    """The displacement field of one identity's proportions (see the module docstring)."""

    def __init__(self, rig: ProportionsRig, mesh: np.ndarray, params: dict, scale: float = 1.0, look: dict | None = None,
                 look_scale: float = 1.0):
        from .identity_look import eye_matrix

        p = np.asarray(mesh, np.float64)
        self.rig = rig
        self.eyes_c = tuple(p[v].mean(axis=0) for v in rig.eyes)
        # The identity look's eye similarity (datagen.identity_look), None without one: the eye
        # assembly then only translates.
        self.eye_m = tuple(eye_matrix(look, float(np.sign(c[0])), look_scale) for c in self.eyes_c) if look else None
        lv = {k: v * scale for k, v in params["levers"].items()}
        self.handles = _handles(p[rig.landmarks], self.eyes_c, lv, params["sag"] * scale)
        self.neck_y0 = rig.neck_top_y + NECK_MARGIN_CM
        self.teeth_c = p[rig.teeth].mean(axis=0)
        self.eye_d = tuple(self._raw(c[None])[0] for c in self.eyes_c)

    def _raw(self, x: np.ndarray) -> np.ndarray:
        d = np.zeros_like(x)
        for c, r, core, t, k, e in self.handles:
            w = _bump(x, c, r, core)
            lin = t[None, :] + (k * ((x - np.asarray(c)) @ e))[:, None] * e[None, :] if k else t[None, :]
            d += w[:, None] * lin
        return d

    def _eye_rigid(self, k: int, x: np.ndarray) -> np.ndarray:
        """The rigid motion of eye assembly k at points x: its centre's translation, plus the
        look's similarity about the centre when there is one."""
        if self.eye_m is None:
            return self.eye_d[k][None, :]
        return self.eye_d[k][None, :] + (x - self.eyes_c[k]) @ self.eye_m[k].T

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """d(x) for points (N, 3) of the skin, sockets and eyes (the mouth's rigid parts apart)."""
        d = self._raw(x)
        r0, r1 = EYE_RIGID_CM
        for k, c in enumerate(self.eyes_c):
            b = _bump(x, c, (r1, r1, r1), r0 / r1)
            d += b[:, None] * (self._eye_rigid(k, x) - d)
        u = np.clip((x[:, 1] - self.neck_y0) / NECK_FADE_CM, 0.0, 1.0)
        return d * (u * u * u * (u * (6.0 * u - 15.0) + 10.0))[:, None]

    def displacements(self, mesh: np.ndarray) -> np.ndarray:
        p = np.asarray(mesh, np.float64)
        d = self(p)
        for k, v in enumerate(self.rig.eyes):  # exactly the rigid motion on every eyeball vertex
            d[v] = self._eye_rigid(k, p[v])
        d[self.rig.rigid_mouth] = self.mouth_affine(p)(p[self.rig.rigid_mouth])
        return d

    def mouth_affine(self, p: np.ndarray):
        """The teeth, gums and tongue move as one affine piece: the least-squares affine fit of
        the field over the teeth (arch width and placement follow the jaw; no tooth bends)."""
        x = p[self.rig.teeth]
        A = np.c_[x - self.teeth_c, np.ones(len(x))]
        M = np.linalg.lstsq(A, self(x), rcond=None)[0]
        return lambda y: np.c_[y - self.teeth_c, np.ones(len(y))] @ M

    def check(self, mesh: np.ndarray, h: float = 1e-3) -> dict:
        """Plausibility figures: the Jacobian's largest spectral norm over the deforming
        vertices and the teeth's slip against the field around them (cm)."""
        p = np.asarray(mesh, np.float64)
        x = p[self.rig.check_ids]
        J = np.empty((len(x), 3, 3))
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            J[:, :, j] = (self(x + e) - self(x - e)) / (2 * h)
        jac = float(np.linalg.norm(J, ord=2, axis=(1, 2)).max()) if len(x) else 0.0
        from scipy.spatial import cKDTree

        teeth = p[self.rig.teeth]
        moved = teeth + self.mouth_affine(p)(teeth)
        slip = float(np.linalg.norm(self(teeth) + teeth - moved, axis=1).max())
        lips = p[self.rig.lips]
        clear = float(cKDTree(lips + self(lips)).query(moved)[0].min())
        before = float(cKDTree(lips).query(teeth)[0].min())
        return {"max_jacobian": jac, "teeth_slip_cm": slip, "teeth_clearance_cm": clear,
                "teeth_clearance_before_cm": before}


def deform(mesh: np.ndarray, rig: ProportionsRig, params: dict, look: dict | None = None) -> tuple[np.ndarray, dict]:
    """(deformed mesh (V, 3) float32, check record). A draw that fails the plausibility check
    is halved (at most MAX_HALVINGS times, then dropped) so the face never folds. `look`: the
    identity look's eye levers (datagen.identity_look): a draw that fails with them halves them
    first (to 0), then the proportions (recorded as check.look_scale and check.scale)."""
    scale = 1.0
    look_scales = LOOK_SCALES if look else (None,)
    for _ in range(MAX_HALVINGS + 1):
        for ls in look_scales:
            f = Field(rig, mesh, params, scale, look if ls else None, ls or 1.0)
            rec = f.check(mesh)
            if rec["max_jacobian"] < MAX_JACOBIAN and \
                    rec["teeth_clearance_cm"] >= MIN_TEETH_CLEARANCE * rec["teeth_clearance_before_cm"]:
                out = (np.asarray(mesh, np.float64) + f.displacements(mesh)).astype(np.float32)
                return out, {**rec, "scale": scale, **({"look_scale": ls} if look else {})}
        scale *= 0.5
    return np.asarray(mesh, np.float32).copy(), {**rec, "scale": 0.0}
