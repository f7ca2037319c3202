"""Exports of a written dataset for other codebases (reads only the dataset's files)."""
