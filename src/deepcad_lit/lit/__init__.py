"""LightningModules: the training loops of the networks of ``deepcad_lit.models``."""

from .autoencoder import CADAutoencoder

__all__ = ["CADAutoencoder"]
