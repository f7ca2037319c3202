"""Convert the official ICT-FaceKit release (its ``FaceXModel/`` OBJ files) into the compact
``ict_face_model_light.npz`` archive that `datagen.facemodel.FaceModel` reads.

Usage: ``datagen assets import-ict PATH [--out FILE] [--indices FILE] [--no-verify]`` where PATH
is the kit's root folder, its ``FaceXModel/`` folder, or a ``.zip`` of the release.

What the kit holds and how it becomes the archive
-------------------------------------------------
* ``generic_neutral_mesh.obj``: the neutral; gives ``neutral`` (float32), ``uvs`` (float32), the
  polygon lists (``face_vertex_counts`` int8, ``face_vertex_indices`` / ``face_uv_indices`` int32)
  and ``face_material`` (int8 index into ``material_names``, in ``usemtl`` first-use order).
* ``identity000.obj`` ... ``identity099.obj``: each identity mode at +1 std. Stored as
  ``float16(identity - neutral)``, the difference taken in float64 on the parsed OBJ values.
* one OBJ per expression shape (ARKit names, `EXPRESSION_NAMES`; the last four are optional),
  stored the same way as ``expression_deltas``.
* ``vertex_indices.json`` (the kit's own file): ``idx_to_landmark_verts``,
  ``idx_to_rigid_verts`` and ``idx_to_fitting_verts``. A sidecar (`SIDECAR_NAMES`) in the kit or
  an explicit ``--indices FILE`` takes precedence; both may use those keys or the archive's own
  names (``landmarks_multipie68``, ``rigid_vertices``, ``fitting_vertices``). Without any of them
  the landmarks fall back to `LANDMARKS_MULTIPIE68` and the rigid / fitting lists are empty (with
  a warning).

Verification
------------
Every produced array is hashed (`array_digest`: sha256 of dtype, shape and C-order bytes) and
compared with `REFERENCE_ARRAY_SHA256`, the digests of the reference conversion of the
official release. Each mode is also compared, as soon as its OBJ has been read, with
`REFERENCE_MODE_SHA256_16` so that a wrong file is named at once. The comparison is bit-exact:
float64 parsing of the OBJ decimals is correctly rounded and float64 -> float16 is one rounding,
so the same inputs always give the same bits (checked against samples of the official OBJs).
A mismatch raises `AssetError` unless ``verify=False`` / ``--no-verify``, in which case the
archive is written anyway and its provenance records ``"verified": false``.

The reference digests belong to the release whose neutral starts ``v 0 -2.48251 11.8387`` (six
significant digits, 2020 layout). Later revisions of the repository renumbered vertices and
print more digits; they convert fine with ``--no-verify`` but cannot verify.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
import warnings
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import AssetError, DatagenError
from ..hashing import sha256_file as _file_sha256

__all__ = [
    "ObjMesh",
    "ImportReport",
    "AssetWarning",
    "parse_obj",
    "import_ict",
    "array_digest",
    "default_output_path",
    "add_import_ict_parser",
    "run_import_ict",
    "main_import_ict",
    "EXPRESSION_NAMES",
    "OPTIONAL_EXPRESSIONS",
    "IDENTITY_NAMES",
    "LANDMARKS_MULTIPIE68",
    "REFERENCE_ARRAY_SHA256",
    "REFERENCE_MODE_SHA256_16",
]

MODEL_FILENAME = "ict_face_model_light.npz"
NEUTRAL_FILE = "generic_neutral_mesh.obj"
LICENSE_OUT_NAME = "ICT-FaceKit-LICENSE.txt"
KIT_INDICES_FILE = "vertex_indices.json"  # ships in the kit's FaceXModel/ folder
# A project-side sidecar with the vertex lists, looked for in FaceXModel/ and the kit root.
SIDECAR_NAMES = ("datagen_vertex_indices.json", "datagen_indices.json")

N_IDENTITIES = 100
IDENTITY_NAMES: tuple[str, ...] = tuple(f"identity{i:03d}" for i in range(N_IDENTITIES))

# The 53 ARKit-style shapes of the kit's own list, then four shapes that ship as OBJs but are
# not in that list (optional).
EXPRESSION_NAMES: tuple[str, ...] = (
    "browDown_L", "browDown_R", "browInnerUp_L", "browInnerUp_R", "browOuterUp_L",
    "browOuterUp_R", "cheekPuff_L", "cheekPuff_R", "cheekSquint_L", "cheekSquint_R",
    "eyeBlink_L", "eyeBlink_R", "eyeLookDown_L", "eyeLookDown_R", "eyeLookIn_L", "eyeLookIn_R",
    "eyeLookOut_L", "eyeLookOut_R", "eyeLookUp_L", "eyeLookUp_R", "eyeSquint_L", "eyeSquint_R",
    "eyeWide_L", "eyeWide_R", "jawForward", "jawLeft", "jawOpen", "jawRight", "mouthClose",
    "mouthDimple_L", "mouthDimple_R", "mouthFrown_L", "mouthFrown_R", "mouthFunnel",
    "mouthLeft", "mouthLowerDown_L", "mouthLowerDown_R", "mouthPress_L", "mouthPress_R",
    "mouthPucker", "mouthRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower",
    "mouthShrugUpper", "mouthSmile_L", "mouthSmile_R", "mouthStretch_L", "mouthStretch_R",
    "mouthUpperUp_L", "mouthUpperUp_R", "noseSneer_L", "noseSneer_R",
    "PupilDilate_L", "PupilDilate_R", "cheekRaiser_L", "cheekRaiser_R",
)
OPTIONAL_EXPRESSIONS: tuple[str, ...] = EXPRESSION_NAMES[-4:]

# Multi-PIE 68 landmark vertex indices of this topology (a 68-number fact about the mesh, read
# once from the reference archive; identical to `idx_to_landmark_verts` of the kit's
# vertex_indices.json of the matching release). Used only when the kit provides no list.
LANDMARKS_MULTIPIE68: tuple[int, ...] = (
    1225, 1888, 1052, 367, 1719, 1722, 2199, 1447, 966, 3661, 4390, 3927, 3924, 2608, 3272,
    4088, 3443, 268, 493, 1914, 2044, 1401, 3615, 4240, 4114, 2734, 2509, 978, 4527, 4942,
    4857, 1140, 2075, 1147, 4269, 3360, 1507, 1542, 1537, 1528, 1518, 1511, 3742, 3751, 3756,
    3721, 3725, 3732, 5708, 5695, 2081, 0, 4275, 6200, 6213, 6346, 6461, 5518, 5957, 5841,
    5702, 5711, 5533, 6216, 6207, 6470, 5517, 5966,
)

# Array order of the archive (matches the reference file).
ARRAY_ORDER: tuple[str, ...] = (
    "neutral", "identity_deltas", "expression_deltas", "identity_names", "expression_names",
    "uvs", "face_vertex_counts", "face_vertex_indices", "face_uv_indices", "face_material",
    "material_names", "landmarks_multipie68", "rigid_vertices", "fitting_vertices",
)

# sha256 of every array of the reference conversion (see `array_digest`). Digests, not data.
REFERENCE_ARRAY_SHA256: dict[str, str] = {
    "neutral": "bddc4e1115b5eb5936e851a5385ba6df2b1396e6c3fc48eb4a96618b50d34286",
    "identity_deltas": "94e2c5757c24df4f26a4dcd49499ca8fd11a9e24694c6e0c520661f3296daffb",
    "expression_deltas": "a374d45aa99cc18f7a7d2bb01b4439b3c8a082dcfff0fd0ca8361ebe43c2c67e",
    "identity_names": "2e7ee014d904b1645d66ceb5c0fe453a6d1bc8c3b20f17542e614d20e4f7f38f",
    "expression_names": "0e7c35ac0cd0bcfe726d62d446c8a11c4b4769d09e26076799bdce7b4ed9bdd8",
    "uvs": "18e86de73bd2413ddeebfc37e2b2d8f73c08e0a115ae93ccef6aa3e1773548b9",
    "face_vertex_counts": "7889d4eccf04f07de08912374fb1c28b6dac23bcec0f6556fd30735007a240d0",
    "face_vertex_indices": "ca4bda3ad07a5772fb8743f254f03bae85d8e57d6203311d905ded93b3cfe8d3",
    "face_uv_indices": "79885631d3332985cf5c1ffb48cd09c585a63a26db7f459576968a1366298261",
    "face_material": "bb32d0a1d7faa24aa080a51fc4d83cd71ea4e5b375d5e9970dca2f252379aaa9",
    "material_names": "33876bad654070920c412f84803326e3453d5720f6efabeeafedbaaf323f056e",
    "landmarks_multipie68": "3d9cbf81d0dd9dc0f07e3df327eb1a1c3b17138ad5ab8048b9763c1bd7e24563",
    "rigid_vertices": "15246d44c5ed9daeafcca201e7c51f2f966bced8f05e7c11e0774471238a59c9",
    "fitting_vertices": "7d2cb05b09a62332e1bf888b84f432c39c4a608669dbcaee8ba446d01c7d66fc",
}
# First 16 hex digits of sha256(float16 delta bytes) of every mode of the reference conversion.
REFERENCE_MODE_SHA256_16: dict[str, str] = {
    "identity000": "951e64b961baf047", "identity001": "2df426a204432e1c", "identity002": "44cbf02b2a112838",
    "identity003": "f04fcab152192032", "identity004": "2a91a2100bd3e194", "identity005": "72e0d13cd8ec6dfc",
    "identity006": "3b0127b1fd72d5de", "identity007": "5dc663693557ca9d", "identity008": "85427c1393293a5f",
    "identity009": "c4fe4b2de266f260", "identity010": "e0123ae87d2bfc43", "identity011": "d34e83bc197647ca",
    "identity012": "dc7cd843b389a4c8", "identity013": "3a3ba49337a9571a", "identity014": "df13f8695129316c",
    "identity015": "ce482899d7cda2d5", "identity016": "28fb103a4e5972d9", "identity017": "9f3d81cfc34ce8bd",
    "identity018": "3e4aa2455fefc454", "identity019": "42ef3e166f63b6de", "identity020": "b085d8c0f5c51222",
    "identity021": "d4b682b79f2bc6a7", "identity022": "28f03ff82d1e4447", "identity023": "83333871f325096d",
    "identity024": "8a76caf010407d14", "identity025": "1f07785d7cad3a94", "identity026": "4c7d209c24f7f45d",
    "identity027": "90a1dbf0fc212d3c", "identity028": "b597e5f1de011c99", "identity029": "5bd856d40cec59c5",
    "identity030": "43c1601691b48870", "identity031": "f77cb0c138186d0c", "identity032": "2d3caea459933346",
    "identity033": "8d57d686d07ea66d", "identity034": "b9c976f9e1a2d78b", "identity035": "ee340d7eb2f384fd",
    "identity036": "46c5a0d4f089da74", "identity037": "cc46c7fcfae6538e", "identity038": "b8a2d91e5f20c27f",
    "identity039": "7183bac9aad834c0", "identity040": "b7dc720d16b2a00a", "identity041": "bbdf61619b03f196",
    "identity042": "29416c88b721ad53", "identity043": "24567de40451fac5", "identity044": "35fddbbb41e3beea",
    "identity045": "d579652be9c596ea", "identity046": "cad14000517eb5ee", "identity047": "079fef31168ce479",
    "identity048": "e6f9a3e8bd37a359", "identity049": "77bd52f1486d38ca", "identity050": "e666194fa08cac46",
    "identity051": "6aaa884d5bc3e7b5", "identity052": "6cfbd1d5f0ede4d8", "identity053": "561cc6614de9eb05",
    "identity054": "2a02852ec757fd5b", "identity055": "9d1374a5cd156af3", "identity056": "dfcffce78827018c",
    "identity057": "9deab86bebbe75cd", "identity058": "1524bf153b14e9a4", "identity059": "86f8c12758adb66c",
    "identity060": "b0dd2a0d19593818", "identity061": "3e4790e84fb38d63", "identity062": "21fa3fcd046d5ac7",
    "identity063": "5aea71a94259b034", "identity064": "141d2e25919197f7", "identity065": "f65f99088d766300",
    "identity066": "56a7e1a194b05136", "identity067": "5397c47649750319", "identity068": "0405831e4a74cef4",
    "identity069": "7453b0f57706af7b", "identity070": "1878535769040b19", "identity071": "824a14b101632452",
    "identity072": "f2d46d90f36d1d3f", "identity073": "efa0427b96ca65c8", "identity074": "76822f8c819213de",
    "identity075": "04148bec0817f804", "identity076": "a526aa82fcf796a8", "identity077": "0499d30a6029e017",
    "identity078": "05314e5cdbfc3453", "identity079": "8999dedcd941cc7b", "identity080": "9f87bf1c28fe9c8a",
    "identity081": "576b338dd8923e49", "identity082": "297aeedc0cd716ec", "identity083": "4351f5197027e6e1",
    "identity084": "1b52a218ff232907", "identity085": "8a880a61a44495ae", "identity086": "a8d9ff5aa8cc9cff",
    "identity087": "916d765067c75f4c", "identity088": "1f9d9e8097e28add", "identity089": "7c4d1d82b60f1256",
    "identity090": "49c460162c7c640b", "identity091": "18165ae3fa498a2c", "identity092": "ed50970912206d7b",
    "identity093": "779d4997fc9012e5", "identity094": "dfb22243ae552f51", "identity095": "18116b3c4d2440a8",
    "identity096": "bca4585f7f7d7ba0", "identity097": "7985a32c9d087452", "identity098": "21b11f0593a6ad42",
    "identity099": "4e5b1a5b3e74b5c2", "browDown_L": "976a472f1b892952", "browDown_R": "a73749347bc68856",
    "browInnerUp_L": "6926898d302ec69b", "browInnerUp_R": "d6a33f932de0c0d7", "browOuterUp_L": "4ca0262300e7bc9a",
    "browOuterUp_R": "79adbd4d66692451", "cheekPuff_L": "20a4968ad50118cd", "cheekPuff_R": "78e4aea88a07b3b0",
    "cheekSquint_L": "94fe5ef7155cc213", "cheekSquint_R": "f29881e9aa83a54d", "eyeBlink_L": "a4e0cba70dd130e5",
    "eyeBlink_R": "27fb007b0a26f9d9", "eyeLookDown_L": "9b3adb70fc74fa87", "eyeLookDown_R": "b767464f70007d55",
    "eyeLookIn_L": "3d6ed35bf3ee32cd", "eyeLookIn_R": "9212e495c1ba6132", "eyeLookOut_L": "c13ded9155e66734",
    "eyeLookOut_R": "1d6fda93fa4d5074", "eyeLookUp_L": "94ac2b7f3e1d0b63", "eyeLookUp_R": "357a9548335dd695",
    "eyeSquint_L": "cf339dce8b680c5e", "eyeSquint_R": "d1859d3d1d787420", "eyeWide_L": "c3246d00d55295d2",
    "eyeWide_R": "8a4cb7c65cbbc5dd", "jawForward": "37a1e82d32d01298", "jawLeft": "2dd222f52c0a552b",
    "jawOpen": "44e935c64679a4d7", "jawRight": "5c5605b6f8f1e7ca", "mouthClose": "c4717b54610e033d",
    "mouthDimple_L": "eaa0afe7b5e400de", "mouthDimple_R": "0ca8391f2863f220", "mouthFrown_L": "46ac69762dcb4e5c",
    "mouthFrown_R": "d1f4a033458e81c4", "mouthFunnel": "1439ba53568c7f55", "mouthLeft": "fb774b80a3957ab5",
    "mouthLowerDown_L": "d0609cb334488d72", "mouthLowerDown_R": "bfdbdb289f4ec8d0", "mouthPress_L": "b6491e5f562eebe9",
    "mouthPress_R": "7e5f30226e613931", "mouthPucker": "e78bbdad04c08fde", "mouthRight": "81a8af5ffbce2351",
    "mouthRollLower": "f3e4fca13ac7877a", "mouthRollUpper": "179cc8afe62a811a", "mouthShrugLower": "1ec39428e0e1b12f",
    "mouthShrugUpper": "a0cd1397bae570cd", "mouthSmile_L": "9509dd4f84213759", "mouthSmile_R": "e39c3e1f3483882a",
    "mouthStretch_L": "49b908ff50421ccb", "mouthStretch_R": "e20d930e781c25ac", "mouthUpperUp_L": "69616f6c92b5703b",
    "mouthUpperUp_R": "614acfa2ba967950", "noseSneer_L": "8c3e0dbb1bca1e54", "noseSneer_R": "294ab90173275994",
    "PupilDilate_L": "4472feb3672e7b01", "PupilDilate_R": "971f54b17fc6bf27", "cheekRaiser_L": "bcd248b7c8a2458f",
    "cheekRaiser_R": "7c7d3e92f5a02956",
}

ProgressFn = Callable[[int, int, str], None]


class AssetWarning(UserWarning):
    """Something about the kit is incomplete but the import can go on."""


# --------------------------------------------------------------------------------------------
# OBJ parsing
# --------------------------------------------------------------------------------------------


@dataclass
class ObjMesh:
    """A polygon mesh as read from an OBJ (0-based indices).

    positions      : (V, 3) float64
    uvs            : (U, 2) float64
    face_vertex_counts : (F,) int64  corners per polygon
    face_vertex_indices: (C,) int64  position index per corner, polygons back to back
    face_uv_indices    : (C,) int64  UV index per corner (-1 where the corner has none)
    face_material      : (F,) int64  index into material_names (-1 before any usemtl)
    material_names     : list[str]   in order of first use
    """

    positions: np.ndarray
    uvs: np.ndarray
    face_vertex_counts: np.ndarray
    face_vertex_indices: np.ndarray
    face_uv_indices: np.ndarray
    face_material: np.ndarray
    material_names: list[str]

    @property
    def n_vertices(self) -> int:
        return len(self.positions)

    @property
    def n_faces(self) -> int:
        return len(self.face_vertex_counts)




def _read_bytes(path: Path) -> bytes:
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise AssetError(f"{path}: cannot read: {exc}") from exc
    if data.startswith(b"version https://git-lfs"):
        raise AssetError(
            f"{path} is a Git LFS pointer, not the mesh: fetch the real files "
            "(`git lfs pull` in the ICT-FaceKit clone, or download the release archive)."
        )
    return data


def _fromstring(text: bytes, dtype) -> np.ndarray | None:
    """Whitespace-separated numbers via numpy's C parser (correctly rounded); None on junk."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            return np.fromstring(text, dtype=dtype, sep=" ")
        except ValueError:
            return None


