"""Learned updates (docs/design.md §4): estimation from a recorded calibration grid instead of a model.

- :class:`TableLikelihood`: a table over the calibration grid read at ``phi + c`` (nearest point or
  periodic multilinear interpolation); the NN posterior and the frequency baseline are this proxy.
- :class:`NNPosterior`: the paper's Bayesian NN (torch training from the count table, NumPy inference).
- :func:`frequency_likelihood`: the paper's "approx" baseline, raw or with additive smoothing.
- :class:`SurrogateLikelihood`: a smooth network ``P(d | theta)`` with Fisher information.
- :mod:`.builders`: the env variants ``update="learned" | "frequency" | "surrogate" | "device"``.

Torch is imported only when something is trained.
"""

from .frequency import frequency_likelihood, frequency_table
from .nn_posterior import NNPosterior, eigen_prior, exact_posterior
from .surrogate import SurrogateLikelihood, total_variation
from .table import INTERPOLATIONS, TableLikelihood, grid_points_in_box

__all__ = [
           "INTERPOLATIONS",
           "NNPosterior",
           "SurrogateLikelihood",
           "TableLikelihood",
           "eigen_prior",
           "exact_posterior",
           "frequency_likelihood",
           "frequency_table",
           "grid_points_in_box",
           "total_variation",
]
