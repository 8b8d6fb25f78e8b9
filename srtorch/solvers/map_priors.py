"""MAP super-resolution with Tikhonov (Laplacian), Gaussian-MRF and Huber-MRF priors.

The MAP estimate minimises the weighted data term plus a prior (dissertation
eq. 1.5 and Table 2):

* **Tikhonov / Laplacian**: ``(λκ/2) ‖L x‖²``, ``L`` the 5-point Laplacian
  (Tikhonov & Arsenin 1977; eq. 1.5 with ``γ² = λκ``).
* **Gaussian MRF**: ``(λκ/2) Σ_c (d_c x)²`` over first-difference cliques in four
  directions (horizontal, vertical, both diagonals with weight ½).
* **Huber MRF** (Schultz & Stevenson 1996): ``(λκ/2) Σ_c ρ_T(d_c x)`` over the
  four second-difference cliques of Schultz & Stevenson, with the Huber function
  ``ρ_T(d) = d²`` for ``|d| <= T`` and ``2T|d| − T²`` otherwise: quadratic for
  small differences, linear (edge preserving) for large ones.

The quadratic priors are solved exactly by conjugate gradients on the normal
equations; the Huber prior by iteratively reweighted least squares (a
majorise–minimise scheme: each outer iteration replaces ``ρ_T`` by the quadratic
majoriser ``u d²`` with ``u = min(1, T/|d|)`` and runs ``inner_iter`` CG steps
from the current estimate, so the true cost never increases).

Convention:
    Differences are taken over the *valid* region only (no padding, no
    wrap-around), so ``L`` and its adjoint (a transposed convolution) are exact
    and the image border is not pulled towards zero. ``λ`` is relative (see
    :mod:`srtorch.solvers._loop`); ``T`` is on the ``[0, 1]`` intensity scale
    (a dissertation-style threshold ``T₂₅₅`` is ``T₂₅₅ / 255``).

References:
    A. N. Tikhonov and V. Y. Arsenin, *Solutions of Ill-Posed Problems*, 1977.
    R. R. Schultz and R. L. Stevenson, "Extraction of high-resolution frames from
    video sequences", IEEE Trans. Image Processing 5(6):996-1011, 1996.
    doi:10.1109/83.503915
    M. Gevrekci, PhD dissertation, LSU, 2009, eq. 1.5 and Table 2.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from srtorch.core.checks import ShapeError, check_choice
from srtorch.solvers._loop import Callback, Loop, SRResult, _bsum, grad_mode, kappa, prepare, reject_options
from srtorch.solvers.cg import QuadraticTerm, cg_solve, lagged_cg

__all__ = [
    "CliqueOperator",
    "MAPSR",
    "gmrf_cliques",
    "huber",
    "laplacian_clique",
    "schultz_stevenson_cliques",
    "sr_map",
]

PRIORS = ("tikhonov", "gmrf", "huber")


class CliqueOperator:
    """A stack of small difference kernels applied per channel over the valid region.

    ``apply``: ``(B, C, H, W) -> (B, C, K, H-k+1, W-k+1)``; ``adjoint`` is its
    exact transpose (a transposed convolution).

    Example:
        >>> op = CliqueOperator(laplacian_clique())
        >>> x, z = torch.randn(2, 3, 6, 7), torch.randn(2, 3, 1, 4, 5)
        >>> bool(torch.isclose((op.apply(x) * z).sum(), (x * op.adjoint(z)).sum(), atol=1e-4))
        True
    """

    def __init__(self, kernels: torch.Tensor) -> None:
        if kernels.dim() != 3 or kernels.shape[-1] != kernels.shape[-2]:
            raise ValueError(f"kernels must be (K, k, k), got {tuple(kernels.shape)}")
        self.kernels = kernels

    def _k(self, x: torch.Tensor) -> torch.Tensor:
        return self.kernels.to(dtype=x.dtype, device=x.device).unsqueeze(1)

    def apply(self, x: torch.Tensor) -> torch.Tensor:
        B, C, H, W = x.shape
        k = self.kernels.shape[-1]
        if H < k or W < k:
            raise ShapeError(f"the image ({H}x{W}) is smaller than the prior's {k}x{k} clique window")
        z = F.conv2d(x.reshape(B * C, 1, H, W), self._k(x))
        return z.view(B, C, *z.shape[1:])

    def adjoint(self, z: torch.Tensor) -> torch.Tensor:
        B, C, K, h, w = z.shape
        x = F.conv_transpose2d(z.reshape(B * C, K, h, w), self._k(z))
        return x.view(B, C, *x.shape[-2:])


def laplacian_clique() -> torch.Tensor:
    """The 5-point Laplacian as a ``(1, 3, 3)`` kernel stack."""
    return torch.tensor([[[0.0, 1.0, 0.0], [1.0, -4.0, 1.0], [0.0, 1.0, 0.0]]])


def gmrf_cliques() -> torch.Tensor:
    """First differences ``x_p − x_{p+s}`` for ``s`` = right, down, down-right, down-left.

    The diagonal ones are scaled by ``1/√2`` (weight ½ on their squares).
    """
    k = torch.zeros(4, 3, 3)
    k[:, 1, 1] = 1.0
    k[0, 1, 2] = -1.0
    k[1, 2, 1] = -1.0
    k[2, 2, 2] = -1.0
    k[3, 2, 0] = -1.0
    k[2:] *= 2.0**-0.5
    return k


def schultz_stevenson_cliques() -> torch.Tensor:
    """The four second-difference cliques of Schultz & Stevenson (1996).

    Horizontal ``x[m,n−1] − 2x[m,n] + x[m,n+1]``, vertical, and the two diagonals
    with a factor ½.
    """
    k = torch.zeros(4, 3, 3)
    k[:, 1, 1] = -2.0
    k[0, 1, 0] = k[0, 1, 2] = 1.0
    k[1, 0, 1] = k[1, 2, 1] = 1.0
    k[2, 0, 0] = k[2, 2, 2] = 1.0
    k[3, 0, 2] = k[3, 2, 0] = 1.0
    k[2:] *= 0.5
    return k


def huber(d: torch.Tensor, T: float) -> torch.Tensor:
    """Huber function of Schultz & Stevenson: ``d²`` if ``|d| <= T`` else ``2T|d| − T²``.

    Example:
        >>> huber(torch.tensor([0.5, 3.0]), 1.0)
        tensor([0.2500, 5.0000])
    """
    a = d.abs()
    return torch.where(a <= T, d * d, 2 * T * a - T * T)


def sr_map(
    op: Any,
    y: torch.Tensor,
    x0: torch.Tensor,
    *,
    prior: str = "huber",
    weights: torch.Tensor | None = None,
    max_iter: int | None = None,
    tol: float = 1e-4,
    lam: float | None = None,
    T: float = 0.005,
    inner_iter: int = 4,
    differentiable: bool = False,
    callback: Callback | None = None,
    **options: Any,
) -> SRResult:
    r"""MAP super-resolution with a Tikhonov-Laplacian, Gaussian-MRF or Huber-MRF prior.

    .. math::
        \min_x\ ½ \sum_i (y_i - H_i x)^T W_i (y_i - H_i x) + \frac{λκ}{2} R(x)

    with ``R = ‖L x‖²`` (``"tikhonov"``), ``Σ_c (d_c x)²`` (``"gmrf"``) or
    ``Σ_c ρ_T(d_c x)`` (``"huber"``); see the module docstring.

    Convention:
        ``op`` maps ``x`` ``(B, C, H, W)`` to ``(B, N, C, h, w)``; ``λ`` is
        relative to ``κ = Σ_i mean(W_i)/F²``; ``T`` on the ``[0, 1]`` scale.

    Args:
        op: burst forward operator ``H``.
        y: observations ``(B, N, C, h, w)``.
        x0: initial estimate ``(B, C, H, W)``.
        prior: ``"tikhonov"``, ``"gmrf"`` or ``"huber"``.
        weights: per-pixel certainty ``W_i`` broadcasting against ``y``.
        max_iter: CG iterations (quadratic priors, default 20) or IRLS outer
            iterations (Huber, default 6; each runs ``inner_iter`` CG steps).
        tol: relative-change stopping threshold (0 disables).
        lam: relative prior weight ``λ >= 0`` (defaults: tikhonov 0.003, gmrf 0.001,
            huber 0.003; tuned at x2 on a held-out non-Kodak image, ``benchmarks/sr_tune.py``).
        T: Huber threshold (Huber prior only; default 0.005, tuned with ``lam``).
        inner_iter: CG steps per IRLS iteration (Huber prior only).
        differentiable: keep the autograd graph (default: ``torch.no_grad``).
        callback: ``callback(k, x, info)``; return ``True`` to stop.

    Returns:
        :class:`~srtorch.solvers._loop.SRResult` (``history["cost"]`` is the MAP
        objective, for Huber the true non-quadratic one).

    Raises:
        ValueError: unknown prior, negative ``lam``/``T``; ShapeError for bad shapes.

    Example:
        >>> from srtorch.operators.base import LinearOperator
        >>> class Id(LinearOperator):  # one frame, no blur, F = 1
        ...     def A(self, x):
        ...         return x.unsqueeze(1)
        ...     def A_adjoint(self, y):
        ...         return y.sum(1)
        >>> y = torch.rand(1, 1, 1, 8, 8, generator=torch.Generator().manual_seed(0))
        >>> res = sr_map(Id(), y, torch.zeros(1, 1, 8, 8), prior="gmrf", lam=0.1, max_iter=50)
        >>> bool(res.x.std() < y.std())  # smoothed
        True
    """
    reject_options(f"map_{prior}", options)
    check_choice(prior, PRIORS, "prior")
    defaults = {"tikhonov": (0.003, 20), "gmrf": (0.001, 20), "huber": (0.003, 6)}
    lam = defaults[prior][0] if lam is None else float(lam)
    max_iter = defaults[prior][1] if max_iter is None else int(max_iter)
    if lam < 0:
        raise ValueError(f"lam must be >= 0, got {lam}")
    if T <= 0:
        raise ValueError(f"T must be > 0, got {T}")
    if inner_iter < 1:
        raise ValueError(f"inner_iter must be >= 1, got {inner_iter}")
    y, x0, w, F2 = prepare(op, y, x0, weights, max_iter=max_iter, tol=tol, differentiable=differentiable)
    name = f"map_{prior}"
    with grad_mode(differentiable):
        mu = lam * kappa(y, w, F2)
        if prior in ("tikhonov", "gmrf"):
            L = CliqueOperator(laplacian_clique() if prior == "tikhonov" else gmrf_cliques())
            loop = Loop(name, max_iter=max_iter, tol=tol, callback=callback)
            x, _ = cg_solve(op, y, x0, w, [QuadraticTerm(mu, L.apply, L.adjoint)], loop)
            return loop.result(x, final_cost=loop.info.pop("final_cost"))
        return _huber_irls(
            op, y, x0, w, mu, T, inner_iter, Loop(name, max_iter=max_iter, tol=tol, callback=callback)
        )


def _huber_irls(op, y, x0, w, mu, T, inner_iter, loop: Loop) -> SRResult:
    L = CliqueOperator(schultz_stevenson_cliques())

    def cost(x: torch.Tensor, Ax: torch.Tensor) -> torch.Tensor:
        r = y - Ax
        d = _bsum(r * r if w is None else w * r * r)
        return 0.5 * d + 0.5 * mu * _bsum(huber(L.apply(x), T))

    def term_at(x: torch.Tensor, state: dict[str, torch.Tensor]) -> QuadraticTerm:
        a = L.apply(x).abs()
        u = torch.where(a <= T, torch.ones_like(a), T / a.clamp_min(T))
        return QuadraticTerm(mu, L.apply, L.adjoint, u)

    return lagged_cg(op, y, x0, w, loop, cost, term_at, inner_iter)


class MAPSR(nn.Module):
    """Module shell of :func:`sr_map`: holds the options, ``forward(op, y, x0, weights=None)``."""

    def __init__(self, prior: str = "huber", **options: Any) -> None:
        super().__init__()
        check_choice(prior, PRIORS, "prior")
        self.prior = prior
        self.options = options

    def forward(self, op: Any, y: torch.Tensor, x0: torch.Tensor, weights: torch.Tensor | None = None):
        return sr_map(op, y, x0, prior=self.prior, weights=weights, **self.options)
