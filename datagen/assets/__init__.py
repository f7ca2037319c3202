"""Asset import tools (the face model is data the repository never carries)."""

from .ict_import import add_import_ict_parser, import_ict, main_import_ict, parse_obj, run_import_ict

__all__ = ["add_import_ict_parser", "import_ict", "main_import_ict", "parse_obj", "run_import_ict"]
