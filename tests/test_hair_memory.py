"""The pre-flight memory estimate covers the scalp groom: an upper bound on what a real curve
scene of the groom's strand slots holds, and a groom that does not fit names `hair.strands`."""

import subprocess
import sys
from pathlib import Path

import pytest

from datagen.checks import check_memory, estimate_resources, hair_memory_bytes
from datagen.errors import ManifestError

REPO = Path(__file__).resolve().parent.parent

# A fresh process builds the hair contributor's curve shape with `slots` strands, fills it, builds
# its BVH (one ray) and prints the resident-memory growth in bytes.
_MEASURE = """
import sys, numpy as np
from datagen.memory import resident_mb
from datagen.render.mitsuba_env import mitsuba
from datagen.render.contributors.hair import curve_shape
mi = mitsuba()
import drjit as dr
slots, k = int(sys.argv[1]), int(sys.argv[2])
r0 = resident_mb()
shape = curve_shape(mi, slots, k)
p = mi.traverse(shape)
rng = np.random.default_rng(0)
cp = np.concatenate([rng.uniform(-10, 10, (slots * k, 3)), np.full((slots * k, 1), 0.01)], 1).astype(np.float32)
p["control_points"] = mi.Float(cp.ravel())
p.update()
scene = mi.load_dict({"type": "scene", "s": shape})
dr.eval(scene.ray_intersect(mi.Ray3f(mi.Point3f(0, 0, -50), mi.Vector3f(0, 0, 1))).t)
print(int((resident_mb() - r0) * 2**20))
"""


def test_estimate_bounds_the_memory_a_real_groom_scene_holds(make_manifest):
    from datagen.groom.groom import lod_slots, pixel_footprint_cm

    # Every slot (hair.lod off): the level of detail would thin them at this footprint (below).
    m = make_manifest({"hair": {"enabled": True, "strands": [10000, 30000], "points_per_strand": 16, "lod": False}})
    lod = make_manifest({"hair": {"enabled": True, "strands": [10000, 30000], "points_per_strand": 16}})
    slots = lod_slots(lod.hair, pixel_footprint_cm(lod.camera))
    assert slots < 30000 and hair_memory_bytes(lod) == hair_memory_bytes(m) * slots // 30000
    proc = subprocess.run([sys.executable, "-c", _MEASURE, "30000", "16"], cwd=REPO, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    measured = int(proc.stdout.strip().splitlines()[-1])
    est = estimate_resources(m)
    assert est["hair_memory_bytes"] == hair_memory_bytes(m) > 0
    # The estimate holds the scene twice (renderer and validator) plus our own copies.
    assert 1.5 * measured <= est["hair_memory_bytes"] <= 8 * measured, (measured, est["hair_memory_bytes"])
    assert est["memory_bytes"] > estimate_resources(make_manifest({"hair": {"enabled": False}}))["memory_bytes"]
    assert hair_memory_bytes(make_manifest({"hair": {"enabled": False}})) == 0


def test_a_groom_that_does_not_fit_names_hair_strands(make_manifest):
    m = make_manifest({"hair": {"enabled": True, "strands": [10000, 200000], "points_per_strand": 64}})
    est = estimate_resources(m)
    check_memory(m, est, est["memory_bytes"])  # fits exactly: no error
    with pytest.raises(ManifestError) as err:
        check_memory(m, est, est["memory_bytes"] - 1)
    assert err.value.path == "hair.strands" and "200000" in str(err.value) and "points_per_strand 64" in str(err.value)
    # Without hair the image is what drives the estimate.
    small = make_manifest({"hair": {"enabled": False}})
    with pytest.raises(ManifestError) as err:
        check_memory(small, estimate_resources(small), 1 << 20)
    assert err.value.path == "camera.resolution"
