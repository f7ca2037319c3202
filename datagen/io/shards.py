"""Dataset layout on disk, atomic shard commit, resume.

    DIR/dataset.json                   manifest as run, versions, legend, conventions
    DIR/topology.usdc, DIR/rig.usdc    written once per dataset
    DIR/identities/<id>/               per-identity maps (EXR) and params, written once
    DIR/shards/<shard>/index.json      every sample of the shard: params, files, sha256, status
    DIR/shards/<shard>/<sample>.exr    all passes of one sample
    DIR/shards/<shard>/<sample>.usdc   posed head, rig animation, camera, lights, material
    DIR/shards/<shard>/<sample>_env.exr  the environment radiance map the sample was lit by
    DIR/contact_sheet.png, DIR/dataset_card.json

Names are zero-padded to 12 digits (10^12 samples before names get longer, and they still sort
numerically after that). A shard is written as shards/.staging-<shard>-<pid>-<tag>/ (the same depth as a shard, so its
relative paths to the dataset root stay valid through the rename), fsync'ed, verified by the
driver and renamed into place: a shard directory is complete or absent. Resume = skip shards
that exist.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path

from ..hashing import sha256_file  # noqa: F401  (re-exported for the pipeline and validate)

NAME_DIGITS = 12
STAGING = ".staging"


def sample_name(index: int) -> str:
    return f"{index:0{NAME_DIGITS}d}"


def shard_name(shard: int) -> str:
    return f"{shard:0{NAME_DIGITS}d}"


def identity_name(identity: int) -> str:
    return f"{identity:0{NAME_DIGITS}d}"


def fsync_tree(path: Path) -> None:
    for p in sorted(path.rglob("*")):
        if p.is_file():
            with open(p, "rb") as f:
                os.fsync(f.fileno())
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json_atomic(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1, sort_keys=True)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


class DatasetLayout:
    """Paths of one dataset root; no I/O beyond directory creation."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    @property
    def dataset_json(self) -> Path:
        return self.root / "dataset.json"

    @property
    def topology(self) -> Path:
        return self.root / "topology.usdc"

    @property
    def rig(self) -> Path:
        return self.root / "rig.usdc"

    @property
    def shards_dir(self) -> Path:
        return self.root / "shards"

    def shard_dir(self, shard: int) -> Path:
        return self.shards_dir / shard_name(shard)

    def identity_dir(self, identity: int) -> Path:
        return self.root / "identities" / identity_name(identity)

    def committed_shards(self) -> list[int]:
        if not self.shards_dir.is_dir():
            return []
        return sorted(int(p.name) for p in self.shards_dir.iterdir()
                      if p.is_dir() and p.name.isdigit() and (p / "index.json").is_file())

    def new_staging(self, shard: int) -> Path:
        """A fresh staging directory at the same depth as a shard (relative paths stay valid)."""
        d = self.shards_dir / f"{STAGING}-{shard_name(shard)}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        d.mkdir(parents=True)
        return d


def commit_dir(staging: Path, final: Path) -> bool:
    """Atomically move a finished directory into place; False if another writer won."""
    fsync_tree(staging)
    final.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.rename(staging, final)
    except OSError:
        if final.exists():  # same deterministic content already committed
            shutil.rmtree(staging, ignore_errors=True)
            return False
        raise
    fd = os.open(final.parent, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    return True


class ShardVerificationError(RuntimeError):
    pass


def nonfinite_paths(obj, path: str = "") -> list[str]:
    """JSON paths of every NaN/Inf number in a parsed record (json reads NaN, Infinity)."""
    out, stack = [], [(obj, path)]
    while stack:
        node, where = stack.pop()
        if isinstance(node, float):
            if node != node or node in (float("inf"), float("-inf")):
                out.append(where or "<value>")
        elif isinstance(node, dict):
            stack += [(v, f"{where}.{k}" if where else str(k)) for k, v in node.items()]
        elif isinstance(node, list):
            stack += [(v, f"{where}[{i}]") for i, v in enumerate(node)]
    return sorted(out)


def _nulled(node):
    if isinstance(node, float) and (node != node or node in (float("inf"), float("-inf"))):
        return None
    if isinstance(node, dict):
        return {k: _nulled(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_nulled(v) for v in node]
    return node


def quarantine_records(staging: Path, index: dict, reasons: dict[int, str]) -> int:
    """Quarantine the ok samples named in `reasons` (sample index -> reason): their files are
    removed from the staged shard and staging/index.json is rewritten. Returns how many."""
    n = 0
    for s in index["samples"]:
        if s["index"] in reasons and s.get("status") == "ok":
            for f in s.get("files", {}).values():
                (staging / f["path"]).unlink(missing_ok=True)
            s["files"] = {}
            s["status"] = "quarantined"
            s["reason"] = reasons[s["index"]]
            n += 1
    if n:
        write_json_atomic(staging / "index.json", index)
    return n


def quarantine_nonfinite_records(staging: Path, index: dict) -> int:
    """A staged sample whose record holds NaN/Inf is quarantined (reason names the fields, its
    files are removed) and every non-finite number becomes null, so no index ever holds one.
    Rewrites staging/index.json when anything changed; returns the samples quarantined."""
    changed = quarantined = 0
    for k, s in enumerate(index["samples"]):
        bad = nonfinite_paths(s)
        if not bad:
            continue
        changed += 1
        if s.get("status") == "ok":
            for f in s.get("files", {}).values():
                (staging / f["path"]).unlink(missing_ok=True)
            s["files"] = {}
            s["status"] = "quarantined"
            s["reason"] = (f"non-finite values in the record ({len(bad)}): {', '.join(bad[:5])}"
                           + (" ..." if len(bad) > 5 else ""))
            quarantined += 1
        index["samples"][k] = _nulled(s)
    if changed:
        write_json_atomic(staging / "index.json", index)
    return quarantined


def verify_staged_shard(staging: Path, expected_indices: list[int]) -> dict:
    """The driver's check before commit: every expected sample present once, files hash right,
    no NaN/Inf in any record (such a sample is quarantined here, see quarantine_nonfinite_records)."""
    index_path = staging / "index.json"
    if not index_path.is_file():
        raise ShardVerificationError(f"{staging}: no index.json")
    index = json.loads(index_path.read_text())
    quarantine_nonfinite_records(staging, index)
    got = [s["index"] for s in index["samples"]]
    if got != list(expected_indices):
        raise ShardVerificationError(f"{staging}: samples {got} != expected {list(expected_indices)}")
    for s in index["samples"]:
        for f in s.get("files", {}).values():
            p = staging / f["path"]
            if not p.is_file() or sha256_file(p) != f["sha256"]:
                raise ShardVerificationError(f"{staging}: {f['path']} missing or checksum mismatch")
    return index


def clear_stale_staging(layout: DatasetLayout) -> int:
    """Remove attempts left by interrupted runs (never committed, so nothing is lost)."""
    stale = [p for p in layout.shards_dir.iterdir() if p.name.startswith(STAGING)] if layout.shards_dir.is_dir() else []
    # Temporary dataset-level layers of an interrupted first run (see pipeline.ensure_dataset_files).
    stale += [p for p in layout.root.glob(".topology.*.usdc")] + [p for p in layout.root.glob(".rig.*.usdc")]
    for p in stale:
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
    return len(stale)
