from pathlib import Path

import numpy as np
import pytest

from datagen import appearance as A

MODEL = Path("/work/shared/assets/ict_face_model_light.npz")
R = 128


@pytest.fixture(scope="module")
def model():
    if not MODEL.is_file():
        pytest.skip(f"face model {MODEL} not available")
    from datagen.facemodel import FaceModel

    return FaceModel(MODEL)


@pytest.fixture(scope="module")
def atlas(model):
    return A.UVAtlas(model.topology, model.neutral, R)


@pytest.fixture(scope="module")
def maps(atlas):
    p = A.sample_appearance_params(np.random.default_rng(0), {"melanin": (0.05, 0.05), "beard_density": (0.5, 0.5)})
    return A.make_appearance_maps(p, atlas, seed=7)


# ---- parameters ------------------------------------------------------------------------------


def test_sample_params_ranges_and_dict():
    rng = np.random.default_rng(1)
    for _ in range(20):
        p = A.sample_appearance_params(rng)
        d = p.to_dict()
        assert set(d) == set(A.PARAM_NAMES)
        for k, (lo, hi) in A.DEFAULT_RANGES.items():
            assert lo <= d[k] <= hi
    lo, hi = A.DEFAULT_RANGES["melanin"]
    assert lo <= 0.015 and hi >= 0.4
    p = A.sample_appearance_params(rng, {"melanin": (0.3, 0.3)})
    assert p.melanin == pytest.approx(0.3)
    a = A.sample_appearance_params(np.random.default_rng(5))
    b = A.sample_appearance_params(np.random.default_rng(5))
    assert a == b


def test_unknown_range_raises_with_name():
    with pytest.raises(ValueError, match="skin_shininess"):
        A.sample_appearance_params(np.random.default_rng(0), {"skin_shininess": (0, 1)})
    with pytest.raises(ValueError, match="melanin"):
        A.sample_appearance_params(np.random.default_rng(0), {"melanin": (0.5, 0.1)})


# ---- spectral albedo -------------------------------------------------------------------------

LUMA = np.array([0.2126, 0.7152, 0.0722])


def test_albedo_monotone_in_melanin():
    mel = np.linspace(0.01, 0.45, 30)
    rgb = A.skin_albedo_rgb(mel, 0.012)
    assert rgb.shape == (30, 3)
    assert np.all((rgb > 0) & (rgb < 1))
    assert np.all(np.diff(rgb @ LUMA) < 0)


def test_albedo_redder_with_haemoglobin():
    # over the default blood range; (in very dark skin the epidermal back-scatter dominates green
    # and extra blood mostly darkens red, so the ratio saturates: not asserted there)
    hb = np.linspace(*A.DEFAULT_RANGES["haemoglobin"], 25)
    for mel in (0.01, 0.1, 0.2):
        rgb = A.skin_albedo_rgb(mel, hb)
        ratio = rgb[:, 0] / rgb[:, 1]
        assert np.all(np.diff(ratio) > 0)


def test_albedo_plausible_ranges():
    light = A.skin_albedo_rgb(0.01, 0.01)
    dark = A.skin_albedo_rgb(0.45, 0.01)
    assert 0.5 < light[0] < 0.75 and 0.35 < light[1] < 0.55 and 0.25 < light[2] < 0.5
    assert 0.08 < dark[0] < 0.22
    assert light[0] > light[1] > light[2] and dark[0] > dark[1] > dark[2]
    # broadcasting
    out = A.skin_albedo_rgb(np.full((4, 5), 0.1), np.full((1, 5), 0.02))
    assert out.shape == (4, 5, 3)


# ---- atlas -----------------------------------------------------------------------------------


def test_atlas_coverage_matches_rasterisation(atlas, model):
    topo = model.topology
    assert atlas.coverage.shape == (R, 2 * R)
    assert atlas.position.shape == (R, 2 * R, 3)
    rows, cols = np.nonzero(atlas.coverage)
    u = (cols + 0.5) / R
    v = 1.0 - (rows + 0.5) / R
    tri = atlas.triangle[rows, cols]
    assert np.isin(topo.tri_part[tri], [1, 2]).all()
    uv = topo.uvs[topo.tri_uvs[tri]].astype(np.float64)
    a, b, c = uv[:, 0], uv[:, 1], uv[:, 2]
    p = np.stack([u, v], -1)

    def cross(o, q, r):
        return (q[:, 0] - o[:, 0]) * (r[:, 1] - o[:, 1]) - (q[:, 1] - o[:, 1]) * (r[:, 0] - o[:, 0])

    area = cross(a, b, c)
    w0, w1, w2 = cross(b, c, p) / area, cross(c, a, p) / area, cross(a, b, p) / area
    tol = 1e-5
    assert (w0 >= -tol).all() and (w1 >= -tol).all() and (w2 >= -tol).all()
    # the stored barycentrics are those of the texel centre
    bary = atlas.bary[rows, cols].astype(np.float64)
    assert np.allclose(bary, np.stack([w0, w1, w2], -1), atol=1e-4)
    # covered texel count ~ total UV area of the skin triangles in texel units
    skin = topo.triangle_mask(("face", "head_neck"))
    suv = topo.uvs[topo.tri_uvs[skin]].astype(np.float64)
    e1, e2 = suv[:, 1] - suv[:, 0], suv[:, 2] - suv[:, 0]
    uv_area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    assert atlas.coverage.sum() == pytest.approx(uv_area * R * R, rel=0.03)
    # position map is the barycentric interpolation of the neutral mesh
    pos = np.einsum("nk,nkd->nd", bary, model.neutral[topo.triangles[tri]].astype(np.float64))
    assert np.allclose(atlas.position[rows, cols], pos, atol=1e-3)
    assert np.isfinite(atlas.position).all() and np.isfinite(atlas.texel_mm).all()
    assert (atlas.texel_mm[atlas.coverage] > 0).all()
    # padding dilates coverage
    assert atlas.padded.sum() > atlas.coverage.sum() and (atlas.padded | ~atlas.coverage).all()


