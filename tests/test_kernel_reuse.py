"""Dr.Jit kernels depend on the scene's content, not on where numpy put its arrays.

Dr.Jit's LLVM backend maps numpy arrays without copying and compiles a different kernel for
a buffer that is not aligned to its vector width (see datagen/render/jit_arrays.py). Before
every conversion went through `jit_array`, re-rendering the very same sample recompiled the
path tracer, the eye and irradiance kernels (~2.5 s each on a 2-core machine).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from conftest import _merge

from datagen.render.jit_arrays import ALIGN, aligned, jit_array


def _misaligned(values: np.ndarray, offset_bytes: int) -> np.ndarray:
    raw = np.empty(values.nbytes + 2 * ALIGN, np.uint8)
    start = (-raw.ctypes.data) % ALIGN + offset_bytes
    out = raw[start:start + values.nbytes].view(values.dtype)
    out[:] = values
    return out


def test_aligned_copies_only_what_needs_it():
    v = np.arange(40, dtype=np.float32)
    off = _misaligned(v, 4)
    assert off.ctypes.data % ALIGN == 4
    a = aligned(off)
    assert a.ctypes.data % ALIGN == 0 and np.array_equal(a, v) and a.dtype == v.dtype
    assert aligned(a) is a  # already aligned and contiguous: no copy
    strided = np.arange(30, dtype=np.float64).reshape(10, 3)[:, 1]
    s = aligned(strided)
    assert s.flags.c_contiguous and s.ctypes.data % ALIGN == 0 and np.array_equal(s, strided)
    grid = aligned(_misaligned(np.arange(24, dtype=np.float32), 12).reshape(2, 3, 4))
    assert grid.shape == (2, 3, 4) and grid.ctypes.data % ALIGN == 0
    assert aligned(np.zeros(0, np.float32)).size == 0


def _gather_kernel_hash(mi, dr, source) -> str:
    """Hash of the kernel that gathers Vector4f from `source` (a packet gather when aligned)."""
    idx = mi.UInt32(np.arange(0, 64, 3, dtype=np.uint32))
    dr.kernel_history()  # clear
    g = dr.gather(mi.Vector4f, source, idx)
    y = g.x + 2 * g.y + 3 * g.z + g.w
    dr.eval(y)
    (launch,) = [h for h in dr.kernel_history() if h["type"] == dr.KernelType.JIT]
    return launch["hash"]


def test_numpy_addresses_no_longer_change_the_kernel():
    from datagen.render.mitsuba_env import mitsuba

    mi = mitsuba("cpu")
    import drjit as dr

    values = np.linspace(0.0, 1.0, 4 * 64, dtype=np.float32)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        raw = {off: _gather_kernel_hash(mi, dr, mi.Float(_misaligned(values, off))) for off in (0, 4)}
        ours = {off: _gather_kernel_hash(mi, dr, jit_array(mi.Float, _misaligned(values, off))) for off in (0, 4, 16)}
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    # Why jit_array exists: Dr.Jit itself compiles another kernel for the misaligned buffer.
    assert raw[0] != raw[4]
    assert len(set(ours.values())) == 1 and ours[0] == raw[0]


# The two checks below run in a fresh interpreter: Mitsuba objects that earlier tests left for
# the garbage collector would join the virtual calls while they live and leave them when
# collected, which says nothing about the job's own kernels.
_RE_RENDER = """
import json, sys
import drjit as dr
from datagen.manifest import parse_manifest
from datagen.pipeline import Worker
from datagen.sampling import plan_sample
m = parse_manifest(json.loads(sys.argv[1]))
w = Worker(m, "/nonexistent-never-written")
def hashes(i):
    dr.kernel_history()
    w.render(plan_sample(m, i), complete=False)
    return sorted({h["hash"] for h in dr.kernel_history() if h["type"] == dr.KernelType.JIT})
dr.set_flag(dr.JitFlag.KernelHistory, True)
print(json.dumps([hashes(0), hashes(1), hashes(0)]))
"""

_TWO_SHARDS = """
import json, sys
import drjit as dr
from datagen.executors.local import run_job
from datagen.manifest import parse_manifest
m = parse_manifest(json.loads(sys.argv[1]))
per_shard = []
def on_shard(shard, index):
    per_shard.append({h["hash"]: h["operation_count"] for h in dr.kernel_history()
                      if h["type"] == dr.KernelType.JIT and h["operation_count"] > 3000})
