"""`datagen serve` against the real server: a subprocess on loopback, spoken to over HTTP.

Three servers: an idle one (--max-running 0: jobs queue, nothing renders) for every bad-input
class, auth, limits, pagination, concurrency and the fuzz runs; a rendering one for a tiny job
end to end; and one per durability run (SIGKILL mid-job, restart, SIGTERM, restart).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
TOKEN = "test-token-0123456789abcdef"
TINY = {"job": {"seed": 7, "samples": 2, "shard_size": 1}, "identity": {"count": 1},
        "camera": {"resolution": [64, 64]}, "render": {"spp": 2}, "appearance": {"texture_resolution": 128}}


# --------------------------------------------------------------------------- helpers

class Server:
    def __init__(self, data_root: Path, *args: str, token: str | None = TOKEN, env: dict | None = None):
        self.data_root = data_root
        self.args = list(args)
        self.token = token
        self.env = env
        self.proc = None
        self.url = None

    def start(self, timeout: float = 60.0) -> "Server":
        cmd = [sys.executable, "-m", "datagen", "serve", "--port", "0", "--data-root", str(self.data_root),
               *self.args]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop("DATAGEN_TOKEN", None)
        if self.token is not None:
            tf = self.data_root.parent / f"{self.data_root.name}.token"
            tf.write_text(self.token + "\n")
            cmd += ["--token-file", str(tf)]
        env.update(self.env or {})
        self.log = open(self.data_root.parent / f"{self.data_root.name}.log", "ab")
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=self.log, env=env)
        deadline = time.monotonic() + timeout
        line = b""
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if b"listening on" in line or not line:
                break
        if b"listening on" not in line:
            self.proc.kill()
            raise RuntimeError(f"server did not start: {line!r}; log: {self.read_log()[-2000:]}")
        self.url = line.decode().strip().rsplit(" ", 1)[-1]
        return self

    def read_log(self) -> str:
        return (self.data_root.parent / f"{self.data_root.name}.log").read_text(errors="replace")

    def stop(self, sig=signal.SIGTERM, timeout: float = 90.0) -> int:
        if self.proc is None or self.proc.poll() is not None:
            return self.proc.returncode if self.proc else 0
        self.proc.send_signal(sig)
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return self.proc.wait()

    def request(self, method: str, path: str, body=None, *, token: str | None | bool = True,
                ctype: str | None = None, headers: dict | None = None, timeout: float = 30.0):
        """(status, headers, parsed JSON or bytes)."""
        data = None
        hdrs = dict(headers or {})
        if body is not None:
            if isinstance(body, (dict, list)):
                data = json.dumps(body).encode()
                hdrs.setdefault("Content-Type", ctype or "application/json")
            else:
                data = body if isinstance(body, bytes) else body.encode()
                if ctype:
                    hdrs["Content-Type"] = ctype
        tok = self.token if token is True else token
        if tok:
            hdrs["Authorization"] = f"Bearer {tok}"
        req = urllib.request.Request(self.url + path, data=data, method=method, headers=hdrs)
        try:
            with urllib.request.urlopen(req, timeout=timeout) as r:
                status, rh, raw = r.status, dict(r.headers), r.read()
        except urllib.error.HTTPError as e:
            status, rh, raw = e.code, dict(e.headers), e.read()
        if rh.get("Content-Type", "").startswith("application/json"):
            return status, rh, json.loads(raw)
        return status, rh, raw

    def submit(self, manifest, **kw):
        return self.request("POST", "/v1/jobs", manifest, **kw)

    def wait(self, job_id: str, states=("succeeded", "failed", "cancelled"), timeout: float = 180.0,
             pred=None) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            st, _, job = self.request("GET", f"/v1/jobs/{job_id}")
            assert st == 200, job
            if job["state"] in states if pred is None else pred(job):
                return job
            if self.proc.poll() is not None:
                raise AssertionError(f"server exited {self.proc.returncode}: {self.read_log()[-3000:]}")
            time.sleep(0.25)
        raise AssertionError(f"job {job_id} still {job['state']} after {timeout} s: {job}")


def assert_error(resp, status: int, field=None, code=None):
    st, headers, body = resp
    assert st == status, (st, body)
    assert headers.get("Content-Type", "").startswith("application/json")
    assert set(body) == {"error"} and {"code", "message", "field"} <= set(body["error"]), body
    assert "Traceback" not in json.dumps(body)
    if field is not None:
        assert body["error"]["field"] == field, body
    if code is not None:
        assert body["error"]["code"] == code, body
    return body["error"]


@pytest.fixture(scope="module")
def idle(tmp_path_factory):
    """Accepts and queues jobs, renders nothing (--max-running 0)."""
    root = tmp_path_factory.mktemp("idle") / "data"
    allowed = tmp_path_factory.mktemp("allowed")
    (allowed / "model.npz").write_bytes(b"not really a model")
    srv = Server(root, "--max-running", "0", "--max-queued", "4", "--max-samples", "50",
                 "--checkpoint-dir", str(allowed)).start()
    srv.allowed = allowed
    yield srv
    assert srv.stop() == 0


def cancel_all(srv: Server) -> None:
    st, _, page = srv.request("GET", "/v1/jobs?state=queued&limit=100")
    for job in page["items"]:
        assert srv.request("POST", f"/v1/jobs/{job['id']}/cancel")[0] == 202


# --------------------------------------------------------------------------- basics / errors

def test_healthz_openapi_and_unknown_routes(idle):
    st, _, h = idle.request("GET", "/healthz", token=None)
    assert st == 200 and h["status"] == "ok" and h["accepting"] is True
    st, _, doc = idle.request("GET", "/openapi.json", token=None)
    assert st == 200 and doc["openapi"].startswith("3.0")
    assert {"/v1/jobs", "/v1/jobs/{id}", "/v1/jobs/{id}/cancel", "/v1/jobs/{id}/samples",
            "/v1/jobs/{id}/files/{path}", "/healthz", "/openapi.json"} <= set(doc["paths"])
    assert_error(idle.request("GET", "/v2/nothing"), 404, code="not_found")
    assert_error(idle.request("GET", "/v1/jobs/doesnotexist"), 404, field="id")
    assert_error(idle.request("GET", "/v1/jobs/doesnotexist/samples"), 404)
    assert_error(idle.request("POST", "/v1/jobs/doesnotexist/cancel"), 404)
    err = assert_error(idle.request("DELETE", "/v1/jobs"), 405, code="method_not_allowed")
    assert "GET" in err["allowed"]
    assert idle.request("PUT", "/healthz")[1]["Allow"] == "GET"
    assert_error(idle.request("GET", "/v1/jobs/x/cancel"), 405)
    assert_error(idle.request("GET", "/v1/jobs?limit=0"), 400, field="limit")
    assert_error(idle.request("GET", "/v1/jobs?limit=abc"), 400, field="limit")
    assert_error(idle.request("GET", "/v1/jobs?cursor=zz"), 400, field="cursor")
    assert_error(idle.request("GET", "/v1/jobs?offset=18088371101611868553216"), 400, field="offset")
    assert_error(idle.request("GET", "/v1/jobs?state=bogus"), 400, field="state")
    # DNS rebinding: a loopback server answers only loopback Host names.
    assert_error(idle.request("GET", "/healthz", headers={"Host": "evil.example"}), 421, field="Host")


def test_auth_required_on_mutations(idle):
    assert_error(idle.submit(TINY, token=None), 401, field="Authorization", code="unauthorized")
    st, headers, _ = idle.submit(TINY, token="wrong-token-wrong-token")
    assert st == 401 and headers["WWW-Authenticate"].startswith("Bearer")
    assert_error(idle.request("POST", "/v1/jobs/x/cancel", token=None), 401)
    assert_error(idle.submit(TINY, token=None, headers={"Authorization": f"Basic {TOKEN}"}), 401)
    # reads need no token on loopback
    assert idle.request("GET", "/v1/jobs", token=None)[0] == 200


@pytest.mark.parametrize("manifest,field,code", [
    ({"job": {"samples": 0}}, "job.samples", "invalid_field"),
    ({"job": {"samples": "two"}}, "job.samples", "invalid_field"),
    ({"camera": {"resolution": [64]}}, "camera.resolution", "invalid_field"),
    ({"render": {"sampler": "fancy"}}, "render.sampler", "invalid_field"),
    ({"render": {"passes": ["beauty", "xray"]}}, "render.passes[1]", "invalid_field"),
    ({"job": {"samples": 2, "colour": "red"}}, "job.colour", "unknown_field"),
    ({"bogus_section": {}}, "bogus_section", "unknown_field"),
    ({"job": {"samples": 51}}, "job.samples", "too_many_samples"),
    ({"identity": {"count": 3}, "job": {"samples": 2}}, "identity.count", "invalid_field"),
    ({"job": {"output": "/tmp/elsewhere"}}, "job.output", "path_escape"),
    ({"job": {"output": "a/../../elsewhere"}}, "job.output", "path_escape"),
    ({"job": {"output": "."}}, "job.output", "invalid_path"),
    ({"job": {"output": ".datagen-service/x"}}, "job.output", "reserved_path"),
    ({"face_model": {"path": "/etc/passwd"}}, "face_model.path", "path_not_allowed"),
    ({"face_model": {"path": "../../../../etc/passwd"}}, "face_model.path", "path_not_allowed"),
    ({"face_model": {"path": "missing.npz"}}, "face_model.path", "path_not_found"),
    ({"face_model": {"path": "~nosuchuser/x.npz"}}, "face_model.path", "path_not_allowed"),
    ({"job": {"output": "~/x"}}, "job.output", "path_escape"),
    ({"lights": {"environment": {"sources": ["hdr"], "hdr_dir": "/usr/share"}}},
     "lights.environment.hdr_dir", "path_not_allowed"),
    # Every weights file a manifest names is confined too (the server would read it).
    ({"projection": {"enabled": True, "generator": "/etc/passwd"}}, "projection.generator", "path_not_allowed"),
    ({"projection": {"vgg16": "/etc/passwd"}}, "projection.vgg16", "path_not_allowed"),
    ({"projection": {"face_parser": "/etc/passwd"}}, "projection.face_parser", "path_not_allowed"),
])
def test_bad_manifest_names_the_field(idle, manifest, field, code):
    err = assert_error(idle.submit(manifest), 400, field=field, code=code)
    assert err["message"]


def test_bad_documents(idle):
    assert_error(idle.submit(b"{not json", ctype="application/json"), 400, field="<document>")
    assert_error(idle.submit(b"[1, 2]", ctype="application/json"), 400, field="<document>")
    assert_error(idle.submit(b"job = = 1", ctype="application/toml"), 400, field="<document>")
    assert_error(idle.submit(b"\xff\xfe", ctype="application/json"), 400, field="<document>")
    assert_error(idle.submit(b"samples: 2", ctype="application/yaml"), 415, field="Content-Type")
    assert_error(idle.submit(b"[" * 100_000, ctype="application/json"), 400, field="<document>")


def test_body_too_large(idle):
    big = b'{"job": {"name": "' + b"x" * (1 << 20) + b'"}}'
    err = assert_error(idle.submit(big, ctype="application/json"), 413, field="body", code="body_too_large")
    assert "bytes" in err["message"]
    # the server is still fine afterwards
    assert idle.request("GET", "/healthz")[0] == 200


def test_symlink_escape_in_output(idle, tmp_path):
    outside = tmp_path / "outside"
    outside.mkdir()
    (idle.data_root / "link").symlink_to(outside)
    assert_error(idle.submit({"job": {"output": "link/ds"}}), 400, field="job.output", code="path_escape")
    assert_error(idle.submit({"job": {"output": "link"}}), 400, field="job.output", code="path_escape")
    # a symlinked face model pointing out of the allowed directory
    (idle.allowed / "evil.npz").symlink_to("/etc/hostname")
    assert_error(idle.submit({"face_model": {"path": "evil.npz"}}), 400, field="face_model.path")


def test_allowed_face_model_path_is_resolved(idle):
    st, _, job = idle.submit({"face_model": {"path": "model.npz"}, "job": {"samples": 1}, "identity": {"count": 1}})
    assert st == 202, job
    assert job["manifest"]["face_model"]["path"] == str((idle.allowed / "model.npz").resolve())
    cancel_all(idle)


def test_toml_submission_list_cancel_and_pagination(idle):
    toml = b'[job]\nname = "toml-job"\nsamples = 2\noutput = "named/out"\n[identity]\ncount = 1\n'
    st, headers, job = idle.submit(toml, ctype="application/toml")
    assert st == 202, job
    assert headers["Location"] == f"/v1/jobs/{job['id']}"
    assert job["state"] == "queued" and job["output"] == "named/out" and job["name"] == "toml-job"
    assert job["progress"] == {"samples_done": 0, "samples_total": 2, "samples_ok": 0, "samples_quarantined": 0,
                               "shards_done": 0, "shards_total": 1, "fraction": 0.0}
    # the same output while the first is queued: conflict naming the field
    assert_error(idle.submit({"job": {"output": "named/out/inner"}}), 409, field="job.output")
    st, _, got = idle.request("GET", f"/v1/jobs/{job['id']}")
    assert st == 200 and got["manifest"]["job"]["samples"] == 2
    ids = [job["id"]]
    for _ in range(2):
        st, _, j = idle.submit({"job": {"samples": 1}, "identity": {"count": 1}})
        assert st == 202
        ids.append(j["id"])
    # cursor pagination walks every job once, oldest first
    seen, cursor = [], None
    while True:
        st, _, page = idle.request("GET", "/v1/jobs?limit=1" + (f"&cursor={cursor}" if cursor else ""))
        assert st == 200 and len(page["items"]) <= 1
        seen += [j["id"] for j in page["items"]]
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen[-3:] == ids and len(seen) == len(set(seen))
    st, _, page = idle.request("GET", "/v1/jobs?limit=2&offset=1")
    assert [j["id"] for j in page["items"]] == seen[1:3]
    # cancel: queued jobs end at once; a second cancel conflicts
    st, _, c = idle.request("POST", f"/v1/jobs/{ids[0]}/cancel")
    assert st == 202 and c["state"] == "cancelled"
    assert_error(idle.request("POST", f"/v1/jobs/{ids[0]}/cancel"), 409, field="state")
    cancel_all(idle)


def test_queue_full_429_under_concurrent_submissions(idle):
    cancel_all(idle)

    def submit(k):
        return idle.submit({"job": {"samples": 1, "name": f"c{k}"}, "identity": {"count": 1}})

    with ThreadPoolExecutor(12) as pool:
        results = list(pool.map(submit, range(12)))
    accepted = [r for r in results if r[0] == 202]
    refused = [r for r in results if r[0] == 429]
    assert len(accepted) == 4 and len(refused) == 8, [r[0] for r in results]  # --max-queued 4, atomically
    assert len({r[2]["id"] for r in accepted}) == 4
    for r in refused:
        assert int(r[1]["Retry-After"]) > 0
        assert_error(r, 429, code="queue_full")
    cancel_all(idle)
    assert idle.submit({"job": {"samples": 1}, "identity": {"count": 1}})[0] == 202
    cancel_all(idle)


def test_concurrent_reads_and_writes(idle):
    cancel_all(idle)
    errors = []

    def worker(k):
        try:
            for _ in range(5):
                st, _, j = idle.submit({"job": {"samples": 1, "name": f"rw{k}"}, "identity": {"count": 1}})
                assert st in (202, 429), (st, j)
                if st == 202:
                    assert idle.request("GET", f"/v1/jobs/{j['id']}")[0] == 200
                    assert idle.request("POST", f"/v1/jobs/{j['id']}/cancel")[0] in (202, 409)
                assert idle.request("GET", "/v1/jobs?limit=5")[0] == 200
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    cancel_all(idle)
    assert "Traceback" not in idle.read_log()


def test_non_loopback_without_token_refuses_to_start(tmp_path):
    r = subprocess.run([sys.executable, "-m", "datagen", "serve", "--host", "0.0.0.0", "--port", "0",
                        "--data-root", str(tmp_path / "d")], cwd=REPO, capture_output=True, text=True,
                       timeout=60, env={k: v for k, v in os.environ.items() if k != "DATAGEN_TOKEN"})
    assert r.returncode == 2 and "non-loopback" in r.stderr


def test_non_loopback_requires_token_on_every_call(tmp_path):
    srv = Server(tmp_path / "data", "--host", "0.0.0.0", "--max-running", "0").start()
    srv.url = srv.url.replace("0.0.0.0", "127.0.0.1")
    try:
        assert_error(srv.request("GET", "/v1/jobs", token=None), 401, field="Authorization")
        assert_error(srv.request("GET", "/healthz", token=None), 401)
        assert srv.request("GET", "/v1/jobs")[0] == 200
        assert srv.request("GET", "/healthz")[0] == 200
    finally:
        assert srv.stop() == 0


def test_internal_error_is_json_500_without_traceback(tmp_path, caplog):
    """In-process server whose store fails: the client gets a JSON 500, the log the traceback."""
    from datagen.service.http import ServiceApp, ServiceConfig, ServiceHTTPServer
    from datagen.service.store import JobStore

    class NoRunner:
        stopping = False

        def notify(self):
            pass

    store = JobStore(tmp_path / "jobs.sqlite3")

    def boom(job_id):
        raise RuntimeError("secret internal detail")

    store.get = boom
    app = ServiceApp(ServiceConfig(data_root=tmp_path, token=TOKEN), store, NoRunner())
    httpd = ServiceHTTPServer(("127.0.0.1", 0), app)
    t = threading.Thread(target=httpd.serve_forever, daemon=True)
    t.start()
    try:
        srv = Server(tmp_path)
        srv.url = f"http://127.0.0.1:{httpd.server_address[1]}"
        with caplog.at_level("ERROR", logger="datagen.service"):
            err = assert_error(srv.request("GET", "/v1/jobs/abc"), 500, code="internal")
        assert "secret" not in err["message"] and "request id" in err["message"]
        assert "secret internal detail" in caplog.text
        assert srv.request("GET", "/v1/jobs")[0] == 200  # still serving
    finally:
        httpd.shutdown()
        httpd.server_close()
        store.close()


# --------------------------------------------------------------------------- fuzzing

def test_schemathesis_against_served_openapi(idle):
    """Bounded property-based run against /openapi.json: no 5xx, responses match the document."""
    exe = shutil.which("schemathesis", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("schemathesis is not installed")
    cancel_all(idle)
    r = subprocess.run([exe, "run", idle.url + "/openapi.json", "--max-examples", "20", "--no-color",
                        "--checks", "not_a_server_error,status_code_conformance,content_type_conformance,"
                                    "response_schema_conformance",
                        "-H", f"Authorization: Bearer {TOKEN}", "--max-time", "25", "--request-timeout", "10", "--seed", "1", "--workers", "2"],
                       capture_output=True, text=True, timeout=150, cwd=idle.data_root.parent)
    cancel_all(idle)
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    assert "Traceback" not in idle.read_log()


def test_hypothesis_fuzz_bodies_and_paths(idle):
    """Our own bounded fuzzer: arbitrary JSON bodies and paths never give a 5xx."""
    from hypothesis import HealthCheck, given, settings, strategies as st

    cancel_all(idle)
    scalars = st.none() | st.booleans() | st.integers(-10**20, 10**20) | st.floats() | st.text(max_size=20)
    values = st.recursive(scalars, lambda c: st.lists(c, max_size=3) | st.dictionaries(st.text(max_size=8), c,
                                                                                        max_size=3), max_leaves=10)
    sections = st.sampled_from(["job", "camera", "render", "face_model", "lights", "identity", "x"])
    keys = st.sampled_from(["samples", "output", "path", "resolution", "passes", "hdr_dir", "seed", "zz"])
    bodies = st.dictionaries(sections, st.dictionaries(keys, values, max_size=3) | values, max_size=3)

    @settings(max_examples=60, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
    @given(body=bodies, path=st.text(max_size=30))
    def check(body, path):
        st_, _, resp = idle.submit(body)
        assert st_ < 500, resp
        if st_ == 202:
            idle.request("POST", f"/v1/jobs/{resp['id']}/cancel")
        from urllib.parse import quote

        for p in (f"/v1/jobs/{quote(path, safe='')}", f"/v1/jobs/x/files/{quote(path)}",
                  f"/v1/jobs?cursor={quote(path)}"):
            assert idle.request("GET", p)[0] < 500

    check()
    cancel_all(idle)
    assert "Traceback" not in idle.read_log()


# --------------------------------------------------------------------------- rendering

@pytest.mark.slow
def test_tiny_job_end_to_end(tmp_path):
    srv = Server(tmp_path / "data").start()
    try:
        st, _, job = srv.submit(TINY)
        assert st == 202, job
        done = srv.wait(job["id"])
        assert done["state"] == "succeeded", done
        p = done["progress"]
        assert p["samples_done"] == p["samples_total"] == 2 and p["shards_done"] == p["shards_total"] == 2
        assert done["rate"]["samples_per_s"] > 0 and done["errors"] == []
        st, _, page = srv.request("GET", f"/v1/jobs/{job['id']}/samples?limit=1")
        assert st == 200 and [s["index"] for s in page["items"]] == [0] and page["next_cursor"] == "1"
        st, _, page2 = srv.request("GET", f"/v1/jobs/{job['id']}/samples?limit=5&cursor=1")
        assert [s["index"] for s in page2["items"]] == [1] and page2["next_cursor"] is None
        import hashlib

        f = page["items"][0]["files"]["exr"]
        st, headers, raw = srv.request("GET", f["url"])
        assert st == 200 and len(raw) == f["bytes"] and hashlib.sha256(raw).hexdigest() == f["sha256"]
        st, _, ds = srv.request("GET", f"/v1/jobs/{job['id']}/files/dataset.json")
        assert st == 200 and ds["manifest"]["job"]["samples"] == 2
        # confinement: no '..', no symlink out, no directories, no staging
        base = f"/v1/jobs/{job['id']}/files/"
        assert_error(srv.request("GET", base + "../../.datagen-service/jobs.sqlite3"), 400, field="path")
        assert_error(srv.request("GET", base + "%2e%2e/%2e%2e/x"), 400, field="path")
        (tmp_path / "data" / done["output"] / "escape").symlink_to("/etc/hostname")
        assert_error(srv.request("GET", base + "escape"), 404)
        assert_error(srv.request("GET", base + "shards"), 404)
        assert_error(srv.request("GET", base + "nothing.exr"), 404)
        # cancel after the end conflicts
        assert_error(srv.request("POST", f"/v1/jobs/{job['id']}/cancel"), 409)
        # cancel a running job: it stops between shards and ends cancelled
        st, _, job2 = srv.submit({**TINY, "job": {"seed": 8, "samples": 3, "shard_size": 1}})
        assert st == 202
        srv.wait(job2["id"], states=("running", "succeeded", "failed", "cancelled"))
        st, _, c = srv.request("POST", f"/v1/jobs/{job2['id']}/cancel")
        assert st == 202 and c["cancel_requested"] is True, c
        end = srv.wait(job2["id"])
        assert end["state"] == "cancelled" and end["progress"]["shards_done"] < 3, end
    finally:
        assert srv.stop() == 0


@pytest.mark.slow
def test_sigkill_restart_sigterm_resume(tmp_path):
    """SIGKILL mid-job, restart: resumes from its committed shards. SIGTERM: 503 for new jobs,
    the shard in flight finishes, the job goes back to queued; the next server finishes it."""
    from datagen.validate import validate_dataset

    data = tmp_path / "data"
    manifest = {**TINY, "job": {"seed": 11, "samples": 4, "shard_size": 1}}
    srv = Server(data).start()
    st, _, job = srv.submit(manifest)
    assert st == 202, job
    jid = job["id"]
    srv.wait(jid, pred=lambda j: j["progress"]["shards_done"] >= 1 or j["state"] != "running" and
             j["state"] != "queued")
    srv.proc.kill()  # SIGKILL
    srv.proc.wait()
    shards = data / job["output"] / "shards"
    kept = sorted(p.name for p in shards.iterdir() if p.name.isdigit())
    assert 1 <= len(kept) < 4, kept

    srv = Server(data).start()
    st, _, j = srv.request("GET", f"/v1/jobs/{jid}")
    assert j["state"] in ("queued", "running"), j
    j = srv.wait(jid, pred=lambda j: j["progress"]["shards_done"] > len(kept) or j["state"] == "succeeded")
    before = j["progress"]["shards_done"]
    if j["state"] != "succeeded":
        srv.proc.send_signal(signal.SIGTERM)
        try:
            st, headers, body = srv.submit(TINY)
            assert_error((st, headers, body), 503, code="shutting_down")
            assert int(headers["Retry-After"]) > 0
        except urllib.error.URLError:
            pass  # already gone: the shard in flight ended right away
        rc = srv.proc.wait(120)
        assert rc == 0, f"server exit status {rc}; its log ends: {srv.read_log()[-4000:]}"
        import sqlite3

        db = sqlite3.connect(data / ".datagen-service" / "jobs.sqlite3")
        (state,) = db.execute("SELECT state FROM jobs WHERE id=?", (jid,)).fetchone()
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        db.close()
        assert state in ("queued", "succeeded")
        srv = Server(data).start()
    try:
        done = srv.wait(jid)
        assert done["state"] == "succeeded", done
        assert done["progress"]["samples_done"] == 4 and done["progress"]["shards_done"] == 4 >= before
        assert done["attempts"] >= 2
        st, _, page = srv.request("GET", f"/v1/jobs/{jid}/samples?limit=100")
        assert sorted(s["index"] for s in page["items"]) == [0, 1, 2, 3]
        assert not [p for p in shards.iterdir() if not p.name.isdigit()]  # no staging left
        report = validate_dataset(data / done["output"], deep=True)
        assert report.ok, report.summary()
        assert len(report.samples) == 4
    finally:
        assert srv.stop() == 0
    assert "Traceback" not in srv.read_log()


def test_runner_threads_block_shutdown_signals_and_park_on_shutdown(tmp_path):
    """Signals go to the main thread only: runner threads (and the native threads a render
    starts from them, which inherit the mask) block SIGTERM/SIGINT. Shutdown parks them instead
    of letting them exit, so no native per-thread teardown runs while the server goes down."""
    from datagen.service.runner import Runner
    from datagen.service.store import JobStore

    def blocked_mask(native_id: int) -> int:
        for line in Path(f"/proc/self/task/{native_id}/status").read_text().splitlines():
            if line.startswith("SigBlk:"):
                return int(line.split()[1], 16)
        raise AssertionError("no SigBlk line")

    store = JobStore(tmp_path / "jobs.sqlite3")
    runner = Runner(store, tmp_path, max_running=2, render=False)
    runner.start()
    try:
        deadline = time.monotonic() + 10
        while any(t.native_id is None for t in runner._threads) and time.monotonic() < deadline:
            time.sleep(0.01)
        for t in runner._threads:
            mask = blocked_mask(t.native_id)
            assert mask & (1 << (signal.SIGTERM - 1)), hex(mask)
            assert mask & (1 << (signal.SIGINT - 1)), hex(mask)
        # The main thread (this one) still receives them.
        assert not blocked_mask(threading.main_thread().native_id) & (1 << (signal.SIGTERM - 1))
        assert runner.shutdown(10.0) is True
        assert all(t.is_alive() for t in runner._threads)  # parked, not exited
        assert runner.health()["ok"]
    finally:
        store.close()
