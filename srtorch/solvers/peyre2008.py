"""Non-local (self-similarity) regularisation of SR: a patch-weighted graph prior (Peyré et al. 2008).

Local priors (TV, TGV²) compare a pixel with its four neighbours only. A non-local prior
compares it with every pixel ``p + k`` of a ``(2r+1)²`` search window whose *patch* looks
alike, so a repeated texture is regularised along its own copies instead of being flattened:

.. math::
    R_{NL}(x) = \\sum_{k \\in K} \\sum_p w_k(p)\\, φ\\big((Px)_{p+k} - (Px)_p\\big),
    \\qquad w_k(p) = \\exp\\Big(-\\frac{\\overline{(g_{·+k} - g_·)^2}_{\\,p}}{h^2}\\Big)

``K`` is the half window (``dy > 0``, or ``dy = 0, dx > 0``: each pixel pair once);
``overline{·}_p`` is the mean over the ``patch x patch`` box around ``p`` (clipped at the
image border), i.e. the mean squared difference of the two patches ``P_p(g)``, ``P_{p+k}(g)``;
``g`` is the *guide*, the channel mean of an estimate (replicate-padded for the shifted
differences); ``w_k(p) = 0`` where ``p + k`` leaves the image. ``P`` projects onto the
luminance ``Σ_c x_c / √C`` (``channels="luma"``, the ``Y`` of
:func:`srtorch.solvers.farsiu2006.opponent` for RGB) or is the identity (``"all"``: every
channel with the same weights). ``φ(t) = t²/2`` (``phi="quadratic"``: the graph-Laplacian /
NLM-like prior of Peyré, Bougleux & Cohen 2008 and Protter et al. 2009) or
``φ(t) = √(t² + ε²)`` (``phi="tv"``: non-local TV of Gilboa & Osher 2008, majorised by a
quadratic as in the lagged-diffusivity scheme).

The weights are frozen ("lagged") while a quadratic sub-problem is solved; the solver
(:func:`srtorch.solvers.bredies2010.sr_tgv_Bredies2010` with ``nonlocal_weight > 0``, or
:func:`sr_nltgv_Peyre2008` = ``map_nltgv``) re-estimates them from the current estimate
every ``refresh`` outer iterations. The frozen prior is a plain
:class:`~srtorch.solvers.cg.QuadraticTerm` ``½ μ Σ u (L x)²`` with ``L x = (S_k P x − P x)_k``
(shifts ``S_k`` with zero fill, exact adjoint) and ``u = w`` (quadratic) or
``u = w / √((Lx)² + ε²)`` (TV), so it enters the CG normal equations next to TGV².
Every product is one whole-image slice per offset, or, with ``neighbours = M`` (only the
``M`` most similar offsets of each pixel kept), one gather and one scatter-add over ``M``
planes; the weights of all offsets come from one stacked box filter. No pixel loops.

Convention:
    ``x`` ``(B, C, H, W)`` in ``[0, 1]``; ``h`` and ``ε`` on that scale (``h`` is an rms
    patch difference); weights ``(B, 1, K, H, W)``, offset ``k`` at index ``offsets.index(k)``;
    ``w_k(p)`` sits at the first pixel ``p`` of the pair ``(p, p + k)``.

References:
    G. Peyré, S. Bougleux and L. Cohen, "Non-local regularization of inverse problems",
    ECCV 2008, LNCS 5304, pp. 57-68. doi:10.1007/978-3-540-88690-7_5
    M. Protter, M. Elad, H. Takeda and P. Milanfar, "Generalizing the nonlocal-means to
    super-resolution reconstruction", IEEE Trans. Image Processing 18(1):36-51, 2009.
    doi:10.1109/TIP.2008.2008067
    G. Gilboa and S. Osher, "Nonlocal operators with applications to image processing",
    Multiscale Model. Simul. 7(3):1005-1028, 2008. doi:10.1137/070698592
    A. Buades, B. Coll and J.-M. Morel, "A non-local algorithm for image denoising",
    CVPR 2005. doi:10.1109/CVPR.2005.38
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as nnf

from srtorch.solvers._loop import Callback, SolverModule, SRResult, _bsum, check_bound
from srtorch.solvers.cg import QuadraticTerm

__all__ = [
    "NLTGVSR",
    "NonlocalPrior",
    "nonlocal_diff",
    "nonlocal_diff_adjoint",
    "nonlocal_offsets",
    "nonlocal_weights",
    "sr_nltgv_Peyre2008",
]


def nonlocal_offsets(radius: int) -> list[tuple[int, int]]:
    """The half search window: offsets ``(dy, dx)``, ``|dy|, |dx| <= radius``, each pixel pair once.

    Example:
        >>> nonlocal_offsets(1)
        [(0, 1), (1, -1), (1, 0), (1, 1)]
        >>> len(nonlocal_offsets(3))
        24
    """
    r = int(radius)
    return [(dy, dx) for dy in range(r + 1) for dx in range(-r, r + 1) if dy > 0 or dx > 0]


def _shift_stack(
    x: torch.Tensor, offsets: list[tuple[int, int]], r: int, mode: str = "constant"
) -> torch.Tensor:
    """``x_{p+k}`` for every offset: ``(B, C, H, W) -> (B, C, K, H, W)`` (zero or replicate fill)."""
    H, W = x.shape[-2:]
    xp = nnf.pad(x, (r, r, r, r), mode=mode)
    return torch.stack([xp[..., r + dy : r + dy + H, r + dx : r + dx + W] for dy, dx in offsets], 2)


def nonlocal_diff(x: torch.Tensor, offsets: list[tuple[int, int]]) -> torch.Tensor:
    """``D x = (x_{p+k} - x_p)_k`` with zero fill outside: ``(B, C, H, W) -> (B, C, K, H, W)``.

    Example:
        >>> x = torch.arange(6.0).view(1, 1, 2, 3)
        >>> nonlocal_diff(x, [(0, 1)])[0, 0, 0]
        tensor([[ 1.,  1., -2.],
                [ 1.,  1., -5.]])
    """
    r = max(max(abs(dy), abs(dx)) for dy, dx in offsets)
    return _shift_stack(x, offsets, r) - x.unsqueeze(2)


def nonlocal_diff_adjoint(z: torch.Tensor, offsets: list[tuple[int, int]]) -> torch.Tensor:
    """Exact adjoint of :func:`nonlocal_diff`: ``(B, C, K, H, W) -> (B, C, H, W)``.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> x, z = torch.randn(1, 2, 5, 6, generator=g), torch.randn(1, 2, 4, 5, 6, generator=g)
        >>> off = nonlocal_offsets(1)
        >>> lhs, rhs = (nonlocal_diff(x, off) * z).sum(), (x * nonlocal_diff_adjoint(z, off)).sum()
        >>> bool(torch.isclose(lhs, rhs, atol=1e-4))
        True
    """
    r = max(max(abs(dy), abs(dx)) for dy, dx in offsets)
    H, W = z.shape[-2:]
    out = z.new_zeros(*z.shape[:2], H + 2 * r, W + 2 * r)
    if torch.is_grad_enabled() and z.requires_grad:
        for i, (dy, dx) in enumerate(offsets):
            out = out + nnf.pad(z[:, :, i], (r + dx, r - dx, r + dy, r - dy))
    else:
        for i, (dy, dx) in enumerate(offsets):
            out[..., r + dy : r + dy + H, r + dx : r + dx + W].add_(z[:, :, i])
    return out[..., r : r + H, r : r + W] - z.sum(2)


def nonlocal_weights(
    guide: torch.Tensor,
    radius: int = 3,
    patch: int = 5,
    h: float = 0.05,
    neighbours: int = 0,
    *,
    compact: bool = False,
) -> Any:
    """Patch-similarity weights ``w_k(p)`` of the half window: ``(B, 1, H, W) -> (B, 1, K, H, W)``.

    ``w_k(p) = exp(-mean_{q in box(p)} (g_{q+k} - g_q)² / h²)`` (box of side ``patch``
    clipped to the image, guide replicate-padded), zero where ``p + k`` is outside.
    ``neighbours = M > 0`` keeps only the ``M`` largest weights of each ``p`` (smallest
    patch distances; the order among exact ties is unspecified), the sparse graph of
    Peyré et al.; ``0`` keeps all ``K``. ``compact=True`` (with ``0 < M < K``) returns
    ``(w, idx)`` instead: the ``M`` kept weights ``(B, 1, M, H, W)`` and their offset numbers.

    Example:
        >>> w = nonlocal_weights(torch.zeros(1, 1, 6, 6), radius=1, patch=3)
        >>> w.shape, float(w[0, 0, 0, 0, -1]), float(w[0, 0, 0, 0, 0])  # (0, 1) leaves at the right
        (torch.Size([1, 1, 4, 6, 6]), 0.0, 1.0)
    """
    offsets = nonlocal_offsets(radius)
    r, q = int(radius), int(patch)
    H, W = guide.shape[-2:]
    d2 = (_shift_stack(guide, offsets, r, mode="replicate") - guide.unsqueeze(2)).square()
    B, C, K = d2.shape[:3]
    dist = nnf.avg_pool2d(d2.reshape(B * C * K, 1, H, W), q, 1, q // 2, count_include_pad=False)
    dist = dist.reshape(B, C, K, H, W)
    valid = _shift_stack(torch.ones_like(guide[:1, :1]), offsets, r)
    m = int(neighbours)
    if 0 < m < K:  # the M smallest distances among the valid offsets; exp of those only
        dist = torch.where(valid > 0, dist, torch.full_like(dist, float("inf")))
        d_m, idx = dist.topk(m, dim=2, largest=False, sorted=False)
        w_m = torch.exp(d_m / -(h * h))
        if compact:
            return w_m, idx
        return torch.zeros_like(dist).scatter_(2, idx, w_m)
    return torch.exp(dist / -(h * h)) * valid


def _flat_index(idx: torch.Tensor, offsets: list[tuple[int, int]], r: int) -> torch.Tensor:
    """Offset numbers ``(B, 1, M, H, W)`` to flat indices of ``p + k`` in the ``r``-padded image."""
    H, W = idx.shape[-2:]
    off = torch.tensor(offsets, dtype=torch.long, device=idx.device)
    dy, dx = off[:, 0][idx], off[:, 1][idx]
    rows = torch.arange(H, device=idx.device).view(H, 1) + r
    cols = torch.arange(W, device=idx.device).view(1, W) + r
    return ((rows + dy) * (W + 2 * r) + cols + dx).flatten(-2)


def _gather_diff(x: torch.Tensor, fi: torch.Tensor, r: int) -> torch.Tensor:
    """``x_{p+k_m(p)} − x_p`` for the compact neighbour list: ``(B, C, H, W) -> (B, C, M, H, W)``."""
    B, C, H, W = x.shape
    M = fi.shape[2]
    xp = nnf.pad(x, (r, r, r, r)).flatten(2).unsqueeze(2).expand(B, C, M, -1)
    g = torch.gather(xp, 3, fi.expand(B, C, M, H * W)).view(B, C, M, H, W)
    return g - x.unsqueeze(2)


def _gather_diff_adjoint(z: torch.Tensor, fi: torch.Tensor, r: int) -> torch.Tensor:
    """Exact adjoint of :func:`_gather_diff`: ``(B, C, M, H, W) -> (B, C, H, W)``."""
    B, C, M, H, W = z.shape
    Hp, Wp = H + 2 * r, W + 2 * r
    out = z.new_zeros(B, C, Hp * Wp).scatter_add(
        2, fi.expand(B, C, M, H * W).reshape(B, C, M * H * W), z.reshape(B, C, M * H * W)
    )
    return out.view(B, C, Hp, Wp)[..., r : r + H, r : r + W] - z.sum(2)


@dataclass
class NonlocalPrior:
    """The frozen non-local prior of a solver (see the module docstring for the maths).

    Attributes:
        radius: search radius ``r >= 1`` (window ``(2r+1)²``, ``K = 2r(r+1)`` offsets).
        patch: odd patch side ``>= 1``.
        h: weight scale ``> 0`` (rms patch difference on the ``[0, 1]`` scale).
        phi: ``"quadratic"`` or ``"tv"``.
        channels: ``"luma"`` (the luminance ``Σ x_c / √C``) or ``"all"``.
        eps: smoothing ``> 0`` of ``"tv"``.
        refresh: re-estimate the weights from the current estimate every ``refresh``
            outer iterations (``0``: keep those of the first estimate).
        start: first outer iteration with the term (the guide is the estimate then).
        neighbours: keep the ``M`` most similar offsets per pixel (``0``: all).

    Example:
        >>> p = NonlocalPrior(radius=1, patch=3)
        >>> x = torch.rand(1, 3, 8, 8, generator=torch.Generator().manual_seed(0))
        >>> p.update(x)
        >>> t = p.term(x, torch.ones(1))
        >>> bool(float((t.normal(x) * x).sum()) >= 0), tuple(p.w.shape)
        (True, (1, 1, 4, 8, 8))
    """

    radius: int = 3
    patch: int = 5
    h: float = 0.05
    phi: str = "quadratic"
    channels: str = "luma"
    eps: float = 0.005
    refresh: int = 1
    start: int = 0
    neighbours: int = 0

    def __post_init__(self) -> None:
        check_bound("nonlocal radius", self.radius, ">= 1", integer=True)
        if int(self.patch) < 1 or int(self.patch) % 2 == 0:
            raise ValueError(f"nonlocal patch must be an odd integer >= 1, got {self.patch}")
        check_bound("nonlocal h", self.h, "> 0")
        if self.phi not in ("quadratic", "tv"):
            raise ValueError(f"nonlocal phi must be 'quadratic' or 'tv', got {self.phi!r}")
        if self.channels not in ("luma", "all"):
            raise ValueError(f"nonlocal channels must be 'luma' or 'all', got {self.channels!r}")
        check_bound("nonlocal eps", self.eps, "> 0")
        for name in ("refresh", "start", "neighbours"):
            check_bound(f"nonlocal {name}", getattr(self, name), ">= 0", integer=True)
        self.offsets = nonlocal_offsets(self.radius)
        self.w: torch.Tensor | None = None
        self._fi: torch.Tensor | None = None

    def project(self, x: torch.Tensor) -> torch.Tensor:
        """``P x``: ``(B, 1, H, W)`` luminance or ``x`` itself."""
        if self.channels == "all":
            return x
        return x.sum(1, keepdim=True) / math.sqrt(x.shape[1])

    def project_adjoint(self, z: torch.Tensor, C: int) -> torch.Tensor:
        """``Pᵀ z``."""
        if self.channels == "all":
            return z
        return (z / math.sqrt(C)).expand(-1, C, -1, -1)

    def L(self, x: torch.Tensor) -> torch.Tensor:
        """``L x = D P x``: ``(B, C, H, W) -> (B, C', K, H, W)`` (``M`` for ``K`` with ``neighbours``)."""
        if self._fi is not None:
            return _gather_diff(self.project(x), self._fi, int(self.radius))
        return nonlocal_diff(self.project(x), self.offsets)

    def Lt(self, z: torch.Tensor, C: int) -> torch.Tensor:
        """Exact adjoint of :meth:`L` (``C``: channels of ``x``)."""
        if self._fi is not None:
            return self.project_adjoint(_gather_diff_adjoint(z, self._fi, int(self.radius)), C)
        return self.project_adjoint(nonlocal_diff_adjoint(z, self.offsets), C)

    def update(self, x: torch.Tensor) -> None:
        """Re-estimate the weights from ``x`` (guide: the channel mean).

        With ``0 < neighbours < K`` only the kept pairs are stored (``w`` is
        ``(B, 1, M, H, W)``, with their flat indices): the products then touch ``M``
        instead of ``K`` planes.
        """
        g = x.mean(1, keepdim=True)
        m, r = int(self.neighbours), int(self.radius)
        if 0 < m < len(self.offsets):
            self.w, idx = nonlocal_weights(g, r, self.patch, self.h, m, compact=True)
            self._fi = _flat_index(idx, self.offsets, r)
        else:
            self.w, self._fi = nonlocal_weights(g, r, self.patch, self.h), None

    def due(self, k: int) -> bool:
        """Whether the weights are (re-)estimated at outer iteration ``k``."""
        if k < int(self.start):
            return False
        if self.w is None:
            return True
        return int(self.refresh) > 0 and (k - int(self.start)) % int(self.refresh) == 0

    def cost(self, x: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
        """``μ Σ w φ(L x)`` per burst ``(B,)`` (zero before the weights exist)."""
        if self.w is None:
            return torch.zeros_like(mu)
        d = self.L(x)
        if self.phi == "quadratic":
            return 0.5 * mu * _bsum(self.w * d * d)
        return mu * _bsum(self.w * (d * d + self.eps**2).sqrt())

    def term(self, x: torch.Tensor, mu: torch.Tensor) -> QuadraticTerm:
        """The frozen quadratic term at ``x``: ``½ μ Σ u (L ·)²`` (IRLS weights for ``"tv"``)."""
        if self.w is None:
            raise RuntimeError("NonlocalPrior.term: call update() first")
        u = self.w
        if self.phi == "tv":
            d = self.L(x)
            u = u * (d * d + self.eps**2).rsqrt()
        C = x.shape[1]
        return QuadraticTerm(mu, self.L, lambda z: self.Lt(z, C), u)


def sr_nltgv_Peyre2008(
    op: Any,
    y: torch.Tensor,
    x0: torch.Tensor,
    *,
    weights: torch.Tensor | None = None,
    max_iter: int = 15,
    tol: float = 1e-4,
    lam: float = 2.5e-4,
    nl_weight: float = 6e-4,
    nl_radius: int = 5,
    nl_patch: int = 5,
    nl_h: float = 0.05,
    nl_phi: str = "quadratic",
    nl_channels: str = "luma",
    nl_eps: float = 0.005,
    nl_refresh: int = 3,
    nl_start: int = 0,
    nl_neighbours: int = 10,
    differentiable: bool = False,
    callback: Callback | None = None,
    **options: Any,
) -> SRResult:
    r"""TGV² plus a non-local self-similarity prior (``map_nltgv``; Peyré et al. 2008, Bredies et al. 2010).

    .. math::
        \min_{x,v}\ ½ \sum_i \|y_i - H_i x\|^2_{W_i} + λκ\,\mathrm{TGV}(x, v)
        + ν κ \sum_k \sum_p w_k(p)\, φ\big((Px)_{p+k} - (Px)_p\big)

    :func:`srtorch.solvers.bredies2010.sr_tgv_Bredies2010` with ``nonlocal_weight = nl_weight``
    and the ``nl_*`` options as its :class:`NonlocalPrior`; every other option (``alpha0``,
    ``chroma_weight``, ``eps``, ``inner_iter``, ...) is passed on with ``map_tgv``'s default.
    The defaults (``lam`` 2.5e-4 instead of ``map_tgv``'s 3e-4: the non-local term takes
    over part of the smoothing; ``nl_weight`` 6e-4, an 11 x 11 window with the 10 most
    similar 5 x 5 patches per pixel, ``h`` 0.05, weights re-estimated every 3 outer
    iterations) were tuned at x2 on held-out non-Kodak crops (``benchmarks/sr_tune.py``).

    Convention:
        As ``map_tgv``; ``ν = nl_weight`` relative to ``κ = Σ_i mean(W_i)/F²``; ``nl_h``,
        ``nl_eps`` on the ``[0, 1]`` scale.

    Args:
        op: burst forward operator ``H``.
        y: observations ``(B, N, C, h, w)``.
        x0: initial estimate ``(B, C, H, W)``.
        weights: per-pixel certainty ``W_i``, or ``None``.
        max_iter: outer iterations.
        tol: relative-change stopping threshold (0 disables).
        lam: relative weight ``λ >= 0`` of the TGV² term (as ``map_tgv``'s ``lam``).
        nl_weight: relative weight ``ν >= 0`` of the non-local term (0: exactly ``map_tgv``).
        nl_radius: search radius (window ``(2r+1)²``).
        nl_patch: odd patch side.
        nl_h: weight scale (rms patch difference).
        nl_phi: ``"quadratic"`` (graph Laplacian) or ``"tv"`` (non-local TV).
        nl_channels: ``"luma"`` or ``"all"``.
        nl_eps: smoothing of ``"tv"``.
        nl_refresh: re-estimate the weights every ``nl_refresh`` outer iterations (0: once).
        nl_start: first outer iteration with the term.
        nl_neighbours: keep the ``M`` most similar offsets per pixel (0: all).
        differentiable: keep the autograd graph.
        callback: ``callback(k, x, info)``; return ``True`` to stop.
        **options: passed to :func:`~srtorch.solvers.bredies2010.sr_tgv_Bredies2010`.

    Returns:
        :class:`~srtorch.solvers._loop.SRResult` (``method = "map_nltgv"``).

    Raises:
        ValueError: bad ``nl_*`` values (and those ``map_tgv`` rejects); TypeError: unknown options.

    Example:
        >>> from srtorch.operators.base import LinearOperator
        >>> class Id(LinearOperator):  # one frame, F = 1: denoising a periodic texture
        ...     def A(self, x):
        ...         return x.unsqueeze(1)
        ...     def A_adjoint(self, y):
        ...         return y.sum(1)
        >>> g = torch.Generator().manual_seed(0)
        >>> t = torch.arange(24.0)
        >>> clean = (0.5 + 0.3 * torch.sin(t * 2.1)).expand(1, 3, 24, 24).contiguous()
        >>> y = (clean + 0.05 * torch.randn(1, 3, 24, 24, generator=g)).unsqueeze(1)
        >>> res = sr_nltgv_Peyre2008(Id(), y, y[:, 0], lam=0.01, nl_weight=0.5, nl_h=0.1, max_iter=10)
        >>> bool((res.x - clean).pow(2).mean() < (y[:, 0] - clean).pow(2).mean() / 2), res.method
        (True, 'map_nltgv')
    """
    from srtorch.solvers.bredies2010 import sr_tgv_Bredies2010

    for key in ("nonlocal_weight", "nonlocal_prior"):
        if key in options:
            raise TypeError(f"map_nltgv: unknown option(s) {key} (use the nl_* options)")
    prior = NonlocalPrior(
        radius=nl_radius,
        patch=nl_patch,
        h=nl_h,
        phi=nl_phi,
        channels=nl_channels,
        eps=nl_eps,
        refresh=nl_refresh,
        start=nl_start,
        neighbours=nl_neighbours,
    )
    res = sr_tgv_Bredies2010(
        op,
        y,
        x0,
        weights=weights,
        max_iter=max_iter,
        tol=tol,
        lam=lam,
        nonlocal_weight=nl_weight,
        nonlocal_prior=prior,
        differentiable=differentiable,
        callback=callback,
        **options,
    )
    res.method = "map_nltgv"
    return res


class NLTGVSR(SolverModule):
    """Module shell of :func:`sr_nltgv_Peyre2008`: the options; ``forward(op, y, x0, weights=None)``."""

    solver = staticmethod(sr_nltgv_Peyre2008)
