"""Seeded convex basis in S-space (paper §3.2.1).

N latent codes z_n are drawn from ``torch.Generator().manual_seed(seed)``, mapped to W,
truncated towards ``w_avg`` with ψ, and passed through every affine of the synthesis network,
giving N basis vectors b_n in S-space (the concatenation of all style vectors, in
``style_layout()`` order, total width D).

Segments. The S-space vectors fed by the same w index form one *layer* (e.g. ``b4.torgb`` and
``b8.conv0`` both read w[1]); these slots are adjacent in layout order, so a layer is one
contiguous range of the flat S vector. Each layer is split into ``min(segments_per_layer,
layer_width)`` near-equal contiguous pieces (sizes differ by at most 1). The official 1024²
FFHQ generator has 18 w indices; the last two feed 32-wide style vectors, so with 64 segments
per layer C = 16 × 64 + 2 × 32 = 1088 (896 for the 256² generator's 14 layers).
``grouping='slot'`` instead splits every style vector (StyleSlot, one per affine) separately,
as §3.2 of the paper states: C = Σ_slots min(spl, width) = 24 × 64 + 2 × 32 = 1600 at 1024²,
20 × 64 = 1280 at 256² (the manifest's ``projection.grouping = "style_vector"``, its default).
``segments_per_layer=None`` gives C = 1: one segment spanning the whole S vector (the anchor
solve of §3.2.3).

Per frame k and segment c, x_k restricted to c is Σ_n α_kcn B_n|c with α_kc = softmax(logits_kc)
(computed with the log-sum-exp shift), so every segment of x_k lies in the convex hull of the
basis segments. Logits have shape (K, C, N).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = ["SeededBasis", "stable_softmax", "split_sizes"]

_CUT = 60.0


def stable_softmax(logits: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Softmax with the max subtracted first; non-finite logits are sanitised.

    +inf -> the largest finite float, -inf / NaN -> a very negative value, so the result is
    always a point of the simplex (entries >= 0, sum 1 up to rounding).
    """
    finfo = torch.finfo(logits.dtype)
    x = torch.nan_to_num(logits, nan=-finfo.max / 4, posinf=finfo.max / 4, neginf=-finfo.max / 4)
    x = x - x.max(dim=dim, keepdim=True).values.detach()
    # in (0, 1], the max entry is exactly 1 so the sum is >= 1. Weights below e^-60 (relative to
    # the largest) are set to exactly 0: they are numerically irrelevant, and left in they
    # produce subnormal floats downstream, which are very slow on CPUs.
    e = torch.where(x > -_CUT, torch.exp(x), torch.zeros_like(x))
    return e / e.sum(dim=dim, keepdim=True)


def split_sizes(width: int, pieces: int) -> list[int]:
    """``pieces`` near-equal contiguous sizes summing to ``width`` (larger ones first)."""
    pieces = max(1, min(int(pieces), int(width)))
    q, r = divmod(int(width), pieces)
    return [q + 1] * r + [q] * (pieces - r)


@dataclass(frozen=True)
class Segment:
    """One segment: [start, stop) of the flat S vector; ``layer`` = w index (or slot index)."""
    start: int
    stop: int
    layer: int


