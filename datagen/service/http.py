"""HTTP layer: routing, auth, limits, JSON errors (standard library only).

Every error is JSON: {"error": {"code", "message", "field"}} (+ "value"/"allowed" for manifest
errors). A fault inside a handler answers 500 with a request id and no traceback; the
traceback goes to the server log under that id.
"""

from __future__ import annotations

import hmac
import io
import json
import logging
import math
import mimetypes
import os
import re
import threading
import time
import uuid
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path, PurePosixPath
from urllib.parse import parse_qs, quote, unquote, urlsplit

from .. import __version__
from ..errors import DatagenError, ManifestError, safe_repr
from .store import STATES, TERMINAL, JobStore

log = logging.getLogger("datagen.service")

SERVICE_DIR = ".datagen-service"  # under the data root: database, generated token
AUTO_OUTPUT_DIR = "jobs"  # jobs without job.output write to <data root>/jobs/<id>
PAGE_MAX = 100
DRAIN_MAX = 16 << 20  # oversized bodies up to this are read and dropped before the 413
TOML_TYPES = ("application/toml", "text/toml", "application/x-toml")


class ApiError(Exception):
    def __init__(self, status: int, code: str, message: str, field: str | None = None, *,
                 value=None, allowed: str | None = None, headers: dict | None = None):
        super().__init__(message)
        self.status, self.code, self.message, self.field = status, code, message, field
        self.value, self.allowed, self.headers = value, allowed, headers or {}

    def body(self) -> dict:
        err = {"code": self.code, "message": self.message, "field": self.field}
        if self.value is not None:
            err["value"] = _short_repr(self.value)
        if self.allowed is not None:
            err["allowed"] = self.allowed
        return {"error": err}


def _short_repr(v, n: int = 200) -> str:
    return safe_repr(v, n)


def from_manifest_error(exc: ManifestError) -> ApiError:
    unknown = str(exc.allowed).startswith("no such field")
    return ApiError(400, "unknown_field" if unknown else "invalid_field", str(exc), exc.path,
                    value=exc.value, allowed=str(exc.allowed))


@dataclass
class ServiceConfig:
    data_root: Path
    token: str
    require_auth_for_reads: bool = False  # non-loopback bind: every call needs the token
    loopback: bool = True
    max_body: int = 1 << 20
    max_samples: int = 10_000
    max_queued: int = 8
    allowed_dirs: list = field(default_factory=list)  # face model / checkpoints / HDR maps
    retry_after_s: int = 30
    request_timeout: float = 30.0  # seconds from a request's first byte to its last (then 408)


