"""What every executor shares: the warm worker of a process and the shard retry policy.

The local pool and the Ray actors both run `init_worker` once per process and `run_shard_here`
per shard; both put a shard whose worker died back in one `ShardQueue`, which fails the job
after MAX_SHARD_ATTEMPTS deaths of the same shard.
"""

from __future__ import annotations

MAX_SHARD_ATTEMPTS = 3

# Worker process state (one Worker per process, warm across shards).
_WORKER = None


def init_worker(manifest, root: str, threads: int) -> None:
    """Start the renderer with `threads` Dr.Jit threads and build this process's Worker."""
    global _WORKER
    from ..pipeline import Worker
    from ..stages import configure_threads

    configure_threads(manifest.render.device, threads)
    _WORKER = Worker(manifest, root)


def current_worker():
    if _WORKER is None:
        raise RuntimeError("init_worker has not run in this process")
    return _WORKER


def run_shard_here(shard: int) -> tuple[int, str, dict]:
    staging = current_worker().run_shard(shard)
    return shard, str(staging), dict(_WORKER.counters)


class ShardQueue:
    """Shards still to run, in order; a shard whose worker died goes back to the front."""

    def __init__(self, pending: list[int]):
        self.todo = list(pending)
        self.attempts = {k: 0 for k in pending}
        self.retried: set[int] = set()

    def __bool__(self) -> bool:
        return bool(self.todo)

    def pop(self) -> int:
        return self.todo.pop(0)

    def take_all(self) -> list[int]:
        todo, self.todo = self.todo, []
        return todo

    def worker_died(self, shard: int, what: str) -> None:
        """Requeue `shard` (raises after MAX_SHARD_ATTEMPTS deaths: the shard itself kills workers)."""
        self.attempts[shard] += 1
        self.retried.add(shard)
        if self.attempts[shard] >= MAX_SHARD_ATTEMPTS:
            raise RuntimeError(f"shard {shard}: {what} died {self.attempts[shard]} times")
        self.todo.insert(0, shard)
