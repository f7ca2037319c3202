"""The completion stage: seeded-basis projection into the generator's S-space, then composite.

    groups(specs) -> [[spec, ...], ...]    samples projected together
    process(samples)                       adds projection/composite layers and a neural record

Built from the `projection` and `sequence` sections. It owns the generator, the basis cache,
the VGG16 features and face parser (each loaded once per worker) and torch's thread count.

Never worse than the render: what the composite keeps is `projection.keep` ("auto": the kept
skin with a photoreal generator, every rendered pixel with a prior such as the bundled one).
Keeping every rendered pixel leaves nothing to complete with today's renderer (it draws the
environment behind the head), so the stage records why and costs nothing: no generator is
loaded, no layer written. Skipped entirely when projection.enabled is false, and per group when
nothing is left to inpaint in the crop (see neural/project.py).

Exact where kept: the linear `composite` layer is the linear render bit for bit where the
composite alpha is 1 (HDR kept); elsewhere it is the display-space blend (as the paper blends)
decoded with the sample's own exposure. `composite_segmentation` labels every pixel the
generator painted any part of as INPAINTED_LABEL, so no label claims a painted pixel.
"""

from __future__ import annotations

import time

import numpy as np

from ..io import exr as exr_io
from ..assets import BUNDLED_PRIOR
from ..hashing import sha256_file
from ..records import quarantine_nonfinite
from ..registry import INPAINTED_LABEL, LayerSpec
from ..sampling import STAGE_PROJECTION, STAGE_PROJECTION_NOISE, stage_seed



