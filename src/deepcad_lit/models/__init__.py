"""Plain ``nn.Module``s (no Lightning): the Transformer autoencoders (the paper's and the
release's) and their loss, the latent
GAN's generator and critic, the PointNet++ encoder."""

from .autoencoder import CADNetwork, CADTransformer, valid_rows
from .embedding import CommandEmbedding
from .latent_gan import LatentCritic, LatentGenerator
from .loss import CADLoss, LossMasks
from .networks import NETWORKS, build_network
from .pointnet2 import PointNet2Encoder
from .release import ReleaseCADTransformer

__all__ = ["CADNetwork", "CADTransformer", "ReleaseCADTransformer", "NETWORKS",
           "build_network", "valid_rows", "CommandEmbedding", "CADLoss", "LossMasks",
           "PointNet2Encoder",
           "LatentGenerator", "LatentCritic"]
