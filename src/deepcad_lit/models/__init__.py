"""Plain ``nn.Module``s (no Lightning): the Transformer autoencoder and its loss, the latent
GAN's generator and critic, the PointNet++ encoder."""

from .autoencoder import CADTransformer, valid_rows
from .embedding import CommandEmbedding
from .latent_gan import LatentCritic, LatentGenerator
from .loss import CADLoss, LossMasks
from .pointnet2 import PointNet2Encoder

__all__ = ["CADTransformer", "valid_rows", "CommandEmbedding", "CADLoss", "LossMasks",
           "PointNet2Encoder",
           "LatentGenerator", "LatentCritic"]
