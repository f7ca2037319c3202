"""The OpenAPI 3.0 document served at /openapi.json (built from the manifest dataclasses)."""

from __future__ import annotations

import dataclasses

from .. import __version__


def _field_schema(f, default) -> dict:
    meta = f.metadata
    kind = meta.get("kind")
    if kind in ("range", "range_or_empty", "int_range"):
        item = {"type": "integer" if kind == "int_range" else "number"}
        if "min" in meta:
            item["minimum"] = meta["min"]
        if "max" in meta:
            item["maximum"] = meta["max"]
        s = {"type": "array", "items": item, "maxItems": 2,
             "minItems": 0 if kind == "range_or_empty" else 2, "description": "[lo, hi] with lo <= hi"}
        return s
    if kind == "resolution":
        return {"type": "array", "items": {"type": "integer", "minimum": 16, "maximum": 8192},
                "minItems": 2, "maxItems": 2, "description": "[width, height]"}
    from ..manifest import NAME_LIST_KINDS, NON_EMPTY_NAME_LISTS, allowed_names

    if kind in NAME_LIST_KINDS:
        allowed = allowed_names(kind)
        s = {"type": "array", "items": {"type": "string", "enum": list(allowed)}, "uniqueItems": True}
        if kind in NON_EMPTY_NAME_LISTS:
            s["minItems"] = 1
        return s
    from ..manifest import PROBABILITY_KINDS

    if kind in PROBABILITY_KINDS:
        prob = {"type": "number", "minimum": 0, "maximum": 1}
        return {"type": "object", "properties": {n: prob for n in allowed_names(kind)}, "additionalProperties": False,
                "minProperties": 1, "description": "name = probability, summing to 1"}
    if kind == "shape_ranges":
        return {"type": "object", "additionalProperties": {"type": "array", "minItems": 2, "maxItems": 2,
                                                           "items": {"type": "number", "minimum": 0.0,
                                                                     "maximum": 1.0}},
                "description": "ICT expression name = [lo, hi] within [0, 1], lo <= hi"}
    if kind == "float_ranges":
        from ..manifest import APPEARANCE_BOUNDS

        return {"type": "object", "additionalProperties": False, "description": "name = [lo, hi], lo <= hi",
                "properties": {k: {"type": "array", "minItems": 2, "maxItems": 2,
                                   "items": {"type": "number", "minimum": lo, "maximum": hi}}
                               for k, (lo, hi) in APPEARANCE_BOUNDS.items()}}
    if kind == "splits":
        return {"type": "object", "additionalProperties": {"type": "number", "exclusiveMinimum": True,
                                                           "minimum": 0.0, "maximum": 1.0},
                "description": "split name (letters, digits, _) = fraction in (0, 1]; the fractions sum to 1"}
    if kind == "vertex_ranges":
        return {"type": "array", "minItems": 1,
                "items": {"type": "array", "items": {"type": "integer", "minimum": 0, "maximum": 26718},
                          "minItems": 2, "maxItems": 2}}
    if isinstance(default, bool):
        return {"type": "boolean", "default": default}
    if isinstance(default, (int, float)):
        s = {"type": "integer" if isinstance(default, int) else "number", "default": default}
        if "min" in meta:
            s["minimum"] = meta["min"]
        if "max" in meta:
            s["maximum"] = meta["max"]
        if "choices" in meta:
            s["enum"] = list(meta["choices"])
        return s
    if isinstance(default, str):
        from ..manifest import MAX_STRING

        s = {"type": "string", "default": default, "maxLength": MAX_STRING}
        if "choices" in meta:
            s["enum"] = list(meta["choices"])
        return s
    return {}


def manifest_schema(cls=None) -> dict:
    """JSON schema of a manifest section (unknown keys rejected, as parse_manifest does)."""
    from ..manifest import Manifest

    cls = cls or Manifest
    props = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        if dataclasses.is_dataclass(default):
            props[f.name] = manifest_schema(type(default))
        else:
            props[f.name] = _field_schema(f, default)
    if cls is Manifest:
        props["job"]["properties"]["output"]["pattern"] = "^[^\\\\\\x00]*$"
        return {"type": "object", "properties": props, "additionalProperties": False,
                "description": CROSS_FIELD_RULES}
    return {"type": "object", "properties": props, "additionalProperties": False}


