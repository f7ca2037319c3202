"""Issue #14 reproductions, replayed against the real server (a subprocess on loopback), the real
CLI (a subprocess) and real files: no input wedges the service, escapes as a traceback, or is
written as "ok" with NaN in it.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_service import REPO, TOKEN, Server, assert_error

# Pure-Python sampler: the CLI never needs Mitsuba to refuse these manifests.
BASE = {"job": {"samples": 1, "shard_size": 1}, "identity": {"count": 1}, "camera": {"resolution": [64, 64]},
        "render": {"spp": 2, "sampler": "independent"}, "appearance": {"texture_resolution": 128}}


def _toml(d: dict) -> str:
    lines = []

    def emit(prefix, sec):
        scalars = {k: v for k, v in sec.items() if not isinstance(v, dict)}
        if prefix:
            lines.append(f"[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {json.dumps(v)}")
        for k, v in sec.items():
            if isinstance(v, dict):
                emit(f"{prefix}.{k}" if prefix else k, v)

    emit("", d)
    return "\n".join(lines) + "\n"


def _merge(a: dict, b: dict) -> dict:
    out = json.loads(json.dumps(a))
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def run_cli(*args, cwd=None, timeout=120):
    return subprocess.run([sys.executable, "-m", "datagen", *map(str, args)], cwd=cwd or REPO,
                          capture_output=True, text=True, timeout=timeout)


# --------------------------------------------------------------------------- service (item 1)

@pytest.fixture(scope="module")
def wedge(tmp_path_factory):
    """A server whose database already holds the job that wedged the old runner (output of 5000
    characters, accepted before the output rule): it is re-queued at start-up with --max-running 1."""
    from datagen.service.store import JobStore

    root = tmp_path_factory.mktemp("wedge") / "data"
    srv = Server(root, "--max-running", "1", "--request-timeout", "3").start()
    assert srv.stop() == 0
    store = JobStore(root / ".datagen-service" / "jobs.sqlite3")
    manifest = _merge(BASE, {"job": {"output": "o" * 5000, "samples": 2}})
    store.create(job_id="wedge0", name="wedge", manifest=manifest, output="o" * 5000, samples_total=2,
                 shards_total=2)
    store.update("wedge0", state="running")  # as the killed server left it: re-queued at start-up
    store.close()
    srv.start()
    yield srv
    assert srv.stop() == 0
    assert "Traceback" not in srv.read_log()


def test_long_output_is_refused_at_submission(wedge):
    err = assert_error(wedge.submit({"job": {"output": "o" * 5000, "samples": 2}}), 400, field="job.output")
    assert "at most 4096" in err["message"], err
    err = assert_error(wedge.submit({"job": {"output": "o" * 300, "samples": 2}}), 400, field="job.output",
                       code="invalid_path")
    assert "at most 255" in err["message"], err


def test_wedging_job_fails_and_the_queue_moves_on(wedge):
    job = wedge.wait("wedge0", timeout=60)
    assert job["state"] == "failed", job
    assert job["errors"] and "job.output" in job["errors"][-1]["message"], job["errors"]
    # The next job is claimed by the same (single) runner thread and ends too, instead of staying
    # queued forever: its output is a plain file, which the pre-flight refuses before rendering.
    (wedge.data_root / "next").write_text("a file, not a directory")
    st, _, j2 = wedge.submit(_merge(BASE, {"job": {"output": "next"}}))
    assert st == 202, j2
    j2 = wedge.wait(j2["id"], timeout=60)
    assert j2["state"] == "failed" and "not a directory" in j2["errors"][-1]["message"], j2
    st, _, h = wedge.request("GET", "/healthz", token=None)
    assert st == 200 and h["status"] == "ok", h
    assert h["runner"]["alive"] == h["runner"]["threads"] == 1 and h["runner"]["stuck_jobs"] == 0, h
    st, _, page = wedge.request("GET", "/v1/jobs/wedge0/samples")
    assert st == 200 and page["items"] == [], page


def test_stuck_running_job_is_reported_and_cancel_ends_it(tmp_path):
    """A job marked running that no runner thread holds (what a dead thread leaves): /healthz
    says degraded, and cancel ends it at once instead of answering 202 and leaving it running."""
    from datagen.service.store import JobStore

    srv = Server(tmp_path / "data", "--max-running", "0").start()
    try:
        st, _, job = srv.submit(BASE)
        assert st == 202
        store = JobStore(srv.data_root / ".datagen-service" / "jobs.sqlite3")
        store.update(job["id"], state="running")
        store.close()
        st, _, h = srv.request("GET", "/healthz", token=None)
        assert st == 503 and h["status"] == "degraded" and h["runner"]["stuck_jobs"] == 1, h
        st, _, after = srv.request("POST", f"/v1/jobs/{job['id']}/cancel")
        assert st == 202 and after["state"] == "cancelled", after
        st, _, h = srv.request("GET", "/healthz", token=None)
        assert st == 200 and h["status"] == "ok", h
    finally:
        assert srv.stop() == 0
    assert "Traceback" not in srv.read_log()


# --------------------------------------------------------------------------- service (item 2)

def test_huge_integers_and_surrogates_are_400(wedge):
    big = "1" * 5001
    assert_error(wedge.submit('{"job": {"seed": %s}}' % big, ctype="application/json"), 400, field="<document>")
    assert_error(wedge.submit("[job]\nseed = %s\n" % big, ctype="application/toml"), 400, field="<document>")
    err = assert_error(wedge.submit('{"job": {"name": "\\ud800"}}', ctype="application/json"), 400,
                       field="job.name")
    assert "surrogate" in err["allowed"]
    assert_error(wedge.submit('{"job": {"seed": 1}, "x": ' + "[" * 5000 + "]" * 5000 + "}",
                              ctype="application/json"), 400, field="<document>")
    assert wedge.request("GET", "/v1/jobs")[0] == 200


def _raw(srv: Server, data: bytes, *, trickle: float = 0.0, read_timeout: float = 20.0) -> tuple[bytes, float]:
    host, port = srv.url.split("//")[1].rsplit(":", 1)
    t0 = time.monotonic()
    s = socket.create_connection((host, int(port)))
    s.settimeout(read_timeout)
    try:
        if trickle:
            for b in data:
                try:
                    s.sendall(bytes([b]))
                except OSError:
                    break
                time.sleep(trickle)
                if time.monotonic() - t0 > read_timeout:
                    break
        else:
            s.sendall(data)
        out = b""
        while True:
            try:
                chunk = s.recv(65536)
            except (ConnectionResetError, TimeoutError):
                break
            if not chunk:
                break
            out += chunk
    finally:
        s.close()
    return out, time.monotonic() - t0


def test_short_body_is_408_within_the_request_deadline(wedge):
    req = (b"POST /v1/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer " + TOKEN.encode() +
           b"\r\nContent-Type: application/json\r\nContent-Length: 1000\r\n\r\n0123456789")
    out, dt = _raw(wedge, req)
    assert out.startswith(b"HTTP/1.1 408"), out[:200]
    assert b"request_timeout" in out and dt < 10, (dt, out[:300])


def test_trickled_headers_hit_the_deadline(wedge):
    """One header byte every 0.5 s: the per-read timeout never fires, the per-request deadline
    (3 s on this server) does; the client gets a 408, not service after 80 s."""
    req = b"GET /v1/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 40 + b"\r\n\r\n"
    out, dt = _raw(wedge, req, trickle=0.5, read_timeout=15)
    assert out.startswith(b"HTTP/1.1 408"), out[:200]
    assert dt < 8, dt
    assert wedge.request("GET", "/healthz", token=None)[0] == 200


# --------------------------------------------------------------------------- CLI (item 3, 4, 7)

def _cli_refuses(tmp_path, manifest_text: str | bytes, field: str, *, suffix=".toml", out=None):
    mf = tmp_path / f"m{suffix}"
    mf.write_bytes(manifest_text if isinstance(manifest_text, bytes) else manifest_text.encode())
    out = out if out is not None else tmp_path / "out"
    r = run_cli("run", mf, "--out", out, "--no-progress")
    assert r.returncode == 2, (r.returncode, r.stderr[-3000:])
    assert "Traceback" not in r.stderr and "Traceback" not in r.stdout, r.stderr[-3000:]
    assert field in r.stderr and "allowed:" in r.stderr, r.stderr
    assert Path(out).name not in os.listdir(Path(out).parent), sorted(Path(out).rglob("*"))
    return r.stderr


def test_cli_not_utf8(tmp_path):
    _cli_refuses(tmp_path, b"\xff\xfe[job]\nsamples = 1\n", "<file>")


def test_cli_deep_nesting(tmp_path):
    _cli_refuses(tmp_path, "x = " + "[" * 1000 + "]" * 1000 + "\n", "<document>")
    _cli_refuses(tmp_path, '{"x": ' + "[" * 1000 + "]" * 1000 + "}", "<document>", suffix=".json")


def test_cli_huge_integer(tmp_path):
    _cli_refuses(tmp_path, "[job]\nseed = " + "9" * 4301 + "\n", "<document>")


def test_cli_long_out_name(tmp_path):
    _cli_refuses(tmp_path, _toml(BASE), "--out", out=tmp_path / ("o" * 300))


def test_cli_bad_weights_refused_before_any_file(tmp_path):
    err = _cli_refuses(tmp_path, _toml(_merge(BASE, {"projection": {"enabled": True, "vgg16": "/etc/passwd"}})),
                       "projection.vgg16")
    assert "'/etc/passwd'" in err
    _cli_refuses(tmp_path, _toml(_merge(BASE, {"projection": {"face_parser": "/etc/passwd"}})),
                 "projection.face_parser")
    _cli_refuses(tmp_path, _toml(_merge(BASE, {"projection": {"enabled": True, "generator": "/etc/passwd"}})),
                 "projection.generator")


def test_cli_bad_hdr_map_refused_before_any_file(tmp_path):
    hdr = tmp_path / "maps"
    hdr.mkdir()
    (hdr / "broken.exr").write_bytes(b"\x76\x2f\x31\x01" + b"\x00" * 64)  # EXR magic, no header
    _cli_refuses(tmp_path, _toml(_merge(BASE, {"lights": {"environment": {"sources": ["hdr"],
                                                                           "hdr_dir": str(hdr)}}})),
                 "lights.environment.hdr_dir")


def test_cli_face_model_is_a_directory(tmp_path):
    err = _cli_refuses(tmp_path, _toml(_merge(BASE, {"face_model": {"path": "/etc"}})), "face_model.path")
    assert "directory" in err and "does not exist" not in err


def test_cli_unbounded_pose_is_refused(tmp_path):
    _cli_refuses(tmp_path, _toml(_merge(BASE, {"head_pose": {"yaw_deg": [1e10, 1e10]}})), "head_pose.yaw_deg[0]")
    _cli_refuses(tmp_path, _toml(_merge(BASE, {"head_pose": {"translation_cm": [1e30, 1e30]}})),
                 "head_pose.translation_cm[0]")
    _cli_refuses(tmp_path, _toml(_merge(BASE, {"appearance": {"ranges": {"melanin": [5.0, 9.0]}}})),
                 "appearance.ranges.melanin[0]")


def test_cli_engulfing_area_lights_are_refused(tmp_path):
    _cli_refuses(tmp_path, _toml(_merge(BASE, {"lights": {"area": {"count": [8, 8], "size_cm": [10000, 10000],
                                                                   "distance_cm": [1, 1]}}})),
                 "lights.area.distance_cm")


def test_cli_disk_estimate_refuses_what_cannot_fit(tmp_path):
    err = _cli_refuses(tmp_path, _toml(_merge(BASE, {"job": {"samples": 10**9, "shard_size": 1000},
                                                     "camera": {"resolution": [4096, 4096]}})), "job.samples")
    assert "GB" in err and "free" in err


# --------------------------------------------------------------------------- --no-render mode

def test_no_render_mode_schedules_and_records_without_rendering(tmp_path):
    srv = Server(tmp_path / "data", "--max-running", "1", "--no-render").start()
    try:
        st, _, h = srv.request("GET", "/healthz", token=None)
        assert st == 200 and h["runner"]["render"] is False, h
        ids = []
        for k in range(3):
            st, _, job = srv.submit(_merge(BASE, {"job": {"output": f"nr{k}", "samples": 4}}))
            assert st == 202, job
            ids.append(job["id"])
        for job_id in ids:
            job = srv.wait(job_id, timeout=60)
            assert job["state"] == "succeeded" and job["attempts"] == 1, job
        assert not any((srv.data_root / f"nr{k}").exists() for k in range(3))
        assert srv.request("GET", f"/v1/jobs/{ids[0]}/samples")[2]["items"] == []
    finally:
        assert srv.stop() == 0
    assert "Traceback" not in srv.read_log()


def test_schemathesis_all_phases_against_no_render_server(tmp_path):
    """A bounded run of what scripts/fuzz_service.sh runs at scale (README figures): every phase,
    every check but positive_data_acceptance (cross-field manifest rules JSON Schema cannot state,
    listed in the Manifest schema's description), against real routes with real scheduling."""
    import shutil

    exe = shutil.which("schemathesis", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("schemathesis is not installed")
    allowed = tmp_path / "allowed"
    allowed.mkdir()
    srv = Server(tmp_path / "data", "--max-running", "1", "--no-render", "--max-queued", "100000",
                 "--max-samples", "50", "--checkpoint-dir", str(allowed)).start()
    try:
        r = subprocess.run([exe, "run", srv.url + "/openapi.json", "--max-examples", "15", "--no-color",
                            "--checks", "all", "--exclude-checks", "positive_data_acceptance",
                            "--phases", "examples,coverage,fuzzing,stateful", "-H", f"Authorization: Bearer {TOKEN}",
                            # One worker: two threads hit a CPython 3.11 race in ast.parse inside
                            # hypothesis' strategy repr ("AST constructor recursion depth mismatch").
                            "--request-timeout", "10", "--seed", "14", "--workers", "1"],
                           capture_output=True, text=True, timeout=300, cwd=tmp_path)
    finally:
        assert srv.stop() == 0
    assert r.returncode == 0, r.stdout[-6000:] + r.stderr[-2000:]
    assert "Traceback" not in srv.read_log()


def test_cli_malicious_pickle_names_the_field_and_the_file(tmp_path):
    """A generator pickle whose reduce calls os.system: refused by the restricted unpickler
    before anything runs or is written, and the message says which field and which file."""
    import os as _os
    import pickle

    class Evil:
        def __reduce__(self):
            return (_os.system, ("touch " + str(tmp_path / "pwned"),))

    pkl = tmp_path / "evil.pkl"
    pkl.write_bytes(pickle.dumps({"G_ema": Evil()}))
    err = _cli_refuses(tmp_path, _toml(_merge(BASE, {"projection": {"enabled": True, "generator": str(pkl)}})),
                       "projection.generator")
    assert "evil.pkl" in err and "refused global" in err, err
    assert not (tmp_path / "pwned").exists()
