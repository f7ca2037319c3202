"""Face-bound strands: eyelashes, eyebrows and facial hair (moustache, beard), per identity.

    FaceRig(topology, neutral)                               once per job: lash cards, skin triangles
    draw_facial_params(section, job_seed, identity_index)    the identity's facial-hair draws (cheap)
    make_face_strands(section, job_seed, identity_index, identity_mesh, rig, scalp_melanin, params)
        -> {part: FaceStrands}
    FaceStrands.posed(points) -> (N, K, 3)                   the strands on a posed mesh

Unlike the scalp groom (rigid with the head), these strands deform with the face: a blink closes
the lids, a raised brow lifts the brows, an open jaw moves the beard. So a strand is not stored as
points but *bound to the mesh*: every control point is a weighted sum of up to 4 mesh vertices plus
an offset in the orthonormal frame of one triangle of 3 vertices (edge, in-plane perpendicular,
normal), and a sample rebuilds it from its posed points (world space: the head pose is included).

- Lashes follow ICT's eyelash cards, which the blink blendshapes animate: per eye 3 upper and 3
  lower cards, each a 19 x 6 grid (columns along the lid, rows root -> tip; the root row lies on
  the lid-margin vertices of the face part). A lash at column c is rooted on the lid margin
  (interpolated between two margin *face* vertices) and runs through the card's rows at c, scaled
  by its length; a small jitter in the card's frame separates lashes of one card. The cards
  themselves are then not rendered.
- Brows are rooted on face triangles by area x the brow region of datagen.appearance
  (a tube around the brow landmarks), combed laterally and, towards the nose, upwards, lying
  flat with a small lift and bend.
- Facial hair: a style per identity (none, stubble, moustache, beard) from
  hair.facial.style_probabilities. Stubble stays in the albedo (appearance's beard shadow, driven
  by the draw): 0.1-0.3 mm stubble is far below a pixel at 256^2 (a pixel spans ~1 mm on the
  face), so thousands of strands would only re-create the speckle the albedo already has.
  Moustache and beard are strands rooted by area x region (beard: appearance's beard region;
  moustache: between the nose base and the upper lip), combed down and away from the midline.

Every draw comes from `sampling.stage_seed(job_seed, STAGE_FACIAL_HAIR, identity_index, sub)` in a
fixed order, so the strands are the same bytes on any worker. Pure numpy (+ scipy): no renderer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..facemodel import PART_ID
from ..sampling import STAGE_FACIAL_HAIR, stage_seed
from .facial_names import DEFAULT_FACIAL_STYLE_PROBABILITIES, FACIAL_STYLES  # noqa: F401

FACE_STRAND_PARTS = ("brows", "lashes", "beard")
# Part ids assigned to the face-bound strand kinds (the scalp is 64) and their USD prims (per sample).
FACE_HAIR_PART_IDS = {"brows": 65, "lashes": 66, "beard": 67}
FACE_HAIR_PRIMS = {"brows": "/World/FaceHair/Brows", "lashes": "/World/FaceHair/Lashes", "beard": "/World/FaceHair/Beard"}
LASH_K = 7  # the root repeated + the card's 6 rows
BROW_K = 6
BEARD_K = 6
CARD_COLUMNS, CARD_ROWS = 19, 6
BROW_TINT = 0.3  # the painted brows keep this share of their darkness under strand brows
# appearance beard_density (the stubble/shadow channel) per facial style: (lo, hi).
BEARD_SHADOW = {"none": (0.0, 0.25), "stubble": (0.7, 1.0), "moustache": (0.1, 0.3), "beard": (0.5, 0.9)}
_SUB_PARAMS, _SUB_LASHES, _SUB_BROWS, _SUB_BEARD = 0, 1, 2, 3


def _rng(job_seed: int, identity_index: int, sub: int) -> np.random.Generator:
    return np.random.default_rng(stage_seed(job_seed, STAGE_FACIAL_HAIR, identity_index, sub))


def _normalize(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


def triangle_frames(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(N, 3, 3) orthonormal frames (rows: edge v0->v1, in-plane perpendicular, normal)."""
    p = np.asarray(points, np.float64)
    v0, v1, v2 = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    e1 = _normalize(v1 - v0)
    n = _normalize(np.cross(v1 - v0, v2 - v0))
    e2 = np.cross(n, e1)
    return np.stack([e1, e2, n], axis=1)


