"""A small load generator for `datagen serve`: GET /v1/jobs/{id} from N threads.

    python -m datagen.service.loadgen http://127.0.0.1:8765 JOB_ID --seconds 10 --threads 4

Each thread keeps one HTTP/1.1 connection open (reconnecting if the server closes it) and
issues requests back to back. Figures, never assertions.
"""

from __future__ import annotations

import argparse
import http.client
import json
import threading
import time
from urllib.parse import urlsplit


def load_stats(url: str, job_id: str, seconds: float, threads: int, token: str | None = None) -> dict:
    """Requests/s, error count and latency percentiles of GET /v1/jobs/{id} under load."""
    u = urlsplit(url)
    host, port = u.hostname, u.port or 80
    path = f"/v1/jobs/{job_id}"
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    deadline = time.monotonic() + seconds
    lock = threading.Lock()
    totals = {"ok": 0, "errors": 0}
    latencies: list[float] = []

    def worker():
        conn, ok, errors, lat = None, 0, 0, []
        while time.monotonic() < deadline:
            if conn is None:
                conn = http.client.HTTPConnection(host, port, timeout=30)
            t = time.perf_counter()
            try:
                conn.request("GET", path, headers=headers)
                r = conn.getresponse()
                r.read()
                if r.status == 200:
                    ok += 1
                else:
                    errors += 1
                if r.getheader("Connection", "").lower() == "close":
                    conn.close()
                    conn = None
            except (OSError, http.client.HTTPException):
                errors += 1
                conn.close()
                conn = None
            lat.append(time.perf_counter() - t)
        if conn is not None:
            conn.close()
        with lock:
            totals["ok"] += ok
            totals["errors"] += errors
            latencies.extend(lat)

    t0 = time.monotonic()
    pool = [threading.Thread(target=worker, daemon=True) for _ in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    wall = time.monotonic() - t0
    latencies.sort()

    def pct(q):
        return latencies[min(len(latencies) - 1, int(q * len(latencies)))] * 1e3 if latencies else None

    return {"requests_per_s": totals["ok"] / wall, "ok": totals["ok"], "errors": totals["errors"],
            "wall_s": wall, "threads": threads, "p50_ms": pct(0.5), "p99_ms": pct(0.99)}


def load_test(url: str, job_id: str, seconds: float, threads: int, token: str | None = None) -> float:
    """Successful requests per second on GET /v1/jobs/{job_id} from `threads` threads."""
    return load_stats(url, job_id, seconds, threads, token)["requests_per_s"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m datagen.service.loadgen", description=__doc__.splitlines()[0])
    p.add_argument("url")
    p.add_argument("job_id")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--threads", type=int, default=4)
    p.add_argument("--token")
    a = p.parse_args(argv)
    print(json.dumps(load_stats(a.url, a.job_id, a.seconds, a.threads, a.token), indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
