"""The noise level of the observations, which scales a problem's data weights and prior weights.

Immerkær (1996): the mean absolute response to a Laplacian-difference mask, which cancels
locally linear image content. ``map_tv``'s ``noise_sigma="auto"`` and ``pocs``'s bound use it
(and the pipeline's automatic prior weight, through ``srtorch.solvers.pocs``).

References:
    J. Immerkær, "Fast noise variance estimation", Computer Vision and Image Understanding
    64(2):300-302, 1996. doi:10.1006/cviu.1996.0060
"""

from __future__ import annotations

import math

import torch

__all__ = ["noise_sigma_Immerkaer1996"]


def noise_sigma_Immerkaer1996(y: torch.Tensor) -> torch.Tensor:
    """Noise standard deviation of images ``(..., h, w)`` by Immerkær's method, one value per leading index.

    ``σ = √(π/2) / (6 (h−2)(w−2)) Σ |y * M|``, ``M = [[1,−2,1],[−2,4,−2],[1,−2,1]]``.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> y = 0.5 + 0.02 * torch.randn(1, 128, 128, generator=g)
        >>> abs(float(noise_sigma_Immerkaer1996(y)[0]) - 0.02) < 0.002
        True
    """
    h, w = y.shape[-2:]
    if h < 3 or w < 3:
        raise ValueError(f"noise estimation needs images of at least 3x3, got {h}x{w}")
    lead = y.shape[:-2]
    x = y.reshape(-1, h, w)
    # the 3x3 mask as nine shifted, scaled adds in row-major order: the weights are powers of two
    # (exact products), so this is F.conv2d's result bit for bit on the CPU (oneDNN accumulates the
    # taps in that order), without its one-off set-up cost per new image shape (0.57 CPU s in the
    # 8 x 1 MP hand-held merge, where it ran first; 0.08 s per call after)
    acc = None
    for i in range(3):
        for j in range(3):
            t = x[:, i : h - 2 + i, j : w - 2 + j]
            acc = t.mul(_MASK[i][j]) if acc is None else acc.add_(t, alpha=_MASK[i][j])
    z = acc.abs().flatten(1).sum(1)
    return (math.sqrt(math.pi / 2) / (6 * (h - 2) * (w - 2)) * z).view(lead)


_MASK = ((1.0, -2.0, 1.0), (-2.0, 4.0, -2.0), (1.0, -2.0, 1.0))
