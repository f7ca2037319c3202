"""`datagen assets import-ict`: a synthetic ICT-FaceKit written from the shared reference
archive must convert back to it bit for bit and verify; broken kits must fail clearly."""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest

from datagen.assets import ict_import as ict
from datagen.errors import AssetError

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "assets"
REF_NPZ = SHARED / "ict_face_model_light.npz"
REF_LICENSE = SHARED / "ICT-FaceKit-LICENSE.txt"

needs_ref = pytest.mark.skipif(not REF_NPZ.is_file(), reason="shared reference npz not available")


# --------------------------------------------------------------------------------------------
# Synthetic kit writer
# --------------------------------------------------------------------------------------------


def _structure_text(ref) -> str:
    """vt lines, then polygons grouped by `usemtl`, as `v/vt` corners (1-based)."""
    uvs = ref["uvs"].astype(np.float64)
    counts = ref["face_vertex_counts"].astype(np.int64)
    vi = ref["face_vertex_indices"].astype(np.int64) + 1
    ti = ref["face_uv_indices"].astype(np.int64) + 1
    mat = ref["face_material"]
    names = [str(s) for s in ref["material_names"]]
    corners = np.char.add(np.char.add(vi.astype(str), "/"), ti.astype(str))
    offs = np.concatenate([[0], np.cumsum(counts)])
    out = [("vt %.9g %.9g\n" * len(uvs)) % tuple(uvs.ravel().tolist())]  # exact for float32
    cur = None
    for k in range(len(counts)):
        if mat[k] != cur:
            cur = mat[k]
            out.append(f"usemtl {names[cur]}\n")
        out.append("f " + " ".join(corners[offs[k]:offs[k + 1]]) + "\n")
    return "".join(out)


HEADER = "# synthetic ICT-FaceKit mesh for tests\n\nmtllib ICTFaceModelMaterial.mtl\n"


def _vertex_text(coords: np.ndarray) -> bytes:
    return (("v %s %s %s\n" * len(coords)) % tuple(coords.ravel().tolist())).encode()


def _target_coords(nstr: np.ndarray, neutral64: np.ndarray, delta16: np.ndarray) -> np.ndarray:
    """Decimal coordinates whose float64 difference from the neutral's rounds to exactly
    `delta16` (bit for bit, signed zeros included).

    The neutral is written with 9 significant digits (enough for float32) and parsed as
    `neutral64`; a changed coordinate is neutral64 + d written with 10 digits, an error of at
    most 5e-9 cm for |x| < 100, below half of the smallest float16 step (2.98e-8), so the
    difference rounds back to d. +0 keeps the neutral's text (difference exactly +0); -0 is
    written 1e-8 below the neutral (a negative difference that rounds to -0)."""
    d = delta16.astype(np.float64)
    negzero = (delta16 == 0) & np.signbit(delta16)
    t = np.where(negzero, neutral64 - 1e-8, neutral64 + d)
    assert np.abs(t).max() < 100
    out = nstr.copy()
    changed = (d != 0) | negzero
    out[changed] = ["%.10g" % x for x in t[changed].tolist()]
    return out


def write_kit(root: Path, ref, *, with_indices: bool = True, with_license: bool = True) -> Path:
    model = root / "FaceXModel"
    model.mkdir(parents=True)
    nstr = np.array(["%.9g" % x for x in ref["neutral"].astype(np.float64).ravel().tolist()],
                    dtype=object).reshape(-1, 3)
    neutral64 = np.array([float(x) for x in nstr.ravel()]).reshape(-1, 3)
    assert np.array_equal(neutral64.astype(np.float32), ref["neutral"])
    head = HEADER.encode()
    tail = _structure_text(ref).encode()
    (model / ict.NEUTRAL_FILE).write_bytes(head + _vertex_text(nstr) + tail)
    modes = [(str(n), a) for n, a in zip(ref["identity_names"], ref["identity_deltas"])]
    modes += [(str(n), a) for n, a in zip(ref["expression_names"], ref["expression_deltas"])]
    for name, delta in modes:
        coords = _target_coords(nstr, neutral64, delta)
        (model / f"{name}.obj").write_bytes(head + _vertex_text(coords) + tail)
    if with_indices:
        cfg = {
            "expressions": [str(n) for n in ref["expression_names"][:53]],
            "idx_to_fitting_verts": ref["fitting_vertices"].tolist(),
            "idx_to_rigid_verts": ref["rigid_vertices"].tolist(),
            "idx_to_landmark_verts": ref["landmarks_multipie68"].tolist(),
        }
        (model / ict.KIT_INDICES_FILE).write_text(json.dumps(cfg))
    if with_license:
        shutil.copyfile(REF_LICENSE, root / "LICENSE")
    return root