class ServiceApp:
    """State shared by the request threads: config, store, runner, shutdown flag."""

    def __init__(self, config: ServiceConfig, store: JobStore, runner):
        self.config = config
        self.store = store
        self.runner = runner
        self.accepting = True
        self.data_root_real = Path(os.path.realpath(config.data_root))
        self._index_cache: dict[tuple[str, int], dict] = {}
        self._cache_lock = threading.Lock()
        from .openapi import build_openapi

        self.openapi = json.dumps(build_openapi(config.max_body, config.max_samples)).encode()

    # ------------------------------------------------------------ job records
    def job_view(self, job: dict, full: bool = False) -> dict:
        total, done = job["samples_total"], job["samples_done"]
        base = f"/v1/jobs/{job['id']}"
        view = {
            "id": job["id"], "name": job["name"], "state": job["state"], "output": job["output"],
            "created_at": job["created_at"], "started_at": job["started_at"], "finished_at": job["finished_at"],
            "cancel_requested": job["cancel_requested"], "attempts": job["attempts"],
            "progress": {"samples_done": done, "samples_total": total,
                         "samples_ok": done - job["samples_quarantined"],
                         "samples_quarantined": job["samples_quarantined"],
                         "shards_done": job["shards_done"], "shards_total": job["shards_total"],
                         "fraction": (done / total) if total else 0.0},
            "rate": {"samples_per_s": job["rate"] if job["rate"] is None or math.isfinite(job["rate"]) else None},
            "errors": job["errors"],
            "links": {"self": base, "samples": f"{base}/samples", "files": f"{base}/files/",
                      "cancel": f"{base}/cancel"},
        }
        if full:
            view["manifest"] = job["manifest"]
        return view

    def job_root(self, job: dict) -> Path:
        return self.config.data_root / job["output"]

    # ---------------------------------------------------------------- manifest
    def check_paths(self, data: dict) -> dict:
        """Allow-list every manifest field that names something to read (manifest.PATH_FIELDS:
        face model, generator, VGG16 and face-parser weights, HDR folder); relative values
        resolve from the first allowed directory."""
        from ..manifest import map_path_fields

        return map_path_fields(data, self._allowed_path)

    def _allowed_path(self, fpath: str, value: str) -> str:
        dirs = [Path(os.path.realpath(d)) for d in self.config.allowed_dirs]
        allowed = (f"a path inside an allowed directory ({', '.join(str(d) for d in dirs)})" if dirs
                   else "no paths: this server has no allowed directory (--checkpoint-dir)")
        try:  # a lone surrogate cannot name a file (realpath would raise UnicodeEncodeError)
            value.encode("utf-8")
        except UnicodeEncodeError:
            raise ApiError(400, "invalid_path", f"{fpath}: not valid Unicode text", fpath, value=value,
                           allowed="valid Unicode text (no lone surrogates such as \\ud800)") from None
        if "\x00" in value or value.startswith("~") or not dirs:  # no home-directory expansion
            raise ApiError(400, "path_not_allowed", f"{fpath}: {allowed}", fpath, value=value, allowed=allowed)
        p = Path(value)
        cands = [p] if p.is_absolute() else [d / p for d in dirs]
        for c in cands:
            real = Path(os.path.realpath(c))
            if any(real == d or real.is_relative_to(d) for d in dirs):
                try:
                    if not real.exists():
                        continue
                except OSError:  # name too long and the like
                    raise ApiError(400, "invalid_path", f"{fpath}: not a usable path", fpath, value=value,
                                   allowed=allowed) from None
                return str(real)
        if any(Path(os.path.realpath(c)).is_relative_to(d) for c in cands for d in dirs):
            raise ApiError(400, "path_not_found", f"{fpath}: no such file or folder in the allowed directories",
                           fpath, value=value, allowed=allowed)
        raise ApiError(400, "path_not_allowed", f"{fpath}: {allowed}", fpath, value=value, allowed=allowed)

    def resolve_output(self, value: str, job_id: str) -> str:
        """job.output -> a normalised path relative to the data root (default jobs/<id>)."""
        fpath = "job.output"
        allowed = "a relative path inside the server's data root (no '..', no symlink out of it)"
        if not value:
            return f"{AUTO_OUTPUT_DIR}/{job_id}"
        if "\x00" in value or "\\" in value:
            raise ApiError(400, "invalid_path", f"{fpath}: bad characters", fpath, value=value, allowed=allowed)
        pp = PurePosixPath(value)
        if pp.is_absolute() or value.startswith("~"):
            raise ApiError(400, "path_escape", f"{fpath}: absolute paths are not allowed", fpath, value=value,
                           allowed=allowed)
        if ".." in pp.parts:
            raise ApiError(400, "path_escape", f"{fpath}: '..' is not allowed", fpath, value=value, allowed=allowed)
        parts = [p for p in pp.parts if p not in ("", ".")]
        if not parts:
            raise ApiError(400, "invalid_path", f"{fpath}: the data root itself cannot be a job's output", fpath,
                           value=value, allowed=allowed)
        if parts[0] in (SERVICE_DIR, AUTO_OUTPUT_DIR):
            raise ApiError(400, "reserved_path", f"{fpath}: '{parts[0]}/' is reserved for the service", fpath,
                           value=value, allowed=allowed)
        from ..checks import path_limits_error

        rel = "/".join(parts)
        problem = path_limits_error(self.config.data_root / rel)
        if problem:
            raise ApiError(400, "invalid_path", f"{fpath}: {problem}", fpath, value=value, allowed=allowed)
        real = Path(os.path.realpath(self.config.data_root / rel))
        if not real.is_relative_to(self.data_root_real) or real == self.data_root_real:
            raise ApiError(400, "path_escape", f"{fpath}: resolves outside the data root (symlink)", fpath,
                           value=value, allowed=allowed)
        for other_id, other in self.store.active_outputs():
            a, b = PurePosixPath(rel), PurePosixPath(other)
            if a == b or a.is_relative_to(b) or b.is_relative_to(a):
                raise ApiError(409, "output_in_use", f"{fpath}: overlaps the output of active job {other_id}",
                               fpath, value=value, allowed="a directory no queued or running job writes to")
        return rel

    def submit(self, body: bytes, content_type: str) -> dict:
        from ..manifest import loads_manifest_text, parse_manifest

        if not self.accepting or self.runner.stopping:
            raise ApiError(503, "shutting_down", "the server is shutting down; submit again later",
                           headers={"Retry-After": str(self.config.retry_after_s)})
        ctype = content_type.split(";")[0].strip().lower()
        if ctype in ("", "application/json"):
            fmt = "json"
        elif ctype in TOML_TYPES:
            fmt = "toml"
        else:
            raise ApiError(415, "unsupported_media_type", f"Content-Type {ctype!r}: send application/json or "
                           "application/toml", "Content-Type", value=ctype,
                           allowed="application/json or application/toml")
        try:
            text = body.decode("utf-8")
        except UnicodeDecodeError:
            raise ApiError(400, "invalid_document", "the body is not UTF-8", "<document>") from None
        try:
            data = loads_manifest_text(text, fmt)
            data = self.check_paths(data)
            m = parse_manifest(data)
        except ManifestError as exc:
            raise from_manifest_error(exc) from None
        except DatagenError as exc:
            raise ApiError(400, "invalid_manifest", str(exc), None) from None
        except RecursionError:
            raise ApiError(400, "invalid_document", "the document nests too deeply", "<document>") from None
        if m.job.samples > self.config.max_samples:
            raise ApiError(400, "too_many_samples", f"job.samples: at most {self.config.max_samples} per job on "
                           "this server", "job.samples", value=m.job.samples,
                           allowed=f"an integer in [1, {self.config.max_samples}]")
        job_id = self.store.new_id()
        output = self.resolve_output(m.job.output, job_id)
        manifest = m.to_dict()
        manifest["job"]["output"] = output
        job = self.store.create(job_id=job_id, name=m.job.name, manifest=manifest, output=output,
                                samples_total=m.job.samples, shards_total=m.n_shards,
                                max_queued=self.config.max_queued)
        if job is None:
            raise ApiError(429, "queue_full", f"{self.config.max_queued} jobs are already queued; retry later",
                           None, headers={"Retry-After": str(self.config.retry_after_s)})
        log.info("job %s: queued (%d samples, output %s)", job_id, m.job.samples, output)
        self.runner.notify()
        return job

    # ----------------------------------------------------------------- samples
    def shard_index(self, job: dict, shard: int) -> dict | None:
        key = (job["id"], shard)
        with self._cache_lock:
            if key in self._index_cache:
                return self._index_cache[key]
        from ..io.shards import DatasetLayout

        p = DatasetLayout(self.job_root(job)).shard_dir(shard) / "index.json"
        try:
            index = json.loads(p.read_text())
        except (OSError, ValueError):  # not there (yet), unreadable, or a name the OS refuses
            return None
        if not isinstance(index, dict) or not isinstance(index.get("samples"), list):
            return None
        with self._cache_lock:  # committed shards never change
            if len(self._index_cache) > 4096:
                self._index_cache.clear()
            self._index_cache[key] = index
        return index

    def samples_page(self, job: dict, start: int, limit: int) -> tuple[list, int | None]:
        from ..io.shards import DatasetLayout, shard_name

        m = job["manifest"]["job"]
        n, size = m["samples"], m["shard_size"]
        try:
            committed = [k for k in DatasetLayout(self.job_root(job)).committed_shards() if k * size < n]
        except (OSError, ValueError):  # no directory (yet) or one the OS cannot list: nothing committed
            committed = []
        items, base = [], f"/v1/jobs/{job['id']}/files/"
        next_cursor = None
        for shard in committed:
            if (shard + 1) * size <= start:
                continue
            index = self.shard_index(job, shard)
            if index is None:
                continue
            for s in index["samples"]:
                if s["index"] < start:
                    continue
                if len(items) >= limit:
                    next_cursor = s["index"]
                    break
                files = {}
                for kind, f in s.get("files", {}).items():
                    rel = f"shards/{shard_name(shard)}/{f['path']}"
                    files[kind] = {"path": rel, "bytes": f.get("bytes"), "sha256": f.get("sha256"),
                                   "url": base + quote(rel)}
                items.append({"index": s["index"], "shard": shard, "status": s.get("status"),
                              "reason": s.get("reason", ""), "identity_assets": s.get("identity_assets", ""),
                              "files": files})
            if next_cursor is not None:
                break
        return items, next_cursor

    def file_path(self, job: dict, rel: str) -> Path:
        """The file `rel` of the job's directory; ApiError unless it is a regular file inside it."""
        if "\x00" in rel or "\\" in rel:  # no file the service writes has such a name
            raise ApiError(404, "not_found", f"no file {rel!r} in job {job['id']}", "path", value=rel)
        pp = PurePosixPath(rel)
        if pp.is_absolute() or ".." in pp.parts:
            raise ApiError(400, "path_escape", "file paths are relative to the job's directory, without '..'",
                           "path", value=rel, allowed="a path inside the job's directory")
        root = Path(os.path.realpath(self.job_root(job)))
        real = Path(os.path.realpath(root / rel))
        hidden = any(part.startswith(".") for part in pp.parts)  # staging dirs, temp files
        try:
            is_file = real.is_file()
        except OSError:  # name too long and the like
            is_file = False
        if hidden or not real.is_relative_to(root) or not is_file:
            raise ApiError(404, "not_found", f"no file {rel!r} in job {job['id']}", "path", value=rel)
        return real