def _floats(chunks: list[bytes], width: int, path: Path, what: str) -> np.ndarray:
    """Parse lines of numbers (without their keyword) into an (n, width) float64 array."""
    n = len(chunks)
    if n == 0:
        return np.zeros((0, width), np.float64)
    arr = _fromstring(b" ".join(chunks), np.float64)
    if arr is not None and arr.size == n * width:
        return arr.reshape(n, width)
    # Slow path: extra columns (w coordinate, vertex colours) or bad numbers.
    out = np.empty((n, width), np.float64)
    for i, c in enumerate(chunks):
        parts = c.split()
        if len(parts) < width:
            raise AssetError(f"{path}: {what} line {i + 1} has {len(parts)} numbers, expected {width}")
        try:
            out[i] = [float(p) for p in parts[:width]]
        except ValueError as exc:
            raise AssetError(f"{path}: {what} line {i + 1}: {exc}") from exc
    return out


def _corner_indices(corners: list[bytes], path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Split face corners (`v`, `v/vt`, `v//vn`, `v/vt/vn`) into raw 1-based/negative v, vt
    index arrays; vt is 0 where absent."""
    n = len(corners)
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    joined = b" ".join(corners)
    buf = np.frombuffer(joined, np.uint8)
    corner_id = np.cumsum(buf == 32)
    slashes = np.bincount(corner_id[buf == 47], minlength=n)
    doubles = joined.count(b"//")
    try:
        if not slashes.any():
            v = _fromstring(joined, np.int64)
            if v is not None and v.size == n:
                return v, np.zeros(n, np.int64)
        elif (slashes == 1).all():
            a = _fromstring(joined.replace(b"/", b" "), np.int64)
            if a is not None and a.size == 2 * n:
                a = a.reshape(n, 2)
                return a[:, 0].copy(), a[:, 1].copy()
        elif (slashes == 2).all() and doubles == 0:
            a = _fromstring(joined.replace(b"/", b" "), np.int64)
            if a is not None and a.size == 3 * n:
                a = a.reshape(n, 3)
                return a[:, 0].copy(), a[:, 1].copy()
        elif (slashes == 2).all() and doubles == n:
            a = _fromstring(joined.replace(b"//", b" "), np.int64)
            if a is not None and a.size == 2 * n:
                return a.reshape(n, 2)[:, 0].copy(), np.zeros(n, np.int64)
    except ValueError:
        pass
    # Mixed corner formats or something odd: corner by corner.
    v = np.empty(n, np.int64)
    t = np.zeros(n, np.int64)
    for i, c in enumerate(corners):
        parts = c.split(b"/")
        try:
            v[i] = int(parts[0])
            if len(parts) > 1 and parts[1]:
                t[i] = int(parts[1])
        except ValueError as exc:
            raise AssetError(f"{path}: bad face corner {c!r}") from exc
    return v, t


def _resolve(raw: np.ndarray, before: np.ndarray, total: int, path: Path, what: str) -> np.ndarray:
    """OBJ 1-based / negative (relative) indices -> 0-based; 0 stays 'absent' as -1."""
    out = np.where(raw > 0, raw - 1, np.where(raw < 0, before + raw, -1))
    bad = (raw != 0) & ((out < 0) | (out >= total))
    if bad.any():
        i = int(np.argmax(bad))
        raise AssetError(f"{path}: {what} index {int(raw[i])} out of range (file has {total})")
    return out


def parse_obj(path: str | os.PathLike) -> ObjMesh:
    """Read an OBJ: positions, UVs, polygons (v, v/vt, v//vn, v/vt/vn corners, negative
    indices), per-polygon `usemtl` material. Comments, blank lines, normals, groups, smoothing
    and other statements are skipped. Numbers are parsed in bulk (about 0.1 s for 27k vertices)."""
    path = Path(path)
    return _parse_obj_bytes(_read_bytes(path), path)


def _parse_obj_bytes(data: bytes, path: Path) -> ObjMesh:
    v_chunks: list[bytes] = []
    vt_chunks: list[bytes] = []
    f_chunks: list[bytes] = []
    f_mat: list[int] = []
    f_nv: list[int] = []
    f_nvt: list[int] = []
    materials: dict[str, int] = {}
    cur = -1
    for line in data.splitlines():
        if not line:
            continue
        c = line[0]
        if c == 32 or c == 9:  # leading whitespace
            line = line.lstrip()
            if not line:
                continue
            c = line[0]
        if c == 118:  # 'v'
            k = line[1:2]
            if k == b" " or k == b"\t":
                v_chunks.append(line[2:])
            elif k == b"t" and line[2:3] in (b" ", b"\t"):
                vt_chunks.append(line[3:])
        elif c == 102:  # 'f'
            if line[1:2] in (b" ", b"\t"):
                f_chunks.append(line[2:])
                f_mat.append(cur)
                f_nv.append(len(v_chunks))
                f_nvt.append(len(vt_chunks))
        elif c == 117 and line.startswith(b"usemtl"):  # 'u'
            name = line[6:].strip().decode("utf-8", "replace")
            if name not in materials:
                materials[name] = len(materials)
            cur = materials[name]
    positions = _floats(v_chunks, 3, path, "v")
    uvs = _floats(vt_chunks, 2, path, "vt")
    corners: list[bytes] = []
    counts = np.empty(len(f_chunks), np.int64)
    for i, fc in enumerate(f_chunks):
        parts = fc.split()
        counts[i] = len(parts)
        corners.extend(parts)
    if (counts < 3).any():
        i = int(np.argmax(counts < 3))
        raise AssetError(f"{path}: face {i + 1} has {int(counts[i])} corners (need 3 or more)")
    raw_v, raw_t = _corner_indices(corners, path)
    if (raw_v < 0).any() or (raw_t < 0).any():
        nv_before = np.repeat(np.asarray(f_nv, np.int64), counts)
        nvt_before = np.repeat(np.asarray(f_nvt, np.int64), counts)
    else:
        nv_before = nvt_before = np.zeros(len(raw_v), np.int64)
    if (raw_v == 0).any():
        raise AssetError(f"{path}: a face corner has vertex index 0 (OBJ indices start at 1)")
    vi = _resolve(raw_v, nv_before, len(positions), path, "vertex")
    ti = _resolve(raw_t, nvt_before, len(uvs), path, "texture coordinate")
    return ObjMesh(
        positions=positions,
        uvs=uvs,
        face_vertex_counts=counts,
        face_vertex_indices=vi,
        face_uv_indices=ti,
        face_material=np.asarray(f_mat, np.int64),
        material_names=list(materials),
    )


def _vertex_block(data: bytes) -> tuple[int, int] | None:
    """(start, end) of one contiguous run of `v ` lines holding all of the file's positions,
    or None when the layout is anything else (then the general parser is used)."""
    start = 0 if data.startswith(b"v ") else data.find(b"\nv ") + 1
    if start == 0 and not data.startswith(b"v "):
        return None
    last = data.rfind(b"\nv ")
    last = start if last < start else last + 1
    end = data.find(b"\n", last)
    end = len(data) if end < 0 else end + 1
    block = data[start:end]
    n_lines = block.count(b"\n") + (0 if block.endswith(b"\n") else 1)
    if block.count(b"\nv ") + 1 != n_lines or b"\r" in block:
        return None
    return start, end


def _read_positions(data: bytes, path: Path, n_expected: int) -> tuple[np.ndarray, bytes] | None:
    """Fast read of a morph target: its positions and the bytes after its vertex block (UVs,
    polygons, materials), to compare with the neutral's. None when the file is laid out
    differently (then the caller uses the general parser)."""
    span = _vertex_block(data)
    if span is None:
        return None
    s, e = span
    block = data[s:e]
    n_lines = block.count(b"\n") + (0 if block.endswith(b"\n") else 1)
    if n_lines != n_expected:
        return None
    arr = _fromstring(block.replace(b"v ", b" "), np.float64)
    if arr is None or arr.size != 3 * n_expected:
        return None
    return arr.reshape(n_expected, 3), data[e:]


_W: dict = {}


def _init_worker(neutral64: np.ndarray, tail_sha: str | None) -> None:
    _W["neutral"] = neutral64
    _W["tail_sha"] = tail_sha


def _target_job(path: str) -> tuple[str, np.ndarray | None]:
    """Read one morph target: (sha256 of the file, float16 delta), or (sha, None) when the
    file is not laid out like the neutral (the caller then parses and compares it fully)."""
    p = Path(path)
    data = _read_bytes(p)
    sha = hashlib.sha256(data).hexdigest()
    neutral64 = _W["neutral"]
    fast = _read_positions(data, p, len(neutral64))
    if fast is None or _W["tail_sha"] is None or hashlib.sha256(fast[1]).hexdigest() != _W["tail_sha"]:
        return sha, None
    return sha, (fast[0] - neutral64).astype(np.float16)


def _default_workers() -> int:
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(4, n))


def _map_targets(paths: list[Path], neutral64: np.ndarray, tail_sha: str | None, workers: int | None):
    """Yield `_target_job` results in order; in worker processes when workers > 1."""
    workers = _default_workers() if workers is None else int(workers)
    jobs = [str(p) for p in paths]
    if workers > 1 and len(jobs) > 8:
        import concurrent.futures as cf
        import multiprocessing as mp

        # fork only: spawn / forkserver re-import __main__, which breaks for stdin scripts and
        # unguarded callers; without fork (Windows, macOS default) the targets are read here.
        ex = None
        if "fork" in mp.get_all_start_methods():
            try:
                ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork"),
                                            initializer=_init_worker, initargs=(neutral64, tail_sha))
            except (OSError, ValueError):
                ex = None
        if ex is not None:
            done = 0
            try:
                for res in ex.map(_target_job, jobs, chunksize=1):
                    done += 1
                    yield res
                return
            except (cf.process.BrokenProcessPool, OSError):
                jobs = jobs[done:]  # worker processes unavailable here: finish in-process
            finally:
                ex.shutdown(wait=True, cancel_futures=True)
    _init_worker(neutral64, tail_sha)
    try:
        for j in jobs:
            yield _target_job(j)
    finally:
        _W.clear()


# --------------------------------------------------------------------------------------------
# Import
# --------------------------------------------------------------------------------------------


@dataclass
class ImportReport:
    out_path: Path
    provenance_path: Path
    license_path: Path | None
    verified: bool
    mismatches: list[str]
    n_vertices: int
    n_identities: int
    n_expressions: int
    index_source: str
    warnings: list[str] = field(default_factory=list)
    inputs_sha256: dict[str, str] = field(default_factory=dict)
    output_sha256: str = ""
    elapsed_s: float = 0.0

    @property
    def status(self) -> str:
        return "verified" if self.verified else "unverified"


def array_digest(a: np.ndarray) -> str:
    """sha256 over dtype, shape and C-order bytes of an array (what the reference table holds)."""
    a = np.ascontiguousarray(a)
    h = hashlib.sha256(f"{a.dtype.str}|{a.shape}|".encode())
    h.update(a.tobytes())
    return h.hexdigest()


def _mode_digest(delta16: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(delta16).tobytes()).hexdigest()[:16]




def default_output_path() -> Path:
    """Where `datagen.facemodel.locate_face_model` looks first after DATAGEN_FACE_MODEL."""
    cache = Path(os.environ.get("XDG_CACHE_HOME") or (Path.home() / ".cache"))
    return cache / "datagen" / MODEL_FILENAME


def _find_model_dir(root: Path) -> Path:
    if not root.exists():
        raise AssetError(f"ICT-FaceKit folder {str(root)!r} does not exist")
    if not root.is_dir():
        raise AssetError(f"{str(root)!r} is neither a folder nor a .zip of the ICT-FaceKit release")
    for cand in (root, root / "FaceXModel"):
        if (cand / NEUTRAL_FILE).is_file():
            return cand
    if (root / "FaceXModel").is_dir() or root.name == "FaceXModel":
        where = root / "FaceXModel" if (root / "FaceXModel").is_dir() else root
        raise AssetError(f"{where}: the neutral mesh {NEUTRAL_FILE} is missing")
    # A folder that holds the kit one level down (an unpacked GitHub archive).
    hits = sorted(root.glob(f"*/FaceXModel/{NEUTRAL_FILE}"))
    if hits:
        return hits[0].parent
    raise AssetError(
        f"{root}: no FaceXModel/{NEUTRAL_FILE} here. Pass the ICT-FaceKit folder (the one that "
        "holds FaceXModel/), the FaceXModel folder itself, or a .zip of the release."
    )


def _extract_zip(zpath: Path, dest: Path) -> Path:
    """Extract the FaceXModel folder (and the licence beside it) of a release archive."""
    try:
        zf = zipfile.ZipFile(zpath)
    except (zipfile.BadZipFile, OSError) as exc:
        raise AssetError(f"{zpath}: not a readable zip archive: {exc}") from exc
    with zf:
        names = zf.namelist()
        neutral = sorted((n for n in names if n.endswith("/" + NEUTRAL_FILE) or n == NEUTRAL_FILE),
                         key=len)
        if not neutral:
            raise AssetError(f"{zpath}: the archive holds no {NEUTRAL_FILE} (is it the ICT-FaceKit release?)")
        model_prefix = neutral[0][: -len(NEUTRAL_FILE)]  # '' or '.../FaceXModel/'
        parent_prefix = model_prefix.rstrip("/").rpartition("/")[0]
        parent_prefix = parent_prefix + "/" if parent_prefix else ""
        wanted = []
        for n in names:
            if n.endswith("/"):
                continue
            rel_model = n[len(model_prefix):] if n.startswith(model_prefix) else None
            in_model = rel_model is not None and "/" not in rel_model
            is_license = (n.startswith(parent_prefix) and "/" not in n[len(parent_prefix):]
                          and n[len(parent_prefix):].upper().startswith("LICENSE"))
            if in_model or is_license:
                wanted.append(n)
        root = dest.resolve()
        for n in wanted:
            target = (root / n).resolve()
            if root not in target.parents:
                raise AssetError(f"{zpath}: unsafe member path {n!r}")
            target.parent.mkdir(parents=True, exist_ok=True)
            with zf.open(n) as src, open(target, "wb") as dst:
                shutil.copyfileobj(src, dst, 1 << 20)
    return (root / model_prefix) if model_prefix else root


def _find_license(model_dir: Path) -> Path | None:
    for d in (model_dir.parent, model_dir):
        for name in ("LICENSE", "LICENSE.txt", "LICENSE.md", "LICENCE", "LICENCE.txt"):
            if (d / name).is_file():
                return d / name
    return None


_INDEX_KEYS = {
    "landmarks_multipie68": ("landmarks_multipie68", "idx_to_landmark_verts", "landmarks"),
    "rigid_vertices": ("rigid_vertices", "idx_to_rigid_verts", "rigid"),
    "fitting_vertices": ("fitting_vertices", "idx_to_fitting_verts", "fitting"),
}


def _load_indices(path: Path, n_vertices: int) -> dict[str, np.ndarray]:
    try:
        cfg = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise AssetError(f"{path}: cannot read vertex index JSON: {exc}") from exc
    if not isinstance(cfg, dict):
        raise AssetError(f"{path}: expected a JSON object with vertex index lists")
    out: dict[str, np.ndarray] = {}
    for name, keys in _INDEX_KEYS.items():
        for k in keys:
            if k in cfg:
                try:
                    arr = np.asarray(cfg[k], dtype=np.int64).reshape(-1)
                except (TypeError, ValueError) as exc:
                    raise AssetError(f"{path}: {k}: not a list of integers") from exc
                if arr.size and (arr.min() < 0 or arr.max() >= n_vertices):
                    raise AssetError(f"{path}: {k}: vertex index out of range 0..{n_vertices - 1}")
                out[name] = arr.astype(np.int32)
                break
    if "landmarks_multipie68" in out and out["landmarks_multipie68"].size != 68:
        raise AssetError(f"{path}: landmark list has {out['landmarks_multipie68'].size} entries, expected 68")
    return out


def _describe_topology_mismatch(path: Path, ref: ObjMesh, got: ObjMesh) -> str | None:
    if got.n_vertices != ref.n_vertices:
        return f"{got.n_vertices} vertices, the neutral has {ref.n_vertices}"
    if got.n_faces != ref.n_faces:
        return f"{got.n_faces} polygons, the neutral has {ref.n_faces}"
    diff = np.nonzero(got.face_vertex_counts != ref.face_vertex_counts)[0]
    if diff.size:
        i = int(diff[0])
        return (f"polygon {i} has {int(got.face_vertex_counts[i])} corners, the neutral's has "
                f"{int(ref.face_vertex_counts[i])}")
    diff = np.nonzero(got.face_vertex_indices != ref.face_vertex_indices)[0]
    if diff.size:
        c = int(diff[0])
        poly = int(np.searchsorted(np.cumsum(ref.face_vertex_counts), c, side="right"))
        return (f"polygon {poly} uses vertex {int(got.face_vertex_indices[c])} where the neutral "
                f"uses {int(ref.face_vertex_indices[c])} ({diff.size} corners differ)")
    return None


def import_ict(
    kit_dir: str | os.PathLike,
    out_path: str | os.PathLike | None = None,
    *,
    expected_sha256: dict | None = None,
    progress: ProgressFn | None = None,
    verify: bool = True,
    indices: str | os.PathLike | None = None,
    workers: int | None = None,
) -> ImportReport:
    """Convert an ICT-FaceKit release into the face model archive; see the module docstring.

    kit_dir        : kit root, its FaceXModel folder, or a .zip of the release
    out_path       : output .npz (default `default_output_path()`)
    expected_sha256: per-array digests to verify against (default `REFERENCE_ARRAY_SHA256`;
                     per-mode early checks run only with the default table)
    progress       : called as progress(done, total, file_name) after each OBJ
    verify         : False -> write even when digests differ (warn, "verified": false)
    indices        : JSON with landmark / rigid / fitting vertex lists (overrides the kit's)
    workers        : processes reading the 157 morph targets (default: up to 4 CPUs; 1 = serial)
    """
    t0 = time.perf_counter()
    kit = Path(kit_dir).expanduser()
    out = Path(out_path).expanduser() if out_path is not None else default_output_path()
    if out.suffix != ".npz":
        raise AssetError(f"--out {out}: the output must be a .npz file")
    if kit.is_file() and kit.suffix.lower() == ".zip":
        with tempfile.TemporaryDirectory(prefix="ict-kit-") as tmp:
            model_dir = _extract_zip(kit, Path(tmp))
            rep = _import_dir(model_dir, out, expected_sha256, progress, verify, indices, workers, t0,
                              source=kit, source_sha256=_file_sha256(kit))
        return rep
    model_dir = _find_model_dir(kit)
    return _import_dir(model_dir, out, expected_sha256, progress, verify, indices, workers, t0,
                       source=kit, source_sha256=None)


def _warn(msgs: list[str], msg: str) -> None:
    msgs.append(msg)
    warnings.warn(msg, AssetWarning, stacklevel=3)


def _import_dir(model_dir, out, expected, progress, verify, indices, workers, t0, *,
                source, source_sha256):
    warn_list: list[str] = []
    use_default_table = expected is None
    expected = dict(REFERENCE_ARRAY_SHA256 if expected is None else expected)

    # ---- every input file must be there before any parsing starts
    neutral_path = model_dir / NEUTRAL_FILE
    if not neutral_path.is_file():
        raise AssetError(f"{model_dir}: the neutral mesh {NEUTRAL_FILE} is missing")
    missing_id = [n for n in IDENTITY_NAMES if not (model_dir / f"{n}.obj").is_file()]
    missing_ex = [n for n in EXPRESSION_NAMES if not (model_dir / f"{n}.obj").is_file()]
    missing_required = missing_id + [n for n in missing_ex if n not in OPTIONAL_EXPRESSIONS]
    if missing_required:
        shown = ", ".join(f"{n}.obj" for n in missing_required[:12])
        more = f" and {len(missing_required) - 12} more" if len(missing_required) > 12 else ""
        raise AssetError(
            f"{model_dir}: {len(missing_required)} required OBJ file(s) missing: {shown}{more}. "
            "The ICT-FaceKit FaceXModel folder must hold identity000..identity099.obj and the "
            "53 expression shapes."
        )
    expr_names = [n for n in EXPRESSION_NAMES if n not in missing_ex]
    for n in missing_ex:
        _warn(warn_list, f"{model_dir}: optional expression {n}.obj is missing; the archive "
                         f"will have {len(expr_names)} expression shapes")
    extra = sorted(p.name for p in model_dir.glob("identity*.obj")
                   if p.stem not in IDENTITY_NAMES)
    if extra:
        _warn(warn_list, f"{model_dir}: ignoring identity files beyond identity099: {', '.join(extra[:5])}")

    total = 1 + len(IDENTITY_NAMES) + len(expr_names)
    inputs: dict[str, str] = {}
    mismatches: list[str] = []

    def check(name: str, arr: np.ndarray) -> None:
        want = expected.get(name)
        if want is None or array_digest(arr) != want:
            mismatches.append(name)
            if verify:
                raise _verify_error(name, source, want is None)

    # ---- neutral: positions, UVs, polygons, materials
    neutral_bytes = _read_bytes(neutral_path)
    inputs[NEUTRAL_FILE] = hashlib.sha256(neutral_bytes).hexdigest()
    mesh = _parse_obj_bytes(neutral_bytes, neutral_path)
    neutral_span = _vertex_block(neutral_bytes)
    neutral_tail = neutral_bytes[neutral_span[1]:] if neutral_span is not None else None
    del neutral_bytes
    nv = mesh.n_vertices
    if nv == 0 or mesh.n_faces == 0:
        raise AssetError(f"{neutral_path}: no vertices or no polygons")
    if (mesh.face_uv_indices < 0).any():
        raise AssetError(f"{neutral_path}: some polygon corners have no texture coordinate (v/vt needed)")
    if mesh.face_vertex_counts.max() > 127:
        raise AssetError(f"{neutral_path}: a polygon has more than 127 corners")
    face_mat = mesh.face_material
    mat_names = list(mesh.material_names)
    if (face_mat < 0).any():
        mat_names.append("M_Default")
        face_mat = np.where(face_mat < 0, len(mat_names) - 1, face_mat)
        _warn(warn_list, f"{neutral_path}: polygons before any usemtl get material M_Default")
    if len(mat_names) > 127:
        raise AssetError(f"{neutral_path}: more than 127 materials")
    neutral64 = mesh.positions
    arrays: dict[str, np.ndarray] = {
        "neutral": neutral64.astype(np.float32),
        "uvs": mesh.uvs.astype(np.float32),
        "face_vertex_counts": mesh.face_vertex_counts.astype(np.int8),
        "face_vertex_indices": mesh.face_vertex_indices.astype(np.int32),
        "face_uv_indices": mesh.face_uv_indices.astype(np.int32),
        "face_material": face_mat.astype(np.int8),
        "material_names": np.array(mat_names, dtype=str),
    }
    # fail fast: a different kit revision shows here, before 157 more files are read
    for name in ("neutral", "uvs", "face_vertex_counts", "face_vertex_indices",
                 "face_uv_indices", "face_material", "material_names"):
        check(name, arrays[name])
    if progress:
        progress(1, total, NEUTRAL_FILE)

    # ---- morph targets
    target_names = list(IDENTITY_NAMES) + expr_names
    paths = [model_dir / f"{n}.obj" for n in target_names]
    tail_sha = hashlib.sha256(neutral_tail).hexdigest() if neutral_tail is not None else None
    all16 = np.empty((len(target_names), nv, 3), np.float16)
    results = _map_targets(paths, neutral64, tail_sha, workers)
    try:
        _collect_targets(target_names, paths, results, all16, inputs, mesh, neutral64,
                         use_default_table, mismatches, verify, source, progress, total)
    finally:
        results.close()  # stops worker processes at once when a file fails
    arrays["identity_deltas"] = all16[: len(IDENTITY_NAMES)]
    arrays["expression_deltas"] = all16[len(IDENTITY_NAMES):]
    arrays["identity_names"] = np.array(IDENTITY_NAMES, dtype=str)
    arrays["expression_names"] = np.array(expr_names, dtype=str)

    # ---- vertex lists
    idx_source = "built-in landmarks; no rigid / fitting lists"
    idx: dict[str, np.ndarray] = {}
    cands: list[Path] = []
    if indices is not None:
        ip = Path(indices).expanduser()
        if not ip.is_file():
            raise AssetError(f"--indices {ip}: file not found")
        cands.append(ip)
    for d in (model_dir, model_dir.parent):
        cands += [d / s for s in SIDECAR_NAMES]
    cands.append(model_dir / KIT_INDICES_FILE)
    for cp in cands:
        if cp.is_file():
            got = _load_indices(cp, nv)
            for k, v in got.items():
                idx.setdefault(k, v)
            inputs[cp.name] = _file_sha256(cp)
            if got:
                idx_source = str(cp) if idx_source.startswith("built-in") else idx_source + f", {cp}"
            if len(idx) == 3:
                break
    if "landmarks_multipie68" not in idx:
        idx["landmarks_multipie68"] = np.array(LANDMARKS_MULTIPIE68, np.int32)
        if max(LANDMARKS_MULTIPIE68) >= nv:
            raise AssetError(f"{model_dir}: no landmark list in the kit and the built-in one does "
                             "not fit this mesh; pass --indices FILE")
        _warn(warn_list, "no landmark list in the kit: using the built-in Multi-PIE 68 indices")
    for k in ("rigid_vertices", "fitting_vertices"):
        if k not in idx:
            idx[k] = np.zeros(0, np.int32)
            _warn(warn_list, f"no {k.replace('_', ' ')} list in the kit ({KIT_INDICES_FILE} or "
                             f"--indices): the archive's {k} is empty")
    arrays.update(idx)

    # ---- whole-archive verification
    for name in ARRAY_ORDER:
        if name not in mismatches:
            want = expected.get(name)
            if want is None or array_digest(arrays[name]) != want:
                mismatches.append(name)
    extra_expected = sorted(set(expected) - set(ARRAY_ORDER))
    mismatches += [f"{n} (expected, not produced)" for n in extra_expected]
    verified = not mismatches
    if mismatches and verify:
        raise _verify_error(mismatches[0], source, expected.get(mismatches[0]) is None, all_=mismatches)
    if mismatches:
        _warn(warn_list, f"conversion does NOT match the reference ICT Face Model Light "
                         f"(differs: {', '.join(mismatches[:8])}{' ...' if len(mismatches) > 8 else ''}); "
                         "written anyway because verification is off")

    # ---- write: archive, licence, provenance (each atomically)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=out.name + ".", suffix=".tmp", dir=out.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **{k: arrays[k] for k in ARRAY_ORDER})
        os.replace(tmp_name, out)
    except BaseException:
        try:
            os.unlink(tmp_name)
        except OSError:
            pass
        raise
    out_sha = _file_sha256(out)

    lic_src = _find_license(model_dir)
    lic_out: Path | None = None
    lic_sha = None
    if lic_src is None:
        _warn(warn_list, f"{model_dir.parent}: no LICENSE file in the kit. The ICT-FaceKit is MIT "
                         f"licensed and its licence must travel with the data: put it beside "
                         f"{out.name} as {LICENSE_OUT_NAME}")
    else:
        lic_out = out.parent / LICENSE_OUT_NAME
        text = lic_src.read_bytes()
        lic_sha = hashlib.sha256(text).hexdigest()
        _atomic_write(lic_out, text)

    prov_path = out.with_name(out.name + ".provenance.json")
    prov = {
        "format": "ict_face_model_light",
        "tool": "datagen assets import-ict",
        "source": str(source),
        "source_sha256": source_sha256,
        "created_unix": int(time.time()),
        "verified": verified,
        "verification": "per-array sha256 against the reference conversion (bit-exact)",
        "mismatches": mismatches,
        "index_source": idx_source,
        "warnings": warn_list,
        "inputs": {k: inputs[k] for k in sorted(inputs)},
        "output": {"path": out.name, "sha256": out_sha},
        "arrays_sha256": {k: array_digest(arrays[k]) for k in ARRAY_ORDER},
        "license": {"path": LICENSE_OUT_NAME if lic_out else None,
                    "source": str(lic_src) if lic_src else None, "sha256": lic_sha},
    }
    _atomic_write(prov_path, (json.dumps(prov, indent=2) + "\n").encode())
    return ImportReport(
        out_path=out, provenance_path=prov_path, license_path=lic_out, verified=verified,
        mismatches=mismatches, n_vertices=nv, n_identities=len(IDENTITY_NAMES),
        n_expressions=len(expr_names), index_source=idx_source, warnings=warn_list,
        inputs_sha256=dict(prov["inputs"]), output_sha256=out_sha,
        elapsed_s=time.perf_counter() - t0,
    )


def _collect_targets(target_names, paths, results, all16, inputs, mesh, neutral64,
                     use_default_table, mismatches, verify, source, progress, total) -> None:
    """Check and store each morph target as it arrives (in file order), failing fast."""
    for i, (name, p, (sha, d16)) in enumerate(zip(target_names, paths, results)):
        inputs[p.name] = sha
        if d16 is None:
            # not byte-identical to the neutral after the vertices: compare parsed topology
            try:
                got = parse_obj(p)
            except AssetError as exc:
                data = _read_bytes(p)
                n = data.count(b"\nv ") + data.count(b"\nv\t") + data.startswith(b"v ")
                if n != mesh.n_vertices:
                    raise AssetError(f"{p}: topology differs from {NEUTRAL_FILE}: {n} vertices, "
                                     f"the neutral has {mesh.n_vertices}") from exc
                raise
            why = _describe_topology_mismatch(p, mesh, got)
            if why:
                raise AssetError(f"{p}: topology differs from {NEUTRAL_FILE}: {why}")
            d16 = (got.positions - neutral64).astype(np.float16)
        all16[i] = d16
        if use_default_table:
            want = REFERENCE_MODE_SHA256_16.get(name)
            if want is not None and _mode_digest(d16) != want:
                mismatches.append(name)
                if verify:
                    raise _verify_error(name, source, False, file=p)
        if progress:
            progress(2 + i, total, p.name)


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def _verify_error(name: str, source, no_reference: bool, *, file: Path | None = None,
                  all_: list[str] | None = None) -> AssetError:
    what = f"{file.name} (mode {name})" if file is not None else f"array {name!r}"
    if all_ and len(all_) > 1:
        what += f" and {len(all_) - 1} more ({', '.join(all_[1:6])}{' ...' if len(all_) > 6 else ''})"
    why = ("has no reference digest" if no_reference else
           "does not match the reference ICT Face Model Light conversion")
    return AssetError(
        f"verification failed for {source}: {what} {why}. This kit is not the release the "
        "project was validated with (or a file was modified). Re-download the official "
        "ICT-FaceKit, or pass --no-verify (verify=False) to write it anyway, unverified."
    )


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


def add_import_ict_parser(subparsers) -> argparse.ArgumentParser:
    """Register `import-ict` on an argparse subparsers object (of `datagen assets`).
    The parser's default `func` is `run_import_ict(args) -> int`."""
    p = subparsers.add_parser(
        "import-ict",
        help="convert the official ICT-FaceKit release into the face model archive",
        description="Convert the ICT-FaceKit (https://github.com/ICT-VGL/ICT-FaceKit, MIT) "
                    "FaceXModel OBJ files into ict_face_model_light.npz, verified bit for bit "
                    "against the reference conversion.",
    )
    _add_args(p)
    p.set_defaults(func=run_import_ict)
    return p


def _add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("path", metavar="PATH",
                   help="ICT-FaceKit folder, its FaceXModel folder, or a .zip of the release")
    p.add_argument("--out", default=None,
                   help=f"output .npz (default: {default_output_path()})")
    p.add_argument("--indices", default=None, metavar="FILE",
                   help="JSON with landmark / rigid / fitting vertex lists "
                        "(default: the kit's FaceXModel/vertex_indices.json)")
    p.add_argument("--no-verify", action="store_true",
                   help="write the archive even if it differs from the reference conversion")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def run_import_ict(args: argparse.Namespace) -> int:
    """Run the import for parsed arguments; raises AssetError (a DatagenError) on failure."""
    quiet = getattr(args, "quiet", False)
    last = [0.0]

    def progress(done: int, total: int, name: str) -> None:
        now = time.perf_counter()
        if quiet or (now - last[0] < 0.5 and done != total):
            return
        last[0] = now
        print(f"\r  reading OBJ {done}/{total} {name:<24}", end="" if done != total else "\n",
              file=sys.stderr, flush=True)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AssetWarning)  # printed below, once
        rep = import_ict(args.path, args.out, progress=progress, verify=not args.no_verify,
                         indices=getattr(args, "indices", None))
    for w in rep.warnings:
        print(f"warning: {w}", file=sys.stderr)
    print(f"{rep.out_path}: {rep.status} ({rep.n_vertices} vertices, {rep.n_identities} "
          f"identity modes, {rep.n_expressions} expressions, {rep.elapsed_s:.1f} s)")
    print(f"provenance: {rep.provenance_path}")
    if rep.license_path:
        print(f"licence: {rep.license_path}")
    return 0


def main_import_ict(argv: list[str] | None = None) -> int:
    """Stand-alone entry point: `python -m datagen.assets.ict_import PATH ...`."""
    p = argparse.ArgumentParser(prog="datagen assets import-ict")
    _add_args(p)
    args = p.parse_args(argv)
    try:
        return run_import_ict(args)
    except DatagenError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main_import_ict())