def linked_copy(src: Path, dst: Path) -> Path:
    """Copy a kit with hard links (fast); files to change must be unlinked, not edited."""
    for p in src.rglob("*"):
        q = dst / p.relative_to(src)
        if p.is_dir():
            q.mkdir(parents=True, exist_ok=True)
        else:
            q.parent.mkdir(parents=True, exist_ok=True)
            os.link(p, q)
    return dst


def replace_file(path: Path, data: bytes) -> None:
    path.unlink()
    path.write_bytes(data)


@pytest.fixture(scope="module")
def ref():
    if not REF_NPZ.is_file():
        pytest.skip("shared reference npz not available")
    with np.load(REF_NPZ) as d:
        return {k: d[k] for k in d.files}


@pytest.fixture(scope="module")
def kit(tmp_path_factory, ref):
    t = time.perf_counter()
    root = write_kit(tmp_path_factory.mktemp("kit") / "ICT-FaceKit", ref)
    print(f"\nsynthetic kit written in {time.perf_counter() - t:.1f} s")
    return root


def _assert_same_as_reference(npz_path: Path, ref) -> None:
    with np.load(npz_path) as got:
        assert list(got.files) == list(ref)
        for k, want in ref.items():
            g = got[k]
            assert g.dtype == want.dtype, k
            assert g.shape == want.shape, k
            assert g.tobytes() == want.tobytes(), f"{k} differs from the reference"


# --------------------------------------------------------------------------------------------
# Full conversions
# --------------------------------------------------------------------------------------------


@needs_ref
def test_import_reproduces_reference_and_verifies(kit, ref, tmp_path):
    out = tmp_path / "cache" / "datagen" / ict.MODEL_FILENAME
    seen = []
    t = time.perf_counter()
    rep = ict.import_ict(kit, out, progress=lambda d, n, name: seen.append((d, n, name)))
    print(f"\nimport of 158 OBJs: {time.perf_counter() - t:.1f} s")
    assert rep.verified and rep.status == "verified" and rep.mismatches == []
    assert rep.n_vertices == 26719 and rep.n_identities == 100 and rep.n_expressions == 57
    assert seen[-1][0] == seen[-1][1] == 158
    _assert_same_as_reference(out, ref)
    assert not list(out.parent.glob("*.tmp"))

    prov = json.loads(rep.provenance_path.read_text())
    assert rep.provenance_path.name == out.name + ".provenance.json"
    assert prov["verified"] is True
    model = kit / "FaceXModel"
    objs = sorted(p.name for p in model.glob("*.obj"))
    assert len(objs) == 158
    for name in objs:
        assert prov["inputs"][name] == hashlib.sha256((model / name).read_bytes()).hexdigest()
    assert prov["output"]["sha256"] == hashlib.sha256(out.read_bytes()).hexdigest()
    assert prov["arrays_sha256"] == ict.REFERENCE_ARRAY_SHA256
    # the MIT licence travels with the data
    assert rep.license_path == out.parent / ict.LICENSE_OUT_NAME
    assert rep.license_path.read_bytes() == (kit / "LICENSE").read_bytes()

    # and the project can load it
    from datagen.facemodel import FaceModel

    fm = FaceModel(out)
    assert fm.n_identity == 100 and fm.n_expression == 57


@needs_ref
def test_zip_of_release_imports_and_verifies(kit, ref, tmp_path):
    zpath = tmp_path / "ICT-FaceKit-master.zip"
    with zipfile.ZipFile(zpath, "w", zipfile.ZIP_STORED) as zf:
        for p in sorted(kit.rglob("*")):
            if p.is_file():
                zf.write(p, "ICT-FaceKit-master/" + p.relative_to(kit).as_posix())
    out = tmp_path / "out" / "model.npz"
    rep = ict.import_ict(zpath, out)
    assert rep.verified
    _assert_same_as_reference(out, ref)
    prov = json.loads(rep.provenance_path.read_text())
    assert prov["source_sha256"] == hashlib.sha256(zpath.read_bytes()).hexdigest()
    assert len([k for k in prov["inputs"] if k.endswith(".obj")]) == 158
    assert (out.parent / ict.LICENSE_OUT_NAME).is_file()