# ---------------------------------------------------------------------- routing

_ROUTES = [
    ("healthz", re.compile(r"^/healthz$"), ("GET",)),
    ("openapi", re.compile(r"^/openapi\.json$"), ("GET",)),
    ("jobs", re.compile(r"^/v1/jobs$"), ("GET", "POST")),
    ("job", re.compile(r"^/v1/jobs/(?P<id>[^/]+)$"), ("GET",)),
    ("cancel", re.compile(r"^/v1/jobs/(?P<id>[^/]+)/cancel$"), ("POST",)),
    ("samples", re.compile(r"^/v1/jobs/(?P<id>[^/]+)/samples$"), ("GET",)),
    ("file", re.compile(r"^/v1/jobs/(?P<id>[^/]+)/files/(?P<path>.*)$"), ("GET",)),
]
_LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]", "::1")


def _int_param(q: dict, name: str, default: int | None, lo: int, hi: int | None) -> int | None:
    if name not in q:
        return default
    raw = q[name][-1]
    allowed = f"an integer in [{lo}, {hi}]" if hi is not None else f"an integer >= {lo}"
    try:
        v = int(raw)
    except ValueError:
        raise ApiError(400, "invalid_parameter", f"{name}: {allowed}", name, value=raw, allowed=allowed) from None
    if v < lo or (hi is not None and v > hi):
        raise ApiError(400, "invalid_parameter", f"{name}: {allowed}", name, value=raw, allowed=allowed)
    return v


