"""Adaptive residual interpolation (ARI) of Monno, Kiku, Tanaka and Okutomi.

Reference:
    Y. Monno, D. Kiku, M. Tanaka, M. Okutomi, "Adaptive residual interpolation for color image
    demosaicking", IEEE ICIP 2015, 3861-3865, doi:10.1109/ICIP.2015.7351528 (key ``Monno2015``);
    journal version: "Adaptive residual interpolation for color and multispectral image
    demosaicking", Sensors 17(12), 2787, 2017, doi:10.3390/s17122787 (key ``Monno2017``).

Green, per direction (rows, then columns on the transposed image), two chains run side by
side, one with the RI fit (least squares on intensities) and one with the MLRI fit
(least squares on Laplacians); each is *iterative*: the guides of iteration ``k + 1`` are the
estimates of iteration ``k`` (full G and R / B row planes, starting from 2-tap linear
interpolation), and the guided-filter window grows by 2 x 1 pixels per iteration (RI from
5x3, MLRI from 9x1; 11 iterations). The coefficients are averaged with weights inverse to
each window's RMS fit residual. At every pixel and for each chain, the iteration whose
*criterion* - (Gaussian-smoothed |guide - tentative|)^2 times (smoothed |gradient of it|) -
is smallest is kept (adaptive selection), and the four chains (RI/MLRI x horizontal/vertical)
are combined with weights inverse to their criteria (adaptive combination).

Red and blue: MLRI guided upsampling of the samples with the ARI green as guide (11x11
windows, inverse-RMS weighted coefficients), residuals interpolated with the separable
bicubic (a = -1/2) kernel, as in the authors' ICIP 2015 release. (The 2017 journal version
runs ARI for red and blue too, first along the diagonals then horizontally / vertically;
not implemented here.)

Implementation: computed in float64 whatever the input dtype (no variance floor: float32 window
statistics of flat regions are rounding noise), output in the input's dtype. The four row
problems (G from R, R from G, G from B, B from G) of a chain are one stacked guided filter;
window sums by cumulative sums, so the growing windows cost the same as small ones
(:mod:`srtorch.demosaic._residual`). No per-pixel Python loops.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from srtorch.demosaic._common import check_mosaic, masks_for
from srtorch.demosaic._residual import hfilter, masked_guided_filter, transposed, vfilter
from srtorch.demosaic.kiku2013 import _row_masks, red_blue_residual

__all__ = ["demosaic_Monno2015", "green_Monno2015"]

_LINEAR = [0.0, 0.5]
_RES = [1.0, 0.5]  # [1/2, 1, 1/2]: the residual at the two row neighbours
_LAP1 = [2.0, 0.0, -1.0]
_G5 = [math.exp(-(k * k) / (2 * 2.0**2)) for k in range(3)]  # 5-tap Gaussian, sigma 2
_G5 = [w / (_G5[0] + 2 * _G5[1] + 2 * _G5[2]) for w in _G5]
#: bicubic (a = -1/2) interpolation of a 2-periodic lattice: taps at 0, +-1, +-2, +-3.
_BICUBIC = [1.0, 0.5625, 0.0, -0.0625]

#: (RI, MLRI) initial window radii (x, y), growth per iteration, number of iterations.
_R0 = {"ri": (2, 1), "mlri": (4, 0)}
_GROW = (2, 1)
N_ITER = 11


def _smooth(x: torch.Tensor) -> torch.Tensor:
    return hfilter(vfilter(x, _G5), _G5)


def _hgrad_abs(x: torch.Tensor) -> torch.Tensor:
    xp = F.pad(x, (1, 1, 0, 0), mode="reflect")
    return (xp[..., 2:] - xp[..., :-2]).abs()


def _row_chain(z: torch.Tensor, m: torch.Tensor, kind: str, n_iter: int, eps: float):
    """One ARI chain along rows: the adaptively selected green plane and its criterion."""
    mr, mgr, mb, mgb = _row_masks(m)
    red_rows, blue_rows = mr + mgr, mb + mgb
    raw = hfilter(z, _LINEAR)
    # row planes: G on red rows, R, G on blue rows, B (samples + current estimates)
    g_r, r_r = z * mgr + raw * mr, z * mr + raw * mgr
    g_b, b_b = z * mgb + raw * mb, z * mb + raw * mgb
    M = torch.cat([red_rows, red_rows, blue_rows, blue_rows], dim=1)  # fit on the whole row
    S = torch.cat([mgr, mr, mgb, mb], dim=1)  # samples of p's colour (residuals, Laplacians)
    T = torch.cat([mr, mgr, mb, mgb], dim=1)  # where each estimate is needed
    best_g = g_r + g_b
    best_w = torch.full_like(z, float("inf"))
    rx, ry = _R0[kind]
    for _ in range(n_iter):
        I = torch.cat([r_r, g_r, b_b, g_b], dim=1)  # guides
        p = torch.cat([g_r, r_r, g_b, b_b], dim=1)  # estimated: G from R, R from G, G from B, B from G
        lap = {}
        if kind == "mlri":
            lap = {"lap_I": hfilter(I, _LAP1), "lap_p": hfilter(p, _LAP1), "M_lap": S}
        t = masked_guided_filter(
            I, p, M, rx, ry, kind=kind, eps=eps, weighted=True, floor=False, separable=True, **lap
        )
        est = (t + hfilter((z - t) * S, _RES)) * T
        crit = (p - t) * M
        c = _smooth(crit.abs().sum(1, keepdim=True))
        dc = _smooth(_hgrad_abs(crit).mul_(M).sum(1, keepdim=True))
        w = c * c * dc
        g_r, r_r = z * mgr + est[:, 0:1], z * mr + est[:, 1:2]
        g_b, b_b = z * mgb + est[:, 2:3], z * mb + est[:, 3:4]
        better = w < best_w
        best_g = torch.where(better, g_r + g_b, best_g)
        best_w = torch.where(better, w, best_w)
        rx, ry = rx + _GROW[0], ry + _GROW[1]
    return best_g, best_w


def green_Monno2015(
    mosaic: torch.Tensor, pattern: str = "RGGB", *, n_iter: int = N_ITER, eps: float = 1e-10
) -> torch.Tensor:
    """Green plane by adaptive residual interpolation (Monno et al. 2015).

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic.
        pattern: CFA pattern.
        n_iter: iterations of each chain (11).
        eps: guided-filter regularisation (1e-10).

    Returns:
        ``(B, 1, H, W)`` green; the green samples are kept.

    Example:
        >>> g = green_Monno2015(torch.full((1, 1, 8, 8), 0.5), n_iter=2)
        >>> bool(torch.allclose(g, torch.full_like(g, 0.5)))
        True
    """
    check_mosaic(mosaic)
    return _green(_promote(mosaic), pattern, n_iter, eps).to(mosaic.dtype)


def _green(z: torch.Tensor, pattern: str, n_iter: int, eps: float) -> torch.Tensor:
    m = masks_for(z, pattern)
    num = den = None
    for kind in ("ri", "mlri"):
        for est in (
            _row_chain(z, m, kind, n_iter, eps),
            transposed(lambda zt, mt, k=kind: _row_chain(zt, mt, k, n_iter, eps), z, m),
        ):
            g, w = est
            inv = 1.0 / (w + 1e-10)
            num = inv * g if num is None else num + inv * g
            den = inv if den is None else den + inv
    return torch.where(m[:, 1:2] > 0, z, num / den)


def demosaic_Monno2015(
    mosaic: torch.Tensor, pattern: str = "RGGB", *, n_iter: int = N_ITER, eps: float = 1e-10
) -> torch.Tensor:
    """Demosaic by adaptive residual interpolation (ARI, Monno et al. 2015).

    Convention:
        ``(B, 1, H, W)`` -> ``(B, 3, H, W)``; pattern named by its top-left 2x2 block; samples
        kept; not clipped; device and dtype follow the input.

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic, ``H, W >= 5``.
        pattern: CFA pattern.
        n_iter: iterations of the green chains (authors: 11).
        eps: guided-filter regularisation (authors: 1e-10).

    Returns:
        ``(B, 3, H, W)`` image.

    Example:
        >>> z = torch.full((1, 1, 6, 7), 0.3)
        >>> bool(torch.allclose(demosaic_Monno2015(z, n_iter=2), torch.full((1, 3, 6, 7), 0.3)))
        True
    """
    check_mosaic(mosaic)
    z = _promote(mosaic)
    g = _green(z, pattern, n_iter, eps)
    rgb = red_blue_residual(z, g, pattern, "mlri", weighted=True, eps=eps, residual_taps=_BICUBIC)
    return rgb.to(mosaic.dtype)


def _promote(z: torch.Tensor) -> torch.Tensor:
    # ARI fits without a variance floor (eps = 1e-10): in float32 the window statistics of flat
    # regions are rounding noise and the fits blow up (Kodak kodim15: 28.1 dB in float32, 38.4 in
    # float64). The authors' code runs in double precision; so does this, whatever the input.
    return z.double() if z.dtype != torch.float64 else z
