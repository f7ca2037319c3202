"""Reading a generated dataset back: one dict per sample, numpy or torch.

    ds = Dataset("out/quickstart", layers=["beauty", "depth", "triangle_id"])
    len(ds)                     # committed samples with status "ok"
    s = ds[0]                   # position 0..len-1, in sample-index order
    s["beauty"]                 # (H, W, 3) float32, linear Rec.709
    s["visible"]["face"]        # per-part layers (render pass part_masks): {part: (H, W)}
    s["landmarks68_xy"]         # (68, 2) pixels, origin at the top-left pixel's corner
    s["landmarks68_300w_xy"]    # the same 68 in 300-W semantics (also _xyz, _visible, _on_contour, _on_margin)
    s["camera"]["K"]            # (3, 3), same convention as sampling.CameraSpec
    ds.get(sample_index)        # by the dataset's own sample index
    ds.records                  # every index record, quarantined ones included

With torch=True layers become CHW tensors (float32; int64 for `triangle_id` and
`segmentation`, background triangle -1) and landmarks/camera become tensors. `as_torch_dataset()`
wraps a reader in a `torch.utils.data.Dataset`; use `collate` as the DataLoader's collate_fn
(the per-sample `params` records differ in their keys, so they are batched as lists).
torch is imported only when asked for: the package works without it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from . import exr as _exr
from .exr import LAYERS, read_exr
from .shards import DatasetLayout

INT_LAYERS = ("triangle_id", "mesh_triangle_id", "segmentation")
# Layers stored as one channel per part ("visible.face", ...): read back as {part: (H, W)}.
PART_LAYERS = tuple(getattr(_exr, "PART_LAYERS", {}))


def _is_variant(layer: str) -> bool:
    try:
        return layer not in LAYERS and bool(_exr.layer_spec(layer))
    except KeyError:
        return False


class Dataset:
    """Committed samples of a dataset directory (shards being written or quarantined are skipped)."""

    def __init__(self, root: str | os.PathLike, layers=None, torch: bool = False):
        self.root = Path(root)
        self.layout = DatasetLayout(self.root)
        if not self.layout.dataset_json.is_file():
            raise FileNotFoundError(f"{self.root}: no dataset.json (not a datagen dataset)")
        self.header = json.loads(self.layout.dataset_json.read_text())
        if layers is not None:
            layers = list(layers)
            unknown = [x for x in layers if x not in LAYERS and x not in PART_LAYERS and not _is_variant(x)]
            if unknown:
                raise ValueError(f"unknown layers {unknown}; known: {sorted(LAYERS) + sorted(PART_LAYERS)}")
        self.layers = layers
        self.torch = torch
        self.records: list[dict] = []  # every record of every committed shard, in sample order
        self._shard_of: dict[int, int] = {}
        for shard in self.layout.committed_shards():
            index = json.loads((self.layout.shard_dir(shard) / "index.json").read_text())
            for rec in index["samples"]:
                self.records.append(rec)
                self._shard_of[rec["index"]] = shard
        self.records.sort(key=lambda r: r["index"])
        self._ok = [r for r in self.records if r["status"] == "ok"]
        self._by_index = {r["index"]: r for r in self._ok}
        self._identity_cache: dict[str, dict] = {}

    # ------------------------------------------------------------------ access
    def __len__(self) -> int:
        return len(self._ok)

    @property
    def indices(self) -> list[int]:
        """Dataset sample indices of the readable samples, in the order positions use."""
        return [r["index"] for r in self._ok]

    @property
    def quarantined(self) -> list[dict]:
        return [r for r in self.records if r["status"] != "ok"]

    def __getitem__(self, pos: int) -> dict:
        n = len(self._ok)
        if not isinstance(pos, (int, np.integer)):
            raise TypeError(f"sample position must be an integer, got {type(pos).__name__}")
        if pos < 0:
            pos += n
        if not 0 <= pos < n:
            raise IndexError(f"position {pos} outside [0, {n})")
        return self._load(self._ok[pos])

    def get(self, sample_index: int) -> dict:
        """The sample whose dataset index is `sample_index` (KeyError if absent or quarantined)."""
        if sample_index not in self._by_index:
            raise KeyError(f"sample {sample_index} is not a committed ok sample of {self.root}")
        return self._load(self._by_index[sample_index])

    def iter_samples(self):
        for pos in range(len(self)):
            yield self[pos]

    __iter__ = iter_samples

    def shard_dir_of(self, sample_index: int) -> Path:
        return self.layout.shard_dir(self._shard_of[sample_index])

    # ------------------------------------------------------------------ loading
    def _identity(self, rel: str) -> dict:
        if rel not in self._identity_cache:
            d = self.root / rel
            info = json.loads((d / "identity.json").read_text())
            self._identity_cache[rel] = {
                "dir": str(d), "json": str(d / "identity.json"),
                "textures": {k: str(d / v) for k, v in info.get("textures", {}).items()},
            }
        return self._identity_cache[rel]

    def _load(self, rec: dict) -> dict:
        sdir = self.shard_dir_of(rec["index"])
        files = rec["files"]
        layers, _ = read_exr(sdir / files["exr"]["path"])
        if self.layers is not None:
            missing = [x for x in self.layers if x not in layers]
            if missing:
                raise KeyError(f"sample {rec['index']}: EXR has no layers {missing}; it has {sorted(layers)}")
            layers = {k: layers[k] for k in self.layers}
        cam = rec["params"]["camera"]
        K = np.array([[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]])
        lm = rec["landmarks68"]
        ident = self._identity(rec["identity_assets"])
        out = {
            "index": int(rec["index"]),
            **layers,
            "landmarks68_xy": np.asarray(lm["xy"], np.float64).reshape(-1, 2),
            "landmarks68_visible": np.asarray(lm["visible"], bool),
            "landmarks68_xyz": np.asarray(lm["xyz_world"], np.float64).reshape(-1, 3),
            **{f"{name}_{k}": np.asarray(rec[name][src], dt).reshape(shape)
               for name in ("landmarks68_300w",) if name in rec
               for k, src, dt, shape in (("xy", "xy", np.float64, (-1, 2)), ("visible", "visible", bool, (-1,)),
                                         ("xyz", "xyz_world", np.float64, (-1, 3)),
                                         ("on_contour", "on_contour", bool, (-1,)),
                                         ("on_margin", "on_margin", bool, (-1,)))
               if src in rec[name]},
            "camera": {"K": K, "world_from_camera": np.asarray(cam["world_from_camera"], np.float64),
                       "width": int(cam["width"]), "height": int(cam["height"])},
            "params": rec["params"],
            "paths": {"exr": str(sdir / files["exr"]["path"]), "usd": str(sdir / files["usd"]["path"]),
                      "env": str(sdir / files["env"]["path"]) if "env" in files else None,
                      "identity_dir": ident["dir"], "identity_json": ident["json"],
                      "identity_textures": dict(ident["textures"])},
        }
        if self.torch:
            out = _to_torch(out, list(layers))
        return out

    def as_torch_dataset(self):
        """A torch.utils.data.Dataset over the same samples (tensors, see the module docstring)."""
        return __getattr__("TorchDataset")(self.root, layers=self.layers)


def _to_torch(sample: dict, layer_names: list[str]) -> dict:
    import torch

    out = dict(sample)
    for name in layer_names:
        if isinstance(sample[name], dict):  # per-part masks: {part: (1, H, W) float32}
            out[name] = {k: torch.from_numpy(np.ascontiguousarray(np.asarray(v, np.float32)[None]))
                         for k, v in sample[name].items()}
            continue
        a = np.asarray(sample[name])
        if a.ndim == 2:
            a = a[None]
        else:
            a = np.moveaxis(a, -1, 0)
        dtype = np.int64 if name in INT_LAYERS else np.float32
        out[name] = torch.from_numpy(np.ascontiguousarray(a.astype(dtype)))
    out["landmarks68_xy"] = torch.from_numpy(sample["landmarks68_xy"].astype(np.float32))
    out["landmarks68_xyz"] = torch.from_numpy(sample["landmarks68_xyz"].astype(np.float32))
    out["landmarks68_visible"] = torch.from_numpy(sample["landmarks68_visible"].copy())
    for k in ("landmarks68_300w_xy", "landmarks68_300w_xyz", "landmarks68_300w_visible", "landmarks68_300w_on_contour",
              "landmarks68_300w_on_margin"):
        if k in sample:
            a = sample[k]
            out[k] = torch.from_numpy(a.copy() if a.dtype == bool else a.astype(np.float32))
    cam = sample["camera"]
    out["camera"] = {"K": torch.from_numpy(cam["K"].astype(np.float32)),
                     "world_from_camera": torch.from_numpy(cam["world_from_camera"].astype(np.float32)),
                     "width": cam["width"], "height": cam["height"]}
    return out


def collate(batch: list[dict]) -> dict:
    """DataLoader collate_fn: stacks tensors (and the camera's), keeps params/paths as lists."""
    import torch
    from torch.utils.data import default_collate

    out = {}
    for key in batch[0]:
        vals = [b[key] for b in batch]
        if key in ("params", "paths"):
            out[key] = vals
        elif key == "camera":
            out[key] = default_collate(vals)
        elif isinstance(vals[0], torch.Tensor):
            out[key] = torch.stack(vals)
        else:
            out[key] = default_collate(vals)
    return out


def _make_torch_dataset_class():
    from torch.utils.data import Dataset as _TorchBase

    class TorchDataset(_TorchBase):
        """torch.utils.data.Dataset of a datagen dataset directory (samples as tensor dicts)."""

        def __init__(self, root, layers=None):
            self.reader = Dataset(root, layers=layers, torch=True)

        def __len__(self):
            return len(self.reader)

        def __getitem__(self, pos):
            return self.reader[int(pos)]

    TorchDataset.__module__ = __name__
    return TorchDataset


def __getattr__(name):
    # Built on first use so that importing this module never imports torch; a module attribute
    # (not a closure) so DataLoader workers can pickle it.
    if name == "TorchDataset":
        if "TorchDataset" not in globals():
            globals()["TorchDataset"] = _make_torch_dataset_class()
        return globals()["TorchDataset"]
    raise AttributeError(name)
