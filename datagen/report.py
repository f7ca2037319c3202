"""Job-level products read back from what was written: dataset card and contact sheet."""

from __future__ import annotations

import json
from collections import Counter

import numpy as np

from .display import contact_sheet, meter_light_exposure, to_display, to_uint8, write_png
from .io.exr import read_exr
from .io.shards import DatasetLayout, write_json_atomic


def iter_index(layout: DatasetLayout):
    for shard in layout.committed_shards():
        index = json.loads((layout.shard_dir(shard) / "index.json").read_text())
        for s in index["samples"]:
            yield shard, s


def _stats(values) -> dict:
    a = np.asarray(values, float)
    if a.size == 0:
        return {"n": 0}
    return {"n": int(a.size), "min": float(a.min()), "max": float(a.max()), "mean": float(a.mean()),
            "std": float(a.std()), "quantiles_5_50_95": [float(q) for q in np.quantile(a, [0.05, 0.5, 0.95])]}


def dataset_card(layout: DatasetLayout) -> dict:
    """Summary of the sampled distributions (what a user checks before training on it)."""
    rows = [s for _, s in iter_index(layout)]
    p = [r["params"] for r in rows]
    card = {
        "samples": len(rows),
        "status": dict(Counter(r["status"] for r in rows)),
        "identities": len({x["identity_index"] for x in p}),
        "expression_presets": dict(Counter(x["expression_preset"] for x in p)),
        "active_blendshapes_per_sample": _stats([len(x["expression"]) for x in p]),
        "head_yaw_deg": _stats([x["head_pose"]["yaw_pitch_roll_deg"][0] for x in p]),
        "head_pitch_deg": _stats([x["head_pose"]["yaw_pitch_roll_deg"][1] for x in p]),
        "head_roll_deg": _stats([x["head_pose"]["yaw_pitch_roll_deg"][2] for x in p]),
        "camera_focal_px": _stats([x["camera"]["fx"] for x in p]),
        "camera_distance_cm": _stats([float(np.linalg.norm(np.asarray(x["camera"]["world_from_camera"])[:3, 3]))
                                      for x in p]),
        "environment_sources": dict(Counter(x["lights"][0]["source"] for x in p)),
        "point_lights": dict(Counter(sum(l["type"] == "point" for l in x["lights"]) for x in p)),
        "area_lights": dict(Counter(sum(l["type"] == "area" for l in x["lights"]) for x in p)),
        "melanin": _stats([x["appearance"]["melanin"] for x in p]),
        "haemoglobin": _stats([x["appearance"]["haemoglobin"] for x in p]),
        "visible_landmarks": _stats([sum(r["landmarks68"]["visible"]) for r in rows]),
    }
    return card


def write_job_reports(layout: DatasetLayout, max_sheet: int = 16) -> None:
    write_json_atomic(layout.root / "dataset_card.json", dataset_card(layout))
    tiles = []
    for shard, s in iter_index(layout):
        if len(tiles) >= max_sheet:
            break
        if s["status"] != "ok" or "exr" not in s["files"]:
            continue
        layers, _ = read_exr(layout.shard_dir(shard) / s["files"]["exr"]["path"])
        if "beauty" not in layers:
            continue
        mask = layers.get("skin_mask")
        # metered on the light, so the sheet shows each identity's skin tone (not every face at one lightness)
        exposure = meter_light_exposure(layers["beauty"], mask, layers.get("albedo"))
        tile = to_uint8(to_display(layers["beauty"], exposure))
        if "composite" in layers:  # render | composite side by side
            tile = np.concatenate([tile, to_uint8(to_display(layers["composite"], exposure))], axis=1)
        tiles.append(tile)
    if tiles:
        write_png(layout.root / "contact_sheet.png", contact_sheet(tiles))
