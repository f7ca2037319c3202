"""`datagen serve`: the HTTP job endpoint (standard library only).

    store.py    durable job records (SQLite, WAL) under <data root>/.datagen-service/
    runner.py   background threads calling executors.local.run_job (cancel, shutdown, resume)
    http.py     routes, bearer auth, limits, JSON errors
    openapi.py  the OpenAPI 3.0 document at /openapi.json
    loadgen.py  a small load generator (requests/s on GET /v1/jobs/{id})

Jobs write under --data-root only: <data root>/<job.output> or <data root>/jobs/<id>.
"""

from __future__ import annotations

import argparse
import faulthandler
import ipaddress
import logging
import os
import secrets
import signal
import socket
import sys
import threading
from pathlib import Path

from ..errors import DatagenError

log = logging.getLogger("datagen.service")


def add_serve_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1; non-loopback needs a token)")
    p.add_argument("--port", type=int, default=8765, help="port (default 8765; 0 = any free port, printed)")
    p.add_argument("--data-root", required=True, help="directory holding every job's output and the job database")
    p.add_argument("--token-file", help="file holding the bearer token (else $DATAGEN_TOKEN; else one is "
                                        "generated into <data root>/.datagen-service/token, loopback only)")
    p.add_argument("--max-samples", type=int, default=10_000, help="most samples one job may ask for")
    p.add_argument("--max-running", type=int, default=1, help="jobs rendering at once (0: queue only)")
    p.add_argument("--max-queued", type=int, default=8, help="jobs waiting beyond those; then 429")
    p.add_argument("--max-body", type=int, default=1 << 20, help="largest request body in bytes (413 beyond)")
    p.add_argument("--checkpoint-dir", action="append", default=[],
                   help="directory manifests may name files from (face_model.path, checkpoints, HDR maps); "
                        "repeatable. The default face model's folder is always allowed")
    p.add_argument("--job-workers", type=int, default=1, help="run_job worker processes per job")
    p.add_argument("--grace", type=float, default=60.0,
                   help="seconds SIGTERM waits for the shards in flight (default 60)")
    p.add_argument("--request-timeout", type=float, default=30.0,
                   help="seconds a request may take from its first byte to its last (408 beyond; default 30)")
    p.add_argument("--no-render", action="store_true",
                   help="accept, store and schedule jobs but record a no-op instead of rendering (fuzzing)")
    p.add_argument("--log-level", default="INFO")


def is_loopback(host: str) -> bool:
    try:
        infos = socket.getaddrinfo(host, None)
    except socket.gaierror:
        return False
    addrs = {info[4][0] for info in infos}
    return bool(addrs) and all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addrs)


def _load_token(args, service_dir: Path, loopback: bool) -> tuple[str, str]:
    if args.token_file:
        try:
            token = Path(args.token_file).read_text().strip()
        except OSError as exc:
            raise DatagenError(f"--token-file {args.token_file}: {exc.strerror}") from exc
        if len(token) < 16:
            raise DatagenError(f"--token-file {args.token_file}: the token must be at least 16 characters")
        return token, f"--token-file {args.token_file}"
    env = os.environ.get("DATAGEN_TOKEN", "").strip()
    if env:
        if len(env) < 16:
            raise DatagenError("DATAGEN_TOKEN: the token must be at least 16 characters")
        return env, "$DATAGEN_TOKEN"
    if not loopback:
        raise DatagenError(f"--host {args.host}: refusing to bind a non-loopback address without a token "
                           "(--token-file or DATAGEN_TOKEN)")
    path = service_dir / "token"
    if path.is_file():
        return path.read_text().strip(), str(path)
    token = secrets.token_urlsafe(32)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    return token, f"{path} (generated)"


def _allowed_dirs(extra: list[str]) -> list[Path]:
    from ..facemodel import default_model_candidates

    dirs = []
    for d in extra:
        p = Path(d).expanduser()
        if not p.is_dir():
            raise DatagenError(f"--checkpoint-dir {d}: not a directory")
        dirs.append(p.resolve())
    for cand in default_model_candidates():
        if cand.is_file():
            dirs.append(cand.resolve().parent)
            break
    return dirs


def cmd_serve(args) -> int:
    from .http import SERVICE_DIR, ServiceApp, ServiceConfig, ServiceHTTPServer
    from .runner import Runner
    from .store import JobStore

    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    # A crash in native code (renderer, denoiser) leaves every thread's Python stack in the log.
    try:
        faulthandler.enable(file=sys.stderr, all_threads=True)
    except (AttributeError, OSError, ValueError):  # a stderr without a file descriptor (embedded)
        pass
    for name, v, lo in (("--max-samples", args.max_samples, 1), ("--max-running", args.max_running, 0),
                        ("--max-queued", args.max_queued, 0), ("--max-body", args.max_body, 1024),
                        ("--job-workers", args.job_workers, 1)):
        if v < lo:
            raise DatagenError(f"{name}: at least {lo} (got {v})")
    if not 0.1 <= args.request_timeout <= 3600:
        raise DatagenError(f"--request-timeout: got {args.request_timeout}; allowed: seconds in [0.1, 3600]")
    data_root = Path(args.data_root).expanduser().resolve()
    data_root.mkdir(parents=True, exist_ok=True)
    service_dir = data_root / SERVICE_DIR
    service_dir.mkdir(mode=0o700, exist_ok=True)
    loopback = is_loopback(args.host)
    token, token_src = _load_token(args, service_dir, loopback)
    cfg = ServiceConfig(data_root=data_root, token=token, require_auth_for_reads=not loopback, loopback=loopback,
                        max_body=args.max_body, max_samples=args.max_samples, max_queued=args.max_queued,
                        allowed_dirs=_allowed_dirs(args.checkpoint_dir), request_timeout=args.request_timeout)
    store = JobStore(service_dir / "jobs.sqlite3")
    runner = Runner(store, data_root, max_running=args.max_running, job_workers=args.job_workers,
                    render=not args.no_render)
    app = ServiceApp(cfg, store, runner)
    try:
        server = ServiceHTTPServer((args.host, args.port), app)
    except OSError as exc:
        raise DatagenError(f"--host {args.host} --port {args.port}: cannot bind ({exc.strerror})") from exc
    requeued = runner.start()
    host, port = server.server_address[:2]
    log.info("token from %s; data root %s; %d job(s) re-queued", token_src, data_root, len(requeued))

    done = threading.Event()

    def stop(signum, frame):
        if done.is_set():
            return
        done.set()
        app.accepting = False
        log.info("signal %d: not accepting new jobs; waiting up to %.0f s for shards in flight", signum, args.grace)

        def drain():
            clean = runner.shutdown(args.grace)
            log.info("runner stopped (%s); closing", "clean" if clean else "grace period over")
            server.shutdown()

        threading.Thread(target=drain, name="datagen-shutdown", daemon=True).start()

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    # Announced only once SIGTERM drains: a supervisor that stops the server as soon as it is
    # up must get the clean shutdown, not the default handler's kill (exit -15).
    print(f"datagen serve: listening on http://{host}:{port}", flush=True)
    try:
        server.serve_forever(poll_interval=0.2)
    finally:
        server.server_close()
        store.close()
        logging.shutdown()
        sys.stdout.flush()
        sys.stderr.flush()
    # Abandoned render threads (grace over) must not hold the process up or crash its teardown.
    os._exit(0)
