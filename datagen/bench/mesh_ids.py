"""`datagen bench mesh-ids`: what the `mesh_triangle_id` layer adds to writing and validating a sample.

One Worker renders sample `--index` of the manifest (default the quickstart, neural completion
off) once, optionally with the camera pulled back (`--distance-cm`, so the shoulders, garment and
glasses fill more of the frame). Then, on those passes, alternately `--reps` times each:
the EXR written without the layer (barycentric 0 on the body, as before) and with it; the
sample's USD written by the writer stage; and the validator's mesh_triangle_id check
(`validate._check_mesh_triangles`: the USD's indexed meshes read, every such pixel rebuilt and
projected through the USD camera). The cast itself is shared with the other passes (the hit
face index is read from the same intersection), so it is not timed apart.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import statistics
import tempfile
from pathlib import Path

import numpy as np

from .common import median_seconds
from .spine import DEFAULT_MANIFEST


def add_parser(sub) -> None:
    p = sub.add_parser("mesh-ids", help="added write and validate cost of the mesh_triangle_id layer")
    p.add_argument("--manifest", default=str(DEFAULT_MANIFEST))
    p.add_argument("--index", type=int, default=0, help="the sample to render")
    p.add_argument("--distance-cm", type=float, default=None, help="camera distance (default: the manifest's)")
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--json", help="write the figures here as JSON")
    p.set_defaults(func=run)



def run(args) -> int:
    from ..io import exr as exr_io
    from ..manifest import load_manifest
    from ..pipeline import Worker
    from ..sampling import plan_sample
    from ..validate import SampleReport, _check_mesh_triangles

    m = load_manifest(args.manifest)
    cam = m.camera
    if args.distance_cm is not None:
        cam = dataclasses.replace(cam, distance_cm=[args.distance_cm, args.distance_cm])
    m = dataclasses.replace(m, camera=cam, projection=dataclasses.replace(m.projection, enabled=False))
    with tempfile.TemporaryDirectory() as tmp:
        w = Worker(m, tmp)
        w.ensure_dataset_files()
        spec = plan_sample(m, args.index)
        rs = w.render(spec, complete=False)
        ident = w.geometry.identity(spec)
        p = rs.passes
        on = p["mesh_triangle_id"] >= 0
        old = {k: v for k, v in p.items() if k != "mesh_triangle_id"}
        old["barycentric"] = np.where(on[..., None], 0.0, p["barycentric"]).astype(np.float32)
        a, b = Path(tmp) / "old.exr", Path(tmp) / "new.exr"
        t_old, t_new = [], []
        for _ in range(args.reps):  # alternate, so load changes hit both alike
            t_old.append(median_seconds(lambda: exr_io.write_exr(a, old), 1))
            t_new.append(median_seconds(lambda: exr_io.write_exr(b, p), 1))
        stage = Path(tmp) / "shards" / "bench"  # where the sample's relative paths resolve
        stage.mkdir(parents=True)
        rec = w.writer.write_sample(stage, rs, ident)
        usd = stage / rec["files"]["usd"]["path"]
        layers, _ = exr_io.read_exr(stage / rec["files"]["exr"]["path"])
        cfw = np.asarray(spec.camera.camera_from_world, np.float64)
        sr = SampleReport(0, args.index)
        t_val = median_seconds(lambda: _check_mesh_triangles(sr, layers, usd, cfw), args.reps)
        t_usd = median_seconds(lambda: w.writer.write_sample(stage, rs, ident), args.reps)
        sizes = a.stat().st_size, b.stat().st_size
    row = {"manifest": args.manifest, "index": args.index, "resolution": list(m.camera.resolution),
           "distance_cm": args.distance_cm, "indexed_pixels": int(on.sum()),
           "exr_write_without_s": statistics.median(t_old), "exr_write_with_s": statistics.median(t_new),
           "exr_bytes_without": sizes[0], "exr_bytes_with": sizes[1],
           "write_sample_s": t_usd, "validate_mesh_triangle_check_s": t_val, "checks": sr.checks,
           "errors": sr.errors}
    print(f"# {platform.machine()}, Python {platform.python_version()}, manifest {args.manifest}")
    print(f"sample {args.index} at {row['resolution'][0]}x{row['resolution'][1]}"
          f"{'' if args.distance_cm is None else f', camera at {args.distance_cm} cm'}: "
          f"{row['indexed_pixels']} indexed pixels; EXR write {row['exr_write_without_s'] * 1e3:.1f} -> "
          f"{row['exr_write_with_s'] * 1e3:.1f} ms, {row['exr_bytes_without']} -> {row['exr_bytes_with']} bytes; "
          f"whole write_sample {t_usd * 1e3:.1f} ms; validate check {t_val * 1e3:.1f} ms; {sr.checks}", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(row, indent=2))
    return 0
