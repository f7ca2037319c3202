"""Hair level of detail (issue 13 item 4): where strands stay far below a pixel at the job's
footprint, a coarser job traces a fixed subset of the finer job's strands, each widened so the
summed width (the hair's coverage) stays. Real face model, real groom, real Mitsuba ray casts,
a real job written and validated from its USD."""

from __future__ import annotations

import tempfile

import numpy as np
import pytest

from datagen.bench.hair import background_through, hair_region
from datagen.groom.groom import HAIR_PART_ID, lod_points, lod_slots, pixel_footprint_cm
from datagen.sampling import plan_sample

PARTS = ["face", "head_neck", "mouth_socket", "eye_socket", "eye_left", "eye_right", "teeth", "gums_tongue"]
# Long straight black hair at the quickstart's upper strand count: at 128 px the real-head cap of
# min_width_px binds (0.29 px wide strands), so the LOD thins; at 256 px it does not.
HAIR = {"enabled": True, "strands": [14000, 14000], "guides": 128, "points_per_strand": 12, "styles": ["long"],
        "textures": ["straight"], "radius_cm": [0.0095, 0.0095], "pattern_probabilities": {"none": 1.0},
        "colour_probabilities": {"black": 1.0}}
CAMERA = {"fov_deg": [19.0, 19.0], "distance_cm": [77.5, 77.5], "yaw_deg": [0.0, 0.0],
          "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0]}
POSE = {"yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0], "roll_deg": [0.0, 0.0], "translation_cm": [0.0, 0.0]}
# Share of the hair region's pixel centres that see a strand: LOD against the full groom.
COVERAGE_TOLERANCE = 0.03


def manifest(make_manifest, res: int, hair: dict | None = None, passes=("segmentation",)):
    return make_manifest({"job": {"samples": 1}, "identity": {"count": 1}, "hair": {**HAIR, **(hair or {})},
                          "camera": {**CAMERA, "resolution": [res, res]}, "head_pose": POSE,
                          "render": {"parts": PARTS, "spp": 4, "denoise": False, "passes": list(passes)}})


def groom_of(m):
    from datagen.pipeline import Worker

    w = Worker(m, tempfile.mkdtemp())
    return w, w.geometry.identity(plan_sample(m, 0)).groom


@pytest.fixture(scope="module")
def grooms(make_manifest):
    return {res: groom_of(manifest(make_manifest, res))[1] for res in (128, 256)}


def test_coarser_job_traces_a_subset_of_the_finer_one(grooms):
    fine, coarse = grooms[256], grooms[128]
    assert "lod_strands" not in fine.params  # 0.4 px reached at 256 px: every strand, as without LOD
    assert coarse.n_strands < 0.8 * fine.n_strands, (coarse.n_strands, fine.n_strands)
    # Every strand of the 128 px groom is one of the 256 px groom's, point for point.
    rows = {p.tobytes() for p in fine.points}
    assert all(p.tobytes() in rows for p in coarse.points)
    # Summed width at the root (the coverage) is kept: fewer, wider strands.
    assert coarse.n_strands * coarse.radius[0, 0] == pytest.approx(coarse.params["strands"] * coarse.params["radius_lod_cm"],
                                                                  rel=1e-4)
    # Widened to lod_width_px (0.4 px) at the job's footprint, no wider.
    f = 2 * 77.5 * np.tan(np.radians(9.5)) / 128
    assert 2 * coarse.radius[0, 0] / f == pytest.approx(0.4, rel=2e-3)


def test_lod_off_keeps_every_strand_and_the_slots_bound_the_groom(make_manifest, grooms):
    m = manifest(make_manifest, 128, {"lod": False})
    _, full = groom_of(m)
    assert full.n_strands == grooms[256].n_strands
    on = manifest(make_manifest, 128)
    f = pixel_footprint_cm(on.camera)
    assert grooms[128].n_strands <= lod_slots(on.hair, f) < full.n_strands
    assert lod_slots(m.hair, f) == 14000


def test_same_groom_bytes_twice(make_manifest, grooms):
    _, again = groom_of(manifest(make_manifest, 128))
    assert again.to_bytes() == grooms[128].to_bytes()


def test_hair_coverage_matches_the_full_groom(make_manifest):
    """The pixel centres of the hair region that see a strand (point-sampled coverage), and the
    background seen through the hair beside the face, with LOD as with every strand."""
    seg = {}
    for lod in (False, True):
        w, _ = groom_of(manifest(make_manifest, 128, {"lod": lod}))
        seg[lod] = w.render(plan_sample(w.m, 0), complete=False).passes["segmentation"]
    region = hair_region(seg[False], seg[True])
    cov = {k: float((v[region] == HAIR_PART_ID).mean()) for k, v in seg.items()}
    through = {k: background_through(v)[0] for k, v in seg.items()}
    print(f"hair region {region.sum()} px, coverage full {cov[False]:.3f} LOD {cov[True]:.3f}; "
          f"background through full {through[False]:.3f} LOD {through[True]:.3f}")
    assert region.sum() > 2000
    assert abs(cov[True] - cov[False]) <= COVERAGE_TOLERANCE, cov
    assert through[True] <= through[False] + COVERAGE_TOLERANCE, through


def test_control_points_follow_the_footprint(make_manifest):
    """Buzz-cut straight hair at 64 px: segments far under a pixel, so fewer control points, the
    refitted B-spline within a fraction of a pixel of the drawn one and still outside the head."""
    from datagen.groom.groom import head_clearance

    m = manifest(make_manifest, 64, {"styles": ["buzz"], "length_cm": [0.3, 1.0], "points_per_strand": 16})
    f = pixel_footprint_cm(m.camera)
    k = lod_points(m.hair, f)
    assert 6 <= k < 16
    w, g = groom_of(m)
    assert g.points.shape[1] == k == g.params["lod_points"]
    assert g.params["lod_refit_max_px"] < 0.25, g.params["lod_refit_max_px"]
    ident = w.geometry.identity(plan_sample(m, 0))
    assert head_clearance(g.points, ident.mesh, w.model.topology).min() >= -1e-4
    assert lod_points(manifest(make_manifest, 64, {"points_per_strand": 16}).hair, f) == 16  # long hair: all


def test_written_groom_is_the_lod_one_and_validates(make_manifest, tmp_path):
    from datagen.executors.local import run_job
    from datagen.validate import validate_dataset

    m = manifest(make_manifest, 64, passes=("beauty", "segmentation", "depth", "alpha", "skin_mask", "part_masks"))
    root = tmp_path / "ds"
    run_job(m, root, workers=1)
    _, g = groom_of(m)
    assert "lod_strands" in g.params
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(next(root.rglob("groom.usdc"))))
    curves = [UsdGeom.BasisCurves(p) for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves)]
    counts = np.concatenate([np.asarray(c.GetCurveVertexCountsAttr().Get()) for c in curves])
    pts = np.concatenate([np.asarray(c.GetPointsAttr().Get()) for c in curves])
    assert len(counts) == g.n_strands and pts.tobytes() == g.points.reshape(-1, 3).tobytes()
    report = validate_dataset(root)
    assert report.ok, str(report)[-2000:]


@pytest.mark.parametrize("name,value", [("lod_width_px", 0.0), ("lod_width_px", 5.0), ("lod_segment_px", -1.0),
                                        ("lod", "yes")])
def test_bad_lod_fields_name_field_value_and_what_is_allowed(make_manifest, name, value):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError) as err:
        make_manifest({"hair": {"enabled": True, name: value}})
    assert err.value.path == f"hair.{name}" and str(value) in str(err.value) and "allowed" in str(err.value)
