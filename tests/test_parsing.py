"""Face-parsing network Ψ loader (datagen.neural.parsing) and its use in the projection's λ_seg.

Tiny TorchScript nets made here (2 convs, 4 classes); nothing is downloaded.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
import torch.nn.functional as F  # noqa: E402
from torch import nn  # noqa: E402

from datagen.neural.parsing import FaceParser, load_face_parser, parser_provenance  # noqa: E402

WEIGHTS = Path(__file__).parent / "data" / "sg2_tiny_weights.safetensors"
CLASSES = ["background", "skin", "hair", "lips"]
# torch.jit is deprecated upstream (torch.export); the format the loader reads is still TorchScript
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit.*` is deprecated:DeprecationWarning")


@pytest.fixture(scope="module", autouse=True)
def one_thread(torch_one_thread):
    yield


class TinyParser(nn.Module):
    def __init__(self, classes: int = 4):
        super().__init__()
        self.c1 = nn.Conv2d(3, 8, 3, padding=1)
        self.c2 = nn.Conv2d(8, classes, 3, padding=1)

    def forward(self, x):
        return self.c2(torch.relu(self.c1(x)))


class TupleParser(TinyParser):
    def forward(self, x):
        y = self.c2(torch.relu(self.c1(x)))
        return y, y * 0.5  # BiSeNet-style (main, aux)


class FlatParser(TinyParser):
    def forward(self, x):
        return self.c2(torch.relu(self.c1(x))).flatten(1)


def _save(tmp_path: Path, net: nn.Module, name: str = "parser.pt", sidecar: dict | None = None,
          sidecar_name: str | None = None) -> Path:
    p = tmp_path / name
    torch.jit.save(torch.jit.script(net.eval()), str(p))
    if sidecar is not None:
        (tmp_path / (sidecar_name or name + ".json")).write_text(json.dumps(sidecar))
    return p


def test_loads_torchscript_gives_probabilities_and_gradients(tmp_path):
    p = _save(tmp_path, TinyParser())
    ps = load_face_parser(p)
    assert isinstance(ps, FaceParser)
    x = (torch.rand(2, 3, 24, 24, generator=torch.Generator().manual_seed(1)) * 2 - 1).requires_grad_(True)
    y = ps(x)
    assert y.shape == (2, 4, 24, 24)
    assert (y >= 0).all() and torch.allclose(y.sum(1), torch.ones(2, 24, 24), atol=1e-6)
    y[:, 1].square().sum().backward()  # (the sum over classes is constant: no gradient)
    assert x.grad is not None and float(x.grad.abs().max()) > 0
    assert all(not q.requires_grad for q in ps.parameters())
    assert not ps.train().training and not ps.net.training
    prov = parser_provenance(ps)
    assert prov["file"] == str(p) and prov["sha256"] == hashlib.sha256(p.read_bytes()).hexdigest()
    assert prov["classes"] is None and prov["sidecar"] is None


@pytest.mark.parametrize("sidecar_name", [None, "parser.json"])  # <path>.json, then <stem>.json
def test_sidecar_normalisation_and_resize(tmp_path, sidecar_name):
    cfg = {"input_size": 16, "mean": [0.5, 0.4, 0.3], "std": [0.2, 0.25, 0.3], "input_range": "0_1",
           "classes": CLASSES}
    net = TinyParser()
    p = _save(tmp_path, net, sidecar=cfg, sidecar_name=sidecar_name)
    ps = load_face_parser(p)
    assert ps.classes == CLASSES and parser_provenance(ps)["classes"] == CLASSES
    x = torch.rand(2, 3, 24, 24, generator=torch.Generator().manual_seed(2)) * 2 - 1
    mean = torch.tensor(cfg["mean"]).view(1, 3, 1, 1)
    std = torch.tensor(cfg["std"]).view(1, 3, 1, 1)
    by_hand = F.interpolate(((x + 1) / 2 - mean) / std, size=(16, 16), mode="bilinear", align_corners=False)
    with torch.no_grad():
        ref = torch.softmax(net(by_hand), 1)
        y = ps(x)
        raw = torch.softmax(net(F.interpolate(x, size=(16, 16), mode="bilinear", align_corners=False)), 1)
    assert y.shape == (2, 4, 16, 16)
    assert torch.allclose(y, ref, atol=1e-6)
    assert not torch.allclose(y, raw, atol=1e-3)  # the normalisation did something


def test_tuple_output_takes_the_first(tmp_path):
    ps = load_face_parser(_save(tmp_path, TupleParser()))
    x = torch.zeros(1, 3, 8, 8)
    net = ps.net
    with torch.no_grad():
        assert torch.allclose(ps(x), torch.softmax(net(x)[0], 1))


def test_refuses_state_dicts_missing_files_and_bad_outputs(tmp_path):
    sd = tmp_path / "parser_state.pth"
    torch.save(TinyParser().state_dict(), sd)
    with pytest.raises(ValueError, match=r"not a TorchScript.*torch\.jit\.script or torch\.jit\.trace.*torch\.jit\.save"):
        load_face_parser(sd)
    with pytest.raises(ValueError, match=r"parser_state\.pth.*torch\.save file"):
        load_face_parser(sd)
    legacy = tmp_path / "legacy.pth"
    torch.save(TinyParser().state_dict(), legacy, _use_new_zipfile_serialization=False)
    with pytest.raises(ValueError, match=r"legacy\.pth.*plain pickle.*torch\.jit\.save"):
        load_face_parser(legacy)
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_face_parser(tmp_path / "nope.pt")
    flat = load_face_parser(_save(tmp_path, FlatParser(), name="flat.pt"))
    with pytest.raises(ValueError, match=r"flat\.pt.*\(B, classes, h, w\)"):
        flat(torch.zeros(1, 3, 8, 8))
    few = load_face_parser(_save(tmp_path, TinyParser(), name="few.pt", sidecar={"classes": ["a", "b"]}))
    with pytest.raises(ValueError, match="4 channels.*2 classes"):
        few(torch.zeros(1, 3, 8, 8))


@pytest.mark.parametrize("cfg, field", [
    ({"mean": [0.5, 0.5], "std": [1, 1, 1], "input_range": "0_1"}, "mean"),
    ({"std": [1, 0, 1], "input_range": "0_1"}, "std"),
    ({"input_range": "0_255"}, "input_range"),
    ({"input_size": 0}, "input_size"),
    ({"input_size": "512"}, "input_size"),
    ({"classes": []}, "classes"),
    ({"mean": [0.5, 0.5, 0.5]}, "input_range"),  # mean/std without saying which range
    ({"input_sise": 512}, "unknown"),
])
def test_bad_sidecar_fields(tmp_path, cfg, field):
    p = _save(tmp_path, TinyParser(), sidecar=cfg)
    with pytest.raises(ValueError, match=rf"parser\.pt\.json.*{field}"):
        load_face_parser(p)


def test_bad_sidecar_json(tmp_path):
    p = _save(tmp_path, TinyParser())
    (tmp_path / "parser.pt.json").write_text("{not json")
    with pytest.raises(ValueError, match="not readable JSON"):
        load_face_parser(p)


def test_project_with_parser_path_uses_seg_term(tmp_path):
    """seg_net=<TorchScript path> turns λ_seg on (nonzero 'seg' every step); without it 'seg' is 0."""
    from datagen.neural.basis import SeededBasis
    from datagen.neural.checkpoints import load_generator
    from datagen.neural.project import ProjectionOptions, project

    G = load_generator(WEIGHTS)
    basis = SeededBasis(G, n_basis=8, seed=1, psi=0.7, segments_per_layer=4)
    p = _save(tmp_path, TinyParser(), sidecar={"input_size": 32, "mean": [0.485, 0.456, 0.406],
                                               "std": [0.229, 0.224, 0.225], "input_range": "0_1",
                                               "classes": CLASSES})
    T = torch.rand(2, 3, 64, 64, generator=torch.Generator().manual_seed(0)) * 2 - 1
    M = torch.ones(2, 1, 64, 64)
    M[:, :, 24:40, 24:40] = 0
    opt = ProjectionOptions(iterations=2, energy="fallback", anchor=False)
    r = project(G, T, M, basis, opt, seg_net=str(p))
    assert all(rec["seg"] > 0 for rec in r.losses)
    assert r.info["seg_net"]["sha256"] == hashlib.sha256(p.read_bytes()).hexdigest()
    r0 = project(G, T, M, basis, opt)
    assert all(rec["seg"] == 0 for rec in r0.losses) and r0.info["seg_net"] is None
    # a Path works too, and gives the same energies as the loaded parser passed as a callable
    r1 = project(G, T, M, basis, opt, seg_net=load_face_parser(p))
    r2 = project(G, T, M, basis, opt, seg_net=p)
    assert [rec["seg"] for rec in r1.losses] == pytest.approx([rec["seg"] for rec in r2.losses], rel=1e-5)
