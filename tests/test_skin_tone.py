"""Skin colour of the spectral model across the Fitzpatrick types, against published colorimetry.

ITA° = atan((L* - 50) / b*) classes (Chardon 1991, Del Bino 2006): > 55 very light, 41-55 light,
28-41 intermediate, 10-28 tan, -30-10 brown, < -30 dark; human skin of every class keeps a hue
angle h_ab of about 40-70° (red-yellow, never purple), and its blue/red ratio falls as melanin
rises (measured dark-skin spectra climb steeply from 400 to 700 nm).
"""

import numpy as np
import pytest

from datagen import appearance as A

ITA_CLASSES = ((55.0, 90.0), (41.0, 55.0), (28.0, 41.0), (10.0, 28.0), (-30.0, 10.0), (-90.0, -30.0))
HUE_RANGE = (40.0, 70.0)
_RGB_TO_XYZ = np.array([[0.4124564, 0.3575761, 0.1804375],
                        [0.2126729, 0.7151522, 0.0721750],
                        [0.0193339, 0.1191920, 0.9503041]])


def lab(rgb):
    """CIE L*a*b* (D65) of linear Rec.709 colours (..., 3)."""
    xyz = np.asarray(rgb, np.float64) @ _RGB_TO_XYZ.T / _RGB_TO_XYZ.sum(1)
    f = np.where(xyz > (6 / 29) ** 3, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], -1)


def ita_hue(rgb):
    L, a, b = np.moveaxis(lab(rgb), -1, 0)
    return np.degrees(np.arctan((L - 50) / b)), np.degrees(np.arctan2(b, a))


def type_middle(k):
    lo, hi = A.FITZPATRICK_MELANIN[k]
    return float(np.sqrt(lo * hi)), float(np.mean(A.FITZPATRICK_EUMELANIN[k]))


def middle_albedo(k):
    mel, eu = type_middle(k)
    return A.skin_albedo_rgb(mel, float(np.mean(A.DEFAULT_RANGES["haemoglobin"])), eu,
                             float(np.mean(A.DEFAULT_RANGES["oxygenation"])))


@pytest.mark.parametrize("k", range(6))
def test_each_type_middle_lies_in_its_ita_class(k):
    ita, hue = ita_hue(middle_albedo(k))
    lo, hi = ITA_CLASSES[k]
    assert lo <= ita < hi, f"type {k + 1}: ITA {ita:.1f} outside [{lo}, {hi})"
    assert HUE_RANGE[0] <= hue <= HUE_RANGE[1], f"type {k + 1}: hue {hue:.1f}"


@pytest.mark.parametrize("k", range(6))
def test_every_corner_of_a_type_keeps_a_skin_hue(k):
    # the type's melanin x eumelanin band corners at middle blood: 40-70 deg; with the whole blood
    # and oxygenation ranges an identity can draw (pale to flushed) still red-yellow, never purple
    hb, ox = A.DEFAULT_RANGES["haemoglobin"], A.DEFAULT_RANGES["oxygenation"]
    for blood, oxy, (hlo, hhi) in (((float(np.mean(hb)),), (float(np.mean(ox)),), HUE_RANGE), (hb, ox, (30.0, 80.0))):
        grids = np.meshgrid(A.FITZPATRICK_MELANIN[k], blood, A.FITZPATRICK_EUMELANIN[k], oxy, indexing="ij")
        rgb = A.skin_albedo_rgb(*(g.ravel() for g in grids))
        _, hue = ita_hue(rgb)
        assert np.all((hue >= hlo) & (hue <= hhi)), f"type {k + 1}: hues {np.round(hue, 1).tolist()}"


def test_blue_and_green_over_red_fall_with_the_type():
    rgb = np.array([middle_albedo(k) for k in range(6)])
    br, gr = rgb[:, 2] / rgb[:, 0], rgb[:, 1] / rgb[:, 0]
    assert np.all(np.diff(br) < 0), f"B/R by type {np.round(br, 3)}"
    assert np.all(np.diff(gr) < 0), f"G/R by type {np.round(gr, 3)}"
    # deep skin is a warm brown: B/R about 0.25-0.35 in linear sRGB, not light skin's ~0.55
    assert 0.2 < br[5] < 0.35 and 0.5 < br[0] < 0.62


def test_contact_sheet_metering_keeps_each_skin_its_own_lightness():
    # the same light on a type II and a type VI skin: one exposure for both (the light is metered),
    # the reference skin lands at the midtone, and the dark face stays darker on the sheet
    from datagen.display import SKIN_MIDTONE, SKIN_REFERENCE_ALBEDO, meter_exposure, meter_light_exposure
    from datagen.colour import REC709_LUMA

    rng = np.random.default_rng(0)
    irradiance = 0.8 * (1 + 0.3 * rng.random((32, 32, 1)))  # shading varies over the face
    mask = np.ones((32, 32))
    exposures, shown = [], []
    for k in (1, 5):
        albedo = np.broadcast_to(middle_albedo(k), (32, 32, 3))
        beauty = albedo * irradiance
        e = meter_light_exposure(beauty, mask, albedo)
        exposures.append(e)
        shown.append(float(np.median(beauty @ REC709_LUMA)) * e)
        assert abs(e * SKIN_REFERENCE_ALBEDO * np.median(irradiance) - SKIN_MIDTONE) < 1e-6
        # skin metering puts both at the midtone
        assert abs(np.median(beauty @ REC709_LUMA) * meter_exposure(beauty, mask) - SKIN_MIDTONE) < 1e-6
    assert exposures[0] == pytest.approx(exposures[1])
    assert shown[1] < 0.35 * shown[0]
    # no albedo: the skin metering
    assert meter_light_exposure(beauty, mask, None) == meter_exposure(beauty, mask)


