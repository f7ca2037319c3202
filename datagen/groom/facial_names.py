"""Names of the facial-hair styles (pure data: the manifest imports it without numpy work)."""

FACIAL_STYLES = ("none", "stubble", "moustache", "beard")
DEFAULT_FACIAL_STYLE_PROBABILITIES = {"none": 0.55, "stubble": 0.15, "moustache": 0.1, "beard": 0.2}
