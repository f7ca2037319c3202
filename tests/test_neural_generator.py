"""StyleGAN2 generator: reference outputs of the official implementation, S-space API, loaders.

Reference data (tests/data/, see tests/data/README.md): a tiny generator built and run once by
the official NVlabs/stylegan2-ada-pytorch code on the CPU; only its weights (safetensors) and
its inputs/outputs (npz) are kept. Official-layout pickles are synthesised here at test time
from our tensors, with fake stand-ins for the official modules and a hostile "embedded source".
"""

from __future__ import annotations

import contextlib
import json
import os
import pickle
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from datagen.neural import checkpoints as ck  # noqa: E402
from datagen.neural.checkpoints import CheckpointError  # noqa: E402
from datagen.neural.networks import Generator  # noqa: E402

DATA = Path(__file__).parent / "data"
WEIGHTS = DATA / "sg2_tiny_weights.safetensors"
REFERENCE = DATA / "sg2_tiny_reference.npz"
TOL = 1e-4  # max abs difference allowed against the official outputs (images are O(1)..O(10))


@pytest.fixture(scope="module")
def ref():
    with np.load(REFERENCE) as r:
        return {k: r[k] for k in r.files}


@pytest.fixture(scope="module")
def G():
    return ck.load_generator(WEIGHTS)


def _maxdiff(a: torch.Tensor, b: np.ndarray) -> float:
    assert tuple(a.shape) == b.shape
    return float(np.abs(a.detach().numpy().astype(np.float64) - b).max())


# ---------------------------------------------------------------------------------------------
# Reference: official computation
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("key,psi,cutoff", [("ws_psi1", 1, None), ("ws_psi07", 0.7, None),
                                            ("ws_psi05_cut4", 0.5, 4)])
def test_mapping_matches_official(G, ref, key, psi, cutoff):
    ws = G.mapping(torch.from_numpy(ref["z"]), None, truncation_psi=psi, truncation_cutoff=cutoff)
    assert _maxdiff(ws, ref[key]) < TOL


def test_styles_match_official(G, ref):
    layout = G.synthesis.style_layout()
    assert [s.name for s in layout] == list(ref["style_names"])
    styles = G.synthesis.w_to_styles(torch.from_numpy(ref["ws_psi07"]))
    for slot, s in zip(layout, styles):
        assert s.shape == (3, slot.width)
        assert _maxdiff(s, ref[f"styles/{slot.name}"]) < TOL, slot.name


def test_images_match_official(G, ref):
    ws07 = torch.from_numpy(ref["ws_psi07"])
    S = [torch.from_numpy(ref[f"styles/{n}"]) for n in ref["style_names"]]
    with torch.no_grad():
        # Rendered from the official S directly, and from ws.
        assert _maxdiff(G.synthesis(styles=S, noise_mode="const"), ref["img_const_psi07"]) < TOL
        assert _maxdiff(G.synthesis(ws07, noise_mode="none"), ref["img_none_psi07"]) < TOL
        img = G(torch.from_numpy(ref["z"]), None, truncation_psi=0.5, truncation_cutoff=4, noise_mode="const")
        assert _maxdiff(img, ref["img_G_psi05_cut4_const"]) < TOL
        # Same random stream as the official layer order.
        torch.manual_seed(7)
        img = G.synthesis(torch.from_numpy(ref["ws_psi1"]), noise_mode="random")
        assert _maxdiff(img, ref["img_random_seed7_psi1"]) < TOL
        # Given noise maps (officially: written into noise_const).
        noise = {k[len("noise/"):]: torch.from_numpy(v) for k, v in ref.items() if k.startswith("noise/")}
        assert set(noise) == {n.name for n in G.synthesis.noise_layout()}
        assert _maxdiff(G.synthesis(ws07, noise_mode="const", noise=noise), ref["img_given_noise_psi07"]) < TOL
        assert _maxdiff(G.synthesis(ws07, noise_mode="none", noise=noise), ref["img_given_noise_psi07"]) < TOL


def test_unfused_modconv_matches_official(G, ref):
    G.synthesis.train()
    try:
        with torch.no_grad():
            img = G.synthesis(torch.from_numpy(ref["ws_psi07"]), noise_mode="const")
    finally:
        G.synthesis.eval()
    assert _maxdiff(img, ref["img_unfused_const_psi07"]) < TOL
    with torch.no_grad():
        img = G.synthesis(torch.from_numpy(ref["ws_psi07"]), noise_mode="const", fused_modconv=False)
    assert _maxdiff(img, ref["img_unfused_const_psi07"]) < TOL