class CompletionStage:
    name = "completion"
    layers = tuple(LayerSpec(n) for n in ("projection", "composite", "neural_alpha", "neural_valid",
                                          "composite_segmentation"))

    def __init__(self, manifest):
        self.m = manifest
        self.pr = manifest.projection
        self.enabled = bool(self.pr.enabled)
        self._generator = None
        self._face_parser = None
        self._vgg = None
        self.generator_record = None
        self.face_parser_record = None
        self.vgg_record = None
        self._encoder = None
        self.encoder_record = None
        self._bases: dict[int, object] = {}
        self.basis_builds = 0

    @property
    def generator(self):
        if self._generator is None:
            import torch

            from ..neural.checkpoints import generator_provenance, open_generator

            # One torch thread: Dr.Jit's render threads stay hot between samples, and two torch
            # threads competing with them made the projection slower, not faster (measured on 2
            # cores: 4.3-5.9 s against 7.1-8.8 s per sample at 30 iterations).
            torch.set_num_threads(1)
            self._generator = open_generator(self.pr.generator or BUNDLED_PRIOR)
            self._generator.eval()
            self.generator_record = generator_provenance(self._generator)
        return self._generator

    @property
    def face_parser(self):
        """Ψ for λ_seg (projection.face_parser), loaded once; None when not configured."""
        if not self.pr.face_parser:
            return None
        if self._face_parser is None:
            from ..neural.parsing import load_face_parser, parser_provenance

            self._face_parser = load_face_parser(self.pr.face_parser)
            self.face_parser_record = parser_provenance(self._face_parser)
        return self._face_parser

    @property
    def vgg(self):
        """VGG16 features for the perceptual energy (projection.vgg16), loaded once; None: fallback."""
        if not self.pr.vgg16:
            return None
        if self._vgg is None:
            from ..neural.vgg import load_vgg16

            self._vgg = load_vgg16(self.pr.vgg16)
            self.vgg_record = {"path": str(self.pr.vgg16), "sha256": sha256_file(self.pr.vgg16)}
        return self._vgg

    @property
    def encoder(self):
        """The generator's logit encoder (projection.initialiser = "encoder"), loaded once; None otherwise."""
        if self.pr.initialiser != "encoder":
            return None
        if self._encoder is None:
            from ..neural.encoder import load_encoder_for

            self.generator  # noqa: B018  (loads the provenance: the fingerprint the encoder must match)
            self._encoder = load_encoder_for(self.pr, self.generator_record["fingerprint"])
            self.encoder_record = self._encoder.info
        return self._encoder

    def generator_kind(self) -> str:
        """'photoreal' or 'prior' (projection.generator_kind; 'auto' reads the weights' provenance:
        what `datagen prior train` made, the bundled prior included, is a prior)."""
        if self.pr.generator_kind != "auto":
            return self.pr.generator_kind
        if not self.pr.generator:
            return "prior"
        self.generator  # noqa: B018  (loads the provenance)
        return "prior" if self.generator_record.get("source") == "datagen prior train" else "photoreal"

    def keep_mode(self) -> str:
        if self.pr.keep != "auto":
            return self.pr.keep
        return "skin" if self.generator_kind() == "photoreal" else "rendered"

    def basis(self, seed: int):
        from ..neural.basis import SeededBasis

        G = self.generator
        if seed not in self._bases:  # built once per seed; the cache holds one per variant
            while len(self._bases) >= self.pr.variants:
                self._bases.pop(next(iter(self._bases)))
            self._bases[seed] = SeededBasis(G, self.pr.basis_size, seed=seed, psi=self.pr.psi,
                                            segments_per_layer=self.pr.segments_per_layer,
                                            grouping={"style_vector": "slot", "w_index": "w_index"}[self.pr.grouping])
            self.basis_builds += 1
        return self._bases[seed]

    def projection_key(self, spec) -> int:
        """What a basis seed is drawn for: the identity (identity_consistent), else the sequence
        (all its frames share one basis), else the sample."""
        if self.pr.identity_consistent:
            return spec.identity_index
        return spec.sequence["index"] if spec.sequence is not None else spec.index

    def groups(self, specs: list) -> list[list]:
        """Samples projected together: a sequence's frames (sequence.joint), or the samples of one
        identity inside a shard (identity_consistent: they share λ_mean's x̄ and P̄), else one by one."""
        m, groups = self.m, []
        if m.sequence.frames > 1:
            key = (lambda s: s.sequence["index"]) if m.sequence.joint else (lambda s: s.index)
        elif self.pr.identity_consistent:
            key = lambda s: s.identity_index  # noqa: E731
        else:
            key = lambda s: s.index  # noqa: E731
        for spec in specs:
            if groups and key(groups[-1][-1]) == key(spec):
                groups[-1].append(spec)
            else:
                groups.append([spec])
        return groups

    def process(self, samples: list) -> None:
        """Complete one projection group of rendered samples (quarantined ones are no target)."""
        good = [s for s in samples if s.status == "ok"]
        if not (self.enabled and good):
            return
        keep = self.keep_mode()
        if keep == "rendered":  # never worse than the render: nothing it draws is painted over
            for s in good:
                s.timings["projection"] = 0.0
                s.neural = {"skipped": True, "keep": "rendered", "generator_kind": self.generator_kind(),
                            "reason": "projection.keep = rendered: the renderer draws every pixel (the "
                                      "environment behind the head), so nothing is left to complete"}
            return
        self.complete(good)

    def complete(self, samples: list) -> None:
        """Every variant solves the group jointly with its own basis and noise seed; one exposure
        (metered on the group's first frame) for all, so the frames share one display transform."""
        from ..colour import srgb_decode
        from ..composite import QualityThresholds
        from ..display import meter_exposure
        from ..neural.project import ProjectionOptions, complete_sequence

        pr, sq = self.pr, self.m.sequence
        t0 = time.perf_counter()
        first = samples[0]
        key = self.projection_key(first.spec)
        sequence = sq.frames > 1 and sq.joint
        # A sequence's frames share one display transform (metered on its first frame); samples
        # grouped only by identity are separate images and each gets its own.
        exposures = ([meter_exposure(first.passes["beauty"], first.passes["skin_mask"])] * len(samples) if sequence
                     else [meter_exposure(s.passes["beauty"], s.passes["skin_mask"]) for s in samples])
        # The view changes between frames (camera or head motion, or another sample of the
        # identity): noise maps would stick to the image, and P̄ is not one image -> off.
        motion = len(samples) > 1 and (not sequence or bool({"camera", "head_pose"} & set(sq.vary))
                                       or sq.capture != "keyframes" or sq.performance)  # datagen.capture moves
        options = ProjectionOptions.from_section(pr, vgg=self.vgg, encoder=self.encoder)
        records = [[] for _ in samples]
        for v in range(pr.variants):
            seed = stage_seed(self.m.job.seed, STAGE_PROJECTION, key, *((v,) if v else ()))
            noise_seed = stage_seed(self.m.job.seed, STAGE_PROJECTION_NOISE, key, *((v,) if v else ()))
            basis = self.basis(seed)
            if v == 0:
                segments = basis.C
            out = complete_sequence(
                self.generator, basis, [s.passes["beauty"] for s in samples],
                [s.passes["skin_mask"] for s in samples], [s.landmarks_2d for s in samples], options,
                exposure=exposures, seg_net=self.face_parser, noise_seed=noise_seed,
                ordered=sequence, camera_motion=motion,
                background_targets=pr.background_targets,
                background_masks=[s.passes["segmentation"] == 0 if "segmentation" in s.passes else None
                                  for s in samples] if pr.background_targets else None,
                thresholds=QualityThresholds(max_skin_fit=pr.max_skin_fit, max_seam=pr.max_seam))
            res = out["result"]
            for k, s in enumerate(samples):
                e, kept = exposures[k], out["alpha"][k] >= 1.0
                s.passes[exr_io.variant_layer("projection", v)] = (srgb_decode(out["projection"][k]) / e).astype(np.float32)
                blend = (srgb_decode(out["composite"][k]) / e).astype(np.float32)
                s.passes[exr_io.variant_layer("composite", v)] = np.where(kept[..., None], s.passes["beauty"], blend)
                if v == 0:
                    s.passes["neural_alpha"] = out["alpha"][k].astype(np.float32)
                    s.passes["neural_valid"] = out["neural_valid"][k].astype(np.float32)
                    if "segmentation" in s.passes:
                        s.passes["composite_segmentation"] = np.where(
                            kept, s.passes["segmentation"], INPAINTED_LABEL).astype(s.passes["segmentation"].dtype)
                quality = {q: (float(x) if isinstance(x, (float, np.floating)) else x)
                           for q, x in out["quality"][k].items()}
                records[k].append({"variant": v, "basis_seed": seed, "noise_seed": None if motion else noise_seed,
                                   "quality": quality, "skipped": bool(res.skipped),
                                   "background_fraction": out["background_fraction"][k]})
        dt = (time.perf_counter() - t0) / len(samples)
        group = {"samples": [s.spec.index for s in samples], "joint": len(samples) > 1, "ordered": sequence,
                 "lambdas": options.lambdas.as_dict(), "energy": res.energy or options.energy,
                 "segments": segments, "grouping": pr.grouping,
                 "camera_motion": motion, "iterations_run": res.iterations_run, "anchor": res.anchor_reason,
                 "initialiser": pr.initialiser, "encoder": self.encoder_record,
                 "noise": res.noise_mode}
        for s, recs in zip(samples, records):
            s.timings["projection"] = dt
            s.neural = {"exposure": exposures[samples.index(s)], "keep": "skin",
                        "generator_kind": self.generator_kind(), "generator": self.generator_record,
                        "group": group, "face_parser": self.face_parser_record, "vgg16": self.vgg_record,
                        "variants": recs, **{k: recs[0][k] for k in ("basis_seed", "quality", "skipped")}}
            failed = [r for r in recs if not r["quality"]["ok"]]
            if failed and s.status == "ok":
                s.status = "rejected"
                s.reason = "neural completion: " + "; ".join(
                    f"variant {r['variant']}: {r['quality']['reason']}" for r in failed)
            quarantine_nonfinite(s)
