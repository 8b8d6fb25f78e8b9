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

import math
from collections.abc import Callable
from typing import Any

import torch

from srtorch.objectives import Charbonnier, Prior, Problem, Quadratic, QuadraticTerm
from srtorch.operators.priors import Cliques, Identity, PairDifferences, gmrf_cliques, laplacian_clique
from srtorch.solvers._loop import (
    Callback,
    Loop,
    SolverModule,
    SRResult,
    _bsum,
    _bview,
    grad_mode,
    kappa,
    prepare,
    reject_options,
)

__all__ = [
    "ConjugateGradientSR",
    "DifferenceTerm",
    "QuadraticTerm",
    "cg_solve",
    "difference_msq",
    "edge_cg",
    "edge_scale",
    "irls",
    "lagged_cg",
    "sr_cg",
]


def DifferenceTerm(mu: torch.Tensor) -> QuadraticTerm:  # noqa: N802 - the class name of the first version
    """The GMRF term ``½ μ Σ_s w_s Σ_p (x_{p+s} − x_p)²`` over every pixel pair inside the image
    (:class:`srtorch.operators.priors.PairDifferences`; ``Lᵀ L x`` by slicing).

    Example:
        >>> t = DifferenceTerm(torch.ones(1))
        >>> x = torch.rand(1, 2, 5, 6, dtype=torch.float64)
        >>> float(t.cost(x)) > 0, bool(t.normal(torch.ones_like(x)).abs().max() < 1e-12)
        (True, True)
    """
    return QuadraticTerm(mu, PairDifferences())