class _DeadlineReader(io.RawIOBase):
    """The request side of a connection, with one deadline per request: `idle_s` of silence
    before a request's first byte closes the connection; from that byte on the whole request
    (line, headers, body) must arrive within `request_s`, however the bytes are spaced (the
    socket timeout alone is per read: one byte every 10 s kept a request alive forever)."""

    def __init__(self, sock, idle_s: float, request_s: float):
        self.sock, self.idle_s, self.request_s = sock, idle_s, request_s
        self.deadline: float | None = None
        self.timed_out = False

    def readable(self) -> bool:
        return True

    def new_request(self) -> None:
        self.deadline, self.timed_out = None, False

    @property
    def started(self) -> bool:
        return self.deadline is not None

    def readinto(self, b) -> int:
        if self.deadline is None:
            timeout = self.idle_s
        else:
            timeout = self.deadline - time.monotonic()
            if timeout <= 0:
                self.timed_out = True
                raise TimeoutError("request deadline passed")
        self.sock.settimeout(timeout)
        try:
            n = self.sock.recv_into(b)
        except TimeoutError:
            self.timed_out = True
            raise
        if n and self.deadline is None:
            self.deadline = time.monotonic() + self.request_s
        return n


class Handler(BaseHTTPRequestHandler):
    protocol_version = "HTTP/1.1"
    server_version = f"datagen/{__version__}"

    def version_string(self) -> str:
        return self.server_version
    timeout = 60  # seconds of silence before a connection is dropped (slow clients)
    disable_nagle_algorithm = True  # headers and body go out without a delayed-ACK stall
    wbufsize = 1 << 16  # one write per small response (flushed after each request)

    @property
    def app(self) -> ServiceApp:
        return self.server.app  # type: ignore[attr-defined]

    def setup(self) -> None:
        super().setup()
        plain = self.rfile
        self._raw = _DeadlineReader(self.connection, self.timeout, self.app.config.request_timeout)
        self.rfile = io.BufferedReader(self._raw, 1 << 16)
        plain.close()  # the socket stays open: only our reader reads from it

    def handle_one_request(self) -> None:
        self._raw.new_request()
        self._sent = False
        super().handle_one_request()  # answers nothing on a timeout; we answer 408 below
        if self._raw.timed_out:
            self.close_connection = True
            if self._raw.started and not self._sent:
                self._send_timeout()

    def _send_timeout(self) -> None:
        if getattr(self, "request_version", "") in ("", "HTTP/0.9", None):
            self.request_version = "HTTP/1.1"  # timed out in the request line: answer HTTP/1.1
        if not hasattr(self, "requestline"):
            self.requestline = ""
        if not hasattr(self, "command"):
            self.command = None
        self.close_connection = True
        t = self.app.config.request_timeout
        try:
            self._send_json(408, {"error": {"code": "request_timeout", "field": None,
                                            "message": f"the request did not arrive within {t:g} s of its first byte",
                                            "allowed": f"a whole request (line, headers, body) within {t:g} s"}})
            self.wfile.flush()
        except OSError:
            pass

    def log_message(self, fmt, *args):  # noqa: D102 - route the access log through logging
        log.debug("%s %s", self.address_string(), fmt % args)

    def __getattr__(self, name):
        # Any other method (TRACE, CONNECT, made-up ones) gets a JSON 404/405, not the default 501 page.
        if name.startswith("do_") and name[3:].isalpha() and len(name) <= 20:
            return lambda: self._dispatch(name[3:])
        raise AttributeError(name)

    def do_GET(self):
        self._dispatch("GET")

    def do_POST(self):
        self._dispatch("POST")

    def do_PUT(self):
        self._dispatch("PUT")

    def do_DELETE(self):
        self._dispatch("DELETE")

    def do_PATCH(self):
        self._dispatch("PATCH")

    def do_HEAD(self):
        self._dispatch("HEAD")

    def do_OPTIONS(self):
        self._dispatch("OPTIONS")

    # ----------------------------------------------------------------- plumbing
    def _dispatch(self, method: str) -> None:
        self._sent = False
        self._body_done = False
        try:
            self._handle(method)
        except ApiError as exc:
            if not self._body_done:
                self._discard_body()  # keep the connection in step (or close it)
            self._send_json(exc.status, exc.body(), exc.headers)
        except (BrokenPipeError, ConnectionResetError):
            self.close_connection = True
        except TimeoutError:  # the body did not arrive within the request deadline
            self.close_connection = True
            if not self._sent:
                self._send_timeout()
        except Exception:  # noqa: BLE001 - 500 without a traceback; the traceback goes to the log
            rid = uuid.uuid4().hex[:12]
            log.exception("request %s: %s %s failed", rid, method, self.path)
            if not self._sent:
                self._send_json(500, {"error": {"code": "internal", "field": None,
                                                "message": f"internal error (request id {rid}; see the server log)"}})
            self.close_connection = True

    def _send_json(self, status: int, obj, headers: dict | None = None) -> None:
        body = json.dumps(obj).encode()
        self._send_bytes(status, body, "application/json", headers)

    def _send_bytes(self, status: int, body: bytes, ctype: str, headers: dict | None = None) -> None:
        self.connection.settimeout(self.timeout)  # the reader may have left a short deadline on it
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        if self.close_connection:
            self.send_header("Connection", "close")
        self.end_headers()
        self._sent = True
        if self.command != "HEAD":
            self.wfile.write(body)

    def _check_auth(self) -> None:
        got = self.headers.get("Authorization", "")
        scheme, _, token = got.partition(" ")
        ok = scheme.lower() == "bearer" and hmac.compare_digest(token.strip().encode(), self.app.config.token.encode())
        if not ok:
            raise ApiError(401, "unauthorized", "missing or wrong bearer token (Authorization: Bearer <token>)",
                           "Authorization", headers={"WWW-Authenticate": 'Bearer realm="datagen"'})

    def _check_host(self) -> None:
        # Bound to loopback: refuse foreign Host headers (DNS rebinding from a browser page).
        if not self.app.config.loopback:
            return
        host = self.headers.get("Host", "")
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        if host and name.lower() not in _LOOPBACK_HOSTS:
            raise ApiError(421, "misdirected_request", f"Host {host!r} is not this loopback server", "Host",
                           value=host)

    def _read_body(self) -> bytes:
        self._body_done = True
        if self.headers.get("Transfer-Encoding"):
            self.close_connection = True
            raise ApiError(411, "length_required", "send the body with a Content-Length (no chunked encoding)",
                           "Content-Length")
        raw = self.headers.get("Content-Length")
        if raw is None:
            return b""
        try:
            n = int(raw)
            if n < 0:
                raise ValueError
        except ValueError:
            self.close_connection = True
            raise ApiError(400, "invalid_header", "Content-Length: a non-negative integer", "Content-Length",
                           value=raw) from None
        limit = self.app.config.max_body
        if n > limit:
            # Read (and drop) a moderately oversized body so the client sees the 413 rather than a
            # reset; beyond DRAIN_MAX just close. The connection is never reused either way.
            self.close_connection = True
            if n <= DRAIN_MAX:
                left = n
                while left > 0:
                    chunk = self.rfile.read(min(left, 1 << 16))
                    if not chunk:
                        break
                    left -= len(chunk)
            raise ApiError(413, "body_too_large", f"the body is {n} bytes; at most {limit} are accepted", "body",
                           value=n, allowed=f"at most {limit} bytes")
        body = self.rfile.read(n)
        if len(body) != n:
            self.close_connection = True
            raise ApiError(400, "incomplete_body", "the body ended before Content-Length bytes", "body")
        return body

    def _handle(self, method: str) -> None:
        split = urlsplit(self.path)
        path = split.path
        query = parse_qs(split.query, keep_blank_values=True)
        cfg = self.app.config
        self._check_host()
        if cfg.require_auth_for_reads:
            self._check_auth()
        for name, rx, methods in _ROUTES:
            mt = rx.match(path)
            if mt is None:
                continue
            if method not in methods:
                # Drain a small body so the connection stays usable; a large one closes it.
                self._discard_body()
                raise ApiError(405, "method_not_allowed", f"{method} is not allowed on {path}", None,
                               value=method, allowed=", ".join(methods), headers={"Allow": ", ".join(methods)})
            if method == "POST":
                self._check_auth()
                body = self._read_body()
            else:
                body = self._discard_body()
            params = {k: unquote(v) for k, v in mt.groupdict().items()}
            getattr(self, f"_r_{name}")(method, params, query, body)
            return
        self._discard_body()
        raise ApiError(404, "not_found", f"no route {path}", None, value=path)

    def _discard_body(self) -> bytes:
        self._body_done = True
        raw = self.headers.get("Content-Length")
        if self.headers.get("Transfer-Encoding"):
            self.close_connection = True
            return b""
        try:
            n = int(raw) if raw is not None else 0
        except ValueError:
            n = -1
        if n < 0 or n > self.app.config.max_body:
            self.close_connection = True
            return b""
        return self.rfile.read(n) if n else b""

    def _job_or_404(self, job_id: str) -> dict:
        job = self.app.store.get(job_id)
        if job is None:
            raise ApiError(404, "not_found", f"no job {job_id!r}", "id", value=job_id)
        return job

    # ------------------------------------------------------------------ routes
    def _r_healthz(self, method, params, query, body):
        st = self.app.store
        accepting = self.app.accepting and not self.app.runner.stopping
        health = getattr(self.app.runner, "health", None)
        runner = health() if health is not None else {"ok": True}
        running = st.count("running")
        # A job marked running that no runner thread holds is stuck (its thread died mid-job).
        stuck = max(0, running - len(runner.get("active", {}))) if "active" in runner else 0
        runner["stuck_jobs"] = stuck
        status = "stopping" if not accepting else ("ok" if runner["ok"] and not stuck else "degraded")
        obj = {"status": status, "version": __version__,
               "jobs": {"queued": st.count("queued"), "running": running},
               "accepting": accepting, "runner": runner}
        self._send_json(200 if status == "ok" else 503, obj)

    def _r_openapi(self, method, params, query, body):
        self._send_bytes(200, self.app.openapi, "application/json")

    def _r_jobs(self, method, params, query, body):
        if method == "POST":
            job = self.app.submit(body, self.headers.get("Content-Type", ""))
            self._send_json(202, self.app.job_view(job, full=True), {"Location": f"/v1/jobs/{job['id']}"})
            return
        limit = _int_param(query, "limit", 20, 1, PAGE_MAX)
        offset = _int_param(query, "offset", None, 0, 10**12)
        state = query.get("state", [None])[-1]
        if state is not None and state not in STATES:
            raise ApiError(400, "invalid_parameter", f"state: one of {list(STATES)}", "state", value=state,
                           allowed=f"one of {list(STATES)}")
        after = None
        if "cursor" in query:  # with offset: skip that many rows after the cursor
            raw = query["cursor"][-1]
            if not raw.isdigit() or len(raw) > 18:
                raise ApiError(400, "invalid_parameter", "cursor: the next_cursor of a previous page", "cursor",
                               value=raw)
            after = int(raw)
        rows = self.app.store.list(limit=limit + 1, after_seq=after, offset=offset, state=state)
        more = len(rows) > limit
        rows = rows[:limit]
        self._send_json(200, {"items": [self.app.job_view(r) for r in rows],
                              "next_cursor": str(rows[-1]["seq"]) if more and rows else None,
                              "total": self.app.store.count(state)})

    def _r_job(self, method, params, query, body):
        self._send_json(200, self.app.job_view(self._job_or_404(params["id"]), full=True))

    def _r_cancel(self, method, params, query, body):
        job = self._job_or_404(params["id"])
        if job["state"] in TERMINAL:
            raise ApiError(409, "conflict", f"job {job['id']} is already {job['state']}", "state",
                           value=job["state"], allowed="queued or running")
        cancel = getattr(self.app.runner, "cancel", None)
        job = cancel(job["id"]) if cancel is not None else self.app.store.request_cancel(job["id"])
        if job is None:
            raise ApiError(404, "not_found", f"no job {params['id']!r}", "id", value=params["id"])
        log.info("job %s: cancel requested (%s)", job["id"], job["state"])
        self._send_json(202, self.app.job_view(job))

    def _r_samples(self, method, params, query, body):
        job = self._job_or_404(params["id"])
        limit = _int_param(query, "limit", 20, 1, PAGE_MAX)
        start = _int_param(query, "cursor", 0, 0, 10**13)
        items, nxt = self.app.samples_page(job, start, limit)
        self._send_json(200, {"items": items, "next_cursor": None if nxt is None else str(nxt),
                              "total": job["samples_done"]})

    def _r_file(self, method, params, query, body):
        job = self._job_or_404(params["id"])
        real = self.app.file_path(job, params["path"])
        ctype = mimetypes.guess_type(real.name)[0] or "application/octet-stream"
        self.connection.settimeout(self.timeout)
        with open(real, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            self.send_response(200)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(size))
            self.send_header("X-Content-Type-Options", "nosniff")
            self.send_header("Content-Disposition", f"attachment; filename*=UTF-8''{quote(real.name)}")
            self.end_headers()
            self._sent = True
            while chunk := f.read(1 << 20):
                self.wfile.write(chunk)


class ServiceHTTPServer(ThreadingHTTPServer):
    daemon_threads = True
    request_queue_size = 64

    def __init__(self, addr, app: ServiceApp):
        import socket

        if ":" in addr[0]:
            self.address_family = socket.AF_INET6
        super().__init__(addr, Handler)
        self.app = app
