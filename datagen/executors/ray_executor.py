"""The Ray executor: the same warm `Worker` in Ray actors, the same driver-side commit.

    datagen run MANIFEST --out DIR --executor ray [--address ADDR] [--workers N]

One actor per worker (`--workers N`; 0 = one per GPU of the cluster, else one per CPU), each
holding a warm `Worker` (Mitsuba scene, face model, current identity) across shards. GPU actors
(num_gpus=1) are used when the cluster has GPUs; the Mitsuba variant follows from what the
actor's process can see (cuda_ad_rgb on a GPU, llvm_ad_rgb otherwise).

The shard is the unit of work. An actor renders a shard into a staging directory under the
dataset root and returns its path; the driver alone verifies it (every expected sample once,
checksums) and commits it with an atomic rename, exactly as the local executor does (the
`commit` callback of `run_job`). The dataset root must therefore be a POSIX path that every
node mounts at the same place (NFS or similar), so that staging written on a worker node is
readable, and renameable, by the driver.

An actor that dies mid-shard (RayActorError / ActorDiedError: the process was killed, the node
went away) loses only its uncommitted staging directory: the shard goes back to the queue, a
fresh actor takes the dead one's place, and the abandoned staging directories of retried shards
are removed when the job ends. A shard whose actor dies MAX_SHARD_ATTEMPTS times fails the job.

Without --address a private local Ray instance is started (and shut down at the end); with
--address (e.g. `auto`, or `HEAD:6379`) the driver joins that cluster. If Ray is already
initialised in this process (tests, notebooks) that session is used and left running.
"""

from __future__ import annotations

import os
import resource
import shutil
import time
from pathlib import Path

from ..errors import DatagenError
from ..io.shards import STAGING, DatasetLayout, shard_name
from .common import MAX_SHARD_ATTEMPTS, ShardQueue, current_worker, init_worker


def _import_ray():
    try:
        import ray
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise DatagenError("--executor ray: Ray is not installed (pip install 'ray>=2.40')") from exc
    return ray


class ShardActor:
    """Warm worker state inside a Ray actor (wrapped with ray.remote at first use)."""

    def __init__(self, manifest, root: str, threads: int):
        t0 = time.perf_counter()
        init_worker(manifest, root, threads)
        self.init_s = time.perf_counter() - t0

    def info(self) -> dict:
        """pid, host and start-up time; calling it also waits until the actor is up."""
        import socket

        return {"pid": os.getpid(), "host": socket.gethostname(), "init_s": self.init_s}

    def run_shard(self, shard: int) -> tuple[int, str, dict, dict]:
        t0 = time.perf_counter()
        worker = current_worker()
        staging = worker.run_shard(shard)
        stats = {"pid": os.getpid(), "shard_s": time.perf_counter() - t0,
                 "maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}
        return shard, str(staging), dict(worker.counters), stats


_REMOTE = None


def _remote_actor_class(ray):
    global _REMOTE
    if _REMOTE is None:
        # max_restarts=0: a dead actor stays dead; the driver replaces it and reruns its shard.
        _REMOTE = ray.remote(max_restarts=0, max_task_retries=0)(ShardActor)
    return _REMOTE


def _ensure_ray(ray, address: str | None, workers: int) -> bool:
    """Connect or start Ray; True when this call started it (and so must shut it down)."""
    if ray.is_initialized():
        return False
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=max(os.cpu_count() or 1, workers, 1), include_dashboard=False,
                 log_to_driver=False)
    return True


def _thread_env() -> dict:
    """BLAS/OpenMP thread counts for the actors: what a local worker process gets.

    Ray sets OMP_NUM_THREADS to an actor's num_cpus when it is unset, and numpy's OpenBLAS sums
    matrix-vector products in a thread-count-dependent order (the face model's identity and
    expression blends change in the last bit with OMP_NUM_THREADS=1 against the default on a
    2-core machine). Actors therefore get the driver's settings, or the OpenBLAS default (one
    thread per core of this machine), so their records and USD files match the local executor
    on the same machine class."""
    env = {}
    default = str(os.cpu_count() or 1)
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        if os.environ.get(name):
            env[name] = os.environ[name]
    omp = os.environ.get("OMP_NUM_THREADS") or default
    env.setdefault("OMP_NUM_THREADS", omp)
    env.setdefault("OPENBLAS_NUM_THREADS", os.environ.get("OPENBLAS_NUM_THREADS") or omp)
    return env


