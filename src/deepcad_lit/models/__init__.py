"""Plain ``nn.Module``s (no Lightning): the Transformer autoencoder and its loss."""

from .autoencoder import CADTransformer, valid_rows
from .embedding import CommandEmbedding
from .loss import CADLoss, LossMasks

__all__ = ["CADTransformer", "valid_rows", "CommandEmbedding", "CADLoss", "LossMasks"]
