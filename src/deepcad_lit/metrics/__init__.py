"""Every metric of the project as a torchmetrics class (the math: :mod:`.functional`).

Autoencoding (format.md section 5): :class:`CommandAccuracy`, :class:`ParameterAccuracy`
(on (B, 60, 17) int vectors), :class:`ChamferDistance` (on (B, N, 3) clouds),
:class:`ChamferOverAll` (per-model distances over all models, an invalid one as +inf),
:class:`InvalidRatio`. Generation: :class:`Coverage`, :class:`MinimumMatchingDistance`,
:class:`JensenShannonDivergence`, and :class:`GenerationMetrics` (all three from one
pairwise Chamfer matrix); :class:`Novelty` and :class:`Uniqueness` (exact vectors). Every value is unscaled: fractions in [0, 1], distances in the
normalised space.
"""

from . import functional
from .accuracy import CommandAccuracy, ParameterAccuracy
from .chamfer import ChamferDistance, ChamferOverAll
from .generation import Coverage, GenerationMetrics, JensenShannonDivergence, MinimumMatchingDistance
from .invalid import InvalidRatio
from .novelty import Novelty, Uniqueness

__all__ = [
    "functional", "CommandAccuracy", "ParameterAccuracy", "ChamferDistance", "ChamferOverAll",
    "InvalidRatio",
    "Coverage", "MinimumMatchingDistance", "JensenShannonDivergence", "GenerationMetrics",
    "Novelty", "Uniqueness",
]