def _actor_plan(ray, workers: int, threads_per_worker: int | None) -> tuple[int, dict, int]:
    """(actor count, actor resource options, render threads per actor) from the cluster."""
    res = ray.cluster_resources()
    gpus = int(res.get("GPU", 0))
    cpus = int(res.get("CPU", 1)) or 1
    if gpus > 0:
        n = workers if workers > 0 else gpus
        threads = threads_per_worker or max(1, cpus // max(n, 1))
        return n, {"num_gpus": 1, "num_cpus": 1, "runtime_env": {"env_vars": _thread_env()}}, threads
    n = workers if workers > 0 else cpus
    # An actor never asks for more CPUs than the largest node has, or it would never be placed.
    node_cpus = [int(nd.get("Resources", {}).get("CPU", 0)) for nd in ray.nodes() if nd.get("Alive")]
    biggest = max(node_cpus or [cpus]) or 1
    threads = threads_per_worker or max(1, min(biggest, cpus // max(n, 1)))
    return n, {"num_cpus": min(threads, biggest), "runtime_env": {"env_vars": _thread_env()}}, threads


def run_pool_ray(m, root: Path, pending: list[int], workers: int, threads_per_worker: int | None,
                 commit, summary, should_stop=None, address: str | None = None, on_actor=None) -> dict:
    """Run `pending` shards on Ray actors; `commit(shard, staging)` is the driver's commit.

    on_actor(info) is called with each actor's {pid, host, init_s, slot} once it is up (tests
    use it to kill one). Returns figures: actor start-up times and per-actor peak RSS."""
    ray = _import_ray()
    from ray.exceptions import RayActorError

    started = _ensure_ray(ray, address, workers)
    figures = {"actor_init_s": [], "maxrss_kib": {}, "ray_started_here": started}
    summary.ray_figures = figures  # read by datagen.bench.executors
    queue = ShardQueue(pending)
    try:
        n, opts, threads = _actor_plan(ray, workers, threads_per_worker)
        n = max(1, min(n, len(pending))) if pending else 0
        cls = _remote_actor_class(ray)
        slots: dict[int, object] = {}
        ready: dict[object, int] = {}  # info ref -> slot

        def new_actor(slot: int) -> None:
            a = cls.options(**opts).remote(m, str(root), threads)
            slots[slot] = a
            ready[a.info.remote()] = slot

        for slot in range(n):
            new_actor(slot)
        running: dict[object, tuple[int, int]] = {}  # task ref -> (slot, shard)
        start_failures = 0
        idle: list[int] = []

        def dispatch() -> None:
            while idle and queue and not summary.stopped:
                if should_stop is not None and should_stop():
                    summary.stopped = True
                    return
                slot, shard = idle.pop(0), queue.pop()
                running[slots[slot].run_shard.remote(shard)] = (slot, shard)

        while queue or running:
            if summary.stopped and not running:
                break
            if not ready and not running:
                raise RuntimeError("no Ray actor is alive or starting")  # pragma: no cover
            refs = list(ready) + list(running)
            done, _ = ray.wait(refs, num_returns=1)
            ref = done[0]
            if ref in ready:
                slot = ready.pop(ref)
                try:
                    info = ray.get(ref)
                except RayActorError as exc:
                    # Died while starting (nothing was running on it): replace it, but a
                    # constructor that keeps failing (missing face model, bad install) is an error.
                    start_failures += 1
                    if start_failures >= MAX_SHARD_ATTEMPTS * max(n, 1):
                        raise RuntimeError(f"Ray actors keep dying while starting: {exc}") from exc
                    new_actor(slot)
                    continue
                figures["actor_init_s"].append(info["init_s"])
                if on_actor is not None:
                    on_actor({**info, "slot": slot})
                idle.append(slot)
                dispatch()
                continue
            slot, shard = running.pop(ref)
            try:
                _, staging, counters, stats = ray.get(ref)
            except RayActorError:
                queue.worker_died(shard, "Ray actor")
                summary.retries += 1
                try:
                    ray.kill(slots[slot])
                except Exception:  # already gone
                    pass
                new_actor(slot)  # a fresh actor: it joins `idle` once it is up
                continue
            if should_stop is not None and should_stop():
                summary.stopped = True
            commit(shard, Path(staging))
            summary.worker_counters = counters
            figures["maxrss_kib"][stats["pid"]] = stats["maxrss_kib"]
            idle.append(slot)
            dispatch()
        for a in slots.values():
            try:
                ray.kill(a)
            except Exception:
                pass
    finally:
        _remove_abandoned_staging(DatasetLayout(root), queue.retried)
        if started:
            ray.shutdown()
    return figures


def _remove_abandoned_staging(layout: DatasetLayout, shards: set[int]) -> None:
    """Staging directories of attempts whose actor died (never committed, so nothing is lost)."""
    if not shards or not layout.shards_dir.is_dir():
        return
    prefixes = tuple(f"{STAGING}-{shard_name(k)}-" for k in shards)
    for p in layout.shards_dir.iterdir():
        if p.name.startswith(prefixes):
            shutil.rmtree(p, ignore_errors=True)
