"""Directional linear minimum mean-square-error (DLMMSE) green interpolation of Zhang and Wu.

Reference:
    L. Zhang, X. Wu, "Color demosaicking via directional linear minimum mean square-error
    estimation", IEEE Trans. Image Process. 14(12), 2167-2178, 2005,
    doi:10.1109/TIP.2005.857260 (key ``Zhang2005``).

Along each row (column) the missing colour is first estimated with the 5-tap
Hamilton-Adams filter, giving a noisy horizontal (vertical) colour difference
``Delta = G - C`` at every pixel. Each is denoised by a local LMMSE estimate (signal =
the Gaussian-smoothed difference, noise = the rest; local statistics over 9 taps along the
direction), and the two are fused with weights inversely proportional to their estimated
error variances. Green at a red/blue site is the sample plus the fused difference. Red and
blue then follow from colour-difference interpolation (or the POCS sets, see
:mod:`srtorch.demosaic.gunturk2002`).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from srtorch.demosaic._common import (
    check_mosaic,
    colour_difference_rb,
    conv_h,
    conv_v,
    in_strips,
    masks_for,
    sym_valid,
)

__all__ = ["demosaic_Zhang2005", "green_Zhang2005"]

_HA = torch.tensor([-0.25, 0.5, 0.5, 0.5, -0.25], dtype=torch.float64)
_GAUSS = torch.tensor([math.exp(-(i**2) / (2 * 2.0**2)) for i in range(-4, 5)], dtype=torch.float64)
_GAUSS = _GAUSS / _GAUSS.sum()
_BOX = torch.ones(9, dtype=torch.float64) / 9
_EPS = 1e-10


_HA_HALF = [0.5, 0.5, -0.25]
_GAUSS_HALF = _GAUSS[4:].tolist()
_R = 10  # support radius of the green estimate along a row (column): 2 (HA) + 4 (Gauss) + 4 (box)


def _box9(x: torch.Tensor, dim: int) -> torch.Tensor:
    # 9-tap mean as a 3-tap sum followed by taps at 0 and +-3 (4 additions instead of 8)
    return sym_valid(sym_valid(x, [1.0 / 9, 1.0 / 9], dim), [1.0, 0.0, 0.0, 1.0], dim)


def _lmmse_valid(delta: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """LMMSE estimate and error variance of ``delta`` along ``dim`` ('valid': 8 shorter)."""
    s = sym_valid(delta, _GAUSS_HALF, dim)  # signal estimate, 4 shorter at both ends
    n = s.shape[dim] - 8
    mu = _box9(s, dim)
    var_x = _box9(s * s, dim).sub_(mu * mu).clamp_min_(0).add_(_EPS)
    var_n = _box9((delta.narrow(dim, 4, s.shape[dim]) - s).square_(), dim).add_(_EPS)
    gain = var_x / (var_x + var_n)
    est = (delta.narrow(dim, 8, n) - mu).mul_(gain).add_(mu)
    err = var_x.mul_(1 - gain)  # = var_x var_n / (var_x + var_n)
    return est, err


def _directional(z: torch.Tensor, sign: torch.Tensor, dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    # every filter is symmetric, so one reflect padding by the support radius equals the
    # reflect padding before each filter of the reference formulation.
    pad = (_R, _R, 0, 0) if dim == -1 else (0, 0, _R, _R)
    zp = F.pad(z, pad, mode="reflect")
    sp = F.pad(sign, pad, mode="reflect")
    zc = zp.narrow(dim, 2, zp.shape[dim] - 4)
    delta = (sym_valid(zp, _HA_HALF, dim) - zc).mul_(sp.narrow(dim, 2, zp.shape[dim] - 4))  # G - C
    return _lmmse_valid(delta, dim)


def green_Zhang2005(mosaic: torch.Tensor, pattern: str = "RGGB") -> torch.Tensor:
    """Green plane by directional LMMSE estimation of the colour differences (Zhang and Wu 2005).

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic, ``H, W >= 5``.
        pattern: CFA pattern.

    Returns:
        ``(B, 1, H, W)`` green; the green samples are kept.

    Example:
        >>> g = green_Zhang2005(torch.full((1, 1, 8, 8), 0.5))
        >>> bool(torch.allclose(g, torch.full_like(g, 0.5)))
        True
    """
    check_mosaic(mosaic)
    return _green(mosaic, pattern)


def _green_full(z: torch.Tensor, pattern: str) -> torch.Tensor:
    mg = masks_for(z, pattern)[:, 1:2] > 0
    sign = torch.where(mg, -1.0, 1.0).to(z.dtype)
    e_h, v_h = _directional(z, sign, -1)
    e_v, v_v = _directional(z, sign, -2)
    d = (v_v * e_h + v_h * e_v).div_(v_h.add_(v_v))
    return torch.where(mg, z, z + d)


def _green(z: torch.Tensor, pattern: str) -> torch.Tensor:
    if min(z.shape[-2:]) <= _R:  # reflect padding needs a larger image: the reference formulation
        return _green_reference(z, pattern)
    return in_strips(lambda t: _green_full(t, pattern), [z], halo=_R)


def _lmmse(delta: torch.Tensor, conv) -> tuple[torch.Tensor, torch.Tensor]:
    s = conv(delta, _GAUSS)  # signal estimate
    mu = conv(s, _BOX)
    var_x = (conv(s * s, _BOX) - mu * mu).clamp_min(0) + _EPS
    var_n = conv((delta - s) ** 2, _BOX) + _EPS
    gain = var_x / (var_x + var_n)
    est = mu + gain * (delta - mu)
    err = var_x * (1 - gain)  # = var_x var_n / (var_x + var_n)
    return est, err


def _green_reference(z: torch.Tensor, pattern: str) -> torch.Tensor:
    # direct formulation (reflect padding before every filter); used for images of <= 10 px
    mg = masks_for(z, pattern)[:, 1:2] > 0
    sign = torch.where(mg, -torch.ones_like(z), torch.ones_like(z))
    d_h = sign * (conv_h(z, _HA) - z)  # G - C along rows
    d_v = sign * (conv_v(z, _HA) - z)
    e_h, v_h = _lmmse(d_h, conv_h)
    e_v, v_v = _lmmse(d_v, conv_v)
    d = (v_v * e_h + v_h * e_v) / (v_h + v_v)
    return torch.where(mg, z, z + d)


def demosaic_Zhang2005(mosaic: torch.Tensor, pattern: str = "RGGB") -> torch.Tensor:
    """Demosaic with DLMMSE green (Zhang and Wu 2005) and colour-difference red and blue.

    Convention:
        ``(B, 1, H, W)`` -> ``(B, 3, H, W)``; pattern named by its top-left 2x2 block; reflect
        padding; samples kept; not clipped. (The paper's own R/B step is replaced by bilinear
        colour-difference interpolation.)

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic.
        pattern: CFA pattern.

    Returns:
        ``(B, 3, H, W)`` image.

    Example:
        >>> z = torch.full((1, 1, 6, 6), 0.2)
        >>> bool(torch.allclose(demosaic_Zhang2005(z), torch.full((1, 3, 6, 6), 0.2)))
        True
    """
    check_mosaic(mosaic)
    return colour_difference_rb(mosaic, _green(mosaic, pattern), pattern)