def test_conv_clamp_matches_official(G, ref):
    kw = G.init_kwargs
    kw["synthesis_kwargs"]["conv_clamp"] = 0.6
    Gc = Generator(**kw).eval().requires_grad_(False)
    Gc.load_state_dict(G.state_dict())
    with torch.no_grad():
        img = Gc.synthesis(torch.from_numpy(ref["ws_psi07"]), noise_mode="const")
    assert _maxdiff(img, ref["img_clamp06_const_psi07"]) < TOL
    assert float(img.abs().max()) <= 0.6 * 5 + 1e-6  # five toRGB terms, each clamped to 0.6
    assert _maxdiff(img, ref["img_const_psi07"]) > 0.1  # the clamp really bites here


# ---------------------------------------------------------------------------------------------
# S-space API
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("res,num_ws,num_styles", [(64, 10, 14), (256, 14, 20), (1024, 18, 26)])
def test_style_layout(res, num_ws, num_styles):
    G = Generator(z_dim=8, c_dim=0, w_dim=8, img_resolution=res, img_channels=3,
                  mapping_kwargs=dict(num_layers=1), synthesis_kwargs=dict(channel_base=4096, channel_max=16))
    layout = G.synthesis.style_layout()
    assert G.num_ws == num_ws and len(layout) == num_styles
    assert layout[:5] == [("b4.conv1", 0, 16), ("b4.torgb", 1, 16), ("b8.conv0", 1, 16),
                          ("b8.conv1", 2, 16), ("b8.torgb", 3, 16)]
    assert sorted({s.w_index for s in layout}) == list(range(num_ws))
    last = res
    assert layout[-1] == (f"b{last}.torgb", num_ws - 1, min(4096 // last, 16))
    assert layout[-2].width == min(4096 // last, 16)  # conv1 of the last block: its own channels
    assert layout[-3].width == min(4096 // (last // 2), 16)  # conv0: channels of the block below


def test_render_from_styles_api(G, ref):
    ws = torch.from_numpy(ref["ws_psi07"])
    S = G.synthesis.w_to_styles(ws)
    by_name = {s.name: t for s, t in zip(G.synthesis.style_layout(), S)}
    with torch.no_grad():
        a = G.synthesis(styles=S, noise_mode="none")
        b = G.synthesis(styles=by_name, noise_mode="none")
    assert torch.equal(a, b)
    # (N, W) broadcast equals an explicitly repeated ws.
    w = ws[:, 0]
    S1 = G.synthesis.w_to_styles(w)
    S2 = G.synthesis.w_to_styles(w.unsqueeze(1).repeat(1, G.num_ws, 1))
    assert all(torch.equal(x, y) for x, y in zip(S1, S2))
    with pytest.raises(ValueError):
        G.synthesis(styles=S[:-1])
    with pytest.raises(ValueError):
        G.synthesis(ws, styles=S)
    with pytest.raises(ValueError):
        G.synthesis(styles=[s[:, :-1] for s in S])
    with pytest.raises(ValueError):
        G.synthesis(ws, noise_mode="bogus")
    with pytest.raises(ValueError):
        G.synthesis(ws, noise={"b4.torgb": torch.zeros(4, 4)})


def test_styles_are_differentiable(G):
    S = [s.detach().clone().requires_grad_(True)
         for s in G.synthesis.w_to_styles(G.mapping(torch.randn(2, G.z_dim), None))]
    noise = G.synthesis.make_noise(batch=1, generator=torch.Generator().manual_seed(0))
    img = G.synthesis(styles=S, noise=noise)
    assert img.shape == (2, 3, 64, 64)
    img.square().mean().backward()
    assert all(s.grad is not None and torch.isfinite(s.grad).all() and s.grad.abs().sum() > 0 for s in S)


def test_w_avg_update_in_training_mode():
    G = Generator(z_dim=8, c_dim=0, w_dim=8, img_resolution=8, img_channels=3,
                  mapping_kwargs=dict(num_layers=2, w_avg_beta=0.9), synthesis_kwargs=dict(channel_base=64, channel_max=8))
    z = torch.randn(5, 8)
    G.mapping.train()
    w = G.mapping(z, None)[:, 0]
    assert torch.allclose(G.mapping.w_avg, 0.1 * w.mean(0), atol=1e-6)
    G.mapping.eval()
    before = G.mapping.w_avg.clone()
    ws = G.mapping(z, None, truncation_psi=0.0)
    assert torch.equal(G.mapping.w_avg, before)
    assert torch.allclose(ws, before.expand_as(ws))


# ---------------------------------------------------------------------------------------------
# Official pickle layout, written here from our tensors
# ---------------------------------------------------------------------------------------------

@contextlib.contextmanager
def _fake_official_modules():
    """Temporarily register stand-ins for torch_utils.persistence and dnnlib.util so that pickle
    writes globals with the official names. Nothing here is official code."""
    names = ["torch_utils", "torch_utils.persistence", "dnnlib", "dnnlib.util"]
    saved = {n: sys.modules.get(n) for n in names}
    tu, per = types.ModuleType(names[0]), types.ModuleType(names[1])
    dn, du = types.ModuleType(names[2]), types.ModuleType(names[3])

    def _reconstruct_persistent_obj(meta):  # writer side only; a loader must never call it
        raise AssertionError("official persistence hook called")
    _reconstruct_persistent_obj.__module__ = "torch_utils.persistence"
    _reconstruct_persistent_obj.__qualname__ = "_reconstruct_persistent_obj"

    class EasyDict(dict):
        pass
    EasyDict.__module__ = "dnnlib.util"
    EasyDict.__qualname__ = "EasyDict"
    per._reconstruct_persistent_obj = _reconstruct_persistent_obj
    tu.persistence = per
    du.EasyDict = EasyDict
    dn.util = du
    sys.modules.update({names[0]: tu, names[1]: per, names[2]: dn, names[3]: du})
    try:
        yield _reconstruct_persistent_obj, EasyDict
    finally:
        for n, m in saved.items():
            if m is None:
                sys.modules.pop(n, None)
            else:
                sys.modules[n] = m


class _Persistent:
    """Pickles as ``_reconstruct_persistent_obj(meta)``, the official persistence layout."""

    def __init__(self, hook, meta):
        self.hook, self.meta = hook, meta

    def __reduce__(self):
        return self.hook, (self.meta,)


def _easy(EasyDict, x):
    if isinstance(x, dict):
        return EasyDict({k: _easy(EasyDict, v) for k, v in x.items()})
    return x


def _record(module, hook, EasyDict, src, init_kwargs=None):
    state = dict(module.__dict__)
    state.pop("provenance", None)
    state["_modules"] = {n: _record(c, hook, EasyDict, src) for n, c in module._modules.items()}
    for k, v in list(state.items()):
        if isinstance(v, float) and k.endswith("gain"):
            state[k] = np.float64(v)  # the official code stores numpy scalars here
    state["_init_args"] = ()
    state["_init_kwargs"] = {k: _easy(EasyDict, v) for k, v in (init_kwargs or {}).items()}
    meta = dict(type="class", version=6, module_src=src, class_name=type(module).__name__, state=state)
    return _Persistent(hook, meta)


def write_official_layout_pickle(path: Path, G_ema: Generator, src: str, protocol: int = 3,
                                 G_train: Generator | None = None, extra=None) -> None:
    """Write {'G','D','G_ema','augment_pipe','training_set_kwargs'} like a training snapshot."""
    with _fake_official_modules() as (hook, EasyDict):
        D = torch.nn.Module()
        D.register_buffer("b", torch.randn(3))
        aug = torch.nn.Module()
        aug.register_buffer("p", torch.zeros([]))
        data = dict(
            G=_record(G_train or G_ema, hook, EasyDict, src, G_ema.init_kwargs),
            D=_Persistent(hook, dict(type="class", version=6, module_src=src, class_name="Discriminator",
                                     state=dict(_record(D, hook, EasyDict, src).meta["state"]))),
            G_ema=_record(G_ema, hook, EasyDict, src, G_ema.init_kwargs),
            augment_pipe=_Persistent(hook, dict(type="class", version=6, module_src=src, class_name="AugmentPipe",
                                                state=_record(aug, hook, EasyDict, src).meta["state"])),
            training_set_kwargs=EasyDict(class_name="training.dataset.ImageFolderDataset", path="ffhq.zip",
                                         use_labels=False, max_size=None, xflip=False, resolution=64),
        )
        if extra:
            data.update(extra)
        path.write_bytes(pickle.dumps(data, protocol=protocol))


def _hostile_src(marker: Path) -> str:
    # If anything ever executed the embedded source, the marker file would appear.
    return (f"print('embedded source executed')\nopen({str(marker)!r}, 'w').write('pwned')\n"
            "import os\nclass Generator:\n    pass\n")


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_official_layout_pickle_loads_every_tensor(G, tmp_path, protocol):
    marker = tmp_path / "executed.txt"
    src = _hostile_src(marker)
    compile(src, "<embedded>", "exec")  # valid Python: it would run if a loader exec'd it
    G_train = Generator(**G.init_kwargs)  # different weights under 'G': the loader must take G_ema
    path = tmp_path / "network-snapshot.pkl"
    write_official_layout_pickle(path, G, src, protocol=protocol, G_train=G_train)

    data = ck.read_official_pickle(path)
    assert set(data) == {"G", "D", "G_ema", "augment_pipe", "training_set_kwargs"}
    assert data["G_ema"].class_name == "Generator" and data["D"].class_name == "Discriminator"
    assert data["training_set_kwargs"]["resolution"] == 64

    G2 = ck.load_official_pickle(path)
    assert not marker.exists()
    sd, sd2 = G.state_dict(), G2.state_dict()
    assert set(sd) == set(sd2) and len(sd) == 94
    for k in sd:
        assert sd2[k].dtype == sd[k].dtype and torch.equal(sd2[k], sd[k]), k
    assert G2.init_kwargs == G.init_kwargs
    assert not G2.training and not any(p.requires_grad for p in G2.parameters())
    prov = ck.generator_provenance(G2)
    assert prov["non_commercial"] and "NVIDIA" in prov["licence"]
    assert prov["fingerprint"] == ck.generator_fingerprint(G) == ck.generator_fingerprint(path)
    assert prov["file_sha256"] == ck.file_sha256(path)
    assert ck.open_generator(path).provenance["fingerprint"] == prov["fingerprint"]


def test_truncated_and_malformed_pickles_are_refused(G, tmp_path):
    good = tmp_path / "good.pkl"
    write_official_layout_pickle(good, G, "pass\n")
    blob = good.read_bytes()
    for n, cut in enumerate([len(blob) // 2, len(blob) - 1, 40, 1]):
        p = tmp_path / f"trunc{n}.pkl"
        p.write_bytes(blob[:cut])
        with pytest.raises(CheckpointError, match="truncated|malformed"):
            ck.load_official_pickle(p)
    rng = np.random.default_rng(0)
    for n, bad in enumerate([b"", b"not a pickle at all", rng.bytes(4096), b"\x80\x04\x95" + rng.bytes(64),
                             pickle.dumps([1, 2, 3]), pickle.dumps({"G": 1})]):
        p = tmp_path / f"bad{n}.pkl"
        p.write_bytes(bad)
        with pytest.raises(CheckpointError):
            ck.load_official_pickle(p)
    with pytest.raises(CheckpointError, match="cannot read"):
        ck.load_official_pickle(tmp_path / "missing.pkl")


def _global_call_pickle(module: str, name: str, arg: str) -> bytes:
    """Protocol-0 bytes for ``module.name(arg)`` (the classic pickle exploit shape)."""
    return f"c{module}\n{name}\n(V{arg}\ntR.".encode()


class _PopenBomb:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return subprocess.Popen, (["touch", str(self.marker)],)


@pytest.mark.parametrize("module,name", [("os", "system"), ("posix", "system"), ("builtins", "exec"),
                                         ("builtins", "eval"), ("builtins", "getattr"),
                                         ("torch_utils.persistence", "_src_to_module")])
def test_malicious_globals_are_refused(tmp_path, module, name):
    marker = tmp_path / "pwned"
    code = f"open({str(marker)!r}, 'w')" if module == "builtins" else f"touch {marker}"
    p = tmp_path / "evil.pkl"
    p.write_bytes(_global_call_pickle(module, name, code))
    with pytest.raises(CheckpointError, match=f"refused global {module}.{name}"):
        ck.load_official_pickle(p)
    assert not marker.exists()


def test_popen_and_nested_payloads_are_refused(G, tmp_path):
    marker = tmp_path / "pwned"
    p = tmp_path / "popen.pkl"
    p.write_bytes(pickle.dumps({"G_ema": _PopenBomb(marker)}))
    with pytest.raises(CheckpointError, match="refused global subprocess.Popen"):
        ck.load_official_pickle(p)
    # Hidden inside an otherwise valid snapshot.
    p2 = tmp_path / "nested.pkl"
    write_official_layout_pickle(p2, G, "pass\n", extra={"training_set_kwargs": {"x": _PopenBomb(marker)}})
    with pytest.raises(CheckpointError, match="refused global subprocess.Popen"):
        ck.load_official_pickle(p2)
    assert not marker.exists()


def test_pickle_that_does_not_fit_is_refused(G, tmp_path):
    kw = G.init_kwargs
    kw["synthesis_kwargs"]["channel_max"] = 32  # state of a different architecture
    other = Generator(**kw)
    p = tmp_path / "mismatch.pkl"
    with _fake_official_modules() as (hook, EasyDict):
        rec = _record(other, hook, EasyDict, "pass\n", G.init_kwargs)  # claims G's kwargs
        p.write_bytes(pickle.dumps({"G_ema": rec}))
    with pytest.raises(CheckpointError, match="shape|does not fit"):
        ck.load_official_pickle(p)
    kw = G.init_kwargs
    kw["synthesis_kwargs"]["architecture"] = "resnet"
    p = tmp_path / "resnet.pkl"
    with _fake_official_modules() as (hook, EasyDict):
        p.write_bytes(pickle.dumps({"G_ema": _record(G, hook, EasyDict, "pass\n", kw)}))
    with pytest.raises(CheckpointError, match="unsupported generator architecture"):
        ck.load_official_pickle(p)


# ---------------------------------------------------------------------------------------------
# Own safetensors format and fingerprint
# ---------------------------------------------------------------------------------------------

def test_safetensors_round_trip_is_exact(G, tmp_path):
    p = tmp_path / "g.safetensors"
    fp = ck.save_generator(G, p, {"licence": "CC-BY-4.0", "source": "unit test", "note": "hello"})
    G2 = ck.load_generator(p)
    assert G2.init_kwargs == G.init_kwargs
    for k, v in G.state_dict().items():
        assert torch.equal(G2.state_dict()[k], v), k
    assert fp == ck.generator_fingerprint(G2) == ck.generator_fingerprint(p) == ck.generator_fingerprint(G)
    prov = ck.generator_provenance(G2)
    assert prov["licence"] == "CC-BY-4.0" and not prov["non_commercial"]
    assert G2.provenance["meta"] == {"note": "hello"} and prov["source"] == "unit test"
    assert ck.open_generator(p).provenance["fingerprint"] == fp
    # A changed tensor changes the fingerprint.
    G3 = ck.load_generator(p)
    with torch.no_grad():
        G3.synthesis.b4.const[0, 0, 0] += 1e-3
    assert ck.generator_fingerprint(G3) != fp


def test_bad_safetensors_are_refused(G, tmp_path):
    p = tmp_path / "g.safetensors"
    ck.save_generator(G, p)
    blob = p.read_bytes()
    (tmp_path / "trunc.safetensors").write_bytes(blob[: len(blob) // 2])
    with pytest.raises(CheckpointError):
        ck.load_generator(tmp_path / "trunc.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x10\x00\x00\x00\x00\x00\x00\x00{not json}")
    with pytest.raises(CheckpointError):
        ck.load_generator(tmp_path / "junk.safetensors")
    from safetensors.torch import save_file
    save_file({"x": torch.zeros(2)}, str(tmp_path / "foreign.safetensors"))
    with pytest.raises(CheckpointError, match="not a datagen generator"):
        ck.load_generator(tmp_path / "foreign.safetensors")


def test_reference_weights_file_header():
    from safetensors import safe_open
    with safe_open(str(WEIGHTS), "pt") as f:
        meta = f.metadata()
    arch = json.loads(meta["architecture"])
    assert arch["img_resolution"] == 64 and arch["mapping_kwargs"] == {"num_layers": 2}
    assert os.path.getsize(WEIGHTS) < 2 * 2 ** 20 and os.path.getsize(REFERENCE) < 2 * 2 ** 20
