"""Conjugate gradients on the normal equations of the (weighted, regularised) least-squares SR problem.

Solves ``(Σ_i H_iᵀ W_i H_i + Σ_j μ_j L_jᵀ U_j L_j) x = Σ_i H_iᵀ W_i y_i`` by the
conjugate-gradient method of Hestenes & Stiefel (1952), started from ``x0``.
Without a prior this is the maximum-likelihood / least-squares estimate of
the dissertation's eq. 1.2 (chapter I reviews CG as an SR solver); the number of
iterations then acts as the regulariser (CG from the interpolated reference
converges first along the well-determined directions).

References:
    M. R. Hestenes and E. Stiefel, "Methods of conjugate gradients for solving
    linear systems", J. Res. Nat. Bur. Standards 49(6), 1952. doi:10.6028/jres.049.044
    M. Gevrekci, *Super resolution and dynamic range enhancement of image
    sequences*, PhD dissertation, LSU, 2009, eq. 1.2 and chapter I.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from srtorch.solvers._loop import (
    Callback,
    Loop,
    SolverModule,
    SRResult,
    _bsum,
    _bview,
    data_cost,
    grad_mode,
    kappa,
    prepare,
    reject_options,
)

__all__ = ["ConjugateGradientSR", "QuadraticTerm", "cg_solve", "sr_cg"]


@dataclass
class QuadraticTerm:
    """A prior term ``½ μ Σ u (L x)²`` of a quadratic problem.

    Attributes:
        mu: per-burst weight ``(B,)``.
        L: linear map ``x -> z``.
        Lt: its exact adjoint ``z -> x``.
        u: optional non-negative per-element weights of ``z`` (IRLS weights).
    """

    mu: torch.Tensor
    L: Callable[[torch.Tensor], torch.Tensor]
    Lt: Callable[[torch.Tensor], torch.Tensor]
    u: torch.Tensor | None = None

    def normal(self, x: torch.Tensor) -> torch.Tensor:
        z = self.L(x)
        if self.u is not None:
            z = self.u * z
        return _bview(self.mu, x) * self.Lt(z)

    def cost(self, x: torch.Tensor) -> torch.Tensor:
        z = self.L(x)
        z2 = z * z if self.u is None else self.u * z * z
        return 0.5 * self.mu * _bsum(z2)


def cg_solve(
    op: Any,
    y: torch.Tensor,
    x0: torch.Tensor,
    w: torch.Tensor | None,
    terms: list[QuadraticTerm],
    loop: Loop,
    state: dict[str, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run CG on ``(Hᵀ W H + Σ μ Lᵀ U L) x = Hᵀ W y`` for ``loop``'s iterations.

    Every iteration costs one ``A`` and one ``A_adjoint``; ``H x`` and
    ``Hᵀ W H x`` are carried along by recurrence, so the objective is recorded
    for free and a warm restart (IRLS) passes them in ``state`` (keys ``b``,
    ``Ax``, ``AtWAx``; updated in place) instead of recomputing them. Returns
    ``(x, H x)``. Scalars (step ``α``, ``β``) are per burst.
    """

    def wmul(t: torch.Tensor) -> torch.Tensor:
        return t if w is None else w * t

    def data_normal(p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        Ap = op.A(p)
        return op.A_adjoint(wmul(Ap)), Ap

    def prior_normal(p: torch.Tensor) -> torch.Tensor:
        out = torch.zeros_like(p)
        for t in terms:
            out = out + t.normal(p)
        return out

    def cost(x: torch.Tensor, Ax: torch.Tensor) -> torch.Tensor:
        c = data_cost(y - Ax, w)
        for t in terms:
            c = c + t.cost(x)
        return c

    x = x0
    st = {} if state is None else state
    if "b" not in st:
        st["b"] = op.A_adjoint(wmul(y))
    if "Ax" not in st or "AtWAx" not in st:
        st["AtWAx"], st["Ax"] = data_normal(x)
    b, Ax, AtWAx = st["b"], st["Ax"], st["AtWAx"]
    r = b - AtWAx - prior_normal(x)
    p = r
    rs = _bsum(r * r)
    b2 = _bsum(b * b).clamp_min(torch.finfo(b.dtype).tiny)
    loop.info["rel_residual"] = [float((rs / b2).detach().sqrt().max())]
    for _ in loop:
        AtWAp, Ap = data_normal(p)
        Np = AtWAp + prior_normal(p)
        pNp = _bsum(p * Np)
        ok = pNp > 0
        alpha = torch.where(ok, rs / torch.where(ok, pNp, torch.ones_like(pNp)), torch.zeros_like(rs))
        c = cost(x, Ax)
        x_new = x + _bview(alpha, x) * p
        Ax = Ax + _bview(alpha, Ax) * Ap
        AtWAx = AtWAx + _bview(alpha, AtWAx) * AtWAp
        r = r - _bview(alpha, r) * Np
        rs_new = _bsum(r * r)
        beta = torch.where(
            rs > 0, rs_new / torch.where(rs > 0, rs, torch.ones_like(rs)), torch.zeros_like(rs)
        )
        p = r + _bview(beta, p) * p
        rs = rs_new
        loop.info["rel_residual"].append(float((rs / b2).detach().sqrt().max()))
        stop = loop.step(x, x_new, cost=c, step=alpha)
        x = x_new
        if stop:
            break
    st["Ax"], st["AtWAx"] = Ax, AtWAx
    loop.info["final_cost"] = float(cost(x, Ax).detach().sum())
    return x, Ax


def sr_cg(
    op: Any,
    y: torch.Tensor,
    x0: torch.Tensor,
    *,
    weights: torch.Tensor | None = None,
    max_iter: int = 12,
    tol: float = 1e-4,
    lam: float = 0.0,
    differentiable: bool = False,
    callback: Callback | None = None,
    **options: Any,
) -> SRResult:
    r"""Least-squares SR by conjugate gradients on the normal equations.

    .. math::
        \min_x\ ½ \sum_i (y_i - H_i x)^T W_i (y_i - H_i x) + \frac{λκ}{2}\|x\|^2

    ``lam = 0`` (default) is the plain ML estimate (eq. 1.2) with early stopping;
    ``lam > 0`` adds the identity (ridge) Tikhonov term (relative weight, see
    :mod:`srtorch.solvers._loop`). Laplacian and MRF priors are in
    :mod:`srtorch.solvers.map_priors`.

    Convention:
        ``op`` maps ``x`` ``(B, C, H, W)`` to ``(B, N, C, h, w)``; ``weights``
        broadcast against ``y``; the scalars of CG are per burst.

    Args:
        op: burst forward operator ``H`` (a ``LinearOperator``).
        y: observations ``(B, N, C, h, w)``.
        x0: initial estimate ``(B, C, H, W)``.
        weights: per-pixel certainty ``W_i`` broadcasting against ``y``, or ``None``.
        max_iter: CG iterations.
        tol: relative-change stopping threshold (0 disables).
        lam: relative ridge weight ``λ >= 0``.
        differentiable: keep the autograd graph (for learning); default is the
            ``torch.no_grad`` fast path.
        callback: ``callback(k, x, info)``; return ``True`` to stop.

    Returns:
        :class:`~srtorch.solvers._loop.SRResult`; ``info["rel_residual"]`` holds
        ``‖b − N x‖ / ‖b‖`` per iteration.

    Raises:
        ShapeError, ValueError, TypeError: bad shapes, NaNs, unknown options.

    Example:
        >>> from srtorch.operators.base import LinearOperator
        >>> class Half(LinearOperator):  # a toy "burst" operator: 2 frames, each 0.5 x
        ...     def A(self, x):
        ...         return torch.stack([0.5 * x, 0.5 * x], 1)
        ...     def A_adjoint(self, y):
        ...         return 0.5 * y.sum(1)
        >>> y = torch.ones(1, 2, 1, 3, 3)
        >>> res = sr_cg(Half(), y, torch.zeros(1, 1, 3, 3), max_iter=3)
        >>> round(float(res.x.mean()), 4)
        2.0
    """
    reject_options("cg", options)
    if lam < 0:
        raise ValueError(f"lam must be >= 0, got {lam}")
    y, x0, w, F2 = prepare(op, y, x0, weights, max_iter=max_iter, tol=tol, differentiable=differentiable)
    loop = Loop("cg", max_iter=max_iter, tol=tol, callback=callback)
    with grad_mode(differentiable):
        terms = []
        if lam > 0:
            mu = lam * kappa(y, w, F2)
            terms.append(QuadraticTerm(mu, lambda x: x, lambda z: z))
        x, _ = cg_solve(op, y, x0, w, terms, loop)
    return loop.result(x, final_cost=loop.info.pop("final_cost"))


class ConjugateGradientSR(SolverModule):
    """Module shell of :func:`sr_cg`: holds the options, ``forward(op, y, x0, weights=None)``."""

    solver = staticmethod(sr_cg)
