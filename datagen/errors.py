"""Errors that carry a field path, so users learn exactly what to fix."""

import reprlib

_REPR = reprlib.Repr()
_REPR.maxlevel = 4
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = 120
_REPR.maxlist = _REPR.maxdict = _REPR.maxtuple = 8


def safe_repr(value, n: int = 200) -> str:
    """repr for error messages: bounded in depth and length (a 5000-digit integer, a 1000-level
    list or a lone surrogate never make the message itself fail or run to megabytes)."""
    try:
        if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 1000:
            r = f"<integer of about {int(value.bit_length() * 0.30103) + 1} digits>"
        else:
            r = _REPR.repr(value)
    except Exception:  # noqa: BLE001 - RecursionError, ValueError (digit limit), odd __repr__
        r = f"<{type(value).__name__}>"
    r = r.encode("utf-8", "backslashreplace").decode("utf-8")  # lone surrogates -> \ud800
    return r if len(r) <= n else r[:n] + "..."


class DatagenError(Exception):
    """Base class for errors that are the user's to fix (exit code 2 in the CLI)."""


class ManifestError(DatagenError):
    """A manifest field is unknown, missing or out of range."""

    def __init__(self, path: str, value, allowed: str):
        path = str(path).encode("utf-8", "backslashreplace").decode("utf-8")  # a key may hold \ud800
        allowed = str(allowed).encode("utf-8", "backslashreplace").decode("utf-8")
        self.path = path
        self.value = value
        self.allowed = allowed
        super().__init__(f"{path}: got {safe_repr(value)}; allowed: {allowed}")


class AssetError(DatagenError):
    """A required asset (face model, environment map) is missing or malformed."""


class SampleAssetError(AssetError):
    """An asset one sample needs (a backplate photo) cannot be read at run time: the render
    stage quarantines that sample with this message; the shard goes on."""
