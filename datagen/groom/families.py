"""Names and ranges of the procedural groom: style families, textures, baldness patterns and
colour families. Pure data (the manifest imports it; no numpy work, no renderer)."""

from __future__ import annotations

# Style family -> strand length range (cm) before the manifest's hair.length_cm clamps it, how
# far the first part of a strand stands off the scalp (0 lies flat, 1 along the normal) and the
# bend towards gravity per cm of strand (1/cm).
STYLES: dict[str, dict] = {
    "buzz": {"length_cm": (0.3, 1.0), "lift": 0.55, "gravity": 0.02, "volume_cm": (0.05, 0.12)},
    "short": {"length_cm": (2.0, 6.0), "lift": 0.45, "gravity": 0.12, "volume_cm": (0.15, 0.5)},
    "medium": {"length_cm": (8.0, 20.0), "lift": 0.3, "gravity": 0.22, "volume_cm": (0.3, 0.9)},
    "long": {"length_cm": (22.0, 45.0), "lift": 0.25, "gravity": 0.3, "volume_cm": (0.4, 1.2)},
}
# Texture -> curl radius (cm), curl pitch (cm per turn; wavy: per wave), frizz (cm at the tip).
TEXTURES: dict[str, dict] = {
    "straight": {"radius_cm": (0.0, 0.0), "pitch_cm": (1.0, 1.0), "frizz_cm": (0.0, 0.08)},
    "wavy": {"radius_cm": (0.2, 0.6), "pitch_cm": (3.0, 6.0), "frizz_cm": (0.03, 0.15)},
    "curly": {"radius_cm": (0.25, 0.6), "pitch_cm": (1.0, 2.5), "frizz_cm": (0.05, 0.2)},
}
# Baldness patterns (a Norwood-like vocabulary): full hairline, receding temples, thinning crown,
# bald with a horseshoe fringe at the sides and back.
PATTERNS = ("none", "receding", "crown_thinning", "bald")
# Colour family -> (eumelanin, pheomelanin) concentration ranges of Mitsuba's `hair` BSDF
# (Chiang et al. 2016 absorption: sigma_a = eu (0.419, 0.697, 1.37) + pheo (0.187, 0.4, 1.05)).
COLOURS: dict[str, dict] = {
    "black": {"eumelanin": (6.0, 8.5), "pheomelanin": (0.0, 0.3)},
    "brown": {"eumelanin": (1.3, 3.5), "pheomelanin": (0.2, 0.8)},
    "blond": {"eumelanin": (0.12, 0.4), "pheomelanin": (0.15, 0.5)},
    "red": {"eumelanin": (0.25, 0.6), "pheomelanin": (1.4, 3.0)},
    "grey": {"eumelanin": (0.2, 0.45), "pheomelanin": (0.0, 0.04)},
    "white": {"eumelanin": (0.0, 0.06), "pheomelanin": (0.0, 0.02)},
}
DEFAULT_PATTERN_PROBABILITIES = {"none": 0.7, "receding": 0.15, "crown_thinning": 0.1, "bald": 0.05}
DEFAULT_COLOUR_PROBABILITIES = {"black": 0.3, "brown": 0.3, "blond": 0.15, "red": 0.07, "grey": 0.12, "white": 0.06}
