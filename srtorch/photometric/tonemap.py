"""Display of radiance maps: the dissertation's gamma curve and Reinhard's global operator.

* :func:`tonemap_gamma`: ``d = (q / s)^gamma``, clipped to [0, 1], with the scale
  ``s`` a high percentile of the luminance (Gevrekci 2009 used gamma 0.5 to show its
  radiance results).
* :func:`tonemap_reinhard`: the global operator of Reinhard et al., "Photographic
  tone reproduction for digital images", SIGGRAPH 2002, doi:10.1145/566654.566575:
  ``L_m = a L / L_avg`` (log-average luminance), ``L_d = L_m (1 + L_m / L_white^2) / (1 + L_m)``,
  colours scaled by ``L_d / L``, then encoded with ``gamma`` for display.

Convention:
    Radiance ``(B, C, H, W)`` linear, >= 0 (C = 3: Rec. 709 luminance weights; other C:
    the channel mean). Output: display-encoded ``(B, C, H, W)`` on [0, 1].
"""

from __future__ import annotations

import torch

from srtorch.core.checks import check_finite, check_shape

__all__ = ["luminance", "tonemap_gamma", "tonemap_reinhard"]


def luminance(radiance: torch.Tensor) -> torch.Tensor:
    """``(B, 1, H, W)`` luminance: Rec. 709 weights for 3 channels, else the channel mean.

    Example:
        >>> luminance(torch.ones(1, 3, 2, 2)).shape
        torch.Size([1, 1, 2, 2])
    """
    check_shape(radiance, "B C H W", name="radiance")
    if radiance.shape[1] == 3:
        wts = torch.tensor([0.2126, 0.7152, 0.0722], dtype=radiance.dtype, device=radiance.device)
        return (radiance * wts.view(1, 3, 1, 1)).sum(1, keepdim=True)
    return radiance.mean(1, keepdim=True)


def tonemap_gamma(radiance: torch.Tensor, gamma: float = 0.5, percentile: float = 99.0) -> torch.Tensor:
    """``clip((q / s)^gamma, 0, 1)``, ``s`` = the ``percentile`` of each image's luminance.

    Example:
        >>> out = tonemap_gamma(torch.rand(1, 3, 8, 8) * 100)
        >>> float(out.min()) >= 0 and float(out.max()) <= 1
        True
    """
    check_shape(radiance, "B C H W", name="radiance")
    check_finite(radiance, "radiance")
    if not 0 < percentile <= 100:
        raise ValueError(f"percentile must be in (0, 100], got {percentile}")
    L = luminance(radiance).flatten(1)
    s = torch.quantile(L, percentile / 100.0, dim=1).clamp_min(torch.finfo(radiance.dtype).tiny)
    return (radiance.clamp_min(0) / s.view(-1, 1, 1, 1)).pow(gamma).clamp(0, 1)


def tonemap_reinhard(
    radiance: torch.Tensor,
    key: float = 0.18,
    white: float | None = None,
    gamma: float = 1.0 / 2.2,
    eps: float = 1e-6,
) -> torch.Tensor:
    """Reinhard et al. 2002 global operator, display-encoded with ``gamma``.

    Args:
        radiance: ``(B, C, H, W)`` linear radiance.
        key: the key value ``a`` (0.18: middle grey).
        white: smallest luminance mapped to white, in units of the scaled luminance
            (default: the maximum of the scaled luminance, per image).
        gamma: display encoding exponent applied to the result.
        eps: floor of the luminance in the log average.

    Example:
        >>> out = tonemap_reinhard(torch.rand(1, 3, 8, 8) * 1000)
        >>> float(out.max()) <= 1.0
        True
    """
    check_shape(radiance, "B C H W", name="radiance")
    check_finite(radiance, "radiance")
    q = radiance.clamp_min(0)
    L = luminance(q)
    L_avg = torch.exp(torch.log(L + eps).mean((1, 2, 3), keepdim=True))
    Lm = key / L_avg * L
    Lw = Lm.amax((1, 2, 3), keepdim=True) if white is None else torch.as_tensor(white, dtype=q.dtype)
    Ld = Lm * (1 + Lm / (Lw * Lw).clamp_min(eps)) / (1 + Lm)
    out = q * (Ld / L.clamp_min(eps))
    return out.clamp(0, 1).pow(gamma)
