"""Penalties ``φ`` of a prior ``φ(L x)``: value, gradient, proximal map and IRLS reweighting.

A penalty acts elementwise (or per group of elements) on ``z = L x``; the prior's weight
``μ`` (per burst, ``(B,)``) multiplies it. Each penalty states its cost *with* its own
constant (``½ μ Σ z²`` for the quadratic, ``μ Σ |z|`` for L1), as the papers write them.

==================  ====================================  ==========================  =====================
penalty             ``cost(z, μ)``                        IRLS weights ``u``          ``prox(v, t)``
==================  ====================================  ==========================  =====================
:class:`Quadratic`  ``½ μ Σ u z²``                        ``None`` (quadratic)        ``v / (1 + t)``
:class:`Huber`      ``½ μ Σ ρ_T(z)`` (Schultz-Stevenson)  ``min(1, T/|z|)``           closed form
:class:`L1`         ``μ Σ |z|``                           ``1 / max(|z|, ε)``         soft threshold
:class:`GroupL2`    ``μ Σ_g w_g √(Σ_{i∈g} z_i² + ε²)``    ``w_g / √(·)`` per element  group shrink (ε = 0)
:class:`Charbonnier` ``μ ε² Σ_g n_g (√(1 + m_g²/ε²) − 1)`` ``1 / √(1 + m_g²/ε²)``      Newton on ``m_g``
==================  ====================================  ==========================  =====================

(:class:`Charbonnier`: ``m_g² = mean_{i∈g} z_i²`` over a group of ``n_g`` elements, e.g. the colour
channels of one difference; quadratic, ``½ μ Σ z²``, for ``m ≪ ε``, linear for ``m ≫ ε``.)

The IRLS weights ``u`` define the quadratic majoriser ``½ μ Σ u z²`` (plus a constant)
that touches the penalty at the current ``z`` with the same gradient (the lagged
diffusivity of Vogel & Oman 1996; the half-quadratic scheme of Geman & Yang 1995).

Example:
    >>> z = torch.tensor([[0.5, -3.0]])
    >>> Huber(1.0).cost(z, torch.ones(1)), L1().prox(z, 1.0)
    (tensor([2.6250]), tensor([[ 0., -2.]]))
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from srtorch.objectives._batch import bsum

__all__ = [
    "L1",
    "Charbonnier",
    "GroupL2",
    "Huber",
    "Penalty",
    "Quadratic",
    "groups_to_channels",
    "huber",
    "lumchrom_penalty",
]


def huber(d: torch.Tensor, T: float) -> torch.Tensor:
    """Huber function of Schultz & Stevenson: ``d²`` if ``|d| <= T`` else ``2T|d| − T²``.

    Example:
        >>> huber(torch.tensor([0.5, 3.0]), 1.0)
        tensor([0.2500, 5.0000])
    """
    a = d.abs()
    return torch.where(a <= T, d * d, 2 * T * a - T * T)


class Penalty:
    """Base class: ``cost(z, mu)`` per burst ``(B,)``; ``grad(z)`` = ``∂φ/∂z`` (without ``μ``;
    with the constant of ``cost``: ``cost = ½ μ Σ ρ`` has ``grad = ½ ρ'``); ``prox(v, t)`` =
    ``argmin_z φ(z) + ‖z − v‖² / (2t)``; ``irls_weights(z)`` (``None``: quadratic)."""

    quadratic = False

    def cost(self, z: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def grad(self, z: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def prox(self, v: torch.Tensor, t: float | torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def irls_weights(self, z: torch.Tensor) -> torch.Tensor | None:
        raise NotImplementedError


class Quadratic(Penalty):
    """``φ(z) = ½ Σ z²`` (Tikhonov, GMRF, ridge)."""

    quadratic = True

    def cost(self, z: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
        return 0.5 * mu * bsum(z * z)

    def grad(self, z: torch.Tensor) -> torch.Tensor:
        return z

    def prox(self, v: torch.Tensor, t: float | torch.Tensor) -> torch.Tensor:
        return v / (1 + t)

    def irls_weights(self, z: torch.Tensor) -> None:
        return None


class Huber(Penalty):
    """``φ(z) = ½ Σ ρ_T(z)``, ``ρ_T`` of :func:`huber` (Schultz & Stevenson 1996); ``T`` on [0, 1]."""

    def __init__(self, T: float) -> None:
        if not T > 0:
            raise ValueError(f"T must be > 0, got {T}")
        self.T = float(T)

    def cost(self, z: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
        return 0.5 * mu * bsum(huber(z, self.T))

    def grad(self, z: torch.Tensor) -> torch.Tensor:
        return z.clamp(-self.T, self.T)  # ½ ρ_T'(z)

    def prox(self, v: torch.Tensor, t: float | torch.Tensor) -> torch.Tensor:
        T = self.T
        small = v / (1 + t)
        return torch.where(small.abs() <= T, small, v - t * T * torch.sign(v))

    def irls_weights(self, z: torch.Tensor) -> torch.Tensor:
        a = z.abs()
        T = self.T
        return torch.where(a <= T, torch.ones_like(a), T / a.clamp_min(T))


class L1(Penalty):
    """``φ(z) = Σ |z|`` (bilateral TV, the robust L1 data term of Farsiu et al. 2004); ``eps`` floors
    the IRLS weights."""

    def __init__(self, eps: float = 1e-6) -> None:
        self.eps = float(eps)

    def cost(self, z: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
        return mu * bsum(z.abs())

    def grad(self, z: torch.Tensor) -> torch.Tensor:
        return torch.sign(z)  # a subgradient

    def prox(self, v: torch.Tensor, t: float | torch.Tensor) -> torch.Tensor:
        return torch.sign(v) * (v.abs() - t).clamp_min(0)

    def irls_weights(self, z: torch.Tensor) -> torch.Tensor:
        return 1.0 / z.abs().clamp_min(self.eps)


class GroupL2(Penalty):
    """``φ(z) = Σ_g w_g √(‖z_g‖² + ε²)``: (colour / luminance-chroma) total variation and TGV.

    Args:
        eps: smoothing ``ε > 0`` (``0`` only for :meth:`prox`).
        group_sq: ``z -> ‖z_g‖²`` per group, e.g. the sum over the gradient components
            (default: components dim 2 and channels dim 1, the coupled colour TV).
        expand: group values back to the shape of ``z``'s channels (default: broadcast).
        group_weight: ``w_g`` broadcasting against ``group_sq(z)``, or ``None``.
    """

    def __init__(
        self,
        eps: float,
        group_sq: Callable[[torch.Tensor], torch.Tensor] | None = None,
        expand: Callable[[torch.Tensor], torch.Tensor] | None = None,
        group_weight: torch.Tensor | None = None,
    ) -> None:
        self.eps = float(eps)
        self.group_sq = group_sq or (lambda z: z.pow(2).sum(2, keepdim=True).sum(1, keepdim=True))
        self.expand = expand or (lambda u: u)
        self.group_weight = group_weight

    def magnitude(self, z: torch.Tensor) -> torch.Tensor:
        """``√(‖z_g‖² + ε²)`` per group (without ``w_g``)."""
        return (self.group_sq(z) + self.eps * self.eps).sqrt()

    def _weighted(self, m: torch.Tensor) -> torch.Tensor:
        return m if self.group_weight is None else m * self.group_weight

    def cost(self, z: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
        return mu * bsum(self._weighted(self.magnitude(z)))

    def grad(self, z: torch.Tensor) -> torch.Tensor:
        return self.irls_weights(z) * z

    def irls_weights(self, z: torch.Tensor) -> torch.Tensor:
        u = 1.0 / self.magnitude(z)
        return self.expand(self._weighted(u))

    def prox(self, v: torch.Tensor, t: float | torch.Tensor) -> torch.Tensor:
        if self.eps != 0:
            raise ValueError("GroupL2.prox is the group soft threshold of eps = 0")
        n = self.group_sq(v).sqrt()
        w = 1.0 if self.group_weight is None else self.group_weight
        shrink = (1 - t * w / n.clamp_min(torch.finfo(v.dtype).tiny)).clamp_min(0)
        return self.expand(shrink) * v


# ----------------------------------------------------------------------------- colour TV


def groups_to_channels(u: torch.Tensor) -> torch.Tensor:
    """Per-group weights ``(B, 2, ...)`` (luminance, joint chroma) to the 3 opponent channels."""
    return torch.cat([u[:, :1], u[:, 1:2].expand(-1, 2, -1, -1, -1)], 1)


def _sq_lumchrom(z: torch.Tensor) -> torch.Tensor:
    g2 = z.pow(2).sum(2, keepdim=True)
    return torch.cat([g2[:, :1], g2[:, 1:].sum(1, keepdim=True)], 1)


def _sq_all(z: torch.Tensor) -> torch.Tensor:
    return z.pow(2).sum((1, 2), keepdim=True)[:, 0:1]


def lumchrom_penalty(eps: float, channels: int, group_weight: torch.Tensor | None = None) -> GroupL2:
    """The luminance / chroma TV penalty on ``∇(T x)`` (``channels == 3``: two groups, luminance
    and the joint chroma pair, weights ``group_weight`` ``(1, 2, 1, 1, 1)``) or, for other channel
    counts, one coupled magnitude on ``∇x``."""
    if channels == 3:
        return GroupL2(eps, _sq_lumchrom, groups_to_channels, group_weight)
    return GroupL2(eps, _sq_all)


# ----------------------------------------------------------------------------- Charbonnier


class Charbonnier(Penalty):
    """``φ(z) = ε² Σ_g n_g (√(1 + m_g²/ε²) − 1)``, ``m_g² = mean_{i∈g} z_i²``: the edge-preserving
    Charbonnier (pseudo-Huber) penalty, normalised so that it is the quadratic ``½ Σ z²`` for small
    ``z`` (the same ``μ`` as a GMRF) and ``ε m_g n_g`` (linear, TV-like) across edges ``m ≫ ε``.

    Its IRLS weights ``u = 1 / √(1 + m_g²/ε²)`` lie in ``(0, 1]``: the lagged-diffusivity majoriser
    ``½ μ Σ u z²`` is the GMRF with the differences across edges down-weighted (Charbonnier et al.
    1997, "Deterministic edge-preserving regularization in computed imaging", IEEE TIP 6(2),
    doi:10.1109/83.551699).

    Args:
        eps: the edge scale ``ε > 0``: a number, or per-burst values ``(B,)`` (a tensor).
        coupled: one magnitude per difference over the channels (dim 1 of ``z``: an edge is an edge
            in every colour channel), else elementwise (``n_g = 1``).

    Example:
        >>> phi = Charbonnier(0.1)
        >>> z = torch.tensor([[[0.001], [1.0]]])  # (B, C, 1): a flat difference and an edge
        >>> [round(float(v), 4) for v in phi.irls_weights(z).flatten()]
        [1.0, 0.0995]
    """

    def __init__(self, eps: float | torch.Tensor, *, coupled: bool = False) -> None:
        if isinstance(eps, torch.Tensor):
            if not bool((eps > 0).all()):
                raise ValueError(f"eps must be > 0, got {eps.tolist()}")
        elif not eps > 0:
            raise ValueError(f"eps must be > 0, got {eps}")
        self.eps = eps
        self.coupled = bool(coupled)

    def _eps(self, z: torch.Tensor) -> torch.Tensor | float:
        if isinstance(self.eps, torch.Tensor):
            return self.eps.to(dtype=z.dtype, device=z.device).view(-1, *([1] * (z.dim() - 1)))
        return float(self.eps)

    def _msq(self, z: torch.Tensor) -> tuple[torch.Tensor, int]:
        """``(m_g², n_g)``: the mean square over the group (channels, dim 1) or ``z²``."""
        if self.coupled and z.dim() > 1:
            return z.pow(2).mean(1, keepdim=True), z.shape[1]
        return z * z, 1

    def _root(self, z: torch.Tensor) -> torch.Tensor:
        m2, _ = self._msq(z)
        e = self._eps(z)
        return (1 + m2 / (e * e)).sqrt()

    def cost(self, z: torch.Tensor, mu: torch.Tensor) -> torch.Tensor:
        m2, n = self._msq(z)
        # ε²(√(1 + m²/ε²) − 1) = m² / (√(1 + m²/ε²) + 1): no cancellation for small m
        return mu * n * bsum(m2 / (self._root(z) + 1))

    def grad(self, z: torch.Tensor) -> torch.Tensor:
        return self.irls_weights(z) * z

    def irls_weights(self, z: torch.Tensor) -> torch.Tensor:
        u = 1.0 / self._root(z)
        return u.expand_as(z) if self.coupled and z.dim() > 1 else u

    def weights_from_msq(self, msq: torch.Tensor) -> torch.Tensor:
        """The IRLS weights ``1 / √(1 + m²/ε²)`` from the group mean squares ``m²`` (e.g.
        :meth:`srtorch.operators.priors.PairDifferences.channel_msq`; shape of ``msq``)."""
        e = self._eps(msq)
        return torch.rsqrt(1 + msq / (e * e))

    def prox(self, v: torch.Tensor, t: float | torch.Tensor) -> torch.Tensor:
        """``argmin_z φ(z) + ‖z − v‖² / (2t)``: ``z = (r / m_v) v`` per group, the magnitude ``r`` of
        ``r/√(1 + r²/ε²) + (r − m_v)/t = 0`` by Newton's method from the quadratic's ``m_v/(1 + t)``
        (a lower bound; the function is convex in ``r``)."""
        m2, _ = self._msq(v)
        n = m2.sqrt()
        e = self._eps(v)
        tt = t if not isinstance(t, torch.Tensor) else t.to(v.dtype).view(-1, *([1] * (v.dim() - 1)))
        r = n / (1 + tt)
        for _ in range(30):
            s = (1 + r * r / (e * e)).sqrt()
            f = r / s + (r - n) / tt
            fp = 1 / (s * s * s) + 1 / tt
            r = torch.minimum(torch.maximum(r - f / fp, n / (1 + tt)), n)
        scale = torch.where(n > 0, r / n.clamp_min(torch.finfo(v.dtype).tiny), torch.zeros_like(n))
        return scale * v
