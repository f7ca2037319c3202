"""Calibration noise: a perturbed "estimated" copy of a sample's camera and expression.

Reconstruction methods never know the exact camera or 3DMM parameters: they estimate them.
`estimate(camera, expression, model, rng)` returns what an estimator with the recorded error
model might have reported, flagged `"estimated": True`, beside (never instead of) the exact
values. A pure function of its inputs: the video export (and anything else) calls it with
`calibration_rng(job_seed, key)` (STAGE_CALIBRATION = 26) and gets the same copy every time.

Error model (all zero-mean Gaussian, sigmas recorded with the copy):
    focal_rel_sigma        fx, fy scaled by one factor (1 + N(0, s)) (square pixels stay square)
    principal_point_px     cx, cy each + N(0, s)
    rotation_deg           camera orientation turned by an axis-angle rotation with N(0, s) per axis
    translation_cm         camera centre moved by N(0, s) per axis
    expression_sigma       each expression weight + N(0, s), clipped to [0, 1]
Lens records (distortion, thin lens) are copied unchanged.
"""

from __future__ import annotations

import numpy as np

from .core import rotation_from_axis_angle

ERROR_MODEL_KEYS = ("focal_rel_sigma", "principal_point_px", "rotation_deg", "translation_cm", "expression_sigma")


def calibration_rng(job_seed: int, key: int, *sub: int) -> np.random.Generator:
    from .sampling import STAGE_CALIBRATION

    return np.random.default_rng(np.random.SeedSequence(job_seed, spawn_key=(STAGE_CALIBRATION, key, *sub)))




def estimate(camera: dict, expression: np.ndarray, model: dict, rng: np.random.Generator) -> dict:
    """The estimated copy: {"estimated": True, "error_model", "camera", "expression", "errors"}.

    camera: a CameraSpec dict (to_dict); expression: (57,) weights. Draws in a fixed order."""
    m = {k: float(model.get(k, 0.0)) for k in ERROR_MODEL_KEYS}
    scale = 1.0 + rng.normal() * m["focal_rel_sigma"]
    dpp = rng.normal(size=2) * m["principal_point_px"]
    aa = np.radians(rng.normal(size=3) * m["rotation_deg"])
    dt = rng.normal(size=3) * m["translation_cm"]
    dex = rng.normal(size=len(expression)) * m["expression_sigma"]
    wfc = np.asarray(camera["world_from_camera"], np.float64).copy()
    wfc[:3, :3] = wfc[:3, :3] @ rotation_from_axis_angle(aa)  # turned about the camera's own axes
    wfc[:3, 3] = wfc[:3, 3] + dt
    cam = {**camera, "fx": camera["fx"] * scale, "fy": camera["fy"] * scale, "cx": camera["cx"] + dpp[0],
           "cy": camera["cy"] + dpp[1], "world_from_camera": wfc.tolist()}
    ex = np.clip(np.asarray(expression, np.float64) + dex, 0.0, 1.0)
    return {"estimated": True, "error_model": m, "camera": cam, "expression": ex.tolist(),
            "errors": {"focal_scale": scale, "principal_point_px": dpp.tolist(),
                       "rotation_axis_angle_rad": aa.tolist(), "translation_cm": dt.tolist()}}
