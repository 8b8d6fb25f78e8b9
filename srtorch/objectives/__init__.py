"""The objectives layer between operators and solvers: priors, penalties, problems.

A **prior** is a linear prior operator with an exact adjoint
(:mod:`srtorch.operators.priors`: gradient, GMRF pair differences, cliques, Jacobian,
non-local differences, the opponent colour transform) plus a **penalty**
(:mod:`srtorch.objectives.penalties`: quadratic, Huber, L1, group L2 / TV) with its value,
gradient, proximal map and IRLS reweighting; a **problem** (:class:`Problem`) holds the
burst operator, the observations, the data weights (or a robust L1 data term) and the
weighted priors. The solvers (:mod:`srtorch.solvers`) take problems; each paper module
there is a named configuration: its paper's penalty, operator and step rule.
:class:`NonlocalPrior` is the lagged patch-similarity prior of Peyré et al. 2008;
:func:`noise_sigma_Immerkaer1996` (the noise level that scales data and prior weights) and
:func:`weighted_norm_sq` (``‖Hᵀ W H‖`` by power iteration, for step sizes) are the
problem-level quantities the solvers share.

Layer order: ``core → io → features → registration → photometric → operators →
objectives → solvers → pipelines → cli`` (``tests/test_layers.py``).

Example:
    >>> from srtorch.operators.priors import Gradient
    >>> x = torch.zeros(1, 3, 5, 5); x[..., 2:] = 1.0
    >>> tv = Prior(Gradient(), GroupL2(eps=1e-9), torch.ones(1))
    >>> round(float(tv.cost(x)), 3)  # one coupled edge of height 1 over 4 rows, 3 channels
    6.928
"""

import torch  # noqa: F401  (doctest namespace)

from srtorch.objectives.noise import noise_sigma_Immerkaer1996
from srtorch.objectives.nonlocal_prior import NonlocalPrior, nonlocal_weights
from srtorch.objectives.penalties import L1, Charbonnier, GroupL2, Huber, Penalty, Quadratic, huber
from srtorch.objectives.problem import Prior, Problem, QuadraticTerm, data_cost, kappa, weighted_norm_sq

__all__ = [
    "L1",
    "Charbonnier",
    "GroupL2",
    "Huber",
    "NonlocalPrior",
    "Penalty",
    "Prior",
    "Problem",
    "Quadratic",
    "QuadraticTerm",
    "data_cost",
    "huber",
    "kappa",
    "noise_sigma_Immerkaer1996",
    "nonlocal_weights",
    "weighted_norm_sq",
]
