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

__all__ = ["ConjugateGradientSR", "DifferenceTerm", "QuadraticTerm", "cg_solve", "lagged_cg", "sr_cg"]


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


#: the four first-difference directions of the ``"gmrf"`` prior of :func:`sr_cg`: (dy, dx, weight)
_GMRF_STEPS = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, 0.5), (1, -1, 0.5))


def _shifted(x: torch.Tensor, dy: int, dx: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Views ``(x[p], x[p + (dy, dx)])`` over every pixel pair inside the image (``dy >= 0``)."""
    H, W = x.shape[-2:]
    a = x[..., : H - dy, max(0, -dx) : W - max(0, dx)]
    b = x[..., dy:, max(0, dx) : W - max(0, -dx) if dx < 0 else W]
    return a, b


class DifferenceTerm(QuadraticTerm):
    """``½ μ Σ_s w_s Σ_p (x_{p+s} − x_p)²`` over the pixel pairs inside the image (no padding).

    The Gaussian-MRF prior of first differences in four directions (right, down and the
    two diagonals with weight ½), applied by slicing: ``Lᵀ L x`` costs a few elementwise
    passes instead of two convolutions. Its DFT symbol (for the preconditioner) is that of
    :func:`srtorch.solvers.map_priors.gmrf_cliques`.

    Example:
        >>> t = DifferenceTerm(torch.ones(1))
        >>> x = torch.rand(1, 2, 5, 6, dtype=torch.float64)
        >>> float(t.cost(x)) > 0, bool(t.normal(torch.ones_like(x)).abs().max() < 1e-12)
        (True, True)
    """

    def __init__(self, mu: torch.Tensor) -> None:
        super().__init__(mu, self._not_used, self._not_used)

    @staticmethod
    def _not_used(x: torch.Tensor) -> torch.Tensor:  # pragma: no cover - normal/cost are overridden
        raise NotImplementedError

    def normal(self, x: torch.Tensor) -> torch.Tensor:
        if torch.is_grad_enabled() and x.requires_grad:
            return _bview(self.mu, x) * self._normal_autograd(x)
        out = torch.zeros_like(x)
        for dy, dx, wt in _GMRF_STEPS:
            a, b = _shifted(x, dy, dx)
            d = b - a
            if wt != 1.0:
                d.mul_(wt)
            oa, ob = _shifted(out, dy, dx)
            oa.sub_(d)
            ob.add_(d)
        return _bview(self.mu, x) * out

    @staticmethod
    def _normal_autograd(x: torch.Tensor) -> torch.Tensor:
        import torch.nn.functional as nnf

        H, W = x.shape[-2:]
        out = torch.zeros_like(x)
        for dy, dx, wt in _GMRF_STEPS:
            a, b = _shifted(x, dy, dx)
            d = wt * (b - a)
            lo, hi = max(0, -dx), max(0, dx)
            # d sits at p (for -d) and at p + s (for +d): pad it back to (H, W) at both places
            out = out - nnf.pad(d, (lo, hi, 0, dy)) + nnf.pad(d, (hi, lo, dy, 0))
        return out

    def cost(self, x: torch.Tensor) -> torch.Tensor:
        c = torch.zeros(x.shape[0], dtype=x.dtype, device=x.device)
        for dy, dx, wt in _GMRF_STEPS:
            a, b = _shifted(x, dy, dx)
            c = c + wt * _bsum((b - a).square())
        return 0.5 * self.mu * c


def cg_solve(
    op: Any,
    y: torch.Tensor,
    x0: torch.Tensor,
    w: torch.Tensor | None,
    terms: list[QuadraticTerm],
    loop: Loop,
    state: dict[str, torch.Tensor] | None = None,
    *,
    precond: Callable[[torch.Tensor], torch.Tensor] | None = None,
    track: bool = True,
    Ax0: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run CG on ``(Hᵀ W H + Σ μ Lᵀ U L) x = Hᵀ W y`` for ``loop``'s iterations.

    Every iteration costs one ``A`` and one ``A_adjoint``; ``H x`` is carried
    along by recurrence, so the objective is recorded for free. A warm restart
    (IRLS) passes ``state`` (keys ``b``, ``Ax``, ``AtWAx``; updated in place, so
    ``Hᵀ W H x`` is carried too) instead of recomputing them; without ``state``
    the start costs one ``A`` and one ``A_adjoint`` (``Hᵀ W (y − H x0)``; plus one
    for ``b = Hᵀ W y`` with ``track``). Returns ``(x, H x)``. Scalars (step ``α``,
    ``β``) are per burst.

    ``precond``: a symmetric positive definite ``r -> P r`` (e.g.
    :class:`srtorch.solvers.precondition.FourierPreconditioner`) for preconditioned
    CG (``z = P r`` replaces ``r`` in the search directions; same operator count).
    ``track=False`` skips the bookkeeping whose result an inner loop throws away:
    the per-iteration cost (``history["cost"]`` gets ``nan``), the residual norms
    (``info["rel_residual"]`` stays empty) and the final cost (``nan``); the
    iterates are the same. ``Ax0``: ``H x0`` when the caller has it (saves one ``A``).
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
    carry = state is not None  # a warm restart: keep Hᵀ W H x up to date for the caller
    st = {} if state is None else state
    if carry or track:
        if "b" not in st:
            st["b"] = op.A_adjoint(wmul(y))
        b = st["b"]
    if carry:
        if "Ax" not in st or "AtWAx" not in st:
            st["AtWAx"], st["Ax"] = data_normal(x)
        Ax, AtWAx = st["Ax"], st["AtWAx"]
        r = b - AtWAx - prior_normal(x)
    else:  # one adjoint for the initial residual: Hᵀ W (y − H x)
        Ax = op.A(x) if Ax0 is None else Ax0
        r = op.A_adjoint(wmul(y - Ax)) - prior_normal(x)
        AtWAx = None
    z = r if precond is None else precond(r)
    p = z
    rz = _bsum(r * z)
    loop.info["rel_residual"] = []
    if track:
        b2 = _bsum(b * b).clamp_min(torch.finfo(b.dtype).tiny)
        rs = rz if precond is None else _bsum(r * r)
        loop.info["rel_residual"].append(float((rs / b2).detach().sqrt().max()))
    nan = float("nan")
    for _ in loop:
        AtWAp, Ap = data_normal(p)
        Np = AtWAp + prior_normal(p)
        pNp = _bsum(p * Np)
        ok = pNp > 0
        alpha = torch.where(ok, rz / torch.where(ok, pNp, torch.ones_like(pNp)), torch.zeros_like(rz))
        c = cost(x, Ax) if track else nan
        x_new = x + _bview(alpha, x) * p
        Ax = Ax + _bview(alpha, Ax) * Ap
        if carry:
            AtWAx = AtWAx + _bview(alpha, AtWAx) * AtWAp
        r = r - _bview(alpha, r) * Np
        del Np, Ap, AtWAp
        z = r if precond is None else precond(r)
        rz_new = _bsum(r * z)
        beta = torch.where(
            rz > 0, rz_new / torch.where(rz > 0, rz, torch.ones_like(rz)), torch.zeros_like(rz)
        )
        p = z + _bview(beta, p) * p
        rz = rz_new
        if track:
            rs = rz if precond is None else _bsum(r * r)
            loop.info["rel_residual"].append(float((rs / b2).detach().sqrt().max()))
        stop = loop.step(x, x_new, cost=c, step=alpha)
        x = x_new
        if stop:
            break
    if carry:
        st["Ax"], st["AtWAx"] = Ax, AtWAx
    loop.info["final_cost"] = float(cost(x, Ax).detach().sum()) if track else nan
    return x, Ax


def lagged_cg(
    op: Any,
    y: torch.Tensor,
    x0: torch.Tensor,
    w: torch.Tensor | None,
    loop: Loop,
    cost: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    term_at: Callable[[torch.Tensor, dict[str, torch.Tensor]], QuadraticTerm | list[QuadraticTerm]],
    inner_iter: int,
) -> SRResult:
    """The outer loop of lagged-diffusivity / IRLS solvers: freeze, solve, repeat.

    Each of ``loop``'s iterations records ``cost(x, H x)``, freezes the prior's
    weights at the current ``x`` (``term_at(x, state)`` returns the quadratic term, or a
    list of terms whose normal maps add up; it may also set ``state["b"]`` when the
    frozen problem has a linear prior term)
    and runs ``inner_iter`` warm-started CG steps (:func:`cg_solve`, with ``H x`` and
    ``Hᵀ W H x`` carried in ``state``, bookkeeping off). Returns the
    :class:`~srtorch.solvers._loop.SRResult` with ``final_cost = cost(x, H x)``.
    Used by :func:`~srtorch.solvers.vogel1996.sr_tv_Vogel1996`, the Huber MAP,
    :func:`~srtorch.solvers.farsiu2006.sr_lumchrom_Farsiu2006` and
    :func:`~srtorch.solvers.bredies2010.sr_tgv_Bredies2010` (two terms with a non-local prior).
    """
    x = x0
    Ax = op.A(x)
    state: dict[str, torch.Tensor] = {"Ax": Ax, "AtWAx": op.A_adjoint(Ax if w is None else w * Ax)}
    for _ in loop:
        c = cost(x, Ax)
        term = term_at(x, state)
        terms = term if isinstance(term, list) else [term]
        inner = Loop("cg", max_iter=int(inner_iter), tol=0.0)
        x_new, Ax = cg_solve(op, y, x, w, terms, inner, state, track=False)
        stop = loop.step(x, x_new, cost=c, step=float("nan"))
        x = x_new
        if stop:
            break
    return loop.result(x, final_cost=cost(x, Ax))


def sr_cg(
    op: Any,
    y: torch.Tensor,
    x0: torch.Tensor,
    *,
    weights: torch.Tensor | None = None,
    max_iter: int = 12,
    tol: float = 1e-4,
    lam: float = 0.0,
    prior: str = "ridge",
    precondition: str | None = None,
    tau: float = 0.05,
    track: bool = True,
    Ax0: torch.Tensor | None = None,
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
        lam: relative weight ``λ >= 0`` of the prior.
        prior: the quadratic prior ``λ`` weighs: ``"ridge"`` (``‖x‖²``, default),
            ``"laplacian"`` (``‖L x‖²``, the 5-point Laplacian of
            :mod:`srtorch.solvers.map_priors`, valid region) or ``"gmrf"`` (first
            differences in four directions, :class:`DifferenceTerm`: every pixel pair
            inside the image, so it differs from ``map_gmrf``'s 3x3-window cliques at
            the one-pixel border only).
        precondition: ``None`` (plain CG, default) or ``"fourier"``: preconditioned CG with
            the truncated circulant preconditioner of the normal matrix
            (:mod:`srtorch.solvers.precondition`, Hanke-Nagy-Plemmons 1993); needs a
            burst operator (``op.hr_size``, ``op.blur``).
        tau: floor of the preconditioner's normalised spectrum (``precondition="fourier"``):
            smaller goes further into the frequencies the PSF suppresses per iteration.
        track: record the cost and residual norms per iteration (``False``: ``nan``; same iterates).
        Ax0: ``H x0`` (shape of ``y``) when the caller has it: one ``A`` less.
        differentiable: keep the autograd graph (for learning); default is the
            ``torch.no_grad`` fast path.
        callback: ``callback(k, x, info)``; return ``True`` to stop.

    Returns:
        :class:`~srtorch.solvers._loop.SRResult`; ``info["rel_residual"]`` holds
        ``‖b − N x‖ / ‖b‖`` per iteration, ``info["Ax"]`` the prediction ``H x`` of
        the result (carried by recurrence; not in ``to_dict``).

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
    if prior not in ("ridge", "laplacian", "gmrf"):
        raise ValueError(f"prior must be 'ridge', 'laplacian' or 'gmrf', got {prior!r}")
    if precondition not in (None, "fourier"):
        raise ValueError(f"precondition must be None or 'fourier', got {precondition!r}")
    y, x0, w, F2 = prepare(op, y, x0, weights, max_iter=max_iter, tol=tol, differentiable=differentiable)
    loop = Loop("cg", max_iter=max_iter, tol=tol, callback=callback)
    with grad_mode(differentiable):
        terms = []
        kap = kappa(y, w, F2)
        mu = lam * kap
        kernels = None
        if lam > 0 and prior == "ridge":
            terms.append(QuadraticTerm(mu, lambda x: x, lambda z: z))
        elif lam > 0 and prior == "gmrf":
            from srtorch.solvers.map_priors import gmrf_cliques

            kernels = gmrf_cliques()
            terms.append(DifferenceTerm(mu))
        elif lam > 0:
            from srtorch.solvers.map_priors import CliqueOperator, laplacian_clique

            kernels = laplacian_clique()
            L = CliqueOperator(kernels)
            terms.append(QuadraticTerm(mu, L.apply, L.adjoint))
        P = None
        if precondition == "fourier":
            from srtorch.solvers.precondition import fourier_preconditioner

            ridge = mu if (lam > 0 and prior == "ridge") else None
            P = fourier_preconditioner(
                op, kap, tau=tau, extra=ridge, prior=None if kernels is None else (mu, kernels)
            )
        if Ax0 is not None:
            from srtorch.core.checks import ShapeError

            if tuple(Ax0.shape) != tuple(y.shape):
                raise ShapeError(f"Ax0 must have the shape of y {tuple(y.shape)}, got {tuple(Ax0.shape)}")
            Ax0 = Ax0.to(y)
        x, Ax = cg_solve(op, y, x0, w, terms, loop, precond=P, track=track, Ax0=Ax0)
    loop.info["Ax"] = Ax
    return loop.result(x, final_cost=loop.info.pop("final_cost"))


class ConjugateGradientSR(SolverModule):
    """Module shell of :func:`sr_cg`: holds the options, ``forward(op, y, x0, weights=None)``."""

    solver = staticmethod(sr_cg)