# What JSON Schema cannot say (answered 400 with the field path when broken).
CROSS_FIELD_RULES = (
    "Beyond the per-field bounds: identity.count <= job.samples (and <= the number of sequences); "
    "identity.splits has at most identity.count entries summing to 1; render.spp must be a count the "
    "render.sampler takes as given (stratified/multijitter/orthogonal/ldsampler round some counts; "
    "'independent' takes any); lights.area.distance_cm[0] >= 20 when lights.area.count allows a light; "
    "lights.environment.hdr_dir names a folder of .exr/.hdr maps when 'hdr' is in sources; render.passes "
    "holds 'beauty' for denoise and 'beauty' + 'skin_mask' for projection; render.parts includes 'face'; "
    "with sequence.frames > 1, job.samples and job.shard_size are multiples of it; every [lo, hi] has "
    "lo <= hi; job.output is a relative path (no '..', components <= 255 bytes) not overlapping an active "
    "job's; every path field names a file inside the server's allowed directories; the job fits the "
    "server's free disk space (checked before rendering); hair.pattern_probabilities and "
    "hair.colour_probabilities each sum to 1; every hair.styles entry reaches a length inside "
    "hair.length_cm.")


def _err(desc: str) -> dict:
    return {"description": desc, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}}


def _common_errors(*codes) -> dict:
    names = {"400": "bad request (names the field)", "401": "missing or wrong bearer token",
             "404": "no such job or file", "405": "method not allowed", "409": "conflict with the job's state",
             "411": "Content-Length required", "413": "request body too large",
             "415": "unsupported Content-Type", "421": "Host header not accepted",
             "429": "queue full (Retry-After)", "500": "internal error (details in the server log)",
             "503": "server is shutting down"}
    out = {c: _err(names[c]) for c in codes}
    out.setdefault("401", _err(names["401"]))
    out.setdefault("421", _err(names["421"]))
    out.setdefault("500", _err(names["500"]))
    return out


