"""Durable job records: one SQLite database (WAL mode) under the service's data root.

A job row holds the manifest as submitted (resolved to a dict), where it writes, its state and
its progress counters. States: queued -> running -> succeeded | failed | cancelled; a running
job goes back to queued when the server stops (SIGTERM) or is found running at start-up (the
previous server was killed): the runner resumes it from its committed shards.
"""

from __future__ import annotations

import json
import sqlite3
import threading
import time
import uuid
from pathlib import Path

STATES = ("queued", "running", "succeeded", "failed", "cancelled")
TERMINAL = ("succeeded", "failed", "cancelled")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    id TEXT NOT NULL UNIQUE,
    name TEXT NOT NULL,
    state TEXT NOT NULL,
    manifest TEXT NOT NULL,
    output TEXT NOT NULL,
    created_at REAL NOT NULL,
    started_at REAL,
    finished_at REAL,
    samples_total INTEGER NOT NULL,
    samples_done INTEGER NOT NULL DEFAULT 0,
    samples_quarantined INTEGER NOT NULL DEFAULT 0,
    shards_total INTEGER NOT NULL,
    shards_done INTEGER NOT NULL DEFAULT 0,
    rate REAL,
    attempts INTEGER NOT NULL DEFAULT 0,
    cancel_requested INTEGER NOT NULL DEFAULT 0,
    errors TEXT NOT NULL DEFAULT '[]'
);
CREATE INDEX IF NOT EXISTS jobs_state ON jobs(state, seq);
"""


class JobStore:
    """Thread-safe access to the jobs table (one connection, serialised by a lock)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.RLock()
        self._db = sqlite3.connect(str(self.path), check_same_thread=False, isolation_level=None,
                                   timeout=30.0)
        self._db.row_factory = sqlite3.Row
        with self._lock:
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            if str(mode).lower() != "wal":
                raise RuntimeError(f"{self.path}: SQLite refused WAL mode (got {mode})")
            self._db.execute("PRAGMA synchronous=FULL")
            self._db.executescript(_SCHEMA)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    # ------------------------------------------------------------------ writes
    @staticmethod
    def new_id() -> str:
        return uuid.uuid4().hex

    def create(self, *, job_id: str, name: str, manifest: dict, output: str, samples_total: int,
               shards_total: int, max_queued: int | None = None) -> dict | None:
        """Insert a queued job; None if `max_queued` jobs are already queued (checked atomically)."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                if max_queued is not None:
                    n = self._db.execute("SELECT COUNT(*) FROM jobs WHERE state='queued'").fetchone()[0]
                    if n >= max_queued:
                        self._db.execute("ROLLBACK")
                        return None
                self._db.execute(
                    "INSERT INTO jobs (id, name, state, manifest, output, created_at, samples_total, shards_total)"
                    " VALUES (?, ?, 'queued', ?, ?, ?, ?, ?)",
                    (job_id, name, json.dumps(manifest, sort_keys=True), output, time.time(),
                     samples_total, shards_total))
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        return self.get(job_id)

    def claim_next(self) -> dict | None:
        """Atomically move the oldest queued job to running and return it."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                row = self._db.execute(
                    "SELECT id FROM jobs WHERE state='queued' ORDER BY seq LIMIT 1").fetchone()
                if row is None:
                    self._db.execute("ROLLBACK")
                    return None
                self._db.execute(
                    "UPDATE jobs SET state='running', started_at=?, attempts=attempts+1, rate=NULL"
                    " WHERE id=?", (time.time(), row["id"]))
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        return self.get(row["id"])

    def update(self, job_id: str, **fields) -> None:
        if not fields:
            return
        if "errors" in fields:
            fields["errors"] = json.dumps(fields["errors"])
        cols = ", ".join(f"{k}=?" for k in fields)
        with self._lock:
            self._db.execute(f"UPDATE jobs SET {cols} WHERE id=?", (*fields.values(), job_id))

    def add_error(self, job_id: str, error: dict) -> None:
        with self._lock:
            job = self.get(job_id)
            if job is not None:
                self.update(job_id, errors=job["errors"] + [error])

    def request_cancel(self, job_id: str) -> dict | None:
        """Queued -> cancelled at once; running -> flagged (the runner stops between shards)."""
        with self._lock:
            job = self.get(job_id)
            if job is None:
                return None
            if job["state"] == "queued":
                self.update(job_id, state="cancelled", cancel_requested=1, finished_at=time.time())
            elif job["state"] == "running":
                self.update(job_id, cancel_requested=1)
            return self.get(job_id)

    def requeue_running(self) -> list[str]:
        """Jobs left running by a server that died: back to the queue (resume from their shards)."""
        with self._lock:
            ids = [r["id"] for r in self._db.execute("SELECT id FROM jobs WHERE state='running'")]
            for job_id in ids:
                self.update(job_id, state="queued", rate=None)
            return ids

    # ------------------------------------------------------------------- reads
    def get(self, job_id: str) -> dict | None:
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE id=?", (job_id,)).fetchone()
        return _row(row) if row is not None else None

    def list(self, *, limit: int, after_seq: int | None = None, offset: int | None = None,
             state: str | None = None) -> list[dict]:
        where, args = [], []
        if after_seq is not None:
            where.append("seq > ?")
            args.append(after_seq)
        if state is not None:
            where.append("state = ?")
            args.append(state)
        sql = "SELECT * FROM jobs" + (" WHERE " + " AND ".join(where) if where else "") + " ORDER BY seq LIMIT ?"
        args.append(limit)
        if offset is not None:
            sql += " OFFSET ?"
            args.append(offset)
        with self._lock:
            rows = self._db.execute(sql, args).fetchall()
        return [_row(r) for r in rows]

    def count(self, state: str | None = None) -> int:
        with self._lock:
            if state is None:
                return self._db.execute("SELECT COUNT(*) FROM jobs").fetchone()[0]
            return self._db.execute("SELECT COUNT(*) FROM jobs WHERE state=?", (state,)).fetchone()[0]

    def active_outputs(self) -> list[tuple[str, str]]:
        """(id, output) of every job that is queued or running."""
        with self._lock:
            rows = self._db.execute("SELECT id, output FROM jobs WHERE state IN ('queued', 'running')").fetchall()
        return [(r["id"], r["output"]) for r in rows]


def _row(row: sqlite3.Row) -> dict:
    d = dict(row)
    d["manifest"] = json.loads(d["manifest"])
    d["errors"] = json.loads(d["errors"])
    d["cancel_requested"] = bool(d["cancel_requested"])
    return d