@needs_ref
def test_perturbed_kit_without_verification_writes_unverified(kit, tmp_path):
    bad = linked_copy(kit, tmp_path / "kit")
    p = bad / "FaceXModel" / "jawOpen.obj"
    data = p.read_bytes()
    i = data.index(b"\nv ") + 1
    j = data.index(b"\n", i)
    replace_file(p, data[:i] + b"v 1.5 2.5 3.5" + data[j:])
    (bad / "LICENSE").unlink()
    out = tmp_path / "out.npz"
    with pytest.warns(ict.AssetWarning) as rec:
        rep = ict.import_ict(bad, out, verify=False)
    msgs = " ".join(str(w.message) for w in rec)
    assert "does NOT match" in msgs and "LICENSE" in msgs
    assert not rep.verified and "jawOpen" in rep.mismatches
    assert "expression_deltas" in rep.mismatches
    prov = json.loads(rep.provenance_path.read_text())
    assert prov["verified"] is False and "jawOpen" in prov["mismatches"]
    assert out.is_file() and rep.license_path is None


# --------------------------------------------------------------------------------------------
# Broken kits (all fail before or at the first target OBJ: fast)
# --------------------------------------------------------------------------------------------


@needs_ref
def test_perturbed_vertex_fails_verification(kit, tmp_path):
    bad = linked_copy(kit, tmp_path / "kit")
    p = bad / "FaceXModel" / "identity000.obj"
    lines = p.read_bytes().split(b"\n")
    k = next(i for i, ln in enumerate(lines) if ln.startswith(b"v ")) + 500
    x, y, z = (float(s) for s in lines[k].split()[1:])
    lines[k] = b"v %r %r %r" % (x + 0.01, y, z)
    replace_file(p, b"\n".join(lines))
    out = tmp_path / "out.npz"
    with pytest.raises(AssetError, match=r"verification failed.*identity000\.obj.*--no-verify"):
        ict.import_ict(bad, out)
    assert not out.exists()


@needs_ref
def test_perturbed_neutral_fails_fast(kit, tmp_path):
    bad = linked_copy(kit, tmp_path / "kit")
    p = bad / "FaceXModel" / ict.NEUTRAL_FILE
    replace_file(p, _shift_first_vertex(p.read_bytes()))
    calls = []
    with pytest.raises(AssetError, match=r"array 'neutral'"):
        ict.import_ict(bad, tmp_path / "out.npz", progress=lambda *a: calls.append(a))
    assert calls == []  # stopped before reading any morph target


def _shift_first_vertex(data: bytes) -> bytes:
    i = data.index(b"\nv ") + 1
    j = data.index(b"\n", i)
    x, y, z = (float(s) for s in data[i + 2:j].split())
    return data[:i] + b"v %r %r %r" % (x, y + 0.5, z) + data[j:]


@needs_ref
def test_missing_expression_is_named(kit, tmp_path):
    bad = linked_copy(kit, tmp_path / "kit")
    (bad / "FaceXModel" / "jawOpen.obj").unlink()
    (bad / "FaceXModel" / "identity042.obj").unlink()
    with pytest.raises(AssetError, match=r"identity042\.obj.*jawOpen\.obj"):
        ict.import_ict(bad, tmp_path / "out.npz")


@needs_ref
def test_missing_neutral_and_folder(kit, tmp_path):
    with pytest.raises(AssetError, match="does not exist"):
        ict.import_ict(tmp_path / "nowhere", tmp_path / "out.npz")
    bad = linked_copy(kit, tmp_path / "kit")
    (bad / "FaceXModel" / ict.NEUTRAL_FILE).unlink()
    with pytest.raises(AssetError, match=ict.NEUTRAL_FILE):
        ict.import_ict(bad, tmp_path / "out.npz")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(AssetError, match="FaceXModel"):
        ict.import_ict(empty, tmp_path / "out.npz")


@needs_ref
def test_topology_mismatch_polygon(kit, tmp_path):
    bad = linked_copy(kit, tmp_path / "kit")
    p = bad / "FaceXModel" / "identity000.obj"
    data = p.read_bytes()
    i = data.index(b"\nf ") + 1
    j = data.index(b"\n", i)
    corners = data[i + 2:j].split()
    corners[0], corners[1] = corners[1], corners[0]
    replace_file(p, data[:i] + b"f " + b" ".join(corners) + data[j:])
    with pytest.raises(AssetError, match=r"identity000\.obj: topology differs.*polygon 0"):
        ict.import_ict(bad, tmp_path / "out.npz")