def build_openapi(max_body: int, max_samples: int) -> dict:
    job_id = {"name": "id", "in": "path", "required": True, "schema": {"type": "string"}}
    paging = [
        {"name": "limit", "in": "query", "schema": {"type": "integer", "minimum": 1, "maximum": 100, "default": 20}},
        {"name": "cursor", "in": "query", "schema": {"type": "string", "pattern": "^[0-9]{1,13}$"},
         "description": "next_cursor of the previous page; with offset, offset rows after it are skipped"},
        {"name": "offset", "in": "query", "schema": {"type": "integer", "minimum": 0, "maximum": 10**12}},
    ]
    nullable_num = {"type": "number", "nullable": True}
    job_schema = {
        "type": "object",
        "required": ["id", "name", "state", "output", "progress", "rate", "errors", "created_at"],
        "properties": {
            "id": {"type": "string"},
            "name": {"type": "string"},
            "state": {"type": "string", "enum": ["queued", "running", "succeeded", "failed", "cancelled"]},
            "output": {"type": "string", "description": "the job's directory, relative to the data root"},
            "created_at": {"type": "number"}, "started_at": nullable_num, "finished_at": nullable_num,
            "cancel_requested": {"type": "boolean"},
            "attempts": {"type": "integer"},
            "progress": {"type": "object", "properties": {
                "samples_done": {"type": "integer"}, "samples_total": {"type": "integer"},
                "samples_ok": {"type": "integer"}, "samples_quarantined": {"type": "integer"},
                "shards_done": {"type": "integer"}, "shards_total": {"type": "integer"},
                "fraction": {"type": "number"}}},
            "rate": {"type": "object", "properties": {"samples_per_s": nullable_num}},
            "errors": {"type": "array", "items": {"type": "object"}},
            "links": {"type": "object", "additionalProperties": {"type": "string"}},
            "manifest": {"type": "object", "description": "the manifest as run (GET /v1/jobs/{id} only)"},
        },
    }
    error_schema = {
        "type": "object", "required": ["error"],
        "properties": {"error": {"type": "object", "required": ["code", "message", "field"], "properties": {
            "code": {"type": "string"}, "message": {"type": "string"},
            "field": {"type": "string", "nullable": True},
            "value": {"type": "string", "description": "repr of the offending value (truncated)"},
            "allowed": {"type": "string"}}}},
    }
    sample_schema = {"type": "object", "properties": {
        "index": {"type": "integer"}, "shard": {"type": "integer"}, "status": {"type": "string"},
        "reason": {"type": "string"}, "identity_assets": {"type": "string"},
        "files": {"type": "object", "additionalProperties": {"type": "object", "properties": {
            "path": {"type": "string"}, "bytes": {"type": "integer"}, "sha256": {"type": "string"},
            "url": {"type": "string"}}}}}}

    def page_of(ref):
        return {"type": "object", "required": ["items", "next_cursor"], "properties": {
            "items": {"type": "array", "items": {"$ref": ref}},
            "next_cursor": {"type": "string", "nullable": True}, "total": {"type": "integer"}}}

    def ok(desc, schema, headers=None):
        r = {"description": desc, "content": {"application/json": {"schema": schema}}}
        if headers:
            r["headers"] = headers
        return r

    health_schema = {"type": "object", "required": ["status", "version", "jobs", "accepting", "runner"],
                     "properties": {
                         "status": {"type": "string", "enum": ["ok", "degraded", "stopping"]},
                         "version": {"type": "string"}, "accepting": {"type": "boolean"},
                         "jobs": {"type": "object", "properties": {"queued": {"type": "integer"},
                                                                   "running": {"type": "integer"}}},
                         "runner": {"type": "object", "properties": {
                             "ok": {"type": "boolean"}, "threads": {"type": "integer"},
                             "alive": {"type": "integer"}, "restarts": {"type": "integer"},
                             "render": {"type": "boolean"}, "stuck_jobs": {"type": "integer"},
                             "active": {"type": "object", "additionalProperties": {"type": "number"},
                                        "description": "job id -> seconds on its current run"}}}}}
    job_ref = {"$ref": "#/components/schemas/Job"}
    return {
        "openapi": "3.0.3",
        "info": {"title": "datagen job service", "version": __version__,
                 "description": "Submit synthetic face dataset jobs (the CLI's manifest schema, JSON or TOML), "
                                "follow their progress, list and download their samples. Mutating calls need "
                                "`Authorization: Bearer <token>` (every call when bound to a non-loopback "
                                f"address). Bodies over {max_body} bytes are refused (413); jobs over "
                                f"{max_samples} samples are refused (400)."},
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
            "schemas": {"Job": job_schema, "Error": error_schema, "Sample": sample_schema,
                        "Manifest": manifest_schema(),
                        "JobPage": page_of("#/components/schemas/Job"),
                        "SamplePage": page_of("#/components/schemas/Sample")},
        },
        "paths": {
            "/healthz": {"get": {"operationId": "healthz", "summary": "liveness and queue figures",
                                 "responses": {"200": ok("serving; every runner thread alive", health_schema),
                                               "503": ok("stopping, or degraded (a runner thread died or "
                                                         "a job is stuck)", health_schema),
                                               **_common_errors()}}},
            "/openapi.json": {"get": {"operationId": "openapi", "summary": "this document",
                                      "responses": {"200": ok("OpenAPI 3.0 document", {"type": "object"}),
                                                    **_common_errors()}}},
            "/v1/jobs": {
                "post": {
                    "operationId": "createJob", "summary": "submit a job manifest",
                    "security": [{"bearer": []}],
                    "requestBody": {"required": True, "content": {
                        "application/json": {"schema": {"$ref": "#/components/schemas/Manifest"}},
                        "application/toml": {"schema": {"type": "string"}}}},
                    "responses": {
                        "202": ok("queued", job_ref, {"Location": {"schema": {"type": "string"}}}),
                        **_common_errors("400", "401", "409", "411", "413", "415", "429", "503")},
                },
                "get": {"operationId": "listJobs", "summary": "jobs, oldest first",
                        "parameters": paging + [{"name": "state", "in": "query", "schema": {
                            "type": "string", "enum": ["queued", "running", "succeeded", "failed", "cancelled"]}}],
                        "responses": {"200": ok("a page of jobs", {"$ref": "#/components/schemas/JobPage"}),
                                      **_common_errors("400")}},
            },
            "/v1/jobs/{id}": {"get": {
                "operationId": "getJob", "parameters": [job_id],
                "responses": {"200": ok("the job", job_ref), **_common_errors("404")}}},
            "/v1/jobs/{id}/cancel": {"post": {
                "operationId": "cancelJob", "parameters": [job_id], "security": [{"bearer": []}],
                "summary": "cancel: queued jobs at once, running ones after the shard in flight",
                "responses": {"202": ok("cancelled or cancelling", job_ref),
                              **_common_errors("401", "404", "409", "413")}}},
            "/v1/jobs/{id}/samples": {"get": {
                "operationId": "listSamples", "parameters": [job_id] + paging[:2],
                "summary": "samples of the committed shards (cursor = next sample index)",
                "responses": {"200": ok("a page of samples", {"$ref": "#/components/schemas/SamplePage"}),
                              **_common_errors("400", "404")}}},
            "/v1/jobs/{id}/files/{path}": {"get": {
                "operationId": "getFile",
                "parameters": [job_id, {"name": "path", "in": "path", "required": True,
                                        "schema": {"type": "string"},
                                        "description": "path relative to the job's directory"}],
                "responses": {"200": {"description": "the file",
                                      "content": {"*/*": {"schema": {"type": "string", "format": "binary"}}}},
                              **_common_errors("400", "404")}}},
        },
    }
