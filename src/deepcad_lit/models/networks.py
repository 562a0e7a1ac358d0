"""The autoencoder networks by architecture name: a checkpoint's ``net_config`` rebuilds its
network through :func:`build_network` (``arch``: ``paper``, this project's reading of the
paper, :class:`~.autoencoder.CADTransformer`; ``release``, the DeepCAD release's network,
:class:`~.release.ReleaseCADTransformer`). A config without ``arch`` is ``paper`` (every
checkpoint written before the release's architecture existed)."""

from __future__ import annotations

from collections.abc import Mapping

from .autoencoder import CADNetwork, CADTransformer
from .release import ReleaseCADTransformer

NETWORKS: dict[str, type[CADNetwork]] = {"paper": CADTransformer,
                                         "release": ReleaseCADTransformer}


def build_network(config: Mapping) -> CADNetwork:
    """The network of a ``net_config`` (the ``config`` of a network)."""
    config = dict(config)
    arch = config.pop("arch", "paper")
    if arch not in NETWORKS:
        raise ValueError(f"unknown autoencoder architecture {arch!r} (one of: "
                         f"{', '.join(NETWORKS)})")
    return NETWORKS[arch](**config)


__all__ = ["NETWORKS", "build_network"]
