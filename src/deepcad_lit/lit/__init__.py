"""LightningModules: the training loops of the networks of ``deepcad_lit.models``."""

from .autoencoder import CADAutoencoder
from .pc2cad import PointCloudEncoderModule
from .latent_gan import LatentGANModule

__all__ = ["CADAutoencoder", "LatentGANModule", "PointCloudEncoderModule"]
