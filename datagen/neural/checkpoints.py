"""Loading and saving generators: official StyleGAN2-ADA pickles (restricted) and safetensors.

Official pickles (``network-snapshot-*.pkl``, the published FFHQ networks) are dicts with
'G', 'D', 'G_ema', 'augment_pipe', 'training_set_kwargs'. Each network object was pickled by
``torch_utils.persistence`` as a call ``_reconstruct_persistent_obj(meta)`` where ``meta`` holds
the *source code of the defining module*, the class name and the object's ``__dict__``
(``_parameters``, ``_buffers``, ``_modules`` with nested persistent objects, ``_init_kwargs``,
...). Unpickling it normally ``exec``s that source. :func:`load_official_pickle` instead uses a
restricted unpickler: every global the pickle names must be on an explicit allow-list, each
mapped to a local stand-in; the persistence hook is replaced by one that returns a plain
:class:`PersistentRecord` and never looks at the source beyond hashing it. Our
:class:`~datagen.neural.networks.Generator` is then built from the recorded ``init_kwargs`` of
'G_ema' and its parameters and buffers are loaded strictly.

Own format: one safetensors file holding the state dict, with the architecture (JSON of
``Generator.init_kwargs``), licence, source and free metadata in the header.
"""

from __future__ import annotations

import _compat_pickle
import collections
import hashlib
import io
import json
import pickle
from pathlib import Path

import numpy as np
import torch

from ..errors import DatagenError
from .networks import Generator

__all__ = [
    "CheckpointError", "PersistentRecord", "OFFICIAL_LICENCE", "FORMAT_TAG", "load_official_pickle",
    "read_official_pickle", "save_generator", "load_generator", "open_generator",
    "generator_fingerprint", "generator_provenance", "file_sha256",
]

FORMAT_TAG = "datagen.stylegan2/1"
OFFICIAL_LICENCE = ("NVIDIA Source Code License for StyleGAN2 with Adaptive Discriminator "
                    "Augmentation (ADA) - non-commercial use only (NC)")
UNSPECIFIED_LICENCE = "unspecified"


class CheckpointError(DatagenError):
    """A generator checkpoint is malformed, truncated, unsafe or does not fit the architecture."""


# ---------------------------------------------------------------------------------------------
# Stand-ins for the globals an official pickle may reference
# ---------------------------------------------------------------------------------------------

class PersistentRecord:
    """What a ``torch_utils.persistence`` object is read as: data only, its source never run.

    class_name: e.g. 'Generator'; version: persistence format version (6);
    module_src_sha256 / module_src_len: identify the embedded source without keeping it;
    state: the pickled ``__dict__``; init_args / init_kwargs: constructor arguments.
    """

    def __init__(self, class_name: str, version, module_src_sha256: str, module_src_len: int,
                 state: dict):
        self.class_name = class_name
        self.version = version
        self.module_src_sha256 = module_src_sha256
        self.module_src_len = module_src_len
        self.state = state
        self.init_args = tuple(state.get("_init_args", ()) or ())
        self.init_kwargs = dict(state.get("_init_kwargs", {}) or {})

    def __repr__(self) -> str:
        return f"PersistentRecord({self.class_name!r}, src sha256 {self.module_src_sha256[:12]})"

    def __setstate__(self, state):  # a BUILD opcode aimed at a record is refused
        raise CheckpointError("malformed pickle: state applied to a persistent record")


def _reconstruct_persistent_obj(meta):
    """Stand-in for ``torch_utils.persistence._reconstruct_persistent_obj``: records, never execs."""
    if not isinstance(meta, dict):
        raise CheckpointError("malformed persistent object: meta is not a dict")
    if meta.get("type") != "class":
        raise CheckpointError(f"unsupported persistent object type {meta.get('type')!r}")
    src = meta.get("module_src", "")
    if not isinstance(src, str):
        raise CheckpointError("malformed persistent object: module_src is not a string")
    name = meta.get("class_name")
    if not isinstance(name, str):
        raise CheckpointError("malformed persistent object: class_name is not a string")
    state = meta.get("state")
    if state is None:
        state = {}
    if not isinstance(state, dict):
        raise CheckpointError(f"malformed persistent object {name}: state is not a dict")
    return PersistentRecord(name, meta.get("version"), hashlib.sha256(src.encode("utf-8", "surrogatepass")).hexdigest(),
                            len(src), dict(state))