dr.set_flag(dr.JitFlag.KernelHistory, True)
dr.kernel_history()
summary = run_job(m, sys.argv[2], workers=1, on_shard=on_shard)
print(json.dumps({"ok": summary.samples_ok, "big": per_shard}))
"""


def _fresh_process(code: str, *args: str):
    proc = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_re_rendering_a_sample_compiles_no_new_kernel(tiny_manifest_dict):
    """Render samples 0 and 1, then 0 again: the re-render launches only kernels compiled
    before (hair, face strands, body and garment in the scene)."""
    m = _merge(tiny_manifest_dict, {"identity": {"count": 1}, "job": {"samples": 2},
                                    "hair": {"enabled": True, "strands": [300, 400], "points_per_strand": 8,
                                             "lashes": {"enabled": True}, "brows": {"enabled": True}},
                                    "body": {"enabled": True}})
    first, second, again = map(set, _fresh_process(_RE_RENDER, json.dumps(m)))
    assert len(first) > 10  # the first render also builds the identity (textures in fused kernels)
    new = again - (first | second)
    assert not new, f"{len(new)} of {len(again)} kernels of the re-render were new"


def test_a_job_s_second_shard_reuses_the_first_shard_s_render_kernels(tiny_manifest_dict, tmp_path):
    """Two shards of one identity, neutral and in the same studio: after shard 0 the driver's
    validator has re-cast it with scenes of its own; while those lived, Dr.Jit traced them into
    shard 1's virtual calls and recompiled every big kernel. None may be new in shard 1."""
    m = _merge(tiny_manifest_dict, {"identity": {"count": 1}, "job": {"samples": 2, "shard_size": 1},
                                    "expression": {"preset_probability": 1.0, "presets": ["neutral"]},
                                    "lights": {"environment": {"sources": ["studio"]}},
                                    "hair": {"enabled": True, "strands": [300, 400], "points_per_strand": 8},
                                    "body": {"enabled": True}})
    out = _fresh_process(_TWO_SHARDS, json.dumps(m), str(tmp_path / "job"))
    assert out["ok"] == 2 and len(out["big"]) == 2
    first, second = out["big"]
    assert len(first) >= 2  # the path tracer and the irradiance kernel at least
    new = {k: v for k, v in second.items() if k not in first}
    assert not new, f"shard 1 compiled {len(new)} big kernels shard 0 did not: ops {sorted(new.values())}"


def test_every_numpy_conversion_in_datagen_goes_through_jit_array():
    """A Mitsuba array type called on an expression (not a Python number) outside jit_arrays.py
    would bring back address-dependent kernels for whatever part it builds."""
    import re
    from pathlib import Path

    types = "Float|UInt32|Int32|TensorXf|Vector3f|Point3f|Color3f|Float64|Vector2f|Point2f|Bool|Mask"
    call = re.compile(r"(?<![\w.])(?:ctx\.|self\.|self\._)?mi\.(?:" + types + r")\((?!float\(|int\(|[-\d.]|\))")
    root = Path(__file__).resolve().parent.parent / "datagen"
    found = [f"{p.relative_to(root)}:{n}: {line.strip()}"
             for p in sorted(root.rglob("*.py")) if p.name != "jit_arrays.py"
             for n, line in enumerate(p.read_text().splitlines(), 1) if call.search(line)]
    assert not found, "use jit_array(mi.X, value) (datagen/render/jit_arrays.py):\n" + "\n".join(found[:20])


def test_bench_kernels_reports_each_shard(tiny_manifest_dict, tmp_path):
    """`datagen bench kernels` on a two-shard job: a row per shard, from the kernel history."""
    m = _merge(tiny_manifest_dict, {"identity": {"count": 1}, "job": {"samples": 2, "shard_size": 1}})
    (tmp_path / "m.json").write_text(json.dumps(m))
    proc = subprocess.run([sys.executable, "-m", "datagen", "bench", "kernels", str(tmp_path / "m.json"),
                           "--json", str(tmp_path / "k.json")], capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads((tmp_path / "k.json").read_text())
    assert [r["shard"] for r in rows["shards"]] == [0, 1]
    assert all(r["launches"] > 0 for r in rows["shards"])
    assert rows["total"]["launches"] == sum(r["launches"] for r in rows["shards"])
    assert "shard 1:" in proc.stdout and "job:" in proc.stdout
