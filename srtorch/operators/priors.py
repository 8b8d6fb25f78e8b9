"""Prior operators: the linear maps a regulariser measures, each with its exact adjoint.

A prior of the objectives layer (:mod:`srtorch.objectives`) is one of these operators
``L`` plus a penalty ``φ`` applied to ``z = L x``. The operators act on an HR image
``(B, C, H, W)`` (the Jacobian on a vector field ``(B, C, 2, H', W')``) and return a
stack of differences ``(B, C', K, ...)``; ``A_adjoint`` is the exact transpose, borders
included, so every prior is in the operator contract suite
(:data:`srtorch.operators.REGISTRY`, ``tests/operators/test_contracts.py``).

=============================  ==============================================  ===============================
operator                       ``z = L x``                                      used by
=============================  ==============================================  ===============================
:class:`Identity`              ``x``                                            ridge (``cg``)
:class:`Gradient`              forward differences on the valid grid            TV (``map_tv``), TGV
:class:`PairDifferences`       ``x_{p+s} − x_p`` over every pixel pair inside   the one GMRF (``map_gmrf``,
                               the image, 4 directions (diagonals × 1/√2)       ``cg`` ``prior="gmrf"``)
:class:`Cliques`               a stack of small kernels over the valid region   Laplacian, Schultz-Stevenson,
                                                                                bilateral TV
:class:`Opponent`              the orthonormal RGB → (Y, C₁, C₂) transform      colour priors
:class:`OpponentGradient`      ``∇(T x)``                                       ``map_lctv``, ``map_tgv``
:class:`Jacobian`              forward differences of a vector field            TGV² second order
:class:`NonlocalDifferences`   ``(P x)_{p+k} − (P x)_p`` over a search window   ``map_nltgv``
=============================  ==============================================  ===============================

Convention:
    Differences are taken over the *valid* region (no padding, no wrap-around) unless the
    operator says otherwise (:class:`PairDifferences` and :class:`NonlocalDifferences`
    zero-fill the pairs that leave the image), so the image border is not pulled towards
    zero and the adjoint is exact.

Example:
    >>> g = torch.Generator().manual_seed(0)
    >>> L = PairDifferences()
    >>> x = torch.randn(1, 2, 5, 6, generator=g, dtype=torch.float64)
    >>> z = torch.randn(L.A(x).shape, generator=g, dtype=torch.float64)
    >>> bool(torch.isclose((L.A(x) * z).sum(), (x * L.A_adjoint(z)).sum()))
    True
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as nnf

from srtorch.core.checks import ShapeError
from srtorch.operators.base import LinearOperator

__all__ = [
    "GMRF_STEPS",
    "OPPONENT",
    "Cliques",
    "Gradient",
    "Identity",
    "Jacobian",
    "NonlocalDifferences",
    "Opponent",
    "OpponentGradient",
    "PairDifferences",
    "btv_cliques",
    "gmrf_cliques",
    "grad_fwd",
    "grad_fwd_adjoint",
    "jacobian_fwd",
    "jacobian_fwd_adjoint",
    "laplacian_clique",
    "nonlocal_diff",
    "nonlocal_diff_adjoint",
    "nonlocal_offsets",
    "opponent",
    "opponent_grad",
    "opponent_grad_adjoint",
    "pair_differences",
    "pair_differences_adjoint",
    "pair_differences_msq",
    "pair_differences_normal",
    "pair_differences_weighted_normal",
    "schultz_stevenson_cliques",
]


# ----------------------------------------------------------------------------- gradient


def grad_fwd(x: torch.Tensor) -> torch.Tensor:
    """Forward differences on the valid grid: ``(B, C, H, W) -> (B, C, 2, H-1, W-1)``.

    Component 0 is ``x[p + (0, 1)] - x[p]`` (horizontal), 1 is ``x[p + (1, 0)] - x[p]``.

    Example:
        >>> x = torch.arange(6.0).view(1, 1, 2, 3)
        >>> grad_fwd(x)[0, 0, :, 0, 0].tolist()
        [1.0, 3.0]
    """
    base = x[..., :-1, :-1]
    return torch.stack([x[..., :-1, 1:] - base, x[..., 1:, :-1] - base], 2)


def grad_fwd_adjoint(z: torch.Tensor) -> torch.Tensor:
    """Exact adjoint of :func:`grad_fwd`: ``(B, C, 2, H-1, W-1) -> (B, C, H, W)``.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> x, z = torch.randn(1, 2, 5, 6, generator=g), torch.randn(1, 2, 2, 4, 5, generator=g)
        >>> bool(torch.isclose((grad_fwd(x) * z).sum(), (x * grad_fwd_adjoint(z)).sum(), atol=1e-5))
        True
    """
    zx, zy = z[:, :, 0], z[:, :, 1]
    B, C, h, w = zx.shape
    out = z.new_zeros(B, C, h + 1, w + 1)
    out[..., :-1, 1:] += zx
    out[..., :-1, :-1] -= zx
    out[..., 1:, :-1] += zy
    out[..., :-1, :-1] -= zy
    return out


def jacobian_fwd(v: torch.Tensor) -> torch.Tensor:
    """Forward differences of a vector field: ``(B, C, 2, h, w) -> (B, C, 4, h-1, w-1)``.

    Components ``(∂ₓv₀, ∂ᵧv₀, ∂ₓv₁, ∂ᵧv₁)`` on the valid grid (:func:`grad_fwd` per component).

    Example:
        >>> jacobian_fwd(torch.zeros(1, 3, 2, 5, 6)).shape
        torch.Size([1, 3, 4, 4, 5])
    """
    B, C = v.shape[:2]
    g = grad_fwd(v.flatten(1, 2))
    return g.reshape(B, C, 4, *g.shape[-2:])


def jacobian_fwd_adjoint(z: torch.Tensor) -> torch.Tensor:
    """Exact adjoint of :func:`jacobian_fwd`: ``(B, C, 4, h-1, w-1) -> (B, C, 2, h, w)``.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> v, z = torch.randn(1, 2, 2, 5, 6, generator=g), torch.randn(1, 2, 4, 4, 5, generator=g)
        >>> lhs = (jacobian_fwd(v) * z).sum()
        >>> bool(torch.isclose(lhs, (v * jacobian_fwd_adjoint(z)).sum(), atol=1e-4))
        True
    """
    B, C = z.shape[:2]
    g = grad_fwd_adjoint(z.reshape(B, 2 * C, 2, *z.shape[-2:]))
    return g.reshape(B, C, 2, *g.shape[-2:])


# ----------------------------------------------------------------------------- colour

_S3, _S2, _S6 = math.sqrt(3.0), math.sqrt(2.0), math.sqrt(6.0)
#: orthonormal RGB -> (luminance, chroma 1, chroma 2) matrix, one row per output channel
OPPONENT = (
    (1 / _S3, 1 / _S3, 1 / _S3),
    (1 / _S2, 0.0, -1 / _S2),
    (1 / _S6, -2 / _S6, 1 / _S6),
)


def opponent(x: torch.Tensor, inverse: bool = False) -> torch.Tensor:
    """RGB ``(B, 3, ...)`` to the orthonormal opponent space ``(Y, C₁, C₂)``; ``inverse`` maps back.

    The matrix is orthonormal: the inverse is also the exact adjoint.

    Example:
        >>> x = torch.rand(1, 3, 4, 4, generator=torch.Generator().manual_seed(0))
        >>> bool(torch.allclose(opponent(opponent(x), inverse=True), x, atol=1e-6))
        True
        >>> [round(v, 6) for v in opponent(torch.ones(1, 3, 1, 1))[0, 1:, 0, 0].tolist()]  # grey: no chroma
        [0.0, 0.0]
    """
    T = torch.tensor(OPPONENT, dtype=x.dtype, device=x.device)
    return torch.einsum("dc,bc...->bd...", T.T if inverse else T, x)


def opponent_grad(x: torch.Tensor) -> torch.Tensor:
    """``∇(T x)``: forward differences of the opponent channels ``(B, 3, 2, H-1, W-1)``."""
    return grad_fwd(opponent(x))


def opponent_grad_adjoint(z: torch.Tensor) -> torch.Tensor:
    """Exact adjoint of :func:`opponent_grad` (``T`` is orthonormal: ``Tᵀ = T⁻¹``)."""
    return opponent(grad_fwd_adjoint(z), inverse=True)


# ----------------------------------------------------------------------------- cliques


def laplacian_clique() -> torch.Tensor:
    """The 5-point Laplacian as a ``(1, 3, 3)`` kernel stack."""
    return torch.tensor([[[0.0, 1.0, 0.0], [1.0, -4.0, 1.0], [0.0, 1.0, 0.0]]])


def gmrf_cliques() -> torch.Tensor:
    """The GMRF's first differences ``x_p − x_{p+s}`` for ``s`` = right, down, down-right, down-left,
    as ``(4, 3, 3)`` kernels (the diagonal ones scaled by ``1/√2``: weight ½ on their squares).

    :class:`PairDifferences` is the GMRF operator itself (every pixel pair inside the image);
    these kernels give its DFT symbol (``srtorch.solvers.precondition``).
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


