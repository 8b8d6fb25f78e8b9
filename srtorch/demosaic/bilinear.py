"""Bilinear demosaicking: each channel interpolated from its own samples.

The classic baseline (e.g. the ``bilinear`` of colour-demosaicing and OpenCV's
``COLOR_Bayer*2BGR``): green from its 4 neighbours, red and blue from 2 or 4.
"""

from __future__ import annotations

import torch

from srtorch.demosaic._common import _K_RB, check_mosaic, conv2d_same, masks_for

__all__ = ["demosaic_bilinear", "green_bilinear"]

_K_G = torch.tensor([[0.0, 1.0, 0.0], [1.0, 4.0, 1.0], [0.0, 1.0, 0.0]], dtype=torch.float64) / 4


def demosaic_bilinear(mosaic: torch.Tensor, pattern: str = "RGGB") -> torch.Tensor:
    """Demosaic a Bayer mosaic by bilinear interpolation of each channel.

    Convention:
        ``(B, 1, H, W)`` -> ``(B, 3, H, W)``, pattern named by its top-left 2x2 block;
        reflect padding at the borders (the CFA parity is kept, so the result equals
        colour-demosaicing's ``demosaicing_CFA_Bayer_bilinear`` everywhere, borders included).
        Samples are kept; the output is not clipped.

    Args:
        mosaic: ``(B, 1, H, W)`` float mosaic, ``H, W >= 5`` (odd sizes allowed).
        pattern: ``"RGGB"``, ``"BGGR"``, ``"GRBG"`` or ``"GBRG"``.

    Returns:
        ``(B, 3, H, W)`` image on the device and dtype of ``mosaic``.

    Example:
        >>> z = torch.full((1, 1, 5, 6), 0.5)
        >>> demosaic_bilinear(z, "GRBG").shape
        torch.Size([1, 3, 5, 6])
    """
    check_mosaic(mosaic)
    return _bilinear(mosaic, pattern)


def green_bilinear(mosaic: torch.Tensor, pattern: str = "RGGB") -> torch.Tensor:
    """The green plane ``(B, 1, H, W)`` of :func:`demosaic_bilinear`, without red and blue.

    Example:
        >>> z = torch.rand(1, 1, 6, 7, generator=torch.Generator().manual_seed(0))
        >>> bool(torch.equal(green_bilinear(z, "GBRG"), demosaic_bilinear(z, "GBRG")[:, 1:2]))
        True
    """
    check_mosaic(mosaic)
    return _green(mosaic, masks_for(mosaic, pattern))


def _green(mosaic: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    return conv2d_same(mosaic * m[:, 1:2], _K_G)


def _bilinear(mosaic: torch.Tensor, pattern: str) -> torch.Tensor:
    m = masks_for(mosaic, pattern)
    r = conv2d_same(mosaic * m[:, 0:1], _K_RB)
    b = conv2d_same(mosaic * m[:, 2:3], _K_RB)
    return torch.cat([r, _green(mosaic, m), b], dim=1)