class _EasyDict(dict):
    """Stand-in for ``dnnlib.util.EasyDict`` (a dict with attribute access); plain data."""

    def __setstate__(self, state):
        if state:
            raise CheckpointError("malformed pickle: unexpected EasyDict attribute state")


def _rebuild_tensor_v2(storage, storage_offset, size, stride, requires_grad=False,
                       backward_hooks=None, metadata=None):
    if not isinstance(storage, (torch.TypedStorage, torch.UntypedStorage)):
        raise CheckpointError("malformed tensor: storage is not a torch storage")
    if backward_hooks:
        raise CheckpointError("refused tensor with backward hooks")
    if isinstance(storage, torch.TypedStorage):
        dtype, untyped = storage.dtype, storage._untyped_storage
    else:
        dtype, untyped = torch.uint8, storage
    t = torch.empty((0,), dtype=dtype, device=untyped.device)
    t.set_(untyped, int(storage_offset), tuple(int(s) for s in size), tuple(int(s) for s in stride))
    t.requires_grad = bool(requires_grad)
    return t


def _rebuild_parameter(data, requires_grad, backward_hooks=None):
    if not isinstance(data, torch.Tensor):
        raise CheckpointError("malformed parameter: data is not a tensor")
    if backward_hooks:
        raise CheckpointError("refused parameter with backward hooks")
    return torch.nn.Parameter(data, bool(requires_grad))


def _rebuild_parameter_with_state(data, requires_grad, backward_hooks, state):
    if state:
        raise CheckpointError("refused parameter carrying extra Python state")
    return _rebuild_parameter(data, requires_grad, backward_hooks)


