"""Layering: parsing a manifest starts no renderer; the pure sampler rules are Mitsuba's."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def test_parsing_and_planning_a_manifest_imports_no_renderer_or_torch():
    code = (
        "import sys, tomllib\n"
        "from datagen.manifest import load_manifest\n"
        "from datagen.sampling import plan_sample\n"
        f"m = load_manifest({str(REPO / 'manifests' / 'quickstart.toml')!r})\n"
        "plan_sample(m, 3)\n"
        "heavy = sorted(n for n in ('mitsuba', 'drjit', 'torch', 'pxr', 'OpenEXR') if n in sys.modules)\n"
        "print(','.join(heavy))\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"manifest parsing imported {out.stdout.strip()}"


@pytest.mark.parametrize("sampler", ["independent", "stratified", "multijitter", "orthogonal", "ldsampler"])
def test_pure_sample_count_rules_match_mitsuba(sampler):
    from datagen.render.mitsuba_env import mitsuba
    from datagen.samplers import sampler_sample_count

    mi = mitsuba()
    level = mi.log_level()
    mi.set_log_level(mi.LogLevel.Error)  # Mitsuba warns about every count it rounds
    try:
        probe = mi.load_dict({"type": sampler, "sample_count": 4}).fork()
        for spp in range(1, 1025):
            probe.set_sample_count(spp)
            assert sampler_sample_count(sampler, spp) == int(probe.sample_count()), (sampler, spp)
    finally:
        mi.set_log_level(level)


def test_a_rounded_spp_is_refused_with_the_count_the_sampler_would_use(make_manifest):
    from datagen.errors import ManifestError

    with pytest.raises(ManifestError, match=r"render\.spp.*would use 35"):
        make_manifest({"render": {"spp": 32, "sampler": "multijitter"}})
    assert make_manifest({"render": {"spp": 35, "sampler": "multijitter"}}).render.spp == 35


def _imports(rel: str) -> set[str]:
    import ast

    src = (REPO / "datagen" / rel).read_text()
    return {n.module for n in ast.walk(ast.parse(src)) if isinstance(n, ast.ImportFrom) and n.module}


def test_the_two_old_import_cycles_stay_gone():
    # executors: Ray uses the shared worker/retry module, never the local executor
    assert not {"local", "executors.local"} & _imports("executors/ray_executor.py")
    # manifest <-> sampling: the manifest reads names from core, not from the sampler
    assert "sampling" not in _imports("manifest.py") and "manifest" in _imports("sampling.py")
