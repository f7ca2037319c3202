"""Materials of the non-skin parts and the skin BSDF description.

Skin (see README "Skin shading"): a GGX specular layer over a diffuse layer (Mitsuba's
`principled`), with spatially varying roughness, a specular-intensity map realised as a
`blendbsdf` between a specular-free and a full-specular principled lobe (principled's own
`specular` cannot be textured), and a tangent-space normal map for pores and fine wrinkles.
Subsurface scattering is approximated afterwards by screen-space diffusion of the diffuse
irradiance (render/subsurface.py).
"""

from __future__ import annotations

import numpy as np

# Principled parameters per (part, ICT material). Plausible, not measured.
PART_MATERIALS: dict[str, dict] = {
    # The oral cavity: darker than the lips (little light reaches it, and what does is absorbed).
    "mouth_socket": {"base_color": [0.20, 0.055, 0.05], "roughness": 0.4, "specular": 0.4},
    # Gums, tongue and teeth are rendered with per-vertex colours per identity (datagen/mouth.py,
    # `per_vertex`); base_color is their typical colour (the USD look's constant). Wet.
    "gums_tongue": {"base_color": [0.55, 0.19, 0.18], "per_vertex": True, "roughness": 0.3, "specular": 0.5},
    "teeth": {"base_color": [0.72, 0.68, 0.58], "per_vertex": True, "roughness": 0.18, "specular": 0.6,
              "clearcoat": 0.5, "clearcoat_gloss": 0.9},
    # ICT's "sclera" object is the clear outer shell of the eye (cornea and wet layer) around the
    # "iris" object, which is the whole eyeball: a dielectric shell over a coloured ball.
    "M_ScleraLeft": {"type": "dielectric", "int_ior": 1.376, "ext_ior": 1.0},
    "M_IrisLeft": {"base_color": "vertex_color", "roughness": 0.4, "specular": 0.3},
    "eyelashes": {"base_color": [0.03, 0.02, 0.02], "roughness": 0.6, "specular": 0.3},
}
PART_MATERIALS["M_ScleraRight"] = PART_MATERIALS["M_ScleraLeft"]
PART_MATERIALS["M_IrisRight"] = PART_MATERIALS["M_IrisLeft"]

# ICT's lacrimal-fluid shell, shown only with eyes.tear_film (so not in PART_MATERIALS, which
# also decides the USD looks of every job): the tear meniscus along the lid margins, an open
# ~1 mm strip from the lid onto the eyeball. Not a transparent dielectric: Mitsuba's path tracer
# lets no shadow ray through any surface, so a clear film (thindielectric, IOR 1.33, tried)
# only darkened what it covers (mean radiance on its pixels 0.031 -> 0.018 in the quickstart
# at 512^2) and showed no highlight. Instead an opaque wet surface: water's smooth specular
# (F0 0.02 = principled specular 0.25, roughness 0.05) over the colour of the lid-margin tissue
# seen through it; with the meniscus normals (contributors/eyes.py) it gives the margin's line.
TEAR_FILM_MATERIAL = "M_LacrimalFluid"
TEAR_FILM_BSDF = {"base_color": [0.36, 0.24, 0.22], "roughness": 0.05, "specular": 0.25}

# Parts shaded with the identity's skin maps (they live in the skin UV tiles 0 and 1).
SKIN_SHADED_PARTS = ("face", "head_neck", "eye_socket")


# Eyeball colouring by angle from the eye's axis (degrees): pupil, iris with a darker limbal ring.
PUPIL_DEG, IRIS_DEG, LIMBUS_DEG = 10.0, 30.0, 34.0
SCLERA_RGB = (0.75, 0.72, 0.68)


def eyeball_colours(angle_deg, iris_rgb) -> np.ndarray:
    a = np.nan_to_num(np.asarray(angle_deg, np.float64), nan=180.0)[:, None]
    iris = np.asarray(iris_rgb, np.float64)[None, :]
    sclera = np.asarray(SCLERA_RGB)[None, :]
    t = np.clip((a - IRIS_DEG) / (LIMBUS_DEG - IRIS_DEG), 0, 1)
    col = np.where(a < PUPIL_DEG, 0.01, np.where(a < IRIS_DEG, iris * (0.6 + 0.4 * (a - PUPIL_DEG) / (IRIS_DEG - PUPIL_DEG)),
                                                 iris * 0.3 * (1 - t) + sclera * t))
    return col.astype(np.float32)


def principled_dict(params: dict) -> dict:
    if params.get("type", "principled") != "principled":
        return dict(params)
    d = {"type": "principled"}
    per_vertex = params.get("per_vertex", False)
    for k, v in params.items():
        if k == "per_vertex":
            continue
        if k == "base_color":
            d[k] = ({"type": "mesh_attribute", "name": "vertex_color"} if v == "vertex_color" or per_vertex
                    else {"type": "rgb", "value": v})
        else:
            d[k] = v
    return d


def material_key(part: str, material_name: str) -> str:
    """Which material a (part, ICT material) group uses: eyes by ICT material, others by part."""
    if part in SKIN_SHADED_PARTS:
        return "skin"
    if material_name in PART_MATERIALS:
        return material_name
    return part