class SeededBasis:
    """N seeded S-space basis vectors and their segmentation.

    Attributes:
        layout: the generator's ``style_layout()``.
        B: (N, D) float32 basis matrix (rows = basis vectors b_n, flat S-space).
        segments: list of :class:`Segment`; ``C = len(segments)``.
        seg_of_dim: (D,) long, the segment index of every S-space dimension.
        n_basis, seed, psi, segments_per_layer, grouping: as given.
    """

    def __init__(self, G, n_basis: int = 64, seed: int = 0, psi: float = 0.7,
                 segments_per_layer: int | None = 64, grouping: str = "w_index",
                 truncation_cutoff: int | None = None, device=None):
        if grouping not in ("w_index", "slot"):
            raise ValueError(f"grouping must be 'w_index' or 'slot', got {grouping!r}")
        if segments_per_layer is not None and segments_per_layer < 1:
            raise ValueError("segments_per_layer must be >= 1 or None (C = 1)")
        self.layout = G.synthesis.style_layout()
        self.widths = [s.width for s in self.layout]
        self.D = sum(self.widths)
        self.n_basis = int(n_basis)
        self.seed = int(seed)
        self.psi = float(psi)
        self.segments_per_layer = segments_per_layer
        self.grouping = grouping
        self.truncation_cutoff = truncation_cutoff
        if n_basis < 1:
            raise ValueError("n_basis must be >= 1")
        dev = device if device is not None else next(G.parameters()).device
        gen = torch.Generator().manual_seed(self.seed)
        z = torch.randn([self.n_basis, G.z_dim], generator=gen).to(dev)
        c = torch.zeros([self.n_basis, G.c_dim], device=dev) if G.c_dim else None
        with torch.no_grad():
            ws = G.mapping(z, c, truncation_psi=self.psi, truncation_cutoff=truncation_cutoff)
            styles = G.synthesis.w_to_styles(ws)
        self.B = torch.cat(styles, dim=1).detach().contiguous()  # (N, D)
        self._finish()

    def _finish(self) -> None:
        self.segments = self._segment()
        seg_of_dim = torch.empty(self.D, dtype=torch.long)
        for i, s in enumerate(self.segments):
            seg_of_dim[s.start:s.stop] = i
        self.seg_of_dim = seg_of_dim.to(self.B.device)

    # -- segmentation -----------------------------------------------------------------------
    def _segment(self) -> list[Segment]:
        if self.segments_per_layer is None:
            return [Segment(0, self.D, -1)]
        groups: list[tuple[int, int, int]] = []  # (start, stop, layer id)
        off = 0
        for i, s in enumerate(self.layout):
            key = s.w_index if self.grouping == "w_index" else i
            if groups and groups[-1][2] == key and groups[-1][1] == off:
                groups[-1] = (groups[-1][0], off + s.width, key)
            else:
                if self.grouping == "w_index" and any(g[2] == key for g in groups):
                    raise ValueError(f"style slots of w index {key} are not contiguous in the layout")
                groups.append((off, off + s.width, key))
            off += s.width
        segs = []
        for start, stop, key in groups:
            pos = start
            for size in split_sizes(stop - start, self.segments_per_layer):
                segs.append(Segment(pos, pos + size, key))
                pos += size
        return segs

    @property
    def C(self) -> int:
        return len(self.segments)

    @property
    def num_layers(self) -> int:
        return len({s.layer for s in self.segments})

    def coarse(self) -> "SeededBasis":
        """The same basis vectors with C = 1 (one segment over the whole S vector)."""
        return self.with_segments(None)

    def with_segments(self, segments_per_layer: int | None, grouping: str | None = None) -> "SeededBasis":
        """The same basis vectors (shared tensor), segmented differently."""
        new = SeededBasis.__new__(SeededBasis)
        new.__dict__.update({k: v for k, v in self.__dict__.items()
                             if k not in ("segments", "seg_of_dim")})
        new.segments_per_layer = segments_per_layer
        new.grouping = grouping or self.grouping
        new._finish()
        return new

    # -- mixing -----------------------------------------------------------------------------
    def init_logits(self, K: int, noise: float = 0.0, generator: torch.Generator | None = None) -> torch.Tensor:
        """(K, C, N) logits: zeros (every segment at the basis centroid) plus optional noise."""
        x = torch.zeros([K, self.C, self.n_basis])
        if noise:
            x = x + noise * torch.randn(x.shape, generator=generator)
        return x.to(self.B.device)

    def weights(self, logits: torch.Tensor) -> torch.Tensor:
        """(K, C, N) logits -> (K, C, N) convex weights α."""
        self._check(logits)
        return stable_softmax(logits, dim=-1)

    def mix(self, logits: torch.Tensor) -> torch.Tensor:
        """(K, C, N) logits -> flat S vectors x_k, (K, D)."""
        a = self.weights(logits)  # (K, C, N)
        if self.C == 1:
            return a[:, 0, :] @ self.B
        a_d = a[:, self.seg_of_dim, :]  # (K, D, N)
        return torch.einsum("kdn,nd->kd", a_d, self.B)

    def split(self, flat: torch.Tensor) -> list[torch.Tensor]:
        """Flat (K, D) -> [(K, width) per style slot]."""
        return list(torch.split(flat, self.widths, dim=1))

    def styles_from_logits(self, logits: torch.Tensor) -> list[torch.Tensor]:
        """(K, C, N) logits -> list of (K, width) style tensors for ``synthesis(styles=...)``."""
        return self.split(self.mix(logits))

    def lift(self, logits: torch.Tensor, target: "SeededBasis") -> torch.Tensor:
        """Re-express logits of this (e.g. C = 1) segmentation in ``target``'s segmentation,
        giving the same x (each target segment takes the weights of the source segment holding
        its first dimension; exact when the source is C = 1 or coarser-aligned)."""
        self._check(logits)
        src = self.seg_of_dim[torch.tensor([s.start for s in target.segments], device=self.seg_of_dim.device)]
        return logits[:, src, :].clone()

    def _check(self, logits: torch.Tensor) -> None:
        if logits.ndim != 3 or logits.shape[1] != self.C or logits.shape[2] != self.n_basis:
            raise ValueError(f"logits must have shape (K, {self.C}, {self.n_basis}), got {tuple(logits.shape)}")

    def describe(self) -> dict:
        """What a dataset records about the basis."""
        return {"n_basis": self.n_basis, "seed": self.seed, "psi": self.psi, "C": self.C,
                "segments_per_layer": self.segments_per_layer, "grouping": self.grouping,
                "layers": self.num_layers, "s_dim": self.D, "truncation_cutoff": self.truncation_cutoff}