@dataclass(frozen=True)
class FaceStrands:
    """Strands of one part bound to the face mesh (see the module docstring)."""

    part: str
    idx: np.ndarray  # (N, K, 4) int32 vertex ids
    w: np.ndarray  # (N, K, 4) float32 weights
    frame: np.ndarray  # (N, 3) int32 vertex triple of each strand's frame triangle
    offset: np.ndarray  # (N, K, 3) float32 offsets in that frame
    radius: np.ndarray  # (N, K) float32 cm
    eumelanin: float
    pheomelanin: float

    @property
    def n_strands(self) -> int:
        return len(self.idx)

    @property
    def k(self) -> int:
        return self.idx.shape[1]

    def posed(self, points: np.ndarray) -> np.ndarray:
        """(N, K, 3) float32 control points on a (posed) mesh of the face model."""
        if not self.n_strands:
            return np.zeros((0, self.k, 3), np.float32)
        p = np.asarray(points, np.float64)
        base = np.einsum("nkj,nkjc->nkc", self.w.astype(np.float64), p[self.idx])
        f = triangle_frames(p, self.frame)
        return (base + np.einsum("nkr,nrc->nkc", self.offset.astype(np.float64), f)).astype(np.float32)

    def to_bytes(self) -> bytes:
        return b"".join(a.tobytes() for a in (self.idx, self.w, self.frame, self.offset, self.radius))


class FaceRig:
    """What the topology gives once per job: the lash cards and the skin triangles."""

    def __init__(self, topology, neutral: np.ndarray):
        from scipy.spatial import cKDTree

        self.topology = topology
        g = np.asarray(neutral, np.float64)
        self.skin_tris = topology.triangles[np.isin(topology.tri_part, [PART_ID["face"], PART_ID["head_neck"]])].astype(np.int64)
        self.face_tris = topology.triangles[topology.tri_part == PART_ID["face"]].astype(np.int64)
        # Lash cards: connected components of the eyelash part, gridded by their UVs.
        mask = topology.tri_part == PART_ID["eyelashes"]
        lt, luv = topology.triangles[mask], topology.tri_uvs[mask]
        uv_of = np.zeros((topology.n_vertices, 2), np.float64)
        uv_of[lt.ravel()] = topology.uvs[luv.ravel()]
        comp = _components(lt, topology.n_vertices)
        face_v = np.unique(self.face_tris)
        tree = cKDTree(g[face_v])
        self.cards = []  # (eye sign, upper?, grid (19, 6) vertex ids, margin (19,) face vertex ids)
        for c in comp:
            u, v = uv_of[c, 0], uv_of[c, 1]
            us, vs = np.unique(np.round(u, 3)), np.unique(np.round(v, 3))
            if len(us) != CARD_COLUMNS or len(vs) != CARD_ROWS:
                raise ValueError(f"eyelash card of {len(c)} vertices is not a {CARD_COLUMNS} x {CARD_ROWS} grid")
            grid = np.zeros((CARD_COLUMNS, CARD_ROWS), np.int64)
            col = np.searchsorted(us, np.round(u, 3))
            row = CARD_ROWS - 1 - np.searchsorted(vs, np.round(v, 3))  # v is largest at the root
            grid[col, row] = c
            d, i = tree.query(g[grid[:, 0]])
            if d.max() > 1e-3:
                raise ValueError("an eyelash card's root row is not on the lid margin")
            upper = bool(g[grid[:, -1], 1].mean() > g[grid[:, 0], 1].mean() - 0.2)
            self.cards.append((float(np.sign(g[c, 0].mean())), upper, grid, face_v[i]))
        self.cards.sort(key=lambda t: (t[0], not t[1], int(t[2][0, 0])))


