"""Minimised-Laplacian residual interpolation (MLRI) of Kiku, Monno, Tanaka and Okutomi.

Reference:
    D. Kiku, Y. Monno, M. Tanaka, M. Okutomi, "Minimized-Laplacian residual interpolation for
    color image demosaicking", Proc. SPIE 9023, Digital Photography X, 90230L, 2014,
    doi:10.1117/12.2038425 (key ``Kiku2014``); parameters as in the authors' code, described
    in Jin et al., IPOL 2021 (key ``Jin2021``).

The residual-interpolation pipeline of :mod:`srtorch.demosaic.kiku2013` with one change: the
slope of every local fit ``p ~ a I + b`` minimises the *Laplacian* energy of the residual
(``a = sum(lap(I) lap(p)) / sum(lap(I)^2)`` over the window's samples, Laplacians over
same-colour samples), since the residual is interpolated linearly and a linear interpolator
is exact where the residual's Laplacian vanishes. ``b = mean(p) - a mean(I)``.
Settings of the authors' code: green row fits in 7x7 windows with the 1-D Laplacian
``[-1, 0, 2, 0, -1]``, GBTF weights over 3x3 windows one pixel off-centre, one-sided smoothing
sigma 1e8 (flat; the authors' Kodak setting, 1 for IMAX: see :mod:`srtorch.demosaic.kiku2013`); red and
blue: 11x11 windows, 2-D Laplacian (taps at +-2 pixels), bilinear residuals.
"""

from __future__ import annotations

import torch

from srtorch.demosaic._common import check_mosaic
from srtorch.demosaic.kiku2013 import SIGMA, residual_demosaic

__all__ = ["demosaic_Kiku2014"]


def demosaic_Kiku2014(mosaic: torch.Tensor, pattern: str = "RGGB", *, sigma: float = SIGMA) -> torch.Tensor:
    """Demosaic by minimised-Laplacian residual interpolation (MLRI, Kiku et al. 2014).

    Convention:
        ``(B, 1, H, W)`` -> ``(B, 3, H, W)``; pattern named by its top-left 2x2 block; samples
        kept; not clipped; device and dtype follow the input.

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic, ``H, W >= 5``.
        pattern: CFA pattern.
        sigma: sigma of the one-sided smoothing of the colour differences (1e8, the authors'
            Kodak setting; their IMAX setting: 1).

    Returns:
        ``(B, 3, H, W)`` image.

    Example:
        >>> z = torch.full((1, 1, 6, 7), 0.3)
        >>> bool(torch.allclose(demosaic_Kiku2014(z), torch.full((1, 3, 6, 7), 0.3)))
        True
    """
    check_mosaic(mosaic)
    return residual_demosaic(mosaic, pattern, "mlri", sigma)
