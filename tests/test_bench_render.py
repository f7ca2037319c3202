"""`datagen bench render` on a quickstart sample with long hair: the skin and the strand pixels
each get their error against a higher-spp reference and their own Pareto front."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def test_bench_render_measures_strand_pixels_too(tmp_path):
    out = tmp_path / "bench"
    proc = subprocess.run([sys.executable, "-m", "datagen", "bench", "render", "--sample", "4", "--resolution", "64",
                           "--spp", "1,16", "--samplers", "multijitter", "--reference-spp", "64", "--repeats", "1",
                           "--out", str(out)], cwd=REPO, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads((out / "bench_render.json").read_text())
    assert res["hair_pixels"] > 50  # sample 4 is the long-haired identity
    rows = {(r["spp"], r["denoise"]): r for r in res["rows"]}
    for r in rows.values():
        assert {"hair_psnr_db", "hair_rel_rmse", "hair_detail"} <= set(r)
    # More samples and the denoiser bring the strand pixels closer to the reference, as the skin.
    for key in ("psnr_db", "hair_psnr_db", "hair_detail"):
        assert rows[(16, True)][key] > rows[(1, False)][key], key
    assert any(r.get("hair_pareto") for r in res["rows"]) and any(r.get("pareto") for r in res["rows"])
    assert (out / "bench_render.png").stat().st_size > 0
    assert "Pareto front on the hair pixels" in proc.stdout
