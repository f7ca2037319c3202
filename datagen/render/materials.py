"""Materials of the non-skin parts and the skin BSDF description.

Skin (see README "Skin shading"): a GGX specular layer over a diffuse layer (Mitsuba's
`principled`), with spatially varying roughness, a specular-intensity map realised as a
`blendbsdf` between a specular-free and a full-specular principled lobe (principled's own
`specular` cannot be textured), and a tangent-space normal map for pores and fine wrinkles.
Subsurface scattering is approximated afterwards by screen-space diffusion of the diffuse
irradiance (render/subsurface.py).
"""

from __future__ import annotations

# Principled parameters per (part, ICT material). Plausible, not measured.
PART_MATERIALS: dict[str, dict] = {
    "mouth_socket": {"base_color": [0.42, 0.12, 0.12], "roughness": 0.45, "specular": 0.4},
    "gums_tongue": {"base_color": [0.55, 0.17, 0.17], "roughness": 0.35, "specular": 0.5},
    "teeth": {"base_color": [0.80, 0.76, 0.66], "roughness": 0.25, "specular": 0.5},
    "M_ScleraLeft": {"base_color": [0.78, 0.76, 0.72], "roughness": 0.3, "specular": 0.5, "clearcoat": 1.0,
                     "clearcoat_gloss": 0.95},
    "M_IrisLeft": {"base_color": [0.22, 0.12, 0.06], "roughness": 0.3, "specular": 0.5, "clearcoat": 1.0,
                   "clearcoat_gloss": 0.95},
    "eyelashes": {"base_color": [0.03, 0.02, 0.02], "roughness": 0.6, "specular": 0.3},
}
PART_MATERIALS["M_ScleraRight"] = PART_MATERIALS["M_ScleraLeft"]
PART_MATERIALS["M_IrisRight"] = PART_MATERIALS["M_IrisLeft"]

# Parts shaded with the identity's skin maps (they live in the skin UV tiles 0 and 1).
SKIN_SHADED_PARTS = ("face", "head_neck", "eye_socket")


def principled_dict(params: dict) -> dict:
    d = {"type": "principled"}
    for k, v in params.items():
        d[k] = {"type": "rgb", "value": v} if k == "base_color" else v
    return d


def material_key(part: str, material_name: str) -> str:
    """Which material a (part, ICT material) group uses: eyes by ICT material, others by part."""
    if part in SKIN_SHADED_PARTS:
        return "skin"
    if material_name in PART_MATERIALS:
        return material_name
    return part
