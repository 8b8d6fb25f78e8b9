"""Certainty (weight) functions of pixel intensities for photometric registration and HDR.

* :func:`certainty_hat_Gevrekci2009`: the dissertation's piecewise-linear certainty
  (Gevrekci 2009, Fig. 22): 0 at both ends of the range, 1 between the breakpoints
  15 and 240 (of 255), linear in between.
* :func:`certainty_hat_Debevec1997`: the triangle ("hat") of Debevec & Malik 1997,
  ``w(z) = z - z_min`` below the middle, ``z_max - z`` above, scaled to peak 1.
* :func:`certainty_crf_derivative`: the sensitivity of the response,
  ``c(z) = dz / d log E = g(z) / g'(z)`` with ``g = f^-1`` (Mann's certainty 1.24,
  Mitsunaga & Nayar's weight 1.20), scaled to peak 1 per channel.
* :func:`mapping_noise_weights`: the inverse noise variance of intensities pushed through a
  mapping table (an IMF into the reference's range), relative to unmapped ones: ``1 / g'(z)²``
  (not a certainty on [0, 1]: it exceeds 1 where the mapping compresses).

Convention:
    Intensities ``z`` are the camera's encoded values on [0, 1] (the dissertation's
    0..255 breakpoints are taken as ``T / 255``). Weights lie in [0, 1], same shape,
    device and dtype as ``z``; values outside [0, 1] get weight 0.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch

from srtorch.core.checks import check_tensor
from srtorch.core.registry import Registry

__all__ = [
    "CERTAINTY_FUNCTIONS",
    "certainty",
    "certainty_crf_derivative",
    "certainty_hat_Debevec1997",
    "certainty_hat_Gevrekci2009",
    "certainty_uniform",
    "mapping_noise_weights",
]

#: name -> certainty function ``w(z)`` on [0, 1] (``"crf"`` needs a response; see :func:`certainty`).
CERTAINTY_FUNCTIONS: Registry[Callable[..., torch.Tensor]] = Registry("certainty function")


@CERTAINTY_FUNCTIONS.register("hat")
def certainty_hat_Gevrekci2009(
    z: torch.Tensor, low: float = 15.0 / 255.0, high: float = 240.0 / 255.0
) -> torch.Tensor:
    """Piecewise-linear certainty: 0 at 0 and 1, 1 on ``[low, high]`` (Gevrekci 2009, Fig. 22).

    ``w(z) = z / low`` for ``z < low``, ``1`` on ``[low, high]``, ``(1 - z) / (1 - high)``
    above ``high``; 0 outside [0, 1].

    Args:
        z: intensities on [0, 1].
        low: lower breakpoint (dissertation: 15/255).
        high: upper breakpoint (dissertation: 240/255).

    Example:
        >>> certainty_hat_Gevrekci2009(torch.tensor([0.0, 7.5 / 255, 0.5, 1.0])).tolist()
        [0.0, 0.5, 1.0, 0.0]
    """
    check_tensor(z, "z")
    if not 0.0 < low < high < 1.0:
        raise ValueError(f"breakpoints must satisfy 0 < low < high < 1, got low={low}, high={high}")
    w = torch.minimum(z / low, (1.0 - z) / (1.0 - high)).clamp(0.0, 1.0)
    return torch.where((z >= 0) & (z <= 1), w, torch.zeros_like(w))


@CERTAINTY_FUNCTIONS.register("debevec")
def certainty_hat_Debevec1997(z: torch.Tensor) -> torch.Tensor:
    """Debevec & Malik's triangle weight, scaled to peak 1 at mid-range: ``1 - |2z - 1|``.

    Reference: P. E. Debevec, J. Malik, "Recovering high dynamic range radiance maps
    from photographs", SIGGRAPH 1997, doi:10.1145/258734.258884 (eq. 4).

    Example:
        >>> certainty_hat_Debevec1997(torch.tensor([0.0, 0.25, 0.5, 1.0])).tolist()
        [0.0, 0.5, 1.0, 0.0]
    """
    check_tensor(z, "z")
    return (1.0 - (2.0 * z - 1.0).abs()).clamp(0.0, 1.0)


@CERTAINTY_FUNCTIONS.register("uniform")
def certainty_uniform(z: torch.Tensor) -> torch.Tensor:
    """Unit weight everywhere on [0, 1] (0 outside): the "no certainty" baseline.

    Example:
        >>> certainty_uniform(torch.tensor([0.0, 0.5, 1.5])).tolist()
        [1.0, 1.0, 0.0]
    """
    check_tensor(z, "z")
    return ((z >= 0) & (z <= 1)).to(z.dtype)


def certainty_crf_derivative(z: torch.Tensor, inverse_lut: torch.Tensor) -> torch.Tensor:
    """Response sensitivity ``c(z) = dz / d ln E = g(z) / g'(z)``, scaled to peak 1 per channel.

    ``g = f^-1`` is given as a table (``(C, K)``, strictly increasing, positive except
    possibly at ``z = 0``); ``g'`` is its central difference. Mann's certainty (1.24)
    and Mitsunaga & Nayar's weight (1.20) are this function. The end knots get
    weight 0 (saturation / black level cannot be inverted), and so do flat runs of the
    table (``g' = 0``: the level says nothing about the exposure).

    Args:
        z: intensities on [0, 1] with channels at axis -3.
        inverse_lut: ``(C, K)`` table of ``g`` at ``k / (K - 1)``.

    Example:
        >>> g = torch.linspace(0, 1, 256).pow(2.2)[None]          # gamma 2.2 camera
        >>> w = certainty_crf_derivative(torch.tensor([[[0.1, 0.5, 0.9]]]), g)
        >>> bool(w[0, 0, 0] < w[0, 0, 1] < w[0, 0, 2])            # z / 2.2 grows with z
        True
    """
    from srtorch.photometric.lut import apply_lut

    check_tensor(inverse_lut, "inverse_lut")
    K = inverse_lut.shape[-1]
    g = inverse_lut
    dg = torch.empty_like(g)
    dg[..., 1:-1] = (g[..., 2:] - g[..., :-2]) * ((K - 1) / 2.0)
    dg[..., 0] = dg[..., 1]
    dg[..., -1] = dg[..., -2]
    flat = dg <= g[..., -1:].abs() * 1e-9  # no slope: no information (not infinite certainty)
    c = torch.where(flat, torch.zeros_like(g), g.clamp_min(0) / dg.clamp_min(torch.finfo(g.dtype).tiny))
    c[..., 0] = 0.0
    c[..., -1] = 0.0
    c = c / c.amax(dim=-1, keepdim=True).clamp_min(torch.finfo(g.dtype).tiny)
    w = apply_lut(z, c.to(z.dtype) if z.is_floating_point() else c)
    return torch.where((z >= 0) & (z <= 1), w, torch.zeros_like(w))


def certainty(
    z: torch.Tensor,
    kind: str | Callable[[torch.Tensor], torch.Tensor] = "hat",
    inverse_lut: torch.Tensor | None = None,
) -> torch.Tensor:
    """Front door: certainty ``w(z)`` by name or callable.

    Names: ``hat``, ``debevec``, ``uniform``, ``crf``, ``crf2``, ``debevec_crf``.

    ``"crf"`` is :func:`certainty_crf_derivative` and needs ``inverse_lut``;
    ``"crf2"`` is its square (the inverse variance of ``ln g(z)`` for constant noise
    on ``z``); ``"debevec_crf"`` is Debevec's hat times it (the response slope, with
    the ends of the range suppressed). All three need ``inverse_lut``.

    Example:
        >>> certainty(torch.tensor([0.5]), "debevec").tolist()
        [1.0]
        >>> try:
        ...     certainty(torch.tensor([0.5]), "gauss")
        ... except ValueError as e:
        ...     print(e)
        unknown certainty function 'gauss'; choose one of: crf, crf2, debevec, debevec_crf, hat, uniform
    """
    if callable(kind):
        return kind(z)
    if kind in ("crf", "crf2", "debevec_crf"):
        if inverse_lut is None:
            raise ValueError(f"certainty {kind!r} needs the inverse response table (inverse_lut)")
        w = certainty_crf_derivative(z, inverse_lut)
        if kind == "crf2":
            return w**2
        return w * certainty_hat_Debevec1997(z) if kind == "debevec_crf" else w
    if kind not in list(CERTAINTY_FUNCTIONS):  # Registry.__contains__ raises on a miss
        from srtorch.core.checks import check_choice

        check_choice(kind, [*CERTAINTY_FUNCTIONS, "crf", "crf2", "debevec_crf"], "certainty function")
    return CERTAINTY_FUNCTIONS[kind](z)


def mapping_noise_weights(
    z: torch.Tensor, lut: torch.Tensor, *, floor: float = 0.5, smooth: int = 9, max_weight: float = math.inf
) -> torch.Tensor:
    """Inverse noise variance of ``g(z)`` relative to that of ``z``: ``w = 1 / max(g'(z), floor)²``.

    A frame mapped into the reference's tonal range by an intensity mapping function ``g`` (IMF,
    :mod:`srtorch.photometric.imf`) carries its own noise and quantisation step times the slope: a
    dark frame mapped up by ``g' = 1.9`` (a quarter of the exposure through a gamma-2.2 response) is
    ``1.9²`` times noisier than the reference, a bright frame compressed by ``g' = 0.5`` four times
    cleaner. Weighting each mapped pixel by ``1 / g'(z)²`` (first-order error propagation, for a
    camera whose noise on ``z`` is the same in every frame) makes the weighted least squares the
    maximum-likelihood fit in the reference's noise units (the CRF-derivative certainties of HDR
    merging, Mann 2000 / Mitsunaga-Nayar 1999, here on the IMF).

    ``g'`` is the table's central difference box-smoothed over ``smooth`` knots (estimated IMFs are
    staircases), evaluated at ``z``; ``floor`` bounds the weight where the table is flat (``g' -> 0``
    where the reference saturates: the weight would be unbounded), and ``max_weight`` caps it
    (``1``: frames are down-weighted where noisier than the reference, never trusted above it).

    Args:
        z: observed intensities on [0, 1], channels at axis -3 (``(C, h, w)`` or ``(N, C, h, w)``).
        lut: ``(C, K)`` or ``(N, C, K)`` mapping tables at ``k / (K - 1)``
            (:func:`~srtorch.photometric.lut.apply_lut`).
        floor: smallest slope counted (``> 0``).
        smooth: odd box width in knots (``1``: none).
        max_weight: cap of the weight (``> 0``; ``inf``: none beyond ``1 / floor²``).

    Returns:
        Weights, the shape and dtype of ``z``, in ``(0, min(max_weight, 1 / floor²)]``.

    Example:
        >>> lut = (torch.linspace(0, 1, 256) * 2).clamp(max=1)[None]     # a frame at half the exposure
        >>> round(float(mapping_noise_weights(torch.tensor([[[0.2]]]), lut)), 3)   # twice the noise
        0.25
        >>> lut = torch.linspace(0, 1, 256)[None] / 2                      # twice the exposure
        >>> round(float(mapping_noise_weights(torch.tensor([[[0.2]]]), lut)), 3)   # half the noise
        4.0
        >>> round(float(mapping_noise_weights(torch.tensor([[[0.2]]]), lut, max_weight=1.0)), 3)
        1.0
    """
    import torch.nn.functional as Fn

    from srtorch.photometric.lut import apply_lut

    check_tensor(z, "z")
    check_tensor(lut, "lut")
    if not floor > 0:
        raise ValueError(f"floor must be > 0, got {floor}")
    if isinstance(smooth, bool) or int(smooth) != smooth or smooth < 1 or int(smooth) % 2 == 0:
        raise ValueError(f"smooth must be an odd integer >= 1, got {smooth!r}")
    if not max_weight > 0:
        raise ValueError(f"max_weight must be > 0, got {max_weight}")
    t = lut.to(device=z.device, dtype=z.dtype)
    L = t.shape[-1]
    slope = torch.gradient(t, dim=-1)[0] * (L - 1)
    k = int(smooth)
    if k > 1:
        box = torch.ones(1, 1, k, dtype=slope.dtype, device=slope.device) / k
        flat = slope.reshape(-1, 1, L)
        slope = Fn.conv1d(Fn.pad(flat, (k // 2, k // 2), mode="replicate"), box).reshape(slope.shape)
    w = apply_lut(z, slope.clamp_min(0)).clamp_min(float(floor)).square().reciprocal()
    return w.clamp(max=max_weight) if math.isfinite(max_weight) else w
