"""Malvar-He-Cutler high-quality linear demosaicking (gradient-corrected bilinear).

Reference:
    H. S. Malvar, L.-W. He, R. Cutler, "High-quality linear interpolation for demosaicing
    of Bayer-patterned color images", ICASSP 2004, vol. 3, pp. 485-488,
    doi:10.1109/ICASSP.2004.1326587 (key ``Malvar2004``).
"""

from __future__ import annotations

import torch

from srtorch.demosaic._common import check_mosaic, conv2d_same, masks_for, row_masks

__all__ = ["demosaic_Malvar2004"]

# The 5x5 filters of Malvar et al. (2004), Fig. 2, divided by 8.
_G_AT_RB = (
    torch.tensor(
        [
            [0.0, 0.0, -1.0, 0.0, 0.0],
            [0.0, 0.0, 2.0, 0.0, 0.0],
            [-1.0, 2.0, 4.0, 2.0, -1.0],
            [0.0, 0.0, 2.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.0, 0.0],
        ],
        dtype=torch.float64,
    )
    / 8
)
# R at a green pixel in a red row (B at a green pixel in a blue row): horizontal neighbours.
_RB_AT_G_ROW = (
    torch.tensor(
        [
            [0.0, 0.0, 0.5, 0.0, 0.0],
            [0.0, -1.0, 0.0, -1.0, 0.0],
            [-1.0, 4.0, 5.0, 4.0, -1.0],
            [0.0, -1.0, 0.0, -1.0, 0.0],
            [0.0, 0.0, 0.5, 0.0, 0.0],
        ],
        dtype=torch.float64,
    )
    / 8
)
_RB_AT_G_COL = _RB_AT_G_ROW.T.contiguous()
# R at a blue pixel (B at a red pixel): diagonal neighbours.
_RB_AT_BR = (
    torch.tensor(
        [
            [0.0, 0.0, -1.5, 0.0, 0.0],
            [0.0, 2.0, 0.0, 2.0, 0.0],
            [-1.5, 0.0, 6.0, 0.0, -1.5],
            [0.0, 2.0, 0.0, 2.0, 0.0],
            [0.0, 0.0, -1.5, 0.0, 0.0],
        ],
        dtype=torch.float64,
    )
    / 8
)


def demosaic_Malvar2004(mosaic: torch.Tensor, pattern: str = "RGGB") -> torch.Tensor:
    r"""Demosaic a Bayer mosaic with the gradient-corrected linear filters of Malvar et al. (2004).

    Each missing value is bilinear interpolation plus a Laplacian correction from the
    channel sampled at that pixel, e.g. :math:`\hat G = \hat G_{bl} + \alpha \Delta_R`.

    Convention:
        ``(B, 1, H, W)`` -> ``(B, 3, H, W)``, pattern named by its top-left 2x2 block;
        reflect padding (matches colour-demosaicing's ``demosaicing_CFA_Bayer_Malvar2004``,
        whose ``"mirror"`` convolution is the same). Samples are kept; not clipped.

    Args:
        mosaic: ``(B, 1, H, W)`` float mosaic, ``H, W >= 5``.
        pattern: ``"RGGB"``, ``"BGGR"``, ``"GRBG"`` or ``"GBRG"``.

    Returns:
        ``(B, 3, H, W)`` image.

    Example:
        >>> z = torch.full((2, 1, 5, 6), 0.25)
        >>> torch.allclose(demosaic_Malvar2004(z, "BGGR"), torch.full((2, 3, 5, 6), 0.25))
        True
    """
    check_mosaic(mosaic)
    m = masks_for(mosaic, pattern)
    mr, mg, mb = m[:, 0:1], m[:, 1:2], m[:, 2:3]
    red_rows, blue_rows = row_masks(mosaic, pattern)
    z = mosaic
    g_rb = conv2d_same(z, _G_AT_RB)
    at_g_row = conv2d_same(z, _RB_AT_G_ROW)
    at_g_col = conv2d_same(z, _RB_AT_G_COL)
    at_br = conv2d_same(z, _RB_AT_BR)
    g = torch.where(mg > 0, z, g_rb)
    r = torch.where(mr > 0, z, torch.where(mb > 0, at_br, torch.where(red_rows > 0, at_g_row, at_g_col)))
    b = torch.where(mb > 0, z, torch.where(mr > 0, at_br, torch.where(blue_rows > 0, at_g_row, at_g_col)))
    return torch.cat([r, g, b], dim=1)