def _components(tris: np.ndarray, n_vertices: int) -> list[np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    a = np.concatenate([tris[:, 0], tris[:, 1], tris[:, 2]])
    b = np.concatenate([tris[:, 1], tris[:, 2], tris[:, 0]])
    m = coo_matrix((np.ones(len(a)), (a, b)), shape=(n_vertices, n_vertices))
    _, lab = connected_components(m, directed=False)
    verts = np.unique(tris)
    return [verts[lab[verts] == k] for k in np.unique(lab[verts])]


def draw_facial_params(section, job_seed: int, identity_index: int, sex_axis: float | None = None,
                       coupling: float = 0.0) -> dict:
    """The identity's facial-hair draws (JSON-ready), before any geometry: the appearance maps
    need the style (stubble lives in the albedo) and whether brows are strands. sex_axis,
    coupling: the identity's structure axis and `identity.sex_coupling` (datagen.sex_coupling),
    which tilt the style's weights towards beards on the masculine side, from the same draw."""
    from ..sex_coupling import FACIAL_STYLE_MASCULINITY, pick, shift

    rng = _rng(job_seed, identity_index, _SUB_PARAMS)
    u = rng.uniform(size=8)
    style = (pick(section.facial.style_probabilities, rng.uniform(), shift(coupling, sex_axis),
                  FACIAL_STYLE_MASCULINITY) if section.facial.enabled else "none")
    lo, hi = BEARD_SHADOW[style]
    return {"facial_style": style, "beard_shadow": float(lo + (hi - lo) * u[0]),
            "beard_length_cm": float(section.facial.length_cm[0] + (section.facial.length_cm[1] - section.facial.length_cm[0]) * u[1]),
            "beard_density": float(0.6 + 0.4 * u[2]), "brow_melanin_scale": float(1.0 + 0.4 * u[3]),
            "lash_melanin_floor": float(2.0 + 4.0 * u[4]), "brow_lift": float(0.25 + 0.2 * u[5]),
            "brow_length_cm": float(section.brows.length_cm[0] + (section.brows.length_cm[1] - section.brows.length_cm[0]) * u[6]),
            "lash_length_scale": float(section.lashes.length_scale[0]
                                       + (section.lashes.length_scale[1] - section.lashes.length_scale[0]) * u[7])}


def appearance_overrides(section, params: dict) -> dict:
    """AppearanceParams fields the strands take over: a faint painted tint under strand brows,
    the beard shadow (stubble) from the facial-hair draw."""
    out = {}
    if section.facial.enabled:
        out["beard_density"] = params["beard_shadow"]
    return out


def brow_tint(section) -> float:
    return BROW_TINT if section.brows.enabled else 1.0


def _taper(radius: np.ndarray, k: int, tip: float) -> np.ndarray:
    return (radius[:, None] * (1.0 - tip * (np.arange(k) / (k - 1)) ** 2)).astype(np.float32)


def _lashes(section, rng, rig: FaceRig, p: dict, melanin) -> FaceStrands:
    sec = section.lashes
    idx, w, frame, off, rad = [], [], [], [], []
    for sign in (1.0, -1.0):
        for upper in (True, False):
            cards = [c for c in rig.cards if c[0] == sign and c[1] == upper]
            lo, hi = sec.upper if upper else sec.lower
            n = int(rng.integers(lo, hi + 1))
            # Denser and longer in the middle of the lid, sparse at the corners.
            t = rng.uniform(size=(n, 6))
            u = np.clip(0.5 + (t[:, 0] - 0.5) * (0.6 + 0.4 * t[:, 1]) + 0.25 * (t[:, 2] - 0.5) * t[:, 1], 0.0, 1.0)
            col = u * (CARD_COLUMNS - 1)
            c0 = np.minimum(np.floor(col).astype(np.int64), CARD_COLUMNS - 2)
            f = col - c0
            layer = rng.integers(len(cards), size=n)
            s = p["lash_length_scale"] * (0.55 + 0.45 * np.sin(np.pi * u)) * (0.85 + 0.3 * t[:, 3])
            for j in range(n):
                _, _, grid, margin = cards[layer[j]]
                a, b = c0[j], c0[j] + 1
                ii = np.zeros((LASH_K, 4), np.int64)
                ww = np.zeros((LASH_K, 4))
                for k in range(LASH_K):
                    r = max(0, k - 1)
                    ii[k] = (margin[a], margin[b], grid[a, r], grid[b, r])
                    sr = s[j] if r > 0 else 0.0
                    ww[k] = ((1 - sr) * (1 - f[j]), (1 - sr) * f[j], sr * (1 - f[j]), sr * f[j])
                idx.append(ii)
                w.append(ww)
                frame.append((margin[a], margin[b], grid[a, CARD_ROWS - 1]))
            row = np.maximum(np.arange(LASH_K) - 1, 0) / (CARD_ROWS - 1)
            jit = rng.normal(size=(n, 2))
            o = np.zeros((n, LASH_K, 3))
            o[:, :, 0] = 0.05 * jit[:, :1] * row[None, :] ** 1.5  # along the lid
            o[:, :, 2] = 0.03 * jit[:, 1:] * row[None, :] ** 2  # off the card
            off.append(o)
            rad.append(rng.uniform(*sec.radius_cm, size=n))
    radius = _taper(np.concatenate(rad), LASH_K, 0.6)
    return FaceStrands("lashes", np.asarray(idx, np.int32), np.asarray(w, np.float32), np.asarray(frame, np.int32),
                       np.concatenate(off).astype(np.float32), radius, *melanin)


def _sample_on(rng, mesh, tris, weight_v, n):
    """n roots on triangles by area x vertex weight: (triangle rows, barycentrics (n, 3))."""
    p = np.asarray(mesh, np.float64)
    area = 0.5 * np.linalg.norm(np.cross(p[tris[:, 1]] - p[tris[:, 0]], p[tris[:, 2]] - p[tris[:, 0]]), axis=1)
    wt = area * weight_v[tris].mean(axis=1)
    if n == 0 or wt.sum() <= 0:
        return np.zeros(0, np.int64), np.zeros((0, 3))
    t = np.searchsorted(np.cumsum(wt / wt.sum()), rng.uniform(size=n), side="right").clip(0, len(tris) - 1)
    r1, r2 = rng.uniform(size=n), rng.uniform(size=n)
    s = np.sqrt(r1)
    return t, np.stack([1 - s, s * (1 - r2), s * r2], axis=1)


def _bound(part, mesh, tris, t, bary, pts, radius, melanin, collider=None, gap=None) -> FaceStrands:
    """Strands given as model-space points (N, K, 3) rooted at (triangle, barycentrics), bound to
    the root triangle: the root as barycentrics, the rest as offsets in its frame."""
    n, k = pts.shape[:2]
    if collider is not None and n:
        pts = pts.copy()
        pts[:, 1:] = collider.push_out(pts[:, 1:].reshape(-1, 3), np.repeat(gap, k - 1)).reshape(n, k - 1, 3)
    corners = tris[t]
    idx = np.zeros((n, k, 4), np.int32)
    idx[:, :, :3] = corners[:, None, :]
    w = np.zeros((n, k, 4), np.float32)
    w[:, :, :3] = bary[:, None, :]
    root = np.einsum("nj,njc->nc", bary, np.asarray(mesh, np.float64)[corners])
    f = triangle_frames(mesh, corners)
    off = np.einsum("nkc,nrc->nkr", pts - root[:, None, :], f)
    return FaceStrands(part, idx, w, corners.astype(np.int32), off.astype(np.float32), radius, *melanin)


def _comb_strands(rng, mesh, tris, t, bary, direction, length, lift, bend, k, frizz):
    """(N, K, 3) strands from the roots along `direction` (projected onto the skin), lifted off
    it by `lift` and bent back by `bend` (fractions of the length)."""
    p = np.asarray(mesh, np.float64)
    corners = tris[t]
    root = np.einsum("nj,njc->nc", bary, p[corners])
    nrm = triangle_frames(p, corners)[:, 2]
    d = _normalize(direction - np.einsum("nc,nc->n", direction, nrm)[:, None] * nrm)
    s = np.concatenate([[0.0], np.linspace(0.0, 1.0, k - 1)])[None, :, None]
    L = length[:, None, None]
    pts = root[:, None] + L * s * d[:, None] + L * (lift[:, None, None] * s - bend[:, None, None] * s**2) * nrm[:, None]
    pts = pts + frizz * L * s**2 * rng.normal(size=pts.shape)
    pts[:, 0] = root
    pts[:, 1] = root  # the root repeated: the curve starts on the skin
    return pts


def _brow_band(mesh, L: np.ndarray, thickness: float, arch_cm: float) -> np.ndarray:
    """appearance.region_weights' brow tube with the identity look's brows: its radius times
    `thickness` (about the same centre line) and the line lifted by `arch_cm` x
    identity_look.BROW_ARCH_PROFILE (most over the outer third). At thickness 1, arch 0 it is
    region_weights' brows to the bit (same arithmetic, same float32 rounding)."""
    from ..appearance import _polyline_dist, _smoothstep
    from ..identity_look import BROW_ARCH_PROFILE

    p = np.asarray(mesh, np.float64)
    L = np.asarray(L.astype(np.float32), np.float64)
    sub = np.nonzero(p[:, 2] > L[0, 2] - 3.5)[0]  # region_weights' face-front subset
    q = p[sub]
    front = _smoothstep(L[0, 2] - 2.5, L[0, 2] - 0.5, q[:, 2])
    lift = np.asarray(BROW_ARCH_PROFILE) * arch_cm
    band = np.zeros(len(q))
    for idx, prof in ((list(range(17, 22)), lift), (list(range(22, 27)), lift[::-1])):  # inner end last / first
        pts = L[idx] - np.array([0.0, 0.15, 0.0])
        if arch_cm:
            pts[:, 1] += prof
        d = _polyline_dist(q, pts)
        band = np.maximum(band, 1 - _smoothstep(0.3 * thickness, 0.6 * thickness, d))
    band *= front
    full = np.zeros(len(p), np.float32)
    full[sub] = band
    return full.astype(np.float64)


def _brows(section, rng, rig, mesh, p, melanin, collider) -> FaceStrands:
    from ..appearance import region_weights

    sec = section.brows
    L = np.asarray(mesh, np.float64)[rig.topology.landmarks68]
    thickness = p.get("brow_thickness", 1.0)
    if "brow_thickness" in p or "brow_arch_cm" in p:  # the identity look's brows (datagen.identity_look)
        reg = _brow_band(mesh, L, thickness, p.get("brow_arch_cm", 0.0))
    else:
        reg = region_weights(mesh, L.astype(np.float32))["brows"].astype(np.float64)
    reg = np.where(reg > 0.25, reg, 0.0) ** 2
    tris = rig.face_tris
    n = int(rng.integers(sec.strands[0], sec.strands[1] + 1)) * 2
    if thickness != 1.0:  # a wider band holds proportionally more strands (the same density), up to
        n = min(int(round(n * thickness)), 2 * int(sec.strands[1]))  # the scene's slots (face_hair_slots)
    t, bary = _sample_on(rng, mesh, tris, reg, n)
    n = len(t)
    root = np.einsum("nj,njc->nc", bary, np.asarray(mesh, np.float64)[tris[t]])
    # Position along the brow: 0 at the inner end (landmarks 21 / 22), 1 at the outer (17 / 26).
    side = np.where(root[:, 0] > 0, 1.0, -1.0)
    inner = np.where(side[:, None] > 0, L[22], L[21])
    outer = np.where(side[:, None] > 0, L[26], L[17])
    axis = outer - inner
    tt = np.clip(np.einsum("nc,nc->n", root - inner, axis) / np.einsum("nc,nc->n", axis, axis), 0.0, 1.0)
    up = np.array([0.0, 1.0, 0.0])
    m = 0.85 * (1 - tt) ** 2
    direction = (1 - m)[:, None] * _normalize(axis) + m[:, None] * up - 0.2 * tt[:, None] * up
    direction = _normalize(direction + 0.15 * rng.normal(size=(n, 3)))
    length = p["brow_length_cm"] * (0.6 + 0.4 * np.sin(np.pi * np.clip(0.15 + 0.85 * tt, 0, 1))) * rng.uniform(0.8, 1.2, n)
    lift = p["brow_lift"] * rng.uniform(0.6, 1.2, n)
    bend = 0.6 * lift
    pts = _comb_strands(rng, mesh, tris, t, bary, direction, length, lift, bend, BROW_K, 0.03)
    radius = _taper(rng.uniform(*sec.radius_cm, size=n), BROW_K, 0.5)
    return _bound("brows", mesh, tris, t, bary, pts, radius, melanin, collider, radius[:, 0] * 1.5)


def _beard(section, rng, rig, mesh, p, melanin, collider) -> FaceStrands | None:
    from ..appearance import region_weights

    sec = section.facial
    style = p["facial_style"]
    if style not in ("moustache", "beard"):
        return None
    mesh64 = np.asarray(mesh, np.float64)
    L = mesh64[rig.topology.landmarks68]
    reg = region_weights(mesh, L.astype(np.float32))
    x, y = mesh64[:, 0], mesh64[:, 1]
    # Moustache: between the nose base (33) and the upper lip (51), out to the mouth corners.
    corner = abs(L[54, 0] - L[48, 0]) / 2 + 0.3
    mo = ((y > L[51, 1] + 0.05) & (y < L[33, 1] - 0.15) & (np.abs(x) < corner)).astype(np.float64) * reg["front"]
    mo *= 1.0 - reg["lips"]
    weight = mo if style == "moustache" else np.maximum(reg["beard"].astype(np.float64) ** 0.7, mo)
    tris = rig.skin_tris
    share = 0.18 if style == "moustache" else 1.0
    n = int(round(int(rng.integers(sec.strands[0], sec.strands[1] + 1)) * share * p["beard_density"]))
    t, bary = _sample_on(rng, mesh, tris, weight, n)
    n = len(t)
    if n == 0:
        return None
    root = np.einsum("nj,njc->nc", bary, mesh64[tris[t]])
    down = np.array([0.0, -1.0, 0.0])
    lateral = np.stack([np.sign(root[:, 0]), np.zeros(n), np.zeros(n)], axis=1)
    in_mo = (root[:, 1] > L[51, 1]) & (np.abs(root[:, 0]) < corner)
    direction = down[None, :] + np.where(in_mo[:, None], 0.6, 0.15) * lateral + np.array([0.0, 0.0, 0.25])
    direction = _normalize(direction + 0.25 * rng.normal(size=(n, 3)))
    length = np.where(in_mo, np.minimum(p["beard_length_cm"], 1.4), p["beard_length_cm"]) * rng.uniform(0.6, 1.2, n)
    lift = rng.uniform(0.15, 0.45, n)
    pts = _comb_strands(rng, mesh, tris, t, bary, direction, length, lift, 0.5 * lift, BEARD_K, 0.06)
    radius = _taper(rng.uniform(*sec.radius_cm, size=n), BEARD_K, 0.5)
    return _bound("beard", mesh, tris, t, bary, pts, radius, melanin, collider, radius[:, 0] * 1.5)


def make_face_strands(section, job_seed: int, identity_index: int, identity_mesh: np.ndarray, rig: FaceRig,
                      scalp_melanin: tuple[float, float], params: dict) -> dict:
    """{part: FaceStrands} of the enabled face-bound parts (a style without strands: no entry)."""
    from .groom import HeadCollider

    eu, pheo = scalp_melanin
    out = {}
    collider = None
    if section.brows.enabled or section.facial.enabled:
        collider = HeadCollider(identity_mesh, rig.skin_tris)
    if section.lashes.enabled:
        lash_mel = (max(eu, params["lash_melanin_floor"]), pheo)  # lashes stay dark when the hair is fair
        out["lashes"] = _lashes(section, _rng(job_seed, identity_index, _SUB_LASHES), rig, params, lash_mel)
    if section.brows.enabled:
        brow_mel = (eu * params["brow_melanin_scale"], pheo)
        out["brows"] = _brows(section, _rng(job_seed, identity_index, _SUB_BROWS), rig, identity_mesh, params,
                              brow_mel, collider)
    if section.facial.enabled:
        b = _beard(section, _rng(job_seed, identity_index, _SUB_BEARD), rig, identity_mesh, params, (eu, pheo), collider)
        if b is not None:
            out["beard"] = b
    return out
