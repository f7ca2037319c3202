"""One identity's upper body: its draws (STAGE_BODY, STAGE_GARMENT) and model-space geometry.

    make_body(m, identity_index, mesh, topology) -> BodyAssets     once per identity

Widths and depths scale with the identity's own neck cut (the ICT loop), so a broad neck gets
broad shoulders: the one correlation with face shape that is plain geometry. The torso's row 0
is the loop itself; per sample `posed_torso` / `posed_garment` take the posed head's loop points
and the head's pose (torso.pose_body).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import numpy as np

from ..sampling import STAGE_BODY, STAGE_GARMENT, STAGE_GARMENT_EXTRA, stage_rng
from .garment import PALETTE, GarmentParams, fabric_texture, garment_grid
from .shapes import neck_profile, neck_rings
from .garment_kinds import GarmentStyle, Trim, band_texture, build_trims, kind_texture, sample_style, styled_params
from .jacket import jacket_texture
from .torso import BodyParams, TorsoFrame, grid_faces, neck_loop_ids, pose_body, surface, torso_frame, torso_rows

# The ICT neutral's neck cut: half-width and depth (cm) the manifest's widths refer to.
NEUTRAL_NECK_HALF_WIDTH_CM = 12.4
NEUTRAL_NECK_DEPTH_CM = 15.0


@dataclass(frozen=True)
class BodyAssets:
    params: BodyParams
    loop: np.ndarray  # (N,) ICT vertex ids of the neck's cut (the torso's row 0)
    frame: TorsoFrame
    rows: np.ndarray  # (R,) torso row parameters
    torso_faces: np.ndarray  # (F, 3) over the (N, R) column-major grid
    garment: GarmentParams | None
    garment_points: np.ndarray | None  # (G, 3) model space
    garment_t: np.ndarray | None  # (G,) torso parameter of each garment vertex (pose blend)
    garment_uv: np.ndarray | None
    garment_faces: np.ndarray | None
    fabric: np.ndarray | None  # (T, T, 3) linear albedo tile
    # A kind beyond the T-shirt (clothing.kinds): its draws, its trims (collar, hood, ...) and the
    # neck band's own rib tile. None / () for a T-shirt, whose record is unchanged.
    style: GarmentStyle | None = None
    trims: tuple[Trim, ...] = ()
    band_fabric: np.ndarray | None = None
    # A jacket's shell tile (its collar and lapels too; a bomber's rib collar takes band_fabric).
    jacket_fabric: np.ndarray | None = None

    def record(self) -> dict:
        out = {"torso": self.params.to_dict(), "garment": self.garment.to_dict() if self.garment else None}
        if self.style is not None:
            out["garment_kind"] = self.style.to_dict()
        return out


def _u(rng, r) -> float:
    lo, hi = r
    return float(lo) if lo == hi else float(rng.uniform(lo, hi))


def sample_body_params(section, seed: int, identity_index: int, neck_scale: tuple[float, float]) -> BodyParams:
    rng = stage_rng(seed, STAGE_BODY, identity_index)
    build = _u(rng, section.build)
    width = _u(rng, section.shoulder_width_cm) * neck_scale[0] * (1.0 + 0.04 * build)
    depth = _u(rng, section.chest_depth_cm) * neck_scale[1] * (1.0 + 0.08 * build)
    return BodyParams(shoulder_width_cm=width, shoulder_slope_deg=_u(rng, section.shoulder_slope_deg),
                      chest_depth_cm=depth, neck_length_cm=_u(rng, section.neck_length_cm), build=build,
                      torso_share=float(section.torso_share))


def sample_garment(section, seed: int, identity_index: int) -> tuple[GarmentParams | None, np.random.Generator]:
    rng = stage_rng(seed, STAGE_GARMENT, identity_index)
    wears = rng.uniform() < section.probability
    names = list(section.necklines)
    probs = np.array([section.necklines[n] for n in names], np.float64)
    neckline = names[int(rng.choice(len(names), p=probs / probs.sum()))]
    fabric = section.fabrics[int(rng.integers(len(section.fabrics)))]
    colours = sorted(PALETTE)
    colour = colours[int(rng.integers(len(colours)))]
    rgb = np.clip(np.asarray(PALETTE[colour]) * rng.uniform(0.85, 1.15, 3), 0.0, 0.9)
    stripes = bool(rng.uniform() < section.stripe_probability)
    stripe = colours[int(rng.integers(len(colours)))]
    g = GarmentParams(neckline=neckline, fabric=fabric, colour=colour, rgb=tuple(rgb.tolist()), stripes=stripes,
                      stripe_rgb=tuple(PALETTE[stripe]), stripe_period_cm=_u(rng, [0.8, 3.0]),
                      thickness_cm=_u(rng, section.thickness_cm), neck_drop=_u(rng, [0.06, 0.12]))
    return (g if wears else None), rng


def make_body(m, identity_index: int, mesh: np.ndarray, topology, loop_ids=None) -> BodyAssets:
    """The identity's torso (and garment, with [clothing]) in model space."""
    loop, inner = loop_ids if loop_ids is not None else neck_loop_ids(topology, mesh)
    p = np.asarray(mesh, np.float64)
    lp = p[loop]
    scale = (float(np.abs(lp[:, 0]).max()) / NEUTRAL_NECK_HALF_WIDTH_CM,
             float(np.ptp(lp[:, 2])) / NEUTRAL_NECK_DEPTH_CM)
    params = sample_body_params(m.body, m.job.seed, identity_index, scale)
    frame = torso_frame(params, lp, p[inner])
    rows = torso_rows()
    faces = grid_faces(len(loop), len(rows))
    g = gp = gt = guv = gf = fab = style = band = shell = None
    trims = ()
    if m.clothing.enabled:
        g, rng = sample_garment(m.clothing, m.job.seed, identity_index)
        if g is not None:
            # Only a manifest with kinds beyond the T-shirt draws from the kinds' stream.
            if set(m.clothing.kinds) - {"tshirt"}:
                extra = stage_rng(m.job.seed, STAGE_GARMENT_EXTRA, identity_index)
                style = sample_style(m.clothing, extra)
            if style is not None:
                g = styled_params(g, style)
                neck = neck_profile(p, loop, neck_rings(topology, loop))
                trims = tuple(build_trims(frame, g, style, neck))
                band = band_texture(g) if style.kind == "sweater" else None
            gp, gt, guv, gf = garment_grid(frame, g)
            if style is not None and style.kind == "jacket":  # the T-shirt under it as drawn
                fab, shell = fabric_texture(g, rng), jacket_texture(style, extra)
                if style.jacket_style == "bomber":
                    band = band_texture(replace(g, rgb=style.jacket_rgb))
            else:
                fab = fabric_texture(g, rng) if style is None else kind_texture(g, style, extra)
    return BodyAssets(params=params, loop=loop, frame=frame, rows=rows, torso_faces=faces, garment=g,
                      garment_points=gp, garment_t=gt, garment_uv=guv, garment_faces=gf, fabric=fab,
                      style=style, trims=trims, band_fabric=band, jacket_fabric=shell)


def posed_torso(body: BodyAssets, spec, head_points_world: np.ndarray) -> np.ndarray:
    """(N * R, 3) world points of the torso grid (column-major); row 0 = the posed head's loop."""
    n, r = len(body.loop), len(body.rows)
    model = surface(body.frame, body.rows).reshape(-1, 3)
    t = np.tile(body.rows, n)
    pts = pose_body(model, t, body.frame.pivot, spec.head_euler_deg, spec.head_rotation, spec.head_translation,
                    body.params.torso_share).reshape(n, r, 3)
    pts[:, 0] = head_points_world[body.loop]  # the very same floats as the neck's edge
    return pts.reshape(-1, 3)


def posed_garment(body: BodyAssets, spec) -> np.ndarray:
    return pose_body(body.garment_points, body.garment_t, body.frame.pivot, spec.head_euler_deg,
                     spec.head_rotation, spec.head_translation, body.params.torso_share)


def posed_trim(body: BodyAssets, trim: Trim, spec) -> np.ndarray:
    """A trim's world points: the same pose blend as the garment under it (its anchors' t)."""
    return pose_body(trim.points, trim.t, body.frame.pivot, spec.head_euler_deg, spec.head_rotation,
                     spec.head_translation, body.params.torso_share)
