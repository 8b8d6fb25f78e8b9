"""Problems: a burst operator, its data weights and a list of weighted priors.

.. math::
    J(x) = ½ \\sum_i (y_i - H_i x)^T W_i (y_i - H_i x) + \\sum_j φ_j(L_j x; μ_j)

(:class:`Problem`, data term of eq. 3.8; ``"l1"`` makes it ``Σ_i ‖W_i (H_i x − y_i)‖₁``,
Farsiu et al. 2004). A :class:`Prior` is a prior operator ``L``
(:mod:`srtorch.operators.priors`) with a penalty ``φ`` (:mod:`srtorch.objectives.penalties`)
and its per-burst weight ``μ = λκ``. A :class:`QuadraticTerm` is the quadratic form
``½ μ Σ u (L x)²`` the CG solvers work with: a quadratic prior, or the IRLS majoriser of a
non-quadratic one frozen at the current estimate (:meth:`Prior.majoriser`).

Convention:
    ``op`` maps ``x`` ``(B, C, H, W)`` to ``(B, N, C, h, w)``; weights broadcast against
    ``y``; ``μ`` is absolute here (the solvers multiply a relative ``λ`` by
    ``κ = Σ_i mean(W_i)/F²``, :func:`kappa`).

Example:
    >>> from srtorch.operators.priors import PairDifferences
    >>> from srtorch.objectives.penalties import Quadratic
    >>> from srtorch.operators.base import LinearOperator
    >>> class Id(LinearOperator):
    ...     def A(self, x):
    ...         return x.unsqueeze(1)
    ...     def A_adjoint(self, y):
    ...         return y.sum(1)
    >>> y = torch.zeros(1, 1, 1, 4, 4)
    >>> pb = Problem(Id(), y, priors=[Prior(PairDifferences(), Quadratic(), torch.ones(1))])
    >>> x = torch.ones(1, 1, 4, 4)
    >>> pb.cost(x).tolist()  # data only: the constant image has no differences
    [8.0]
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import torch

from srtorch.objectives._batch import bsum, bview
from srtorch.objectives.penalties import Penalty, Quadratic

__all__ = ["Prior", "Problem", "QuadraticTerm", "data_cost", "kappa", "weighted_norm_sq"]


def data_cost(r: torch.Tensor, w: torch.Tensor | None) -> torch.Tensor:
    """``½ Σ w r²`` per burst, ``(B,)``."""
    return 0.5 * bsum(r * r if w is None else w * r * r)


def kappa(y: torch.Tensor, w: torch.Tensor | None, scale_sq: float) -> torch.Tensor:
    """``κ = Σ_i mean(W_i) / F²`` per burst ``(B,)``: the DC gain of ``Σ_i H_iᵀ W_i H_i``."""
    N = y.shape[1]
    if w is None:
        k = torch.full((y.shape[0],), float(N), dtype=y.dtype, device=y.device)
    else:
        k = torch.broadcast_to(w, y.shape).flatten(2).mean(2).sum(1)
    return k / scale_sq


def weighted_norm_sq(
    op: Any,
    x_like: torch.Tensor,
    w: torch.Tensor | None,
    *,
    iters: int = 8,
    generator=None,
    differentiable: bool = False,
) -> torch.Tensor:
    """Largest eigenvalue of ``Hᵀ W H`` per burst ``(B,)`` by power iteration (a slight underestimate).

    The start vector is seeded (deterministic). With ``differentiable=True`` the
    iteration is recorded by autograd, so a step size ``1/λ`` is differentiated
    exactly (e.g. with respect to PSF parameters of ``op``).
    """
    g = generator if generator is not None else torch.Generator().manual_seed(0)
    v = torch.randn(x_like.shape, generator=g, dtype=x_like.dtype).to(x_like.device)
    lam = torch.zeros(x_like.shape[0], dtype=x_like.dtype, device=x_like.device)
    with contextlib.nullcontext() if differentiable else torch.no_grad():
        for _ in range(iters):
            v = v / v.flatten(1).norm(dim=1).clamp_min(1e-30).view(-1, 1, 1, 1)
            Av = op.A(v)
            wv = op.A_adjoint(Av if w is None else w * Av)
            lam = (v * wv).flatten(1).sum(1)
            v = wv
    return lam


def _apply(L: Any) -> Callable[[torch.Tensor], torch.Tensor]:
    return L.A if hasattr(L, "A") else L


class QuadraticTerm:
    """A quadratic term ``½ μ Σ u (L x)²``.

    Args:
        mu: per-burst weight ``(B,)`` (or one number for all bursts).
        L: a prior operator (``A`` / ``A_adjoint``; its ``A_adjoint_A`` and ``sq_norm`` fast
            paths are used when ``u`` is ``None``, ``A_adjoint_U_A(x, u)`` when it has one and ``u``
            is given) or a function ``x -> z``.
        Lt: the exact adjoint ``z -> x`` (omit when ``L`` is an operator).
        u: optional non-negative per-element weights of ``z`` (IRLS weights).
    """

    def __init__(self, mu: torch.Tensor, L: Any, Lt: Callable | None = None, u: torch.Tensor | None = None):
        self.mu = mu
        self.operator = L if hasattr(L, "A") else None
        self.L = _apply(L)
        self.Lt = Lt if Lt is not None else L.A_adjoint
        self.u = u

    def normal(self, x: torch.Tensor) -> torch.Tensor:
        """``μ Lᵀ U L x``."""
        mu = bview(self.mu, x) if isinstance(self.mu, torch.Tensor) else float(self.mu)
        if self.u is None and self.operator is not None:
            return mu * self.operator.A_adjoint_A(x)
        if self.u is not None and hasattr(self.operator, "A_adjoint_U_A"):  # no stack of L x
            return mu * self.operator.A_adjoint_U_A(x, self.u)
        z = self.L(x)
        if self.u is not None:
            z = self.u * z
        return mu * self.Lt(z)

    def cost(self, x: torch.Tensor) -> torch.Tensor:
        """``½ μ Σ u (L x)²`` per burst ``(B,)``."""
        if self.u is None and hasattr(self.operator, "sq_norm"):
            return 0.5 * self.mu * self.operator.sq_norm(x)
        z = self.L(x)
        z2 = z * z if self.u is None else self.u * z * z
        return 0.5 * self.mu * bsum(z2)


@dataclass
class Prior:
    """A weighted prior ``φ(L x; μ)``: a prior operator, a penalty and the per-burst weight ``μ`` ``(B,)``."""

    operator: Any
    penalty: Penalty = field(default_factory=Quadratic)
    mu: torch.Tensor | float = 1.0

    def cost(self, x: torch.Tensor) -> torch.Tensor:
        """The prior's value per burst ``(B,)``."""
        if isinstance(self.penalty, Quadratic):
            return self.quadratic().cost(x)
        return self.penalty.cost(_apply(self.operator)(x), self._mu(x))

    def gradient(self, x: torch.Tensor) -> torch.Tensor:
        """``μ Lᵀ φ'(L x)`` (a subgradient for L1)."""
        g = self.operator.A_adjoint(self.penalty.grad(_apply(self.operator)(x)))
        return bview(self._mu(x), x) * g

    def quadratic(self) -> QuadraticTerm:
        """The term itself (quadratic penalties only)."""
        if not self.penalty.quadratic:
            raise TypeError(f"{type(self.penalty).__name__} is not quadratic: use majoriser(x)")
        return QuadraticTerm(self.mu, self.operator)

    def majoriser(self, x: torch.Tensor) -> QuadraticTerm:
        """The IRLS quadratic ``½ μ Σ u (L ·)²`` frozen at ``x`` (the term itself when quadratic)."""
        if self.penalty.quadratic:
            return self.quadratic()
        u = self.penalty.irls_weights(_apply(self.operator)(x))
        return QuadraticTerm(self.mu, self.operator, u=u)

    def _mu(self, x: torch.Tensor) -> torch.Tensor:
        if isinstance(self.mu, torch.Tensor):
            return self.mu
        return torch.full((x.shape[0],), float(self.mu), dtype=x.dtype, device=x.device)


