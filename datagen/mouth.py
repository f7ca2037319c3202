"""The inside of the mouth: per-identity teeth shade, gums and tongue, as per-vertex colours.

Geometry (`MouthGeometry`, once per topology, on the neutral mesh): ICT's teeth are 32
separate pieces; each is upper or lower by which side of the occlusal plane its centre lies,
and every vertex gets its height along its tooth, 0 at the biting edge and 1 at the gum line.
ICT's "gums_tongue" object is one surface; a vertex is gum by its distance to the nearest tooth
(gums hug the teeth), the rest is tongue and floor of the mouth.

Identity (`make_mouth_look`, seeded): an enamel shade (lightness and yellowness; the biting
edge greyer and bluer, where enamel without dentine behind it is translucent; the neck
yellower, with a little variation from tooth to tooth), a gum pink that darkens with the
skin's melanin (gingival pigmentation) and a tongue red.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OCCLUSAL_Y_CM = -3.15  # between ICT's upper and lower teeth on the neutral (closed) mouth
GUM_REACH_CM = (0.15, 0.45)  # gum colour within the first, none beyond the second distance
EDGE_RGB = np.array([0.55, 0.60, 0.68])  # translucent incisal enamel, relative to the shade


def _smoothstep(a, b, x):
    t = np.clip((np.asarray(x, np.float64) - a) / (b - a), 0.0, 1.0)
    return t * t * (3 - 2 * t)


@dataclass(frozen=True)
class MouthGeometry:
    tooth: np.ndarray  # (V,) int: tooth index of each teeth vertex, -1 elsewhere
    height: np.ndarray  # (V,) float: 0 biting edge .. 1 gum line (teeth vertices), NaN elsewhere
    gum: np.ndarray  # (V,) float: gum weight of each gums_tongue vertex (1 gum, 0 tongue), NaN elsewhere


def mouth_geometry(topology, neutral: np.ndarray) -> MouthGeometry:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    from .facemodel import PART_ID

    V = len(neutral)
    p = neutral.astype(np.float64)
    tooth = np.full(V, -1, np.int64)
    height = np.full(V, np.nan)
    gum = np.full(V, np.nan)
    tris = topology.triangles[topology.tri_part == PART_ID["teeth"]]
    tv = np.unique(tris)
    if len(tv):
        e = np.searchsorted(tv, np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]]]))
        _, lab = connected_components(coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(len(tv),) * 2),
                                      directed=False)
        tooth[tv] = lab
        for k in np.unique(lab):
            v = tv[lab == k]
            y = p[v, 1]
            upper = y.mean() > OCCLUSAL_Y_CM
            tip, root = (y.min(), y.max()) if upper else (y.max(), y.min())
            height[v] = np.clip((y - tip) / (root - tip), 0.0, 1.0)
    gv = np.unique(topology.triangles[topology.tri_part == PART_ID["gums_tongue"]])
    if len(gv):
        if len(tv):
            d, _ = cKDTree(p[tv]).query(p[gv])
            gum[gv] = 1.0 - _smoothstep(*GUM_REACH_CM, d)
        else:
            gum[gv] = 1.0
    return MouthGeometry(tooth=tooth, height=height, gum=gum)


@dataclass(frozen=True)
class MouthLook:
    teeth_rgb: tuple  # enamel shade at mid-height
    gums_rgb: tuple
    tongue_rgb: tuple
    tooth_jitter: np.ndarray  # (32,) per-tooth lightness factors
    vertex_rgb: np.ndarray | None = None  # (V, 3) colours of the teeth and gums_tongue vertices

    def record(self) -> dict:
        return {"teeth_rgb": list(self.teeth_rgb), "gums_rgb": list(self.gums_rgb), "tongue_rgb": list(self.tongue_rgb)}


def make_mouth_look(rng: np.random.Generator, melanin: float, geo: MouthGeometry | None = None) -> MouthLook:
    """Draw order is fixed: shade, yellowness, gum and tongue jitter, per-tooth factors."""
    light, yellow = rng.uniform(0.6, 0.82), rng.uniform(0.0, 1.0)
    teeth = light * np.array([1.0, 0.97 - 0.05 * yellow, 0.88 - 0.16 * yellow])
    pig = 1.0 - 0.7 * min(max(float(melanin), 0.0), 0.5)  # gingival pigmentation follows the skin
    gums = np.array([0.60, 0.24, 0.24]) * np.exp(0.08 * rng.standard_normal(3)) * np.array([pig, pig ** 1.3, pig ** 1.3])
    tongue = np.array([0.52, 0.17, 0.16]) * np.exp(0.08 * rng.standard_normal(3))
    jitter = np.exp(0.04 * rng.standard_normal(32))
    look = MouthLook(teeth_rgb=tuple(map(float, teeth)), gums_rgb=tuple(map(float, np.clip(gums, 0.02, 0.9))),
                     tongue_rgb=tuple(map(float, np.clip(tongue, 0.02, 0.9))), tooth_jitter=jitter)
    if geo is None:
        return look
    rgb = np.zeros((len(geo.tooth), 3), np.float32)
    t = np.nonzero(geo.tooth >= 0)[0]
    gt = np.nonzero(np.isfinite(geo.gum))[0]
    rgb[t] = teeth_colours(look, geo, t)
    rgb[gt] = gums_tongue_colours(look, geo, gt)
    return MouthLook(**{**look.__dict__, "vertex_rgb": rgb})


def teeth_colours(look: MouthLook, geo: MouthGeometry, vertices: np.ndarray) -> np.ndarray:
    """(n, 3) colours of teeth vertices: shade, translucent grey-blue edge, yellower neck."""
    h = np.nan_to_num(geo.height[vertices], nan=0.5)[:, None]
    k = geo.tooth[vertices]
    shade = np.asarray(look.teeth_rgb)[None, :] * look.tooth_jitter[np.where(k >= 0, k % 32, 0)][:, None]
    edge = 1.0 - _smoothstep(0.0, 0.3, h)
    neck = _smoothstep(0.6, 1.0, h)
    col = shade * (1 - 0.45 * edge) + shade.mean(axis=1, keepdims=True) * EDGE_RGB * 0.45 * edge
    col = col * (1 - 0.15 * neck * np.array([0.0, 0.4, 1.0]))
    return np.clip(col, 0.02, 0.95).astype(np.float32)


def gums_tongue_colours(look: MouthLook, geo: MouthGeometry, vertices: np.ndarray) -> np.ndarray:
    g = np.nan_to_num(geo.gum[vertices], nan=0.0)[:, None]
    return (np.asarray(look.gums_rgb) * g + np.asarray(look.tongue_rgb) * (1 - g)).astype(np.float32)