def btv_cliques(P: int, alpha: float) -> torch.Tensor:
    """Kernels ``α^{|l|+|m|} (δ₀ − δ_{(l,m)})`` for every shift ``(l, m) ≠ (0, 0)`` in ``[−P, P]²``.

    Returns a ``(K, 2P+1, 2P+1)`` stack, ``K = (2P+1)² − 1`` (Farsiu et al. 2004's bilateral TV).

    Example:
        >>> btv_cliques(1, 0.5).shape
        torch.Size([8, 3, 3])
    """
    if P < 1:
        raise ValueError(f"P must be >= 1, got {P}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    ks = []
    n = 2 * P + 1
    for m in range(-P, P + 1):
        for l in range(-P, P + 1):
            if l == 0 and m == 0:
                continue
            k = torch.zeros(n, n)
            k[P, P] = 1.0
            k[P + m, P + l] -= 1.0
            ks.append(alpha ** (abs(l) + abs(m)) * k)
    return torch.stack(ks)


# ----------------------------------------------------------------------------- GMRF pairs

#: the four first-difference directions of the GMRF: (dy, dx, weight on the squared difference)
GMRF_STEPS = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, 0.5), (1, -1, 0.5))


def _shifted(x: torch.Tensor, dy: int, dx: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Views ``(x[p], x[p + (dy, dx)])`` over every pixel pair inside the image (``dy >= 0``)."""
    H, W = x.shape[-2:]
    a = x[..., : H - dy, max(0, -dx) : W - max(0, dx)]
    b = x[..., dy:, max(0, dx) : W - max(0, -dx) if dx < 0 else W]
    return a, b


def _scatter_difference(out: torch.Tensor, d: torch.Tensor, dy: int, dx: int, grad: bool) -> torch.Tensor:
    """``out`` plus the adjoint placement of the pair values ``d`` (``−d`` at ``p``, ``+d`` at ``p + s``).

    In place on the two views of ``out`` (returned), or, under autograd (``grad``), out of place:
    ``d`` padded back to ``(H, W)`` at both places.
    """
    if grad:
        lo, hi = max(0, -dx), max(0, dx)
        return out - nnf.pad(d, (lo, hi, 0, dy)) + nnf.pad(d, (hi, lo, dy, 0))
    oa, ob = _shifted(out, dy, dx)
    oa.sub_(d)
    ob.add_(d)
    return out


def pair_differences(x: torch.Tensor, steps=GMRF_STEPS) -> torch.Tensor:
    """``√w_s (x_{p+s} − x_p)`` at ``p`` for each step, zero where ``p + s`` leaves the image:
    ``(B, C, H, W) -> (B, C, K, H, W)``.

    Example:
        >>> pair_differences(torch.arange(6.0).view(1, 1, 2, 3))[0, 0, 0]
        tensor([[1., 1., 0.],
                [1., 1., 0.]])
    """
    zs = []
    for dy, dx, wt in steps:
        a, b = _shifted(x, dy, dx)
        d = b - a if wt == 1.0 else (b - a) * math.sqrt(wt)
        zs.append(nnf.pad(d, (max(0, -dx), max(0, dx), 0, dy)))  # back to (H, W), at p
    return torch.stack(zs, 2)


def pair_differences_adjoint(z: torch.Tensor, steps=GMRF_STEPS) -> torch.Tensor:
    """Exact adjoint of :func:`pair_differences`: ``(B, C, K, H, W) -> (B, C, H, W)``."""
    grad = torch.is_grad_enabled() and z.requires_grad
    out = z.new_zeros(*z.shape[:2], *z.shape[-2:])
    for i, (dy, dx, wt) in enumerate(steps):
        d, _ = _shifted(z[:, :, i], dy, dx)
        if wt != 1.0:
            d = d * math.sqrt(wt)
        out = _scatter_difference(out, d, dy, dx, grad)
    return out


def pair_differences_normal(x: torch.Tensor, steps=GMRF_STEPS) -> torch.Tensor:
    """``Lᵀ L x`` of :func:`pair_differences` by slicing (a few elementwise passes; autograd-safe)."""
    grad = torch.is_grad_enabled() and x.requires_grad
    out = torch.zeros_like(x)
    for dy, dx, wt in steps:
        a, b = _shifted(x, dy, dx)
        d = b - a if wt == 1.0 else (b - a) * wt
        out = _scatter_difference(out, d, dy, dx, grad)
    return out


def pair_differences_weighted_normal(x: torch.Tensor, u: torch.Tensor, steps=GMRF_STEPS) -> torch.Tensor:
    """``Lᵀ U L x`` of :func:`pair_differences` by slicing, ``u`` ``(B, C|1, K, H, W)`` non-negative
    weights of the differences (at ``p``, as :func:`pair_differences` places them; an expanded view is
    fine): no ``(B, C, K, H, W)`` stack of differences (autograd-safe)."""
    grad = torch.is_grad_enabled() and (x.requires_grad or u.requires_grad)
    out = torch.zeros_like(x)
    for i, (dy, dx, wt) in enumerate(steps):
        a, b = _shifted(x, dy, dx)
        ua, _ = _shifted(u[:, :, i], dy, dx)
        d = (b - a) * ua
        if wt != 1.0:
            d = d * wt
        out = _scatter_difference(out, d, dy, dx, grad)
    return out


def pair_differences_msq(x: torch.Tensor, steps=GMRF_STEPS) -> torch.Tensor:
    """``mean_c (√w_s (x_{p+s} − x_p))²`` at ``p``, zero where ``p + s`` leaves the image:
    ``(B, C, H, W) -> (B, 1, K, H, W)`` (the channel mean square of :func:`pair_differences`,
    without its stack).

    Example:
        >>> x = torch.zeros(1, 2, 2, 2); x[:, 0, :, 1] = 2.0
        >>> pair_differences_msq(x)[0, 0, 0]
        tensor([[2., 0.],
                [2., 0.]])
    """
    B, C, H, W = x.shape
    out = x.new_zeros(B, 1, len(steps), H, W)
    for i, (dy, dx, wt) in enumerate(steps):
        a, b = _shifted(x, dy, dx)
        oa, _ = _shifted(out[:, :, i], dy, dx)
        oa.copy_((b - a).square().mean(1, keepdim=True) * wt)
    return out


def pair_differences_sq(x: torch.Tensor, steps=GMRF_STEPS) -> torch.Tensor:
    """``Σ_s w_s Σ_p (x_{p+s} − x_p)²`` per burst ``(B,)`` without the ``(B, C, K, H, W)`` stack."""
    c = torch.zeros(x.shape[0], dtype=x.dtype, device=x.device)
    for dy, dx, wt in steps:
        a, b = _shifted(x, dy, dx)
        c = c + wt * (b - a).square().flatten(1).sum(1)
    return c


# ----------------------------------------------------------------------------- non-local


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


def shift_stack(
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
    return shift_stack(x, offsets, r) - x.unsqueeze(2)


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


def flat_index(idx: torch.Tensor, offsets: list[tuple[int, int]], r: int) -> torch.Tensor:
    """Offset numbers ``(B, 1, M, H, W)`` to flat indices of ``p + k`` in the ``r``-padded image."""
    H, W = idx.shape[-2:]
    off = torch.tensor(offsets, dtype=torch.long, device=idx.device)
    dy, dx = off[:, 0][idx], off[:, 1][idx]
    rows = torch.arange(H, device=idx.device).view(H, 1) + r
    cols = torch.arange(W, device=idx.device).view(1, W) + r
    return ((rows + dy) * (W + 2 * r) + cols + dx).flatten(-2)


def gather_diff(x: torch.Tensor, fi: torch.Tensor, r: int) -> torch.Tensor:
    """``x_{p+k_m(p)} − x_p`` for a compact neighbour list: ``(B, C, H, W) -> (B, C, M, H, W)``."""
    B, C, H, W = x.shape
    M = fi.shape[2]
    xp = nnf.pad(x, (r, r, r, r)).flatten(2).unsqueeze(2).expand(B, C, M, -1)
    g = torch.gather(xp, 3, fi.expand(B, C, M, H * W)).view(B, C, M, H, W)
    return g - x.unsqueeze(2)


def gather_diff_adjoint(z: torch.Tensor, fi: torch.Tensor, r: int) -> torch.Tensor:
    """Exact adjoint of :func:`gather_diff`: ``(B, C, M, H, W) -> (B, C, H, W)``."""
    B, C, M, H, W = z.shape
    Hp, Wp = H + 2 * r, W + 2 * r
    out = z.new_zeros(B, C, Hp * Wp).scatter_add(
        2, fi.expand(B, C, M, H * W).reshape(B, C, M * H * W), z.reshape(B, C, M * H * W)
    )
    return out.view(B, C, Hp, Wp)[..., r : r + H, r : r + W] - z.sum(2)


# ----------------------------------------------------------------------------- operator classes


class Identity(LinearOperator):
    """``L = I`` (the ridge prior ``‖x‖²``)."""

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return x

    def A_adjoint(self, z: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return z


class Gradient(LinearOperator):
    """Forward differences on the valid grid (:func:`grad_fwd`): ``(B, C, H, W) -> (B, C, 2, H-1, W-1)``."""

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return grad_fwd(x)

    def A_adjoint(self, z: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return grad_fwd_adjoint(z)


class Jacobian(LinearOperator):
    """Forward differences of a vector field (:func:`jacobian_fwd`).

    ``(B, C, 2, h, w) -> (B, C, 4, h-1, w-1)``.
    """

    def A(self, v: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return jacobian_fwd(v)

    def A_adjoint(self, z: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return jacobian_fwd_adjoint(z)


class Opponent(LinearOperator):
    """The orthonormal RGB -> ``(Y, C₁, C₂)`` transform (:func:`opponent`); ``(B, 3, ...)``."""

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return opponent(x)

    def A_adjoint(self, z: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return opponent(z, inverse=True)


class OpponentGradient(LinearOperator):
    """``∇(T x)`` (:func:`opponent_grad`): ``(B, 3, H, W) -> (B, 3, 2, H-1, W-1)``."""

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return opponent_grad(x)

    def A_adjoint(self, z: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return opponent_grad_adjoint(z)


class Cliques(LinearOperator):
    """A stack of small difference kernels applied per channel over the valid region.

    ``A``: ``(B, C, H, W) -> (B, C, K, H-k+1, W-k+1)``; ``A_adjoint`` is its exact
    transpose (a transposed convolution).

    Example:
        >>> op = Cliques(laplacian_clique())
        >>> x, z = torch.randn(2, 3, 6, 7), torch.randn(2, 3, 1, 4, 5)
        >>> bool(torch.isclose((op.A(x) * z).sum(), (x * op.A_adjoint(z)).sum(), atol=1e-4))
        True
    """

    def __init__(self, kernels: torch.Tensor) -> None:
        super().__init__()
        if kernels.dim() != 3 or kernels.shape[-1] != kernels.shape[-2]:
            raise ValueError(f"kernels must be (K, k, k), got {tuple(kernels.shape)}")
        self.kernels = kernels

    def _k(self, x: torch.Tensor) -> torch.Tensor:
        return self.kernels.to(dtype=x.dtype, device=x.device).unsqueeze(1)

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        B, C, H, W = x.shape
        k = self.kernels.shape[-1]
        if H < k or W < k:
            raise ShapeError(f"the image ({H}x{W}) is smaller than the prior's {k}x{k} clique window")
        z = nnf.conv2d(x.reshape(B * C, 1, H, W), self._k(x))
        return z.view(B, C, *z.shape[1:])

    def A_adjoint(self, z: torch.Tensor) -> torch.Tensor:  # noqa: N802
        B, C, K, h, w = z.shape
        x = nnf.conv_transpose2d(z.reshape(B * C, K, h, w), self._k(z))
        return x.view(B, C, *x.shape[-2:])

    # the names of the first version (``CliqueOperator``), kept for callers
    def apply(self, x: torch.Tensor) -> torch.Tensor:
        return self.A(x)

    def adjoint(self, z: torch.Tensor) -> torch.Tensor:
        return self.A_adjoint(z)


class PairDifferences(LinearOperator):
    """The GMRF operator: ``√w_s (x_{p+s} − x_p)`` over every pixel pair inside the image.

    Four directions (right, down, down-right, down-left; the diagonals with weight ½ on
    their squares), zero-filled where ``p + s`` leaves the image: ``(B, C, H, W) ->
    (B, C, 4, H, W)``. ``A_adjoint_A`` is evaluated by slicing (no stack), as the CG
    solvers use it.
    """

    def __init__(self, steps=GMRF_STEPS) -> None:
        super().__init__()
        self.steps = tuple(steps)

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return pair_differences(x, self.steps)

    def A_adjoint(self, z: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return pair_differences_adjoint(z, self.steps)

    def A_adjoint_A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return pair_differences_normal(x, self.steps)

    def A_adjoint_U_A(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:  # noqa: N802
        """``Lᵀ diag(u) L x`` without the stack (:func:`pair_differences_weighted_normal`)."""
        return pair_differences_weighted_normal(x, u, self.steps)

    def channel_msq(self, x: torch.Tensor) -> torch.Tensor:
        """``mean_c (L x)²`` ``(B, 1, K, H, W)`` without the stack (:func:`pair_differences_msq`)."""
        return pair_differences_msq(x, self.steps)

    def sq_norm(self, x: torch.Tensor) -> torch.Tensor:
        """``‖L x‖²`` per burst ``(B,)`` without the stack."""
        return pair_differences_sq(x, self.steps)


class NonlocalDifferences(LinearOperator):
    """``L x = D P x``: non-local differences of ``P x`` (luminance ``Σ x_c / √C`` or all channels).

    ``D`` takes ``(P x)_{p+k} − (P x)_p`` for every offset of the half search window
    (:func:`nonlocal_offsets`), zero-filled outside: ``(B, C, H, W) -> (B, C', K, H, W)``;
    with ``index`` (flat indices of a compact neighbour list, ``(B, 1, M, H·W)``) only
    those ``M`` pairs per pixel: ``(B, C', M, H, W)``. ``in_channels`` (``C``) is needed by
    the adjoint of ``"luma"`` (or pass ``C`` to :meth:`A_adjoint`).
    """

    def __init__(
        self,
        offsets: list[tuple[int, int]],
        channels: str = "luma",
        index: torch.Tensor | None = None,
        radius: int | None = None,
        in_channels: int | None = None,
    ) -> None:
        super().__init__()
        if channels not in ("luma", "all"):
            raise ValueError(f"nonlocal channels must be 'luma' or 'all', got {channels!r}")
        self.offsets = list(offsets)
        self.channels = channels
        self.index = index
        self.radius = max(max(abs(dy), abs(dx)) for dy, dx in self.offsets) if radius is None else int(radius)
        self.in_channels = in_channels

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

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        if self.index is not None:
            return gather_diff(self.project(x), self.index, self.radius)
        return nonlocal_diff(self.project(x), self.offsets)

    def A_adjoint(self, z: torch.Tensor, C: int | None = None) -> torch.Tensor:  # noqa: N802
        C = self.in_channels if C is None else C
        if C is None:
            if self.channels == "luma":
                raise ValueError("NonlocalDifferences(channels='luma').A_adjoint needs in_channels (or C)")
            C = z.shape[1]
        if self.index is not None:
            return self.project_adjoint(gather_diff_adjoint(z, self.index, self.radius), C)
        return self.project_adjoint(nonlocal_diff_adjoint(z, self.offsets), C)
