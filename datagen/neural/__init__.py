"""Neural completion stage: a StyleGAN2 generator with S-space inputs and its loaders."""

from .networks import (FullyConnectedLayer, Generator, MappingNetwork, NoiseSlot, StyleSlot,
                       SynthesisBlock, SynthesisLayer, SynthesisNetwork, ToRGBLayer)

__all__ = ["FullyConnectedLayer", "Generator", "MappingNetwork", "NoiseSlot", "StyleSlot",
           "SynthesisBlock", "SynthesisLayer", "SynthesisNetwork", "ToRGBLayer"]