@dataclass
class Problem:
    """``J(x) = data(y − H x; W) + Σ_j prior_j(x)``.

    Attributes:
        op: burst forward operator ``H`` (``A``, ``A_adjoint``).
        y: observations ``(B, N, C, h, w)``.
        weights: per-pixel certainty ``W`` broadcasting against ``y``, or ``None``.
        priors: the weighted priors.
        data: ``"l2"`` (½ weighted squares, eq. 3.8) or ``"l1"`` (weighted absolute residuals).
    """

    op: Any
    y: torch.Tensor
    weights: torch.Tensor | None = None
    priors: list[Prior] = field(default_factory=list)
    data: str = "l2"

    def __post_init__(self) -> None:
        if self.data not in ("l2", "l1"):
            raise ValueError(f"data must be 'l2' or 'l1', got {self.data!r}")

    def wmul(self, t: torch.Tensor) -> torch.Tensor:
        """``W t``."""
        return t if self.weights is None else self.weights * t

    def data_cost(self, Ax: torch.Tensor) -> torch.Tensor:
        """The data term at the prediction ``H x`` per burst ``(B,)``."""
        r = self.y - Ax
        if self.data == "l1":
            return bsum(r.abs() if self.weights is None else self.weights * r.abs())
        return data_cost(r, self.weights)

    def cost(self, x: torch.Tensor, Ax: torch.Tensor | None = None) -> torch.Tensor:
        """``J(x)`` per burst ``(B,)`` (``Ax``: ``H x`` when the caller has it)."""
        c = self.data_cost(self.op.A(x) if Ax is None else Ax)
        for p in self.priors:
            c = c + p.cost(x)
        return c

    def quadratic_terms(self) -> list[QuadraticTerm]:
        """The priors as quadratic terms (all must be quadratic)."""
        return [p.quadratic() for p in self.priors]

    def majorisers(self, x: torch.Tensor) -> list[QuadraticTerm]:
        """Every prior's IRLS quadratic frozen at ``x``."""
        return [p.majoriser(x) for p in self.priors]
