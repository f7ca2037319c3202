"""eyes.tear_film: ICT's lacrimal-fluid strip rendered as a wet surface along the lid margins.
Real renders: the margin gets a brightness change where the film is, the rest of the face keeps
its pixels' values, off leaves the scene as it was; the dataset it writes validates from its
files (the film is the kit's own part, id 9, shown in the USD)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest


def _render(face_model, make_manifest, tmp_path, tear_film, seed=3, size=128, expression=None):
    from datagen.pipeline import Worker
    from datagen.sampling import plan_sample

    over = {"identity": {"spread": 0.0, "leading_spread": 0.0},
            "camera": {"resolution": [size, size], "fov_deg": [7.0, 7.0], "distance_cm": [70.0, 70.0],
                       "yaw_deg": [0.0, 0.0], "pitch_deg": [0.0, 0.0]},
            "head_pose": {"yaw_deg": [0.0, 0.0], "pitch_deg": [-4.0, -4.0], "roll_deg": [0.0, 0.0]},
            "lights": {"point": {"count": [1, 1]}, "area": {"count": [1, 1]}},
            "render": {"spp": 8, "sampler": "independent", "subsurface": False, "denoise": False,
                       "passes": ["beauty", "segmentation"],
                       "parts": ["face", "head_neck", "eye_socket", "eye_left", "eye_right"]},
            "eyes": {"extra_spp": 0}}
    if tear_film is not None:
        over["eyes"]["tear_film"] = tear_film
    m = make_manifest(over)
    w = Worker(m, tmp_path / f"ds_{tear_film}")
    w.model = face_model
    s = plan_sample(m, 0)
    s = dataclasses.replace(s, seeds={**s.seeds, "render": seed, "eyes": seed + 1})
    if expression is not None:
        s = dataclasses.replace(s, expression=expression)
    return m, w.render(s, complete=False)


def test_tear_film_changes_the_lid_margin_and_only_there(face_model, make_manifest, tmp_path, monkeypatch):
    from datagen.facemodel import PART_ID

    m_off, off = _render(face_model, make_manifest, tmp_path, False)
    m_on, on = _render(face_model, make_manifest, tmp_path, True)
    assert "lacrimal_fluid" not in m_off.rendered_parts and m_on.rendered_parts[-1] == "lacrimal_fluid"
    seg_off, seg_on = off.passes["segmentation"], on.passes["segmentation"]
    film = seg_on == PART_ID["lacrimal_fluid"]
    assert not (seg_off == PART_ID["lacrimal_fluid"]).any()
    assert film.sum() > 40  # a thin line along both eyes' margins at this zoom
    # it lies where the lid meets the eyeball: every film pixel touches an eye or lid pixel of the off render
    from scipy import ndimage

    near = ndimage.binary_dilation(np.isin(seg_off, (PART_ID["eye_left"], PART_ID["eye_right"])), iterations=3)
    assert near[film].mean() > 0.85  # (the strip also runs into the eye corners)
    lum = np.array([0.2126, 0.7152, 0.0722])
    l_off, l_on = off.passes["beauty"] @ lum, on.passes["beauty"] @ lum
    change = np.abs(l_on - l_off)[film].mean() / max(l_off[film].mean(), 1e-6)
    assert change > 0.1, change  # a visible change on the margin (same seeds, same sampler)
    # Its wet specular: the same film without water's specular lobe has duller highlights.
    from datagen.render import materials

    monkeypatch.setitem(materials.TEAR_FILM_BSDF, "specular", 0.0)
    _, matte = _render(face_model, make_manifest, tmp_path / "matte", True)
    l_matte = matte.passes["beauty"] @ lum
    assert np.array_equal(matte.passes["segmentation"], seg_on)
    r = (l_on[film] - l_matte[film]) / np.maximum(l_matte[film], 1e-3)
    # (measured: median +4 %, 9 % of the film's pixels +20 % or more: the grazing lid-edge ones)
    assert np.median(r) > 0.02 and (r > 0.2).mean() > 0.05, np.quantile(r, [0.5, 0.9])
    far = ~ndimage.binary_dilation(film, iterations=3) & (seg_off > 0)
    rel_far = np.abs(l_on - l_off)[far].mean() / l_off[far].mean()
    assert rel_far < 0.1 * change, (rel_far, change)  # the rest of the face: indirect light only


def test_off_is_the_scene_without_it(face_model, make_manifest, tmp_path):
    """tear_film = false (the default) adds nothing: the same bytes as a manifest without the field."""
    _, default = _render(face_model, make_manifest, tmp_path, None, size=64)
    _, off = _render(face_model, make_manifest, tmp_path, False, size=64)
    assert default.passes["beauty"].tobytes() == off.passes["beauty"].tobytes()
    assert default.passes["segmentation"].tobytes() == off.passes["segmentation"].tobytes()


def test_meniscus_normals_turn_from_the_lid_to_the_eyeball(face_model):
    from datagen.render.contributors.eyes import EyesContributor
    from datagen.render.scene import _Posed, vertex_normals

    parts = ["face", "eye_left", "eye_right", "lacrimal_fluid"]
    c = EyesContributor(face_model.topology, parts)
    (g,) = c._tear
    pts = face_model.neutral.astype(np.float64)
    from datagen.facemodel import PART_ID

    tris = face_model.topology.triangles[np.isin(face_model.topology.tri_part, [PART_ID[p] for p in parts])]
    n = c.meniscus_normals(g, _Posed(pts, vertex_normals(pts, tris)))
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    from scipy.spatial import cKDTree

    p = pts[g.pos_index]
    d, near = cKDTree(pts[c._lid_verts]).query(p)
    lid_n = vertex_normals(pts, tris)[c._lid_verts[near]]
    on_lid = d < 1e-4  # the strip's lid edge sits on the lid's vertices: their normal
    assert on_lid.sum() > 50 and np.allclose(n[on_lid], lid_n[on_lid], atol=1e-4)
    wide = d > 0.08  # its eye edge: the eyeball's radial normal, not the lid's
    assert wide.sum() > 20 and np.mean(np.sum(n[wide] * lid_n[wide], axis=1)) < 0.99


@pytest.mark.parametrize("over", [{"eyes": {"tear_film": True}, "render": {"parts": ["face", "head_neck"]}},
                                  {"eyes": {"tear_film": "yes"}}])
def test_bad_tear_film_settings_name_their_field(make_manifest, over):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError, match=r"eyes\.tear_film"):
        make_manifest(over)


def test_a_dataset_with_the_tear_film_validates(make_manifest, tmp_path):
    """The film's pixels carry the kit's lacrimal_fluid id; the validator re-casts the sample's
    USD (where the part is no longer a hole) and finds the same labels and depth."""
    from datagen.executors.local import run_job
    from datagen.io.exr import read_exr
    from datagen.validate import validate_dataset

    m = make_manifest({"job": {"samples": 1, "shard_size": 1}, "identity": {"count": 1},
                       "camera": {"resolution": [96, 96], "fov_deg": [9.0, 9.0]},
                       "render": {"parts": ["face", "head_neck", "eye_socket", "eye_left", "eye_right"]},
                       "eyes": {"tear_film": True}})
    root = tmp_path / "ds"
    run_job(m, root, workers=1)
    rep = validate_dataset(root)
    assert rep.ok, rep
    legend = json.loads((root / "dataset.json").read_text())
    assert "lacrimal_fluid" in json.dumps(legend)
    exr = next(root.glob("shards/*/*[0-9].exr"))
    assert (read_exr(exr)[0]["segmentation"] == 9).any()
