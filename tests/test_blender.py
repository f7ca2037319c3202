"""A real DCC renders a datagen sample the way datagen does: Blender (the `bpy` module, pinned
to BPY_VERSION) imports the sample's .usdc with `bpy.ops.wm.usd_import` and renders it with
Cycles on the CPU at low spp; the render is compared with datagen's own EXR.

* silhouette IoU >= 0.99 against datagen's alpha;
* every polygon Blender imported carries the material of its look (the materialBind subsets);
* median linear luminance of the visible skin within 10 % of datagen's beauty (same lights,
  same exposure: Blender's "Standard" view at exposure 0, compared before any display transform);
* under one one-sided light (an environment bright on the +X half only; one RectLight) the
  same side of the face is lit in both renders, and the same dome turned 180° about +Y, or the
  same rectangle mirrored to the other side, fails that check; under each of these lights alone
  the median skin luminance is within 10 % too;
* under one point light alone (a SphereLight, radius 0.05 cm) the same holds once the light's
  radius is put in metres, which Blender 5.0's importer does not do (strict xfail without);
* imported with guides, the rig animates onto the posed head (shape-key weights in [0, 1]).

bpy lives in its own virtualenv (scripts/setup.sh makes `.venv-bpy`; or point
DATAGEN_BPY_PYTHON at a Python that imports bpy) and runs in a subprocess from a folder with
no cycles.py. Where bpy cannot be installed, setup leaves the reason in .venv-bpy/UNAVAILABLE
and this test is skipped with it.
"""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parent.parent
BPY_VERSION = "5.0.1"  # the release whose wheel installs for Python 3.11 (setup.sh pins it)
SCRIPT = REPO / "datagen" / "io" / "blender_render_usd.py"
RES = 96
BLENDER_SPP = 32
REC709_Y = np.array([0.2126, 0.7152, 0.0722])

pytestmark = pytest.mark.slow


def _bpy_python() -> str:
    env = os.environ.get("DATAGEN_BPY_PYTHON")
    if env:
        return env
    venv = REPO / ".venv-bpy"
    if (venv / "UNAVAILABLE").is_file():
        pytest.skip(f"bpy {BPY_VERSION} cannot be installed on this machine: "
                    + (venv / "UNAVAILABLE").read_text().strip())
    py = venv / "bin" / "python"
    if not py.is_file():
        pytest.skip(f"bpy {BPY_VERSION} not installed: run scripts/setup.sh (makes .venv-bpy) "
                    "or set DATAGEN_BPY_PYTHON to a Python that imports bpy")
    return str(py)


@pytest.fixture(scope="module")
def bpy_python(tmp_path_factory) -> str:
    py = _bpy_python()
    out = subprocess.run([py, "-c", "import bpy; print(bpy.app.version_string)"],
                         capture_output=True, text=True, timeout=300,
                         cwd=tmp_path_factory.mktemp("bpy_probe"))
    assert out.returncode == 0, f"{py} cannot import bpy: {out.stderr[-2000:]}"
    assert out.stdout.strip().splitlines()[-1] == BPY_VERSION
    return py


def _render_dataset(make_manifest, root: Path, over: dict):
    from datagen.executors.local import run_job

    base = {"job": {"samples": 1, "shard_size": 1, "seed": 11, "name": "blender"},
            "identity": {"count": 1},
            "camera": {"resolution": [RES, RES], "yaw_deg": [0.0, 0.0]},
            "appearance": {"texture_resolution": 256},
            "render": {"spp": 16, "parts": ["face", "head_neck", "mouth_socket", "eye_socket",
                                            "eye_left", "eye_right", "teeth", "gums_tongue",
                                            "eyelashes"]}}
    for k, v in over.items():
        base[k] = {**base.get(k, {}), **v}
    run_job(make_manifest(base), root, workers=1)
    from datagen.io import exr
    from datagen.io.shards import DatasetLayout

    sdir = DatasetLayout(root).shard_dir(0)
    rec = json.loads((sdir / "index.json").read_text())["samples"][0]
    layers, _ = exr.read_exr(sdir / rec["files"]["exr"]["path"])
    return sdir / rec["files"]["usd"]["path"], layers


def _blender(py: str, usd_path: Path, out: Path, *extra: str):
    out.mkdir(parents=True, exist_ok=True)
    res = subprocess.run([py, str(SCRIPT), str(usd_path), str(out), "--width", str(RES),
                          "--height", str(RES), "--spp", str(BLENDER_SPP), *extra],
                         capture_output=True, text=True, timeout=600, cwd=out)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    if "--rig" in extra:
        return json.loads((out / "rig_report.json").read_text())
    return np.load(out / "render.npy"), json.loads((out / "report.json").read_text())


