"""datagen.io.dataset: the reader over the session's tiny dataset (real EXR files read back)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from datagen.io.dataset import Dataset
from datagen.io.exr import LAYERS
from datagen.io.shards import DatasetLayout
from datagen.sampling import CameraSpec, plan_sample


def test_len_order_and_keys(tiny_root, tiny_manifest, expected_layers):
    ds = Dataset(tiny_root)
    assert len(ds) == 3 and ds.indices == [0, 1, 2]
    assert [r["index"] for r in ds.records] == [0, 1, 2]
    s = ds[1]
    assert s["index"] == 1 and ds[-1]["index"] == 2
    assert expected_layers(tiny_manifest.render.passes) <= set(s)
    with pytest.raises(IndexError):
        ds[3]


def test_shapes_and_dtypes(tiny_root, tiny_manifest, expected_layers):
    w, h = tiny_manifest.camera.resolution
    for s in Dataset(tiny_root).iter_samples():
        for name in expected_layers(tiny_manifest.render.passes):
            if isinstance(s[name], dict):  # per-part layers
                assert s[name] and all(v.shape == (h, w) for v in s[name].values()), name
                continue
            n_ch = len(LAYERS[name][0])
            assert s[name].shape == ((h, w) if n_ch == 1 else (h, w, n_ch)), name
        assert s["beauty"].dtype == np.float32
        assert s["triangle_id"].dtype == np.int64 and s["triangle_id"].min() == -1
        assert s["landmarks68_xy"].shape == (68, 2)
        assert s["landmarks68_xyz"].shape == (68, 3)
        assert s["landmarks68_visible"].shape == (68,) and s["landmarks68_visible"].dtype == bool
        assert s["landmarks68_visible"].any()
        assert s["camera"]["K"].shape == (3, 3) and s["camera"]["world_from_camera"].shape == (4, 4)
        assert (s["camera"]["width"], s["camera"]["height"]) == (w, h)


def test_camera_consistent_with_record_and_landmarks(tiny_root, tiny_manifest):
    for s in Dataset(tiny_root):
        cam = s["params"]["camera"]
        K = s["camera"]["K"]
        assert np.array_equal(K, [[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
        # K and world_from_camera project the recorded 3D landmarks onto the recorded 2D ones.
        cfw = np.linalg.inv(s["camera"]["world_from_camera"])
        pc = s["landmarks68_xyz"] @ cfw[:3, :3].T + cfw[:3, 3]
        xy = (pc @ K.T)[:, :2] / pc[:, 2:3]
        np.testing.assert_allclose(xy, s["landmarks68_xy"], atol=1e-3)
        # ... and the record is the sampler's own plan for that index.
        spec = plan_sample(tiny_manifest, s["index"])
        np.testing.assert_allclose(K, spec.camera.K)
        assert CameraSpec.from_dict(cam).width == spec.camera.width


def test_paths_exist(tiny_root):
    s = Dataset(tiny_root).get(2)
    assert s["index"] == 2
    for key in ("exr", "usd", "env", "identity_dir", "identity_json"):
        assert s["paths"][key] and Path(s["paths"][key]).exists(), key
    assert s["paths"]["usd"].endswith("000000000002.usdc")
    assert set(s["paths"]["identity_textures"]) >= {"albedo", "roughness", "specular", "normal"}
    ident = json.loads(open(s["paths"]["identity_json"]).read())
    assert ident["identity_index"] == s["params"]["identity_index"] == 1


def test_layer_selection(tiny_root):
    ds = Dataset(tiny_root, layers=["depth", "triangle_id"])
    s = ds[0]
    assert not set(LAYERS) - {"depth", "triangle_id"} & set(s)
    assert {"depth", "triangle_id"} <= set(s)
    with pytest.raises(ValueError, match="unknown layers"):
        Dataset(tiny_root, layers=["bogus"])


def test_torch_tensors(tiny_root, tiny_manifest):
    torch = pytest.importorskip("torch")
    w, h = tiny_manifest.camera.resolution
    npy = Dataset(tiny_root)[0]
    t = Dataset(tiny_root, torch=True)[0]
    assert t["beauty"].shape == (3, h, w) and t["beauty"].dtype == torch.float32
    assert t["depth"].shape == (1, h, w)
    assert t["triangle_id"].dtype == torch.int64 and t["segmentation"].dtype == torch.int64
    assert torch.equal(t["triangle_id"][0], torch.from_numpy(npy["triangle_id"]))
    assert np.array_equal(t["normal"].permute(1, 2, 0).numpy(), npy["normal"])
    assert t["landmarks68_xy"].shape == (68, 2) and t["landmarks68_visible"].dtype == torch.bool
    assert t["camera"]["K"].shape == (3, 3)
    for name, v in npy.items():  # per-part layers (part_masks pass): {part: (1, H, W)}
        if isinstance(v, dict) and name not in ("camera", "params", "paths"):
            assert set(t[name]) == set(v)
            for part, m in v.items():
                assert t[name][part].shape == (1, h, w) and t[name][part].dtype == torch.float32
                assert np.array_equal(t[name][part][0].numpy(), m)


def test_torch_dataloader(tiny_root):
    torch = pytest.importorskip("torch")
    from datagen.io.dataset import collate

    tds = Dataset(tiny_root, layers=["beauty", "triangle_id"]).as_torch_dataset()
    assert isinstance(tds, torch.utils.data.Dataset) and len(tds) == 3
    batches = list(torch.utils.data.DataLoader(tds, batch_size=2, collate_fn=collate))
    assert [b["beauty"].shape[0] for b in batches] == [2, 1]
    b = batches[0]
    assert b["beauty"].shape[1:] == (3, 64, 64) and b["triangle_id"].dtype == torch.int64
    assert b["index"].tolist() == [0, 1] and len(b["params"]) == 2
    assert b["camera"]["K"].shape == (2, 3, 3)


def test_skips_quarantined_and_uncommitted(dataset_copy):
    lay = DatasetLayout(dataset_copy)
    index = json.loads((lay.shard_dir(0) / "index.json").read_text())
    index["samples"][0]["status"] = "quarantined"
    (lay.shard_dir(0) / "index.json").write_text(json.dumps(index))
    shutil.copytree(lay.shard_dir(1), lay.shards_dir / ".staging-000000000001-1-abcdef01")
    ds = Dataset(dataset_copy)
    assert ds.indices == [1, 2]
    assert [r["index"] for r in ds.quarantined] == [0]
    assert len(ds.records) == 3
    with pytest.raises(KeyError):
        ds.get(0)


def test_import_does_not_need_torch(tiny_root):
    code = ("import sys; from datagen.io.dataset import Dataset; "
            f"d = Dataset({str(tiny_root)!r}); d[0]; assert 'torch' not in sys.modules, 'torch imported'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
