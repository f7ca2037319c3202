"""Asset import tools (the face model is data the repository never carries)."""

from pathlib import Path

# The bundled 64x64 prior (MIT, trained by `datagen prior train`; see prior/README.md): the one
# place its path is written.
BUNDLED_PRIOR = Path(__file__).resolve().parent / "prior" / "prior64.safetensors"

from .ict_import import add_import_ict_parser, import_ict, main_import_ict, parse_obj, run_import_ict

__all__ = ["BUNDLED_PRIOR", "add_import_ict_parser", "import_ict", "main_import_ict", "parse_obj", "run_import_ict"]
