"""Hamilton-Adams edge-directed demosaicking (adaptive colour-plane interpolation).

Reference:
    J. F. Hamilton Jr., J. E. Adams Jr., "Adaptive color plan interpolation in single sensor
    color electronic camera", US Patent 5,629,734, 1997 (key ``Hamilton1997``). The
    dissertation's "edge-directed interpolation [2]".

Green at a red or blue site is interpolated along the direction (horizontal or vertical)
with the smaller gradient, ``|G(x-1) - G(x+1)| + |2C(x) - C(x-2) - C(x+2)|``, with the
second-order correction ``(2C(x) - C(x-2) - C(x+2)) / 4`` from the sampled colour C; both
directions are averaged on a tie. Red and blue are then interpolated as colour differences
``R - G`` and ``B - G`` (bilinear), which is the patent's second-order correction for the
chrominance planes written in colour-difference form.
"""

from __future__ import annotations

import torch

from srtorch.demosaic._common import check_mosaic, colour_difference_rb, conv_h, conv_v, masks_for

__all__ = ["demosaic_Hamilton_Adams", "green_Hamilton_Adams"]

_HA = torch.tensor([-0.25, 0.5, 0.5, 0.5, -0.25], dtype=torch.float64)
_D1 = torch.tensor([0.0, 1.0, 0.0, -1.0, 0.0], dtype=torch.float64)
_D2 = torch.tensor([-1.0, 0.0, 2.0, 0.0, -1.0], dtype=torch.float64)


def green_Hamilton_Adams(mosaic: torch.Tensor, pattern: str = "RGGB") -> torch.Tensor:
    """Edge-directed green plane of Hamilton and Adams (1997).

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic, ``H, W >= 5``.
        pattern: CFA pattern.

    Returns:
        ``(B, 1, H, W)`` green plane; the green samples are kept.

    Example:
        >>> z = torch.tensor([[0.0, 1.0] * 3] * 6)[None, None]  # vertical stripes
        >>> green_Hamilton_Adams(z, "GRBG").shape
        torch.Size([1, 1, 6, 6])
    """
    check_mosaic(mosaic)
    return _green(mosaic, pattern)


def _green(z: torch.Tensor, pattern: str) -> torch.Tensor:
    mg = masks_for(z, pattern)[:, 1:2] > 0
    grad_h = conv_h(z, _D1).abs() + conv_h(z, _D2).abs()
    grad_v = conv_v(z, _D1).abs() + conv_v(z, _D2).abs()
    g_h, g_v = conv_h(z, _HA), conv_v(z, _HA)
    g = torch.where(grad_h < grad_v, g_h, torch.where(grad_v < grad_h, g_v, 0.5 * (g_h + g_v)))
    return torch.where(mg, z, g)


def demosaic_Hamilton_Adams(mosaic: torch.Tensor, pattern: str = "RGGB") -> torch.Tensor:
    """Demosaic with Hamilton-Adams green and colour-difference red and blue.

    Convention:
        ``(B, 1, H, W)`` -> ``(B, 3, H, W)``; pattern named by its top-left 2x2 block; reflect
        padding; all samples kept; not clipped.

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic, ``H, W >= 5``.
        pattern: CFA pattern.

    Returns:
        ``(B, 3, H, W)`` image.

    Example:
        >>> z = torch.full((1, 1, 5, 5), 0.7)
        >>> bool(torch.allclose(demosaic_Hamilton_Adams(z), torch.full((1, 3, 5, 5), 0.7)))
        True
    """
    check_mosaic(mosaic)
    return colour_difference_rb(mosaic, _green(mosaic, pattern), pattern)
