"""Neural completion stage: a StyleGAN2 generator with S-space inputs and its loaders.

Requires torch (the ``torch`` extra).
"""

from .checkpoints import (OFFICIAL_LICENCE, CheckpointError, generator_fingerprint,
                          generator_provenance, load_generator, load_official_pickle,
                          open_generator, save_generator)
from .networks import (FullyConnectedLayer, Generator, MappingNetwork, NoiseSlot, StyleSlot,
                       SynthesisBlock, SynthesisLayer, SynthesisNetwork, ToRGBLayer)

__all__ = ["CheckpointError", "FullyConnectedLayer", "Generator", "MappingNetwork", "NoiseSlot",
           "OFFICIAL_LICENCE", "StyleSlot", "SynthesisBlock", "SynthesisLayer", "SynthesisNetwork",
           "ToRGBLayer", "generator_fingerprint", "generator_provenance", "load_generator",
           "load_official_pickle", "open_generator", "save_generator"]
