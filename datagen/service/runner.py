"""Background execution of queued jobs: `max_running` threads, each calling `run_job`.

Cancel and shutdown reach a running job through `should_stop`, which `run_job` polls between
shards: the shard in flight finishes and commits, no new one starts. A job stopped by shutdown
goes back to `queued` and is resumed (committed shards skipped) by the next server; one stopped
by cancel ends `cancelled`. Jobs found `running` at start-up (the last server was killed) are
re-queued before the threads start.

The runner can never die: every exception a job raises (in parsing, pre-flight, progress
counting, rendering or bookkeeping) is recorded on that job (`failed` with a code and message)
and the thread moves on to the next one; a thread that still dies is reported by `health()`
(and /healthz) and replaced. `render=False` (`datagen serve --no-render`) keeps the queue,
the states and cancel exactly as they are but records a no-op instead of rendering, so the
routes can be fuzzed without starting real renders.
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from pathlib import Path

from ..errors import DatagenError
from ..io.shards import DatasetLayout
from .store import JobStore

log = logging.getLogger("datagen.service")


def shard_sizes(samples: int, shard_size: int) -> list[int]:
    return [min(shard_size, samples - k) for k in range(0, samples, shard_size)]


def committed_progress(root: Path, samples: int, shard_size: int) -> dict:
    """Counts from the shards already committed under root (what a resumed job starts from).
    A root that cannot be listed (missing, name too long, not a directory) has none."""
    layout = DatasetLayout(root)
    sizes = shard_sizes(samples, shard_size)
    try:
        done = [k for k in layout.committed_shards() if k < len(sizes)]
    except (OSError, ValueError):
        done = []
    quarantined = 0
    for k in done:
        try:
            index = json.loads((layout.shard_dir(k) / "index.json").read_text())
            quarantined += sum(1 for s in index["samples"] if s.get("status") != "ok")
        except (OSError, ValueError, KeyError):
            pass
    return {"shards_done": len(done), "samples_done": sum(sizes[k] for k in done),
            "samples_quarantined": quarantined}


class Runner:
    def __init__(self, store: JobStore, data_root: Path, *, max_running: int = 1, job_workers: int = 1,
                 render: bool = True):
        self.store = store
        self.render = render
        self.restarts = 0  # runner threads found dead and replaced
        self.data_root = Path(data_root)
        self.max_running = max_running
        self.job_workers = job_workers
        self._cond = threading.Condition()
        self._stopping = threading.Event()
        self._threads: list[threading.Thread] = []
        self._parked: list[threading.Event] = []  # set when a thread has left its loop for good
        self._active: dict[str, float] = {}  # job id -> start time of this run

    # ----------------------------------------------------------------- control
    def start(self) -> list[str]:
        requeued = self.store.requeue_running()
        for job_id in requeued:
            log.warning("job %s was running when the last server stopped: re-queued (resumes from its "
                        "committed shards)", job_id)
        for k in range(self.max_running):
            self._parked.append(threading.Event())
            self._threads.append(self._spawn(k))
        return requeued

    def _spawn(self, k: int) -> threading.Thread:
        t = threading.Thread(target=self._thread_main, args=(self._parked[k],), name=f"datagen-runner-{k}",
                             daemon=True)
        t.start()
        return t

    def _thread_main(self, parked: threading.Event) -> None:
        # Signals belong to the main thread. Blocking them here, before the first render, also
        # blocks them in every native thread the renderer starts from this one (Dr.Jit's pool,
        # Embree, OIDN inherit the mask), so a SIGTERM never lands inside native code.
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM, signal.SIGINT})
        try:
            self._loop()
        finally:
            parked.set()
        # A stopped runner thread never exits: thread exit would run the native libraries'
        # per-thread teardown while the process is shutting down. The server ends with
        # os._exit once every thread is parked here.
        if self._stopping.is_set():
            threading.Event().wait()

    def health(self) -> dict:
        """Runner threads alive (dead ones are replaced here and counted in `restarts`) and the
        job each is on with its age. ok: every thread alive (or stopping on purpose)."""
        with self._cond:
            dead = [k for k, t in enumerate(self._threads) if not t.is_alive()]
            if not self._stopping.is_set():
                for k in dead:
                    log.error("runner thread %d was dead; replaced", k)
                    self._parked[k] = threading.Event()
                    self._threads[k] = self._spawn(k)
                    self.restarts += 1
            now = time.monotonic()
            active = {job_id: round(now - t0, 1) for job_id, t0 in self._active.items()}
        return {"threads": self.max_running, "alive": self.max_running - len(dead), "dead_found": len(dead),
                "restarts": self.restarts, "render": self.render, "active": active,
                "ok": not dead or self._stopping.is_set()}

    def cancel(self, job_id: str) -> dict | None:
        """Request a cancel. A job marked running that no runner thread holds (its thread died,
        or it was claimed by a runner that is gone) ends `cancelled` at once."""
        with self._cond:
            job = self.store.request_cancel(job_id)
            if job is not None and job["state"] == "running" and job_id not in self._active:
                self.store.update(job_id, state="cancelled", finished_at=time.time())
                job = self.store.get(job_id)
        return job

    def notify(self) -> None:
        with self._cond:
            self._cond.notify_all()

    @property
    def stopping(self) -> bool:
        return self._stopping.is_set()

    def active_jobs(self) -> list[str]:
        with self._cond:
            return list(self._active)

    def shutdown(self, grace_s: float) -> bool:
        """Stop starting shards; wait up to grace_s for the ones in flight. True if all finished."""
        self._stopping.set()
        self.notify()
        deadline = time.monotonic() + grace_s
        for parked in self._parked:
            parked.wait(max(0.0, deadline - time.monotonic()))
        alive = [k for k, parked in enumerate(self._parked) if not parked.is_set()]
        # A shard still rendering past the grace period is abandoned (its staging directory is
        # cleared on resume); its job goes back to the queue.
        for job_id in self.active_jobs():
            log.warning("job %s: shard still in flight after %.0f s grace; re-queued", job_id, grace_s)
            self.store.update(job_id, state="queued", rate=None)
        return not alive

    # ----------------------------------------------------------------- threads
    def _loop(self) -> None:
        while not self._stopping.is_set():
            try:
                with self._cond:  # claimed and marked active at once: cancel sees one or the other
                    job = self.store.claim_next()
                    if job is not None:
                        self._active[job["id"]] = time.monotonic()
            except Exception:  # noqa: BLE001 - the loop must survive a database hiccup
                log.exception("runner: could not claim a job")
                job = None
            if job is None:
                with self._cond:
                    self._cond.wait(timeout=1.0)
                continue
            try:
                self._run(job)
            except BaseException as exc:  # noqa: BLE001 - no job may take the runner with it
                log.exception("job %s: internal error in the runner", job["id"])
                try:
                    self._finish(job["id"], "failed", {"code": "internal",
                                                       "message": f"{type(exc).__name__}: {exc}"[:2000]})
                except Exception:  # noqa: BLE001
                    log.exception("job %s: could not record the failure", job["id"])
                if not isinstance(exc, Exception):  # SystemExit / KeyboardInterrupt: let it end
                    raise
            finally:
                with self._cond:
                    self._active.pop(job["id"], None)

    def _run(self, job: dict) -> None:
        from ..executors.local import run_job
        from ..manifest import parse_manifest

        job_id = job["id"]
        root = self.data_root / job["output"]
        try:
            m = parse_manifest(job["manifest"])
            if self.render:
                from ..checks import preflight

                preflight(m, root, field="job.output")
        except DatagenError as exc:
            self._finish(job_id, "failed", {"code": "invalid_manifest", "message": str(exc)})
            return
        if not self.render:
            return self._no_op(job_id, m)
        counts = committed_progress(root, m.job.samples, m.job.shard_size)
        self.store.update(job_id, **counts)
        t0, base = time.monotonic(), counts["samples_done"]
        log.info("job %s: running (%d of %d samples already committed)", job_id, base, m.job.samples)

        def on_shard(shard: int, index: dict) -> None:
            counts["shards_done"] += 1
            counts["samples_done"] += len(index["samples"])
            counts["samples_quarantined"] += sum(1 for s in index["samples"] if s.get("status") != "ok")
            rate = (counts["samples_done"] - base) / max(time.monotonic() - t0, 1e-9)
            self.store.update(job_id, rate=rate, **counts)

        def should_stop() -> bool:
            if self._stopping.is_set():
                return True
            rec = self.store.get(job_id)
            return rec is None or rec["cancel_requested"]

        try:
            summary = run_job(m, root, workers=self.job_workers, on_shard=on_shard, should_stop=should_stop)
        except DatagenError as exc:
            log.warning("job %s: failed: %s", job_id, exc)
            self._finish(job_id, "failed", {"code": "job_error", "message": str(exc)})
            return
        except Exception as exc:  # noqa: BLE001 - recorded on the job, traceback in the server log
            log.exception("job %s: internal error", job_id)
            self._finish(job_id, "failed", {"code": "internal", "message": f"{type(exc).__name__}: {exc}"})
            return
        if summary.stopped:
            rec = self.store.get(job_id)
            if rec is not None and rec["cancel_requested"]:
                self._finish(job_id, "cancelled", None)
            else:  # shutdown: resumable
                log.info("job %s: stopped for shutdown after %d samples; re-queued", job_id,
                         counts["samples_done"])
                self.store.update(job_id, state="queued", rate=None)
            return
        self._finish(job_id, "succeeded", None)

    def _no_op(self, job_id: str, m) -> None:
        """--no-render: the job is scheduled and ends as a render would, nothing is written."""
        rec = self.store.get(job_id)
        if rec is None:
            return
        if rec["cancel_requested"]:
            self._finish(job_id, "cancelled", None)
            return
        log.info("job %s: --no-render: scheduled, nothing rendered (%d samples)", job_id, m.job.samples)
        self._finish(job_id, "succeeded", None)

    def _finish(self, job_id: str, state: str, error: dict | None) -> None:
        if error is not None:
            self.store.add_error(job_id, error)
        self.store.update(job_id, state=state, finished_at=time.time())
        log.info("job %s: %s", job_id, state)