@pytest.fixture(scope="module")
def atlas(face_model):
    return A.UVAtlas(face_model.topology, face_model.neutral, 128)


def lips_against_cheeks(atlas, k, haemoglobin, lip_redness):
    """(dL*, da*) of the built albedo map's lips against its cheeks at full cheek flush (the
    reddest a cheek gets), for Fitzpatrick type k's middle."""
    from dataclasses import replace

    mel, eu = type_middle(k)
    p = replace(A.AppearanceParams(mottling=0.5, brow_darkness=0.5), melanin=mel, eumelanin_ratio=eu,
                haemoglobin=haemoglobin, lip_redness=lip_redness, cheek_flush=1.0,
                oxygenation=float(np.mean(A.DEFAULT_RANGES["oxygenation"])))
    m = A.make_appearance_maps(p, atlas, seed=1)
    lips = m.regions["lips"] > 0.8
    cheeks = (m.regions["cheeks"] > 0.6) & (m.regions["lips"] < 0.01)
    d = lab(m.albedo[lips].mean(0)) - lab(m.albedo[cheeks].mean(0))
    return float(d[0]), float(d[1])


@pytest.mark.parametrize("k", range(6))
def test_lips_are_darker_and_redder_than_a_flushed_cheek(atlas, k):
    # Over the face's blood range and the lips' redness range, on every type. Before lips had a
    # blood fraction of their own, they were 0.8-3.9 L* paler than a flushed cheek on every type
    # (a pale lavender mouth); with it but under the face's epidermis (stop 30) the lips of types
    # III-VI with a well-perfused face were as light as that cheek (-1.6..+1.3 L*) and barely
    # redder (+0.2..+2.9 a*): a mauve mouth on medium and dark skin.
    for hb in A.DEFAULT_RANGES["haemoglobin"]:
        for r in A.DEFAULT_RANGES["lip_redness"]:
            dl, da = lips_against_cheeks(atlas, k, hb, r)
            assert da > 4.0, f"type {k + 1}, haemoglobin {hb}, lip_redness {r}: lips a* {da:+.1f} vs cheek"
            assert dl < -3.0, f"type {k + 1}, haemoglobin {hb}, lip_redness {r}: lips L* {dl:+.1f} vs cheek"


@pytest.mark.parametrize("k", range(6))
def test_lips_keep_a_lip_hue(atlas, k):
    # Lip colorimetry puts the vermilion at a hue angle of roughly 15-40 deg (red, between the
    # skin's orange and magenta): a thinner epidermis must deepen the red, not turn it orange.
    # Measured: 5.4-40.4 deg (type I's fullest red lips the pinkest); stop 30's code 1.4-37.7.
    from dataclasses import replace

    mel, eu = type_middle(k)
    for hb in A.DEFAULT_RANGES["haemoglobin"]:
        for r in A.DEFAULT_RANGES["lip_redness"]:
            p = replace(A.AppearanceParams(mottling=0.5), melanin=mel, eumelanin_ratio=eu, haemoglobin=hb,
                        lip_redness=r, oxygenation=float(np.mean(A.DEFAULT_RANGES["oxygenation"])))
            m = A.make_appearance_maps(p, atlas, seed=1)
            _, a, b = lab(m.albedo[m.regions["lips"] > 0.8].mean(0))
            hue = float(np.degrees(np.arctan2(b, a)))
            assert 3.0 < hue < 42.0, f"type {k + 1}, haemoglobin {hb}, lip_redness {r}: lip hue {hue:.1f}"


@pytest.mark.parametrize("k", (0, 1, 2))
def test_fair_lips_read_red(atlas, k):
    # Types I-III on a face of little blood (the range's low end): the mouth is clearly darker and
    # redder than even a flushed cheek (old code: dL* +0.8..+3.9, da* -0.3..+0.4 at low redness).
    dl, da = lips_against_cheeks(atlas, k, A.DEFAULT_RANGES["haemoglobin"][0], A.DEFAULT_RANGES["lip_redness"][0])
    assert dl < -4.0 and da > 5.0, f"type {k + 1}: lips dL* {dl:+.1f}, da* {da:+.1f} against a flushed cheek"


@pytest.mark.parametrize("k", (0, 3, 5))
def test_periorbital_darkening_under_the_eyes_only(atlas, k):
    # Dark circles: under the eyes the skin is darker by a few L* (measured dark circles: 3-10),
    # bluer on fair skin (venous blood through thin lid skin); nowhere else does a texel change.
    from dataclasses import replace

    mel, eu = type_middle(k)
    base = replace(A.AppearanceParams(mottling=0.5), melanin=mel, eumelanin_ratio=eu, haemoglobin=0.015)
    off = A.make_appearance_maps(base, atlas, seed=1)
    on = A.make_appearance_maps(replace(base, periorbital=1.0), atlas, seed=1)
    under = on.regions["periorbital"] > 0.7
    assert under.sum() > 20
    d = lab(on.albedo[under].mean(0)) - lab(off.albedo[under].mean(0))
    assert -14.0 < d[0] < -3.0, f"type {k + 1}: under-eye dL* {d[0]:+.1f}"
    if k == 0:
        assert d[2] < -1.0, f"type 1: under-eye db* {d[2]:+.1f} (venous blood reads bluish on fair skin)"
    elsewhere = on.regions["periorbital"] == 0
    assert np.array_equal(on.albedo[elsewhere], off.albedo[elsewhere])