@needs_ref
def test_topology_mismatch_vertex_count(kit, tmp_path):
    bad = linked_copy(kit, tmp_path / "kit")
    p = bad / "FaceXModel" / "identity000.obj"
    data = p.read_bytes()
    i = data.rindex(b"\nv ") + 1
    j = data.index(b"\n", i) + 1
    replace_file(p, data[:i] + data[j:])
    with pytest.raises(AssetError, match=r"identity000\.obj.*26718 vertices.*26719"):
        ict.import_ict(bad, tmp_path / "out.npz")


# --------------------------------------------------------------------------------------------
# OBJ parser, CLI wiring, defaults (no reference needed)
# --------------------------------------------------------------------------------------------


def test_parse_obj_handles_variants(tmp_path):
    p = tmp_path / "m.obj"
    p.write_text(
        "# comment\n\nmtllib a.mtl\no thing\n"
        "v 0 0 0\nv 1 0 0\nv 1 1 0\n  v 0 1 0 1.0\n"
        "vt 0 0\nvt 1 0\nvt 1 1 0\nvt 0 1\nvn 0 0 1\n"
        "usemtl A\ns 1\nf 1/1/1 2/2/1 3/3/1 4/4/1\n"
        "usemtl B\nf -4/-4 -2/-2 -1/-1\n"
        "g other\nusemtl A\nf 1//1 3//1 4//1\nf 1 2 3\nf 2/2 3 4/4/1\n"
    )
    m = ict.parse_obj(p)
    assert m.positions.dtype == np.float64 and m.positions.shape == (4, 3)
    assert m.positions[3].tolist() == [0.0, 1.0, 0.0]
    assert m.uvs.shape == (4, 2) and m.uvs[2].tolist() == [1.0, 1.0]
    assert m.face_vertex_counts.tolist() == [4, 3, 3, 3, 3]
    assert m.face_vertex_indices.tolist() == [0, 1, 2, 3, 0, 2, 3, 0, 2, 3, 0, 1, 2, 1, 2, 3]
    assert m.face_uv_indices.tolist() == [0, 1, 2, 3, 0, 2, 3, -1, -1, -1, -1, -1, -1, 1, -1, 3]
    assert m.material_names == ["A", "B"]
    assert m.face_material.tolist() == [0, 1, 0, 0, 0]


def test_parse_obj_fast_paths_agree_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(50, 3)) * 10
    p = tmp_path / "a.obj"
    p.write_text("".join("v %r %r %r\n" % tuple(r) for r in pos.tolist())
                 + "vt 0.5 0.5\n" + "f 1/1/1 2/1/1 3/1/1\nf 4/1/1 5/1/1 6/1/1 7/1/1\n")
    m = ict.parse_obj(p)
    assert np.array_equal(m.positions, pos)  # exact decimal round trip
    assert m.face_vertex_indices.tolist() == [0, 1, 2, 3, 4, 5, 6]
    p.write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")
    with pytest.raises(AssetError, match="out of range"):
        ict.parse_obj(p)
    p.write_text("version https://git-lfs.github.com/spec/v1\noid sha256:00\n")
    with pytest.raises(AssetError, match="Git LFS"):
        ict.parse_obj(p)


def test_default_output_path_uses_xdg_cache(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert ict.default_output_path() == tmp_path / "datagen" / "ict_face_model_light.npz"
    from datagen import facemodel

    assert ict.default_output_path() in facemodel.default_model_candidates()


def test_cli_parser_and_errors(tmp_path, capsys):
    top = argparse.ArgumentParser(prog="datagen assets")
    sub = top.add_subparsers(dest="cmd")
    ict.add_import_ict_parser(sub)
    args = top.parse_args(["import-ict", str(tmp_path / "kit.zip"), "--out", "x.npz", "--no-verify"])
    assert args.func is ict.run_import_ict and args.no_verify and args.out == "x.npz"
    assert ict.main_import_ict([str(tmp_path / "missing")]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(AssetError, match=r"\.npz"):
        ict.import_ict(tmp_path, tmp_path / "out.txt")