def cg_solve(
    problem: Problem,
    x0: torch.Tensor,
    loop: Loop,
    state: dict[str, torch.Tensor] | None = None,
    *,
    terms: list[QuadraticTerm] | None = None,
    precond: Callable[[torch.Tensor], torch.Tensor] | None = None,
    track: bool = True,
    Ax0: torch.Tensor | None = None,
    r0: torch.Tensor | None = None,
    keep: dict[str, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Run CG on the normal equations ``(Hᵀ W H + Σ μ Lᵀ U L) x = Hᵀ W y`` of a quadratic ``problem``.

    ``terms``: the quadratic terms (default: ``problem.quadratic_terms()``, every prior of
    the problem must then be quadratic; IRLS passes the majorisers frozen at its estimate).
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
    ``r0``: the residual ``b − N x0`` when the caller has it (a restart after the terms changed,
    :func:`edge_cg`; needs ``Ax0``, no ``state``): the start then applies no operator at all.
    ``keep``: a dict that receives the final residual (``keep["r"]``).
    """
    if problem.data != "l2":
        raise ValueError(f"cg_solve needs a least-squares data term, got data={problem.data!r}")
    op, y, w = problem.op, problem.y, problem.weights
    if terms is None:
        terms = problem.quadratic_terms()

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
        c = problem.data_cost(Ax)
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
    elif r0 is not None:  # a restart: the caller carried the residual
        if Ax0 is None:
            raise ValueError("cg_solve: r0 needs Ax0 (the prediction of x0)")
        Ax, r, AtWAx = Ax0, r0, None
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
    if keep is not None:
        keep["r"] = r
    loop.info["final_cost"] = float(cost(x, Ax).detach().sum()) if track else nan
    return x, Ax


def irls(
    problem: Problem,
    x0: torch.Tensor,
    loop: Loop,
    inner_iter: int,
    *,
    cost: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None,
    term_at: Callable[[torch.Tensor, dict], QuadraticTerm | list[QuadraticTerm]] | None = None,
) -> SRResult:
    """Iteratively reweighted least squares (lagged diffusivity): freeze, solve, repeat.

    Each of ``loop``'s iterations records ``cost(x, H x)`` (default ``problem.cost``),
    freezes the priors at the current ``x`` (default: every prior's IRLS majoriser,
    :meth:`Problem.majorisers`; a ``term_at(x, state)`` returns a quadratic term, or a
    list of terms whose normal maps add up, and may set ``state["b"]`` when the frozen
    problem has a linear term) and runs ``inner_iter`` warm-started CG steps
    (:func:`cg_solve`, with ``H x`` and ``Hᵀ W H x`` carried in ``state``, bookkeeping
    off). Returns the :class:`~srtorch.solvers._loop.SRResult` with
    ``final_cost = cost(x, H x)``. The solver of ``map_huber``, ``map_tv``, ``map_lctv``,
    ``map_tgv`` and ``map_nltgv`` (block-coordinate ``term_at``).
    """
    op, w = problem.op, problem.weights
    if cost is None:
        cost = problem.cost
    if term_at is None:

        def term_at(x: torch.Tensor, state: dict[str, torch.Tensor]) -> list[QuadraticTerm]:
            return problem.majorisers(x)

    x = x0
    Ax = op.A(x)
    state: dict[str, torch.Tensor] = {"Ax": Ax, "AtWAx": op.A_adjoint(Ax if w is None else w * Ax)}
    for _ in loop:
        c = cost(x, Ax)
        term = term_at(x, state)
        terms = term if isinstance(term, list) else [term]
        inner = Loop("cg", max_iter=int(inner_iter), tol=0.0)
        x_new, Ax = cg_solve(problem, x, inner, state, terms=terms, track=False)
        stop = loop.step(x, x_new, cost=c, step=float("nan"))
        x = x_new
        if stop:
            break
    return loop.result(x, final_cost=cost(x, Ax))


#: the name of the first version
lagged_cg = irls


def edge_scale(msq: torch.Tensor, edge: float, *, stride: int = 2) -> torch.Tensor:
    """Per-burst Charbonnier scale ``ε = edge × 1.4826 × median m`` ``(B,)`` from the channel mean
    squares ``msq = m²`` ``(B, 1, K, H, W)`` of an image's differences (:func:`difference_msq`): the
    median of the channel RMS ``m`` over every ``stride``-th row and column, a robust scale of the
    image's differences (noise and texture; edges are the differences well above it). Floored at
    ``1e-6``.

    Example:
        >>> msq = torch.ones(2, 1, 4, 8, 8); msq[1] *= 0.01
        >>> [round(float(v), 4) for v in edge_scale(msq, 2.0)]
        [2.9652, 0.2965]
    """
    med = msq[..., ::stride, ::stride].flatten(1).median(dim=1).values.clamp_min(0).sqrt()
    return (float(edge) * 1.4826 * med).clamp_min(1e-6)


def difference_msq(L: Any, x: torch.Tensor) -> torch.Tensor:
    """``mean_c (L x)²`` ``(B, 1, K, H, W)``: by the operator's ``channel_msq`` when it has one (no
    ``(B, C, K, H, W)`` stack), else from ``L.A(x)``."""
    if hasattr(L, "channel_msq"):
        return L.channel_msq(x)
    return L.A(x).pow(2).mean(1, keepdim=True)


def edge_cg(
    problem: Problem,
    x0: torch.Tensor,
    loop: Loop,
    *,
    edge: float,
    reweight: int = 0,
    precond: Callable[[torch.Tensor], torch.Tensor] | None = None,
    track: bool = True,
    Ax0: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, Prior]:
    """CG on the GMRF of ``problem`` made edge-preserving: the Charbonnier penalty
    (:class:`~srtorch.objectives.Charbonnier`, channels coupled) on its differences, by lagged
    diffusivity.

    ``problem`` has one quadratic prior ``½ μ ‖L x‖²``; it becomes ``μ φ_ε(L x)`` with
    ``ε = edge_scale(mean_c (L x0)², edge)`` fixed for the call. The IRLS weights ``u`` are frozen at
    ``x0``; the ``loop.max_iter`` iterations are split into ``reweight + 1`` runs of preconditioned CG
    (:func:`cg_solve`) with ``u`` updated from the estimate between them. A restart costs no
    operator: the residual of the new system is the old one plus ``μ Lᵀ (u_old − u_new) L x``,
    and ``H x`` is carried. ``precond`` (e.g. the Fourier preconditioner of the GMRF with
    ``u = 1``) stays the same: the reweighted normal matrix differs from the one it inverts only
    by the down-weighted edge differences, and it stays symmetric positive definite. With
    :class:`~srtorch.operators.priors.PairDifferences` no stack of differences is formed
    (``channel_msq``, ``A_adjoint_U_A``).

    Returns ``(x, H x, the Charbonnier prior)`` (the prior with its ``ε``, for the cost).
    """
    (prior,) = problem.priors
    L = prior.operator
    mu = prior.mu
    if int(reweight) < 0:
        raise ValueError(f"reweight must be >= 0, got {reweight}")
    msq = difference_msq(L, x0)
    pen = Charbonnier(edge_scale(msq, edge), coupled=True)
    u = pen.weights_from_msq(msq)  # (B, 1, K, H, W): one weight per difference, all channels
    del msq
    total = loop.max_iter
    n = int(reweight) + 1
    sizes = [total // n + (1 if i < total % n else 0) for i in range(n)]
    sizes = [k for k in sizes if k > 0] or [0]
    x, Ax, r = x0, Ax0, None
    if Ax is None:
        Ax = problem.op.A(x0)
    residuals: list[float] = []
    for i, k in enumerate(sizes):
        keep: dict[str, torch.Tensor] = {}
        term = QuadraticTerm(mu, L, u=u)
        x, Ax = cg_solve(problem, x, _Segment(loop, k), terms=[term], precond=precond, track=track,
                         Ax0=Ax, r0=r, keep=keep)  # fmt: skip
        residuals += loop.info.get("rel_residual", [])
        if loop.stop_reason != "max_iter" or i == len(sizes) - 1:
            break
        u_new = pen.weights_from_msq(difference_msq(L, x))
        # the new system's residual: b − N_new x = (b − N_old x) + μ Lᵀ (u_old − u_new) L x
        r = keep["r"] + QuadraticTerm(mu, L, u=u - u_new).normal(x)
        u = u_new
    loop.info["rel_residual"] = residuals
    return x, Ax, Prior(L, pen, mu)


class _Segment:
    """A view of a :class:`Loop` that yields ``k`` more iterations (the restarts of :func:`edge_cg`
    share one history, tolerance and callback)."""

    def __init__(self, loop: Loop, k: int) -> None:
        self._loop, self._k = loop, int(k)

    def __iter__(self):
        for _ in range(self._k):
            yield self._loop.k

    def __getattr__(self, name: str):
        return getattr(self._loop, name)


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
    edge: float | None = None,
    reweight: int = 0,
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
            :mod:`srtorch.operators.priors`, valid region) or ``"gmrf"`` (the one GMRF:
            first differences in four directions over every pixel pair inside the image,
            :class:`~srtorch.operators.priors.PairDifferences`, as ``map_gmrf``).
        precondition: ``None`` (plain CG, default) or ``"fourier"``: preconditioned CG with
            the truncated circulant preconditioner of the normal matrix
            (:mod:`srtorch.solvers.precondition`, Hanke-Nagy-Plemmons 1993); needs a
            burst operator (``op.hr_size``, ``op.blur``).
        tau: floor of the preconditioner's normalised spectrum (``precondition="fourier"``):
            smaller goes further into the frequencies the PSF suppresses per iteration.
        edge: ``None`` (default): the quadratic prior. A number ``> 0`` (``prior="gmrf"`` or
            ``"laplacian"``, ``lam > 0``): the prior's differences under the edge-preserving
            Charbonnier penalty instead, ``ε = edge ×`` the robust scale of the differences of
            ``x0`` (:func:`edge_scale`), by lagged diffusivity from ``x0`` (:func:`edge_cg`).
        reweight: with ``edge``: IRLS weight updates within the ``max_iter`` iterations (CG
            restarts, no extra operator); ``0`` keeps the weights of ``x0`` (a warm-started caller
            such as the robust stage reweights between its calls).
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
    if edge is not None:
        if not (float(edge) > 0 and math.isfinite(float(edge))):
            raise ValueError(f"edge must be None or a finite number > 0, got {edge}")
        if prior == "ridge":
            raise ValueError("edge needs a difference prior (prior='gmrf' or 'laplacian'), got prior='ridge'")
    if int(reweight) < 0:
        raise ValueError(f"reweight must be >= 0, got {reweight}")
    y, x0, w, F2 = prepare(op, y, x0, weights, max_iter=max_iter, tol=tol, differentiable=differentiable)
    loop = Loop("cg", max_iter=max_iter, tol=tol, callback=callback)
    with grad_mode(differentiable):
        kap = kappa(y, w, F2)
        mu = lam * kap
        kernels = None
        priors = []
        if lam > 0 and prior == "ridge":
            priors.append(Prior(Identity(), Quadratic(), mu))
        elif lam > 0 and prior == "gmrf":
            kernels = gmrf_cliques()
            priors.append(Prior(PairDifferences(), Quadratic(), mu))
        elif lam > 0:
            kernels = laplacian_clique()
            priors.append(Prior(Cliques(kernels), Quadratic(), mu))
        problem = Problem(op, y, w, priors)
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
        if edge is None or lam == 0:
            x, Ax = cg_solve(problem, x0, loop, precond=P, track=track, Ax0=Ax0)
        else:
            x, Ax, pr = edge_cg(problem, x0, loop, edge=float(edge), reweight=reweight, precond=P,
                                track=track, Ax0=Ax0)  # fmt: skip
            if track:  # the edge-preserving objective, not the last majoriser's
                loop.info["final_cost"] = float((problem.data_cost(Ax) + pr.cost(x)).detach().sum())
            loop.info["edge_eps"] = [float(v) for v in pr.penalty.eps]
    loop.info["Ax"] = Ax
    return loop.result(x, final_cost=loop.info.pop("final_cost"))


class ConjugateGradientSR(SolverModule):
    """Module shell of :func:`sr_cg`: holds the options, ``forward(op, y, x0, weights=None)``."""

    solver = staticmethod(sr_cg)