def test_atlas_with_vertices(atlas, model):
    rng = np.random.default_rng(3)
    verts = model.identity_mesh(rng.standard_normal(model.n_identity) * 0.8)
    at2 = atlas.with_vertices(verts)
    assert at2.coverage is atlas.coverage
    assert not np.allclose(at2.position, atlas.position)
    assert np.allclose(at2.landmarks, verts[model.topology.landmarks68])


# ---- maps ------------------------------------------------------------------------------------


def test_maps_shapes_finite(maps):
    H, W = R, 2 * R
    assert maps.albedo.shape == (H, W, 3) and maps.albedo.dtype == np.float32
    assert maps.normal.shape == (H, W, 3) and maps.normal.dtype == np.float32
    for name in ("specular", "roughness", "displacement"):
        arr = getattr(maps, name)
        assert arr.shape == (H, W) and arr.dtype == np.float32
    assert maps.coverage.shape == (H, W) and maps.coverage.dtype == bool
    for name in ("albedo", "normal", "specular", "roughness", "displacement"):
        assert np.isfinite(getattr(maps, name)).all(), name
    assert (maps.albedo > 0).all() and (maps.albedo < 1).all()
    assert (maps.specular >= 0).all() and (maps.specular <= 1).all()
    assert (maps.roughness > 0).all() and (maps.roughness < 1).all()
    cov = maps.coverage
    assert 0.3 < np.median(maps.specular[cov]) < 0.7
    assert 0.3 < np.median(maps.roughness[cov]) < 0.65


def test_normals_unit(maps):
    n = maps.normal.astype(np.float64)
    assert np.allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-4)
    assert (n[..., 2] > 0.5).all()
    # some relief exists
    assert n[maps.coverage][:, :2].std() > 1e-3


def test_determinism(atlas):
    p = A.sample_appearance_params(np.random.default_rng(11))
    a = A.make_appearance_maps(p, atlas, seed=3)
    b = A.make_appearance_maps(p, atlas, seed=3)
    c = A.make_appearance_maps(p, atlas, seed=4)
    for name in ("albedo", "normal", "specular", "roughness", "displacement"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(a.albedo, c.albedo)
    assert not np.array_equal(a.displacement, c.displacement)


def test_lips_redder_than_cheeks(maps):
    lips = maps.regions["lips"] > 0.8
    cheeks = (maps.regions["cheeks"] > 0.6) & (maps.regions["lips"] < 0.01)
    assert lips.sum() > 5 and cheeks.sum() > 5
    rg_lips = (maps.albedo[lips, 0] / maps.albedo[lips, 1]).mean()
    rg_cheeks = (maps.albedo[cheeks, 0] / maps.albedo[cheeks, 1]).mean()
    assert rg_lips > rg_cheeks


def test_tzone_shinier(maps):
    cov = maps.coverage
    tz = (maps.regions["tzone"] > 0.7) & cov
    rest = (maps.regions["tzone"] < 0.05) & (maps.regions["beard"] < 0.05) & (maps.regions["brows"] < 0.05) & cov
    if maps.params.oiliness > 0.1:
        assert maps.specular[tz].mean() > maps.specular[rest].mean()
        assert maps.roughness[tz].mean() < maps.roughness[rest].mean()


def test_darker_params_darker_maps(atlas):
    base = A.sample_appearance_params(np.random.default_rng(2))
    from dataclasses import replace

    light = A.make_appearance_maps(replace(base, melanin=0.02), atlas, seed=1)
    dark = A.make_appearance_maps(replace(base, melanin=0.4), atlas, seed=1)
    cov = light.coverage
    assert (dark.albedo[cov] @ LUMA).mean() < 0.5 * (light.albedo[cov] @ LUMA).mean()


def test_preview_png(maps, tmp_path):
    out = tmp_path / "p.png"
    maps.preview_png(out)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
