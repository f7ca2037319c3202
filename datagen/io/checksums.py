"""sha256 of the files every sample depends on: topology.usdc, rig.usdc, identities/<id>/*.

`record_asset_checksums(root)` writes DIR/assets.sha256.json (atomically). It is incremental and
never re-hashes a file it has already recorded: a file corrupted after it was recorded keeps its
first digest in the record, and `datagen validate` reports it. The driver calls it after each
shard commit (the identities that shard created are hashed right after they were written); a
caller that writes those files itself can call it straight after the write.

`check_asset_checksums(root)` -> (dataset errors, {identity dir: [errors]}).
"""

from __future__ import annotations

import json
from pathlib import Path

from .shards import DatasetLayout, sha256_file, write_json_atomic

RECORD = "assets.sha256.json"
FORMAT = "datagen.asset-checksums/1"


def _asset_files(layout: DatasetLayout) -> list[Path]:
    files = [p for p in (layout.topology, layout.rig) if p.is_file()]
    ident_root = layout.root / "identities"
    if ident_root.is_dir():
        for d in sorted(ident_root.iterdir()):
            # Committed identity directories only (staging ones start with '.'); identity.json
            # is written last, so a directory without it is not complete.
            if d.is_dir() and not d.name.startswith(".") and (d / "identity.json").is_file():
                files += sorted(p for p in d.iterdir() if p.is_file() and not p.name.startswith("."))
    return files


def read_record(root: str | Path) -> dict | None:
    p = Path(root) / RECORD
    if not p.is_file():
        return None
    try:
        rec = json.loads(p.read_text())
    except (OSError, ValueError):
        return {"format": "unreadable", "files": {}}
    return rec if isinstance(rec, dict) and isinstance(rec.get("files"), dict) else {"format": "unreadable",
                                                                                     "files": {}}


def record_asset_checksums(root: str | Path) -> dict:
    """Add the digest of every asset file not yet in the record; returns the record."""
    layout = DatasetLayout(root)
    rec = read_record(layout.root) or {"format": FORMAT, "files": {}}
    if rec.get("format") != FORMAT:
        rec = {"format": FORMAT, "files": {}}
    files = rec["files"]
    added = False
    for p in _asset_files(layout):
        rel = p.relative_to(layout.root).as_posix()
        if rel not in files:
            files[rel] = {"sha256": sha256_file(p), "bytes": p.stat().st_size}
            added = True
    if added or not (layout.root / RECORD).is_file():
        write_json_atomic(layout.root / RECORD, rec)
    return rec


def check_asset_checksums(root: str | Path) -> tuple[list[str], dict[str, list[str]], bool]:
    """(dataset-level errors, identity dir -> errors, whether a record exists)."""
    layout = DatasetLayout(root)
    rec = read_record(layout.root)
    if rec is None:
        return [], {}, False
    errors: list[str] = []
    per_identity: dict[str, list[str]] = {}
    if rec.get("format") != FORMAT:
        return [f"{RECORD}: unreadable or of an unknown format"], {}, True
    for rel, want in sorted(rec["files"].items()):
        p = layout.root / rel
        problem = None
        if not p.is_file():
            problem = f"{rel}: missing (recorded at write time)"
        elif p.stat().st_size != want.get("bytes"):
            problem = f"{rel}: {p.stat().st_size} bytes, recorded {want.get('bytes')}"
        elif sha256_file(p) != want.get("sha256"):
            problem = f"{rel}: sha256 differs from the digest recorded at write time"
        if problem is None:
            continue
        parts = rel.split("/")
        if parts[0] == "identities" and len(parts) >= 3:
            per_identity.setdefault("/".join(parts[:2]), []).append(problem)
        errors.append(problem)
    recorded = set(rec["files"])
    for p in _asset_files(layout):
        rel = p.relative_to(layout.root).as_posix()
        if rel not in recorded:
            errors.append(f"{rel}: not in {RECORD} (written after the last record, or added by hand)")
    return errors, per_identity, True