def _skin(layers) -> np.ndarray:
    from datagen.facemodel import PART_ID

    return np.isin(layers["segmentation"], [PART_ID["face"], PART_ID["head_neck"]])


def _sides(lum: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """Median luminance of the mask's image-left and image-right halves (+X is image right:
    the camera looks along -Z with yaw 0)."""
    cols = np.broadcast_to(np.arange(mask.shape[1])[None, :], mask.shape)
    cx = np.median(cols[mask])
    return float(np.median(lum[mask & (cols < cx)])), float(np.median(lum[mask & (cols >= cx)]))


def test_blender_renders_the_sample_like_datagen(bpy_python, make_manifest, face_model,
                                                 tmp_path):
    from datagen.io import usd

    usd_path, layers = _render_dataset(make_manifest, tmp_path / "ds", {
        "expression": {"presets": ["smile", "jaw_open"], "preset_probability": 1.0}})
    img, report = _blender(bpy_python, usd_path, tmp_path / "blender")
    assert report["blender"].startswith(BPY_VERSION)

    sil_d, sil_b = layers["alpha"] > 0.5, img[..., 3] > 0.5
    iou = float((sil_d & sil_b).sum() / (sil_d | sil_b).sum())
    assert iou >= 0.99, f"silhouette IoU {iou:.4f}"

    (mesh,) = [m for name, m in report["meshes"].items() if name == "Head"]
    assert mesh["polygons"] == len(face_model.topology.triangles)
    got = np.array(mesh["polygon_material"], dtype=object)
    for look, idx in usd.triangle_looks(face_model.topology).items():
        wrong = int(np.sum(got[idx] != look))
        assert wrong == 0, f"{wrong} of {len(idx)} {look} polygons carry another material"

    skin = _skin(layers) & sil_b
    lum_d = float(np.median(layers["beauty"][skin] @ REC709_Y))
    lum_b = float(np.median(img[..., :3][skin] @ REC709_Y))
    print(f"IoU {iou:.4f}; median skin luminance datagen {lum_d:.4f} Blender {lum_b:.4f} "
          f"({lum_b / lum_d - 1:+.1%})")
    assert abs(lum_b / lum_d - 1) <= 0.10

    # The eyeballs are textured in Blender too: both iris looks read this sample's eyeball
    # textures (the renderer's, see tests/test_usd_maps.py), and the eye pixels come out the
    # iris's warm colour as datagen's do (a loose check: ~35 eye pixels at 96^2; the cornea is a
    # clear shell in Blender, so brightness differs).
    eye_files = {f"{usd_path.stem}_eye_left.exr", f"{usd_path.stem}_eye_right.exr"}
    for side in ("Left", "Right"):
        got_images = set(report["material_images"][f"M_Iris{side}"])
        assert got_images and got_images <= eye_files, got_images
    from datagen.facemodel import PART_ID

    eye = np.isin(layers["segmentation"], [PART_ID["eye_left"], PART_ID["eye_right"]]) & sil_b
    rg_d = float(np.median(layers["beauty"][eye][:, 0] / np.maximum(layers["beauty"][eye][:, 1], 1e-6)))
    rg_b = float(np.median(img[..., 0][eye] / np.maximum(img[..., 1][eye], 1e-6)))
    print(f"eye pixels {int(eye.sum())}: median r/g datagen {rg_d:.3f} Blender {rg_b:.3f}")
    assert eye.sum() >= 20 and rg_d > 1.05 and abs(rg_b / rg_d - 1) <= 0.2


def test_blender_lights_the_same_side(bpy_python, make_manifest, tmp_path):
    """An environment bright on its +X half only (the DomeLight alone): the same side of the
    face is lit in both renders, and the median skin luminance is within 10 %; the dome turned
    180 degrees about +Y fails the side check."""
    from pxr import Usd

    from datagen.io import exr

    hdr = tmp_path / "hdr"
    hdr.mkdir()
    half = np.zeros((64, 128, 3), np.float32)
    half[:, :64] = 1.0  # OpenEXR/Mitsuba latlong: the left half of the image is the +X half
    exr.write_rgb_texture(hdr / "half_x.exr", half)
    usd_path, layers = _render_dataset(make_manifest, tmp_path / "ds", {
        "lights": {"environment": {"sources": ["hdr"], "hdr_dir": str(hdr), "intensity": [1.0, 1.0],
                                   "rotation_deg": [0.0, 0.0]},
                   "area": {"count": [0, 0]}, "point": {"count": [0, 0]}}})
    img, _ = _blender(bpy_python, usd_path, tmp_path / "blender")
    skin = _skin(layers) & (img[..., 3] > 0.5)
    ld, rd = _sides(layers["beauty"] @ REC709_Y, skin)
    lb, rb = _sides(img[..., :3] @ REC709_Y, skin)
    lum_d, lum_b = _median_skin(layers, img, skin)

    assert rd / ld > 1.5, f"datagen's render is not lit from +X ({ld:.4f} | {rd:.4f})"
    assert _same_side(ld, rd, lb, rb), \
        f"left|right datagen {ld:.4f}|{rd:.4f}, Blender {lb:.4f}|{rb:.4f}"

    # The same stage with the dome turned 180° about +Y must fail the check.
    turned = usd_path.with_name("turned.usdc")
    stage = Usd.Stage.Open(str(usd_path))
    stage.GetRootLayer().Export(str(turned))
    stage = Usd.Stage.Open(str(turned))
    (dome,) = [p for p in stage.Traverse() if p.GetTypeName() == "DomeLight"]
    attr = dome.GetAttribute("xformOp:rotateY")
    attr.Set(attr.Get() + 180.0)
    stage.Save()
    img2, _ = _blender(bpy_python, turned, tmp_path / "blender_turned")
    lt, rt = _sides(img2[..., :3] @ REC709_Y, skin)
    print(f"left|right datagen {ld:.4f}|{rd:.4f}, Blender {lb:.4f}|{rb:.4f}, "
          f"Blender turned dome {lt:.4f}|{rt:.4f}; median skin luminance datagen {lum_d:.4f} "
          f"Blender {lum_b:.4f} ({lum_b / lum_d - 1:+.1%})")
    assert not _same_side(ld, rd, lt, rt)
    assert abs(lum_b / lum_d - 1) <= 0.10


def _median_skin(layers, img, mask) -> tuple[float, float]:
    """Median linear luminance of the masked pixels: datagen's beauty, Blender's render."""
    return (float(np.median(layers["beauty"][mask] @ REC709_Y)),
            float(np.median(img[..., :3][mask] @ REC709_Y)))


def _same_side(ld, rd, lb, rb) -> bool:
    """Blender's right/left skin luminance ratio within half of datagen's (in log): the same
    side lit, by a comparable factor; a light mirrored or turned to the other side is off by
    twice datagen's log ratio and fails."""
    ref = np.log(rd / ld)
    return abs(np.log(rb / lb) - ref) < 0.5 * abs(ref)


def test_blender_area_light_lights_the_same_side(bpy_python, make_manifest, tmp_path):
    """One one-sided RectLight and no environment: the same side of the face is lit in both
    renders, and the median skin luminance is within 10 %; the same light mirrored through the
    YZ plane (x -> -x) fails the side check."""
    from pxr import Gf, Usd, UsdGeom

    usd_path, layers = _render_dataset(make_manifest, tmp_path / "ds", {
        "lights": {"environment": {"intensity": [0.0, 0.0]},
                   "area": {"count": [1, 1]}, "point": {"count": [0, 0]}}})
    img, _ = _blender(bpy_python, usd_path, tmp_path / "blender")
    skin = _skin(layers) & (img[..., 3] > 0.5)
    ld, rd = _sides(layers["beauty"] @ REC709_Y, skin)
    lb, rb = _sides(img[..., :3] @ REC709_Y, skin)
    lum_d, lum_b = _median_skin(layers, img, skin)
    assert abs(np.log(rd / ld)) > np.log(1.2), f"the light is not one-sided here: {ld}|{rd}"
    assert _same_side(ld, rd, lb, rb), \
        f"left|right datagen {ld:.4f}|{rd:.4f}, Blender {lb:.4f}|{rb:.4f}"

    mirrored = usd_path.with_name("mirrored.usdc")
    stage = Usd.Stage.Open(str(usd_path))
    stage.GetRootLayer().Export(str(mirrored))
    stage = Usd.Stage.Open(str(mirrored))
    (rect,) = [p for p in stage.Traverse() if p.GetTypeName() == "RectLight"]
    op = UsdGeom.Xformable(rect).GetOrderedXformOps()[0]
    flip = Gf.Matrix4d(-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1)
    op.Set(flip * op.Get() * flip)
    stage.Save()
    img2, _ = _blender(bpy_python, mirrored, tmp_path / "blender_mirrored")
    lm, rm = _sides(img2[..., :3] @ REC709_Y, skin)
    print(f"area light left|right datagen {ld:.4f}|{rd:.4f}, Blender {lb:.4f}|{rb:.4f}, "
          f"Blender mirrored light {lm:.4f}|{rm:.4f}; median skin luminance datagen {lum_d:.4f} "
          f"Blender {lum_b:.4f} ({lum_b / lum_d - 1:+.1%})")
    assert not _same_side(ld, rd, lm, rm)
    assert abs(lum_b / lum_d - 1) <= 0.10


def test_blender_animates_the_rig(bpy_python, make_manifest, tmp_path):
    """Imported with guides, the sample's rig (identity rig: identity baked into the rest
    shape, expression shape keys weighted by time samples) evaluates at frame 1 onto the
    posed Head, with every shape-key weight in [0, 1] and some non-zero."""
    usd_path, _ = _render_dataset(make_manifest, tmp_path / "ds", {
        "expression": {"presets": ["smile", "jaw_open"], "preset_probability": 1.0},
        "render": {"passes": ["alpha"]}})
    rep = _blender(bpy_python, usd_path, tmp_path / "blender_rig", "--rig")
    assert "error" not in rep, rep
    print(f"Blender rig vs posed head: max {rep['max_cm']:.3g} cm, mean {rep['mean_cm']:.3g} cm; "
          f"{rep['shape_keys']} shape keys, weights {rep['weights_min']:.3g}..{rep['weights_max']:.3g}")
    assert rep["shape_keys"] == 57
    assert 0.0 <= rep["weights_min"] and rep["weights_max"] <= 1.0 and rep["weights_max"] > 0.1
    assert rep["max_cm"] < 1e-3


def test_blender_shows_the_backplate_card_as_datagen_shows_the_plate(bpy_python, make_manifest, tmp_path):
    """A backplate sample's USD card (/World/Background/Plate, emitting the plate texture) is
    where datagen's camera rays that miss saw the plate: on the clear plate pixels Blender's
    render matches datagen's beauty pixel by pixel (a card flipped, shifted or scaled would put
    the plate's checker and its red-to-blue gradient elsewhere). No point light: Blender's
    import makes the point light's SphereLight 10^4 x too bright (see the point-light tests)."""
    from test_backgrounds import write_plate

    plates = tmp_path / "plates"
    plates.mkdir()
    write_plate(plates / "checker.png", w=192, h=144)
    usd_path, layers = _render_dataset(make_manifest, tmp_path / "ds", {
        "lights": {"point": {"count": [0, 0]}},
        "background": {"kinds": {"backplate": 1.0}, "backplate_dir": str(plates), "plate_zoom": [1.0, 1.0]}})
    img, report = _blender(bpy_python, usd_path, tmp_path / "blender")
    assert "Plate" in report["meshes"]
    clear = (layers["segmentation"] == 87) & (layers["alpha"] == 0)
    clear[1:-1, 1:-1] &= clear[:-2, 1:-1] & clear[2:, 1:-1] & clear[1:-1, :-2] & clear[1:-1, 2:]
    assert clear.sum() > 1000
    d, b = layers["beauty"][clear], img[..., :3][clear]
    rel = np.abs(b - d).sum(axis=1) / np.maximum(d.sum(axis=1), 1e-6)
    print(f"plate pixels {int(clear.sum())}: median per-pixel relative difference {np.median(rel):.4f}, "
          f"median luminance ratio {np.median(b @ REC709_Y) / np.median(d @ REC709_Y):.4f}")
    assert np.median(rel) < 0.1
    assert abs(np.median(b @ REC709_Y) / np.median(d @ REC709_Y) - 1) < 0.05
    # Upside down, the same comparison fails (the plate's top is red, its bottom blue).
    flipped = np.abs(img[::-1, :, :3][clear] - d).sum(axis=1) / np.maximum(d.sum(axis=1), 1e-6)
    assert np.median(flipped) > 0.3


def _point_light_only(bpy_python, make_manifest, tmp_path, *extra):
    """One point light and a black environment: (datagen's, Blender's) median skin luminance."""
    usd_path, layers = _render_dataset(make_manifest, tmp_path / "ds", {
        "lights": {"environment": {"intensity": [0.0, 0.0]}, "point": {"count": [1, 1]}, "area": {"count": [0, 0]}}})
    img, report = _blender(bpy_python, usd_path, tmp_path / "blender", *extra)
    (light,) = report["lights"]
    lum_d, lum_b = _median_skin(layers, img, _skin(layers) & (img[..., 3] > 0.5))
    print(f"point light only{' ' + ' '.join(extra) if extra else ''}: Blender light {light}; median skin "
          f"luminance datagen {lum_d:.5g}, Blender {lum_b:.5g} ({lum_b / lum_d:.4g}x)")
    assert lum_d > 0
    return lum_d, lum_b


def test_blender_point_light_with_its_radius_in_metres_lights_the_skin_as_datagen_does(
        bpy_python, make_manifest, tmp_path):
    """The USD's point light (a SphereLight of radius 0.05 cm and radiance I / (pi r^2), not
    treatAsPoint, unnormalized) is right: once the light's radius is converted to Blender's
    metres (`--light-radius-follows-scale`, the one conversion Blender 5.0's importer leaves
    out), Blender's median skin luminance is within 10 % of datagen's."""
    lum_d, lum_b = _point_light_only(bpy_python, make_manifest, tmp_path, "--light-radius-follows-scale")
    assert abs(lum_b / lum_d - 1) <= 0.10


@pytest.mark.xfail(strict=True, reason="known: Blender 5.0's USD importer copies a SphereLight's radius (scene "
                                       "units, cm) into the light as metres and Cycles ignores the 0.01 object "
                                       "scale for a point light's radius: 10^4 x too bright (9360 x measured)")
def test_blender_point_light_lights_the_skin_as_datagen_does(bpy_python, make_manifest, tmp_path):
    """One point light and a black environment, the importer's defaults: Blender's median skin
    luminance within 10 % of datagen's. Fails today (strict xfail: it reports when the import
    is fixed)."""
    lum_d, lum_b = _point_light_only(bpy_python, make_manifest, tmp_path)
    assert abs(lum_b / lum_d - 1) <= 0.10


def test_blender_shades_the_body_and_accessories_with_their_preview_materials(bpy_python, make_manifest, tmp_path):
    """Torso, garment (a v-neck T-shirt, so the chest shows), glasses, hat and the set carry
    UsdPreviewSurface looks (the renderer's own BSDFs stay in customData): Blender's median
    luminance of each part's interior pixels within 20 % of datagen's (without them Blender draws its
    default grey: a dark garment or a window-lit room comes out several times off)."""
    usd_path, layers = _render_dataset(make_manifest, tmp_path / "ds", {
        "camera": {"distance_cm": [80.0, 90.0]},
        "lights": {"point": {"count": [0, 0]}},
        "body": {"enabled": True}, "clothing": {"enabled": True, "necklines": {"vneck": 1.0}},
        "accessories": {"enabled": True, "glasses_probability": 1.0, "headwear_probability": 1.0},
        "background": {"kinds": {"set": 1.0}}})
    img, report = _blender(bpy_python, usd_path, tmp_path / "blender")
    for name in ("Torso", "Garment", "GlassesFrame", "Headwear", "Room"):
        assert report["meshes"][name]["materials"] == [f"{name}Look"], report["meshes"][name]
    # The fabrics' looks read the identity's repeating tiles (the print), not a mean colour.
    assert report["material_images"]["GarmentLook"] == ["garment_fabric.exr"], report["material_images"]
    assert report["material_images"]["HeadwearLook"] == ["headwear_fabric.exr"], report["material_images"]
    from scipy.ndimage import binary_erosion

    seg = layers["segmentation"]
    # Interior pixels only (a part's edge pixels mix it with its neighbours differently in the
    # two renderers' filters); the glasses' 1-2 px frame has no interior at this size.
    for part, pid in (("torso", 80), ("garment", 81), ("headwear", 84), ("set", 88)):
        on = binary_erosion(seg == pid)
        assert on.sum() >= 20, (part, int(on.sum()))
        lum_d = float(np.median(layers["beauty"][on] @ REC709_Y))
        lum_b = float(np.median(img[..., :3][on] @ REC709_Y))
        print(f"{part}: {int(on.sum())} px, median luminance datagen {lum_d:.4f} Blender {lum_b:.4f} ({lum_b / lum_d - 1:+.1%})")
        assert abs(lum_b / lum_d - 1) <= 0.20, part
