"""The driver and the local executor: shards to warm worker processes, the driver commits.

`run_job` is the one entry point used by the CLI and the HTTP service. Workers (in-process for
workers=1, else spawned processes that each keep a warm `Worker`; workers=0 picks the count with
`auto_workers`) render a shard into a staging
directory; the driver alone verifies it (every sample once, checksums) and renames it into
place. A worker that dies takes only its uncommitted attempt with it: the shard is run again.
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import DatagenError
from ..io.shards import (DatasetLayout, clear_stale_staging, commit_dir, verify_staged_shard,
                         write_json_atomic)
from ..manifest import Manifest
from ..sampling import shard_ranges
from .common import ShardQueue, init_worker, run_shard_here

@dataclass
class JobSummary:
    root: Path
    shards_total: int
    shards_skipped: int  # already committed by an earlier run
    shards_committed: int
    samples_ok: int = 0
    samples_quarantined: int = 0
    wall_s: float = 0.0
    retries: int = 0
    stopped: bool = False  # should_stop() ended the job early; run again to resume
    worker_counters: dict = field(default_factory=dict)
    workers: int = 1  # local worker processes (or Ray actors asked for) this run used


# A worker's resident memory beyond its per-sample working set (interpreter, Mitsuba, Dr.Jit's
# LLVM, torch, the face model, the identity's maps): the quickstart's worker peaks at 1.39 GB
# RSS against checks.estimate_resources' 0.74 GB per sample.
WORKER_OVERHEAD_BYTES = 700 << 20


def usable_cpus() -> int:
    """CPU cores this process may run on (its affinity mask, e.g. a container's cpuset)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def auto_workers(m: Manifest, pending_shards: int, *, cpus: int | None = None,
                 available_bytes: int | None = None) -> int:
    """How many local worker processes `--workers 0` (the CLI's default) starts: one per usable
    core, no more than there are shards to run (a shard is one worker's unit), and no more than
    fit the available memory at the manifest's estimated working set per worker. Outputs do not
    depend on it (a sample's bytes are the same for any worker count)."""
    from ..checks import available_memory, estimate_resources

    cpus = usable_cpus() if cpus is None else cpus
    available = available_memory() if available_bytes is None else available_bytes
    n = min(cpus, max(1, pending_shards))
    if available is not None:
        per_worker = estimate_resources(m)["memory_bytes"] + WORKER_OVERHEAD_BYTES
        n = min(n, available // per_worker)
    return max(1, int(n))


def prepare_root(m: Manifest, root: Path, header: dict) -> DatasetLayout:
    """Create or reopen a dataset root; refuse one that holds a different job."""
    layout = DatasetLayout(root)
    root.mkdir(parents=True, exist_ok=True)
    if layout.dataset_json.is_file():
        old = json.loads(layout.dataset_json.read_text())
        # Re-read the recorded manifest with today's schema, so fields added since (at their
        # defaults) do not turn a resume into "a different manifest".
        from ..errors import ManifestError
        from ..manifest import parse_manifest

        try:
            same = parse_manifest(old.get("manifest", {})) == m
        except ManifestError:
            same = False
        if not same:
            raise DatagenError(f"--out {root}: holds a dataset made from a different manifest; "
                               "use an empty directory or the same manifest to resume")
    else:
        write_json_atomic(layout.dataset_json, header)
    clear_stale_staging(layout)
    return layout


def run_job(m: Manifest, root: str | os.PathLike, *, workers: int = 1, progress: bool = False,
            threads_per_worker: int | None = None, on_shard=None, should_stop=None,
            executor: str = "local", address: str | None = None) -> JobSummary:
    """Generate (or resume) the dataset of manifest `m` under `root`.

    workers: local worker processes (1 = in this process; 0 = `auto_workers`); for Ray the
    actor count (0 = one per cluster GPU, else per CPU).

    on_shard(shard, index) is called after each commit (progress for the service);
    should_stop() is polled between shards: when it returns True no new shard starts, committed
    shards stay, and the job can be resumed later by calling run_job again.
    executor="ray" runs the shards on Ray actors (datagen.executors.ray_executor; `address`
    joins an existing cluster, None starts a local one); the commit path is the same."""
    if executor not in ("local", "ray"):
        raise DatagenError(f"executor {executor!r}: expected 'local' or 'ray'")
    from ..facemodel import FaceModel
    from ..pipeline import Worker
    from ..stages import build_registry, dataset_header, ensure_dataset_files

    t_start = time.perf_counter()
    root = Path(root)
    model = FaceModel(m.face_model.path or None)
    from ..io.checksums import record_asset_checksums
    from ..validate import StagedShardValidator

    layout = prepare_root(m, root, dataset_header(m, model, build_registry(m, model.topology)))
    ensure_dataset_files(layout, model)  # before any worker: they only read these
    record_asset_checksums(root)  # topology and rig, hashed as written
    # The run checks what `datagen validate` checks, with its code: a sample it would fail is
    # quarantined with its reason before the shard commits, never written as ok.
    validator = StagedShardValidator(root)
    ranges = shard_ranges(m)
    done = set(layout.committed_shards())
    pending = [k for k in range(len(ranges)) if k not in done]
    summary = JobSummary(root=root, shards_total=len(ranges), shards_skipped=len(done), shards_committed=0)
    bar = _progress_bar(m, sum(len(ranges[k]) for k in done)) if progress else None
    if executor == "local" and workers == 0:
        workers = auto_workers(m, len(pending))
    summary.workers = workers

    def commit(shard: int, staging: Path) -> None:
        index = verify_staged_shard(staging, list(ranges[shard]))
        validator.quarantine_failures(staging, index)
        commit_dir(staging, layout.shard_dir(shard))
        record_asset_checksums(root)  # the identities this shard wrote
        summary.shards_committed += 1
        for s in index["samples"]:
            if s["status"] == "ok":
                summary.samples_ok += 1
            else:
                summary.samples_quarantined += 1
        if bar is not None:
            bar.update(len(ranges[shard]))
        if on_shard is not None:
            on_shard(shard, index)

    try:
        if executor == "ray":
            from .ray_executor import run_pool_ray

            run_pool_ray(m, root, pending, workers, threads_per_worker, commit, summary, should_stop,
                         address=address)
        elif workers <= 1:
            worker = Worker(m, root)
            for shard in pending:
                if should_stop is not None and should_stop():
                    summary.stopped = True
                    break
                commit(shard, worker.run_shard(shard))
            summary.worker_counters = dict(worker.counters)
        else:
            _run_pool(m, root, pending, workers, threads_per_worker, commit, summary, should_stop)
    finally:
        if bar is not None:
            bar.close()
    from ..report import write_job_reports

    record_asset_checksums(root)  # a resumed job with nothing left to render still gets its record
    write_job_reports(layout)
    summary.wall_s = time.perf_counter() - t_start
    return summary


def _run_pool(m, root, pending, workers, threads_per_worker, commit, summary, should_stop=None) -> None:
    threads = threads_per_worker or max(1, usable_cpus() // workers)
    queue = ShardQueue(pending)
    ctx = mp.get_context("spawn")  # fresh interpreters: no forked Dr.Jit/LLVM state
    while queue:
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=init_worker,
                                    initargs=(m, str(root), threads)) as pool:
            futures = {pool.submit(run_shard_here, k): k for k in queue.take_all()}
            for fut in cf.as_completed(futures):
                shard = futures[fut]
                if should_stop is not None and should_stop():
                    summary.stopped = True
                    for f in futures:
                        f.cancel()  # shards not yet started never start
                try:
                    _, staging, counters = fut.result()
                except cf.process.BrokenProcessPool:
                    queue.worker_died(shard, "worker")
                    summary.retries += 1
                    continue
                commit(shard, Path(staging))
                summary.worker_counters = counters
        # A broken pool is discarded and the unfinished shards go to a fresh one.
        if summary.stopped:
            break


def _progress_bar(m: Manifest, initial: int):
    from tqdm import tqdm

    return tqdm(total=m.job.samples, initial=initial, unit="sample", desc=m.job.name, dynamic_ncols=True)
