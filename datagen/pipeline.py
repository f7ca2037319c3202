"""Per-sample stages wired together: the code every executor (CLI, service, Ray) runs.

    spec      = plan_sample(manifest, i)                       sampling
    identity  = geometry.identity(spec)                        once per identity
    head      = geometry.pose(spec, identity)                  face model, posed
    rendered  = render.render(spec, identity, head)           Mitsuba scene from contributors
    image stages on each projection group                      completion (camera/sensor next)
    record    = writer.write_sample(staging, rendered, identity)  EXR + USD + index

A `Worker` keeps the stages (and so the warm state: face model, Mitsuba scene, generator, the
current identity) across samples and shards. It never commits: `run_shard` returns a staging
directory that the driver verifies and renames (see executors). No stage knows the executor.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from . import SCHEMA_VERSION
from .facemodel import FaceModel
from .io.shards import DatasetLayout, write_json_atomic
from .manifest import Manifest
from .memory import trim_heap
from .records import RenderedSample
from .sampling import plan_sample, shard_ranges
from .stages import IMAGE_STAGES, GeometryStage, RenderStage, WriterStage, build_registry, ensure_dataset_files


class Worker:
    """Warm per-process state. Create once per process; call `run_shard` many times."""

    def __init__(self, manifest: Manifest, root: str | Path):
        self.m = manifest
        self.layout = DatasetLayout(root)
        self.model = FaceModel(manifest.face_model.path or None)
        self.registry = build_registry(manifest, self.model.topology)
        self.geometry = GeometryStage(manifest, self.model)
        self.render_stage = RenderStage(manifest, self.model)
        self.image_stages = [cls(manifest) for cls in IMAGE_STAGES]
        self.writer = WriterStage(manifest, self.layout, self.model)
        self._counts = {"samples": 0, "shards": 0}

    @property
    def renderer(self):
        return self.render_stage.renderer

    @property
    def completion(self):
        return next(s for s in self.image_stages if s.name == "completion")

    @property
    def counters(self) -> dict:
        c = {"identity_builds": self.geometry.identity_builds, **self._counts}
        basis = sum(getattr(s, "basis_builds", 0) for s in self.image_stages)
        if basis:
            c["basis_builds"] = basis
        return c

    def render(self, spec, complete: bool = True) -> RenderedSample:
        """One sample's render and ground truth; with `complete` also the image stages on it
        alone (run_shard runs them on groups instead, see `groups`)."""
        t0 = time.perf_counter()
        identity = self.geometry.identity(spec)
        t_identity = time.perf_counter() - t0
        t0 = time.perf_counter()
        head = self.geometry.pose(spec, identity)
        t_mesh = time.perf_counter() - t0
        rs = self.render_stage.render(spec, identity, head)
        rs.timings = {"identity": t_identity, "mesh": t_mesh, **rs.timings}
        if complete:
            for stage in self.image_stages:
                stage.process([rs])
        return rs

    def groups(self, specs: list) -> list[list]:
        """Samples the image stages process together (each stage may split the groups further;
        today the completion's projection groups). Samples are rendered in index order."""
        groups = [specs]
        for stage in self.image_stages:
            groups = [g for outer in groups for g in stage.groups(outer)]
        return groups

    def run_group(self, staging: Path, group: list) -> list[tuple[dict, RenderedSample]]:
        """Render, process and write one group of samples (see `groups`) into `staging`: the
        path every sample takes (run_shard and the benchmarks call it). Returns (record, sample)."""
        rendered = [self.render(spec, complete=False) for spec in group]
        for stage in self.image_stages:
            stage.process(rendered)
        out = []
        for rs in rendered:
            rec = self.writer.write_sample(staging, rs, self.geometry.identity(rs.spec))
            t0 = time.perf_counter()
            trim_heap()  # see datagen.memory: keeps a long-running worker's resident memory flat
            rs.timings["release"] = time.perf_counter() - t0
            self._counts["samples"] += 1
            out.append((rec, rs))
        return out

    def run_shard(self, shard: int, progress=None) -> Path:
        """Render and write every sample of a shard into a new staging dir; returns its path."""
        ensure_dataset_files(self.layout, self.model)
        staging = self.layout.new_staging(shard)
        records, timings, t_plan, specs = [], [], {}, []
        for i in shard_ranges(self.m)[shard]:
            t0 = time.perf_counter()
            specs.append(plan_sample(self.m, i))
            t_plan[i] = time.perf_counter() - t0
        for group in self.groups(specs):
            for rec, rs in self.run_group(staging, group):
                rs.timings["sampling"] = t_plan[rs.spec.index]
                records.append(rec)
                timings.append({"index": rs.spec.index, **rs.timings})
                if progress is not None:
                    progress(1)
        write_json_atomic(staging / "index.json", {"shard": shard, "schema_version": SCHEMA_VERSION,
                                                   "samples": records})
        # Timings vary run to run: kept apart from the index so checksummed content stays fixed.
        (staging / "timings.json").write_text(json.dumps(timings))
        self._counts["shards"] += 1
        return staging

    def ensure_dataset_files(self) -> None:
        ensure_dataset_files(self.layout, self.model)
