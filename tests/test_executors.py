"""Executors under faults, with real components: a worker process (local) or a Ray actor is
SIGKILLed in the middle of a shard, and the job still completes with every sample once and the
same bytes as an undisturbed single-worker run. One Ray session is shared by the module (its
start-up is the slow part)."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from datagen.io.shards import STAGING, DatasetLayout

pytestmark = pytest.mark.slow

SAMPLES = 5
MANIFEST = {"job": {"samples": SAMPLES, "shard_size": 1, "name": "executors"}, "identity": {"count": 2}}


def _tree_hashes(root: Path) -> dict[str, str]:
    """sha256 of every file under root by relative path (timings.json varies by design).

    Hidden temporaries in the root (.topology.<hex>.usdc, .rig.<hex>.usdc) are left out: when
    the local pool breaks, its surviving workers are terminated, possibly inside
    Worker.ensure_dataset_files between writing the temporary and renaming it. They are never
    read (the real file is renamed into place by whichever worker finishes) and are listed
    separately by _root_litter."""
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != "timings.json" and not (p.parent == root and p.name.startswith("."))}


def _root_litter(root: Path) -> list[str]:
    return sorted(p.name for p in root.iterdir() if p.name.startswith("."))


def _sample_indices(root: Path) -> list[int]:
    lay = DatasetLayout(root)
    out = []
    for shard in lay.committed_shards():
        out += [r["index"] for r in json.loads((lay.shard_dir(shard) / "index.json").read_text())["samples"]]
    return sorted(out)


class StagingKiller(threading.Thread):
    """Waits for a worker's staging directory (.staging-<shard>-<pid>-<tag>) to appear, then
    SIGKILLs the process named in it: that process is, by construction, inside run_shard."""

    def __init__(self, root: Path, timeout: float = 300.0):
        super().__init__(daemon=True)
        self.shards = DatasetLayout(root).shards_dir
        self.timeout = timeout
        self.killed: tuple[str, int] | None = None
        self._halt = threading.Event()

    def run(self) -> None:
        deadline = time.monotonic() + self.timeout
        while not self._halt.is_set() and time.monotonic() < deadline:
            try:
                names = [p.name for p in self.shards.iterdir() if p.name.startswith(STAGING)]
            except FileNotFoundError:
                names = []
            for name in names:
                pid = int(name.split("-")[2])
                if pid == os.getpid():
                    continue
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    continue
                self.killed = (name, pid)
                return
            time.sleep(0.01)

    def stop(self) -> None:
        self._halt.set()
        self.join(5)


@pytest.fixture(scope="module")
def manifest(make_manifest):
    return make_manifest(MANIFEST)


@pytest.fixture(scope="module")
def reference(manifest, tmp_path_factory) -> dict[str, str]:
    """The undisturbed single-worker (in-process) dataset's file hashes."""
    from datagen.executors.local import run_job

    root = tmp_path_factory.mktemp("ref") / "ds"
    s = run_job(manifest, root, workers=1)
    assert s.samples_ok == SAMPLES
    hashes = _tree_hashes(root)
    kinds = {Path(k).suffix for k in hashes}
    assert {".json", ".exr", ".usdc"} <= kinds
    return hashes


@pytest.fixture(scope="module")
def ray_session():
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def _assert_complete(root: Path, reference: dict, summary) -> None:
    from datagen.validate import validate_dataset

    assert summary.shards_committed == SAMPLES and summary.samples_ok == SAMPLES
    assert _sample_indices(root) == list(range(SAMPLES)), "a sample is missing or duplicated"
    rep = validate_dataset(root)
    assert rep.ok, rep.summary()
    assert not [p for p in DatasetLayout(root).shards_dir.iterdir() if p.name.startswith(STAGING)], \
        "an abandoned staging directory was left behind"
    assert _tree_hashes(root) == reference


def test_cli_accepts_executor_and_address():
    from datagen.cli import build_parser

    a = build_parser().parse_args(["run", "m.toml", "--out", "d", "--executor", "ray", "--address", "auto"])
    assert (a.executor, a.address) == ("ray", "auto")
    a = build_parser().parse_args(["run", "m.toml"])
    assert (a.executor, a.address) == ("local", None)


def test_unknown_executor_is_refused(manifest, tmp_path):
    from datagen.errors import DatagenError
    from datagen.executors.local import run_job

    with pytest.raises(DatagenError):
        run_job(manifest, tmp_path / "ds", executor="dask")


def test_local_worker_killed_mid_shard(manifest, reference, tmp_path):
    from datagen.executors.local import run_job
    from datagen.io.shards import clear_stale_staging

    root = tmp_path / "ds"
    killer = StagingKiller(root)
    killer.start()
    try:
        s = run_job(manifest, root, workers=2, threads_per_worker=1)
    finally:
        killer.stop()
    assert killer.killed is not None, "no worker was killed"
    assert s.retries >= 1
    # The local pool leaves the dead attempt's staging directory to the next run's clean-up
    # (prepare_root); it is never committed. Clear it as a resume would, then compare.
    clear_stale_staging(DatasetLayout(root))
    _assert_complete(root, reference, s)


def test_ray_actor_killed_mid_shard(ray_session, manifest, reference, tmp_path):
    from datagen.executors.local import run_job

    root = tmp_path / "ds"
    killer = StagingKiller(root)
    killer.start()
    try:
        s = run_job(manifest, root, workers=2, executor="ray")
    finally:
        killer.stop()
    assert killer.killed is not None, "no actor was killed"
    assert s.retries >= 1
    assert _root_litter(root) == []  # only the killed actor dies, after ensure_dataset_files
    assert ray_session.is_initialized(), "run_job must leave a session it did not start"
    _assert_complete(root, reference, s)


def test_executors_give_identical_bytes(ray_session, manifest, reference, tmp_path):
    """local workers=1 (the reference), local workers=2 and Ray: same index.json, EXR, USD."""
    from datagen.executors.local import run_job

    s = run_job(manifest, tmp_path / "ray", workers=2, executor="ray")
    assert s.retries == 0
    _assert_complete(tmp_path / "ray", reference, s)
    s = run_job(manifest, tmp_path / "w2", workers=2)
    _assert_complete(tmp_path / "w2", reference, s)


# Regression (found with `datagen bench executors`, 24 samples at 128x128, spp 4, seed 11):
# sample 9 (sky environment) rendered after sample 7 (studio) differed in 6 pixels from sample 9
# rendered fresh: moving an area-light rectangle and changing its emitter in one Mitsuba update
# left the render depending on the previous position. Fixed in LightsContributor.set_lights.
WARM_STATE = {"job": {"seed": 11, "samples": 24, "shard_size": 1, "name": "warm-state"},
              "identity": {"count": 2}, "camera": {"resolution": [128, 128]},
              "appearance": {"texture_resolution": 256}, "render": {"spp": 4}}


def test_warm_worker_output_does_not_depend_on_previous_shards(make_manifest, tmp_path):
    from datagen.pipeline import Worker

    m = make_manifest(WARM_STATE)

    def exr_sha(history: list[int], root: Path) -> str:
        w = Worker(m, root)
        for k in history:
            w.run_shard(k)
        index = json.loads((w.run_shard(9) / "index.json").read_text())
        return index["samples"][0]["files"]["exr"]["sha256"]

    assert exr_sha([7], tmp_path / "a") == exr_sha([], tmp_path / "b")
