"""Menon-Andriani-Calvagno directional demosaicking with a-posteriori decision (DDFAPD).

Reference:
    D. Menon, S. Andriani, G. Calvagno, "Demosaicing with directional filtering and a
    posteriori decision", IEEE Trans. Image Process. 16(1), 132-141, 2007,
    doi:10.1109/TIP.2006.884928 (key ``Menon2007``).

Green is interpolated horizontally and vertically with the Hamilton-Adams 5-tap filter;
the direction whose colour differences vary less over a 5x5 neighbourhood wins; red and
blue follow from colour differences along the chosen direction; an optional refining step
smooths the colour differences along it. The layout follows colour-demosaicing's
``demosaicing_CFA_Bayer_Menon2007`` (tested against it), written with torch convolutions.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from srtorch.demosaic._common import (
    check_mosaic,
    col_masks,
    conv2d_same,
    conv_h,
    conv_v,
    masks_for,
    row_masks,
)

__all__ = ["demosaic_Menon2007", "green_Menon2007"]

_H0 = torch.tensor([0.0, 0.5, 0.0, 0.5, 0.0], dtype=torch.float64)
_H1 = torch.tensor([-0.25, 0.0, 0.5, 0.0, -0.25], dtype=torch.float64)
_HA = _H0 + _H1
# Classifier window of the a-posteriori decision (a convolution kernel; flipped below for correlation).
_K_DECIDE = torch.tensor(
    [
        [0.0, 0.0, 1.0, 0.0, 1.0],
        [0.0, 0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 3.0, 0.0, 3.0],
        [0.0, 0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0, 0.0, 1.0],
    ],
    dtype=torch.float64,
)
_KB = torch.tensor([0.5, 0.0, 0.5], dtype=torch.float64)
_FIR = torch.ones(3, dtype=torch.float64) / 3


def green_Menon2007(mosaic: torch.Tensor, pattern: str = "RGGB") -> tuple[torch.Tensor, torch.Tensor]:
    """Directional green interpolation with the a-posteriori decision of Menon et al. (2007).

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic.
        pattern: CFA pattern.

    Returns:
        ``(green, horizontal)``: the ``(B, 1, H, W)`` green plane (samples kept) and a boolean
        ``(B, 1, H, W)`` map, ``True`` where the horizontal estimate was chosen.

    Example:
        >>> g, hor = green_Menon2007(torch.full((1, 1, 6, 6), 0.5))
        >>> bool(torch.allclose(g, torch.full_like(g, 0.5)))
        True
    """
    check_mosaic(mosaic)
    return _green(mosaic, pattern)


def _green(z: torch.Tensor, pattern: str) -> tuple[torch.Tensor, torch.Tensor]:
    m = masks_for(z, pattern)
    mg = m[:, 1:2] > 0
    g_h = torch.where(mg, z, conv_h(z, _HA))
    g_v = torch.where(mg, z, conv_v(z, _HA))
    c_h = torch.where(mg, torch.zeros_like(z), z - g_h)
    c_v = torch.where(mg, torch.zeros_like(z), z - g_v)
    d_h = (c_h - F.pad(c_h, (0, 2, 0, 0), mode="reflect")[..., :, 2:]).abs()
    d_v = (c_v - F.pad(c_v, (0, 0, 0, 2), mode="reflect")[..., 2:, :]).abs()
    k = _K_DECIDE.flip(0, 1)
    s_h = conv2d_same(d_h, k, mode="constant")
    s_v = conv2d_same(d_v, k.T, mode="constant")
    horizontal = s_v >= s_h
    return torch.where(horizontal, g_h, g_v), horizontal


def _refine(r, g, b, m, horizontal, pattern, z):
    mr, mg, mb = (m[:, i : i + 1] > 0 for i in range(3))
    red_rows, blue_rows = (t > 0 for t in row_masks(z, pattern))
    red_cols, blue_cols = (t > 0 for t in col_masks(z, pattern))
    # Green at red and blue sites from the smoothed colour difference along the chosen direction.
    r_g, b_g = r - g, b - g
    r_g_s = torch.where(horizontal, conv_h(r_g, _FIR), conv_v(r_g, _FIR))
    b_g_s = torch.where(horizontal, conv_h(b_g, _FIR), conv_v(b_g, _FIR))
    g = torch.where(mr, r - r_g_s, torch.where(mb, b - b_g_s, g))
    # Red and blue at green sites.
    r_g, b_g = r - g, b - g
    r = torch.where(mg & blue_rows, g + conv_v(r_g, _KB), r)
    r = torch.where(mg & blue_cols, g + conv_h(r_g, _KB), r)
    b = torch.where(mg & red_rows, g + conv_v(b_g, _KB), b)
    b = torch.where(mg & red_cols, g + conv_h(b_g, _KB), b)
    # Red at blue sites and blue at red sites.
    r_b = r - b
    r_b_s = torch.where(horizontal, conv_h(r_b, _FIR), conv_v(r_b, _FIR))
    r = torch.where(mb, b + r_b_s, r)
    b = torch.where(mr, r - r_b_s, b)
    return r, g, b


def demosaic_Menon2007(
    mosaic: torch.Tensor, pattern: str = "RGGB", refining_step: bool = True
) -> torch.Tensor:
    """Demosaic with directional filtering and a-posteriori decision (Menon et al. 2007).

    Convention:
        ``(B, 1, H, W)`` -> ``(B, 3, H, W)``; pattern named by its top-left 2x2 block; reflect
        padding. Not clipped. With ``refining_step`` the green samples stay but the red and blue
        samples are kept only up to the refinement (as in the paper).

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic, ``H, W >= 5``.
        pattern: CFA pattern.
        refining_step: apply the refinement of section III-C of the paper.

    Returns:
        ``(B, 3, H, W)`` image.

    Example:
        >>> z = torch.full((1, 1, 7, 6), 0.3)
        >>> bool(torch.allclose(demosaic_Menon2007(z, "GBRG"), torch.full((1, 3, 7, 6), 0.3)))
        True
    """
    check_mosaic(mosaic)
    return _menon(mosaic, pattern, refining_step)


def _menon(z: torch.Tensor, pattern: str, refining_step: bool = True) -> torch.Tensor:
    g, horizontal = _green(z, pattern)
    m = masks_for(z, pattern)
    mr, mg, mb = (m[:, i : i + 1] > 0 for i in range(3))
    red_rows, blue_rows = (t > 0 for t in row_masks(z, pattern))
    r = z * m[:, 0:1]
    b = z * m[:, 2:3]
    r = torch.where(mg & red_rows, g + conv_h(r, _KB) - conv_h(g, _KB), r)
    r = torch.where(mg & blue_rows, g + conv_v(r, _KB) - conv_v(g, _KB), r)
    b = torch.where(mg & blue_rows, g + conv_h(b, _KB) - conv_h(g, _KB), b)
    b = torch.where(mg & red_rows, g + conv_v(b, _KB) - conv_v(g, _KB), b)
    r = torch.where(
        mb,
        torch.where(horizontal, b + conv_h(r, _KB) - conv_h(b, _KB), b + conv_v(r, _KB) - conv_v(b, _KB)),
        r,
    )
    b = torch.where(
        mr,
        torch.where(horizontal, r + conv_h(b, _KB) - conv_h(r, _KB), r + conv_v(b, _KB) - conv_v(r, _KB)),
        b,
    )
    if refining_step:
        r, g, b = _refine(r, g, b, m, horizontal, pattern, z)
    return torch.cat([r, g, b], dim=1)