def _load_storage_from_bytes(b):
    """Stand-in for ``torch.storage._load_from_bytes``: nested torch stream, weights_only."""
    if not isinstance(b, (bytes, bytearray)):
        raise CheckpointError("malformed storage: payload is not bytes")
    try:
        out = torch.load(io.BytesIO(bytes(b)), map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 - any failure of the nested stream is a bad file
        raise CheckpointError(f"malformed tensor storage in pickle: {type(e).__name__}: {e}") from None
    if not isinstance(out, (torch.TypedStorage, torch.UntypedStorage)):
        raise CheckpointError("malformed storage: nested stream did not hold a storage")
    return out


_NUMERIC_KINDS = set("biufc")


def _np_dtype(spec, align=False, copy=False):
    dt = np.dtype(spec)
    if dt.kind not in _NUMERIC_KINDS or dt.fields is not None or dt.subdtype is not None:
        raise CheckpointError(f"refused numpy dtype {dt!r} (only plain numeric dtypes are allowed)")
    return np.dtype(spec, align, copy)


def _np_scalar(dtype, data=None):
    if not isinstance(dtype, np.dtype) or dtype.kind not in _NUMERIC_KINDS:
        raise CheckpointError("refused numpy scalar of non-numeric dtype")
    if not isinstance(data, (bytes, bytearray)) or len(data) != dtype.itemsize:
        raise CheckpointError("malformed numpy scalar")
    return np.frombuffer(bytes(data), dtype=dtype)[0]


def _np_reconstruct(subtype, shape, dtype_code):
    if subtype is not np.ndarray:
        raise CheckpointError("refused numpy array subclass")
    return np.ndarray.__new__(np.ndarray, shape, dtype_code)


def _codecs_encode(text, encoding="utf-8"):
    """Stand-in for ``_codecs.encode``: protocols 0-2 write bytes as encode(str, 'latin1')."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise CheckpointError("refused _codecs.encode call other than str -> latin1 bytes")
    return text.encode("latin1")


_TORCH_DTYPES = ["float16", "float32", "float64", "bfloat16", "int8", "int16", "int32", "int64",
                 "uint8", "bool", "complex64", "complex128"]

_ALLOWED: dict[tuple[str, str], object] = {
    ("torch_utils.persistence", "_reconstruct_persistent_obj"): _reconstruct_persistent_obj,
    ("dnnlib.util", "EasyDict"): _EasyDict,
    ("dnnlib", "EasyDict"): _EasyDict,
    ("collections", "OrderedDict"): collections.OrderedDict,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("builtins", "slice"): slice,
    ("builtins", "complex"): complex,
    ("builtins", "bytearray"): bytearray,
    ("_codecs", "encode"): _codecs_encode,
    ("torch._utils", "_rebuild_tensor_v2"): _rebuild_tensor_v2,
    ("torch._utils", "_rebuild_parameter"): _rebuild_parameter,
    ("torch._utils", "_rebuild_parameter_with_state"): _rebuild_parameter_with_state,
    ("torch.storage", "_load_from_bytes"): _load_storage_from_bytes,
    ("torch", "Size"): torch.Size,
    ("torch", "device"): torch.device,
    ("numpy", "dtype"): _np_dtype,
    ("numpy.core.multiarray", "scalar"): _np_scalar,
    ("numpy._core.multiarray", "scalar"): _np_scalar,
    ("numpy.core.multiarray", "_reconstruct"): _np_reconstruct,
    ("numpy._core.multiarray", "_reconstruct"): _np_reconstruct,
    ("numpy", "ndarray"): np.ndarray,
    **{("torch", n): getattr(torch, n) for n in _TORCH_DTYPES},
}


class _RestrictedUnpickler(pickle.Unpickler):
    """Unpickler whose globals come only from ``_ALLOWED``; persistent ids are refused."""

    def find_class(self, module, name):
        key = (module, name)
        if isinstance(module, str) and isinstance(name, str):
            # Python-2 names written by protocols 0-2 (the renaming pickle itself applies); the
            # renamed global must still be on the allow-list.
            if key in _compat_pickle.NAME_MAPPING:
                key = _compat_pickle.NAME_MAPPING[key]
            elif module in _compat_pickle.IMPORT_MAPPING:
                key = (_compat_pickle.IMPORT_MAPPING[module], name)
        try:
            return _ALLOWED[key]
        except (KeyError, TypeError):
            raise CheckpointError(
                f"refused global {module}.{name} in pickle: not on the allow-list of the restricted "
                f"loader (the file may be malicious or not a StyleGAN2-ADA network pickle)") from None

    def persistent_load(self, pid):
        raise CheckpointError("refused persistent id in pickle (not an official network pickle)")


# (Pickle's EXT opcodes resolve names through copyreg's registry and then find_class, so they
# are covered by the same allow-list.)


def read_official_pickle(path_or_bytes) -> dict:
    """Read an official network pickle into plain data: {'G_ema': PersistentRecord, ...}.

    Raises CheckpointError on refused globals, truncation or malformed content.
    """
    try:
        data = path_or_bytes if isinstance(path_or_bytes, (bytes, bytearray)) else Path(path_or_bytes).read_bytes()
    except OSError as e:
        raise CheckpointError(f"cannot read checkpoint {path_or_bytes}: {e}") from None
    if not data:
        raise CheckpointError("empty checkpoint file")
    try:
        obj = _RestrictedUnpickler(io.BytesIO(data)).load()
    except CheckpointError:
        raise
    except EOFError:
        raise CheckpointError("truncated pickle: unexpected end of file") from None
    except RecursionError:
        raise CheckpointError("malformed pickle: nesting too deep") from None
    except Exception as e:  # noqa: BLE001 - anything else the parser raises means a bad file
        raise CheckpointError(f"malformed pickle: {type(e).__name__}: {e}") from None
    if not isinstance(obj, dict):
        raise CheckpointError(f"not a StyleGAN2-ADA network pickle: top level is {type(obj).__name__}, expected dict")
    if "G_ema" not in obj or not isinstance(obj["G_ema"], PersistentRecord):
        raise CheckpointError(f"not a StyleGAN2-ADA network pickle: no persistent 'G_ema' (keys {sorted(map(str, obj))})")
    return obj


def _to_plain(x):
    """EasyDict stand-ins and OrderedDicts -> dict, recursively (for init kwargs)."""
    if isinstance(x, dict):
        return {str(k): _to_plain(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_to_plain(v) for v in x]
    if isinstance(x, tuple):
        return tuple(_to_plain(v) for v in x)
    if isinstance(x, np.generic):
        return x.item()
    return x


def _flatten_record(rec: PersistentRecord, prefix: str, tensors: dict, classes: dict) -> None:
    """Collect parameters and persistent buffers of a record tree into ``tensors`` by path."""
    classes[prefix.rstrip(".")] = rec.class_name
    st = rec.state
    skip = set(st.get("_non_persistent_buffers_set", ()) or ())
    for key in ("_parameters", "_buffers"):
        group = st.get(key, {}) or {}
        if not isinstance(group, dict):
            raise CheckpointError(f"malformed state of {prefix or 'root'}: {key} is not a dict")
        for name, t in group.items():
            if t is None or (key == "_buffers" and name in skip):
                continue
            if not isinstance(t, torch.Tensor):
                raise CheckpointError(f"malformed state: {prefix}{name} is not a tensor")
            tensors[prefix + name] = t
    children = st.get("_modules", {}) or {}
    if not isinstance(children, dict):
        raise CheckpointError(f"malformed state of {prefix or 'root'}: _modules is not a dict")
    for name, child in children.items():
        if child is None:
            continue
        if not isinstance(child, PersistentRecord):
            raise CheckpointError(f"malformed state: submodule {prefix}{name} is not a persistent record")
        _flatten_record(child, f"{prefix}{name}.", tensors, classes)


def _load_state(G: Generator, tensors: dict, what: str) -> None:
    own = G.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    if missing or unexpected:
        raise CheckpointError(f"{what} does not fit the architecture: missing {missing[:8]}, unexpected {unexpected[:8]}")
    for k, t in tensors.items():
        if tuple(t.shape) != tuple(own[k].shape):
            raise CheckpointError(f"{what}: tensor {k} has shape {tuple(t.shape)}, expected {tuple(own[k].shape)}")
        if not (t.is_floating_point() or t.dtype == own[k].dtype):
            raise CheckpointError(f"{what}: tensor {k} has dtype {t.dtype}, expected {own[k].dtype}")
    with torch.no_grad():
        G.load_state_dict({k: t.detach().to(own[k].dtype) for k, t in tensors.items()}, strict=True)


def _build_generator(init_kwargs: dict, what: str) -> Generator:
    try:
        return Generator(**init_kwargs)
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{what}: unsupported generator architecture {init_kwargs!r}: {e}") from None


def load_official_pickle(path, key: str = "G_ema", licence: str = OFFICIAL_LICENCE) -> Generator:
    """Load ``key`` (default 'G_ema') of an official StyleGAN2-ADA pickle as our Generator.

    Never executes code from the file. Returns the generator in eval mode without gradients,
    with ``G.provenance`` = {source, file_sha256, licence, fingerprint}.
    """
    data = read_official_pickle(path)
    rec = data.get(key)
    if not isinstance(rec, PersistentRecord):
        raise CheckpointError(f"pickle has no persistent network {key!r}")
    if rec.class_name != "Generator":
        raise CheckpointError(f"{key} is a {rec.class_name!r}, expected 'Generator'")
    if rec.init_args:
        raise CheckpointError(f"{key}: positional init args are not supported")
    G = _build_generator(_to_plain(rec.init_kwargs), key)
    tensors: dict = {}
    classes: dict = {}
    _flatten_record(rec, "", tensors, classes)
    ours = {name: type(m).__name__ for name, m in G.named_modules()}
    for path_, cls in classes.items():
        if path_ in ours and ours[path_] != cls:
            raise CheckpointError(f"{key}.{path_} is a {cls!r}, expected {ours[path_]!r}")
    _load_state(G, tensors, f"{key} of official pickle")
    G.eval().requires_grad_(False)
    name = "<bytes>" if isinstance(path, (bytes, bytearray)) else Path(path).name
    G.provenance = {"source": f"official StyleGAN2-ADA pickle {name}:{key}",
                    "file_sha256": _sha256_of(path), "licence": licence,
                    "module_src_sha256": rec.module_src_sha256}
    G.provenance["fingerprint"] = generator_fingerprint(G)
    return G


# ---------------------------------------------------------------------------------------------
# Own safetensors format
# ---------------------------------------------------------------------------------------------

def save_generator(G: Generator, path, meta: dict | None = None) -> str:
    """Write ``G`` as safetensors with the architecture in the header; returns the fingerprint.

    meta: JSON-able dict; its 'licence' and 'source' (if any) become header fields, the rest is
    stored under 'meta'. Defaults come from ``G.provenance``.
    """
    from safetensors.torch import save_file

    meta = dict(meta or {})
    prov = getattr(G, "provenance", {}) or {}
    licence = str(meta.pop("licence", prov.get("licence", UNSPECIFIED_LICENCE)))
    source = str(meta.pop("source", prov.get("source", "")))
    fp = generator_fingerprint(G)
    header = {"datagen.format": FORMAT_TAG, "architecture": json.dumps(G.init_kwargs, sort_keys=True),
              "licence": licence, "source": source, "fingerprint": fp,
              "meta": json.dumps(meta, sort_keys=True)}
    tensors = {k: v.detach().cpu().contiguous() for k, v in G.state_dict().items()}
    save_file(tensors, str(path), metadata=header)
    return fp


def load_generator(path) -> Generator:
    """Load a generator written by :func:`save_generator` (eval mode, no gradients)."""
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {path} not found") from None
    except Exception as e:  # noqa: BLE001 - SafetensorError and friends
        raise CheckpointError(f"malformed safetensors checkpoint {path}: {type(e).__name__}: {e}") from None
    if header.get("datagen.format") != FORMAT_TAG:
        raise CheckpointError(f"{path}: not a datagen generator (format {header.get('datagen.format')!r}, expected {FORMAT_TAG!r})")
    try:
        arch = json.loads(header["architecture"])
        meta = json.loads(header.get("meta", "{}"))
    except (KeyError, ValueError) as e:
        raise CheckpointError(f"{path}: bad architecture header: {e}") from None
    G = _build_generator(arch, str(path))
    _load_state(G, tensors, str(path))
    G.eval().requires_grad_(False)
    G.provenance = {"source": header.get("source", ""), "file_sha256": file_sha256(path),
                    "licence": header.get("licence", UNSPECIFIED_LICENCE), "meta": meta}
    G.provenance["fingerprint"] = generator_fingerprint(G)
    if header.get("fingerprint") and header["fingerprint"] != G.provenance["fingerprint"]:
        raise CheckpointError(f"{path}: content does not match its recorded fingerprint")
    return G


def open_generator(path) -> Generator:
    """Load either format, by content: safetensors, else an official pickle."""
    p = Path(path)
    try:
        with open(p, "rb") as f:
            head = f.read(16)
    except OSError as e:
        raise CheckpointError(f"cannot read checkpoint {path}: {e}") from None
    if len(head) >= 9 and head[8:9] == b"{":
        return load_generator(p)
    return load_official_pickle(p)


# ---------------------------------------------------------------------------------------------
# Fingerprint and provenance
# ---------------------------------------------------------------------------------------------

def file_sha256(path) -> str:
    return _sha256_of(path)


def _sha256_of(path_or_bytes) -> str:
    h = hashlib.sha256()
    if isinstance(path_or_bytes, (bytes, bytearray)):
        h.update(path_or_bytes)
        return h.hexdigest()
    with open(path_or_bytes, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def generator_fingerprint(path_or_G) -> str:
    """sha256 of a generator's content: architecture JSON + every state tensor (name, dtype,
    shape, little-endian bytes) in name order. The same network gives the same fingerprint
    whether it came from an official pickle, our safetensors or memory. A path is loaded first
    (either format)."""
    G = path_or_G if isinstance(path_or_G, Generator) else open_generator(path_or_G)
    h = hashlib.sha256(b"datagen-stylegan2-fingerprint/1\0")
    h.update(json.dumps(G.init_kwargs, sort_keys=True).encode())
    for name, t in sorted(G.state_dict().items()):
        t = t.detach().cpu().contiguous()
        h.update(f"\0{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def generator_provenance(G: Generator) -> dict:
    """What a dataset records about the generator it used: fingerprint, licence, source,
    file hash, and whether the licence restricts use to non-commercial purposes."""
    prov = dict(getattr(G, "provenance", {}) or {})
    licence = prov.get("licence", UNSPECIFIED_LICENCE)
    return {"fingerprint": prov.get("fingerprint") or generator_fingerprint(G),
            "licence": licence,
            "non_commercial": "non-commercial" in licence.lower() or "(nc)" in licence.lower(),
            "source": prov.get("source", ""),
            "file_sha256": prov.get("file_sha256", ""),
            "architecture": G.init_kwargs}
