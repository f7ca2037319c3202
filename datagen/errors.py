"""Errors that carry a field path, so users learn exactly what to fix."""


class DatagenError(Exception):
    """Base class for errors that are the user's to fix (exit code 2 in the CLI)."""


class ManifestError(DatagenError):
    """A manifest field is unknown, missing or out of range."""

    def __init__(self, path: str, value, allowed: str):
        self.path = path
        self.value = value
        self.allowed = allowed
        super().__init__(f"{path}: got {value!r}; allowed: {allowed}")


class AssetError(DatagenError):
    """A required asset (face model, environment map) is missing or malformed."""
