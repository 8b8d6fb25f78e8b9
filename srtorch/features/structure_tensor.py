"""Structure tensor (second-moment / autocorrelation matrix) of an image.

The building block of the Harris detector (Harris & Stephens 1988) and of CIFT
(Gevrekci 2009, eq. 2.1, 2.4): ``A = sum_N w * [[Ix^2, IxIy], [IxIy, Iy^2]]`` with
Gaussian weights ``w`` (sigma = 1 in a 7x7 window by default).
"""

from __future__ import annotations

import torch
from kornia.filters import gaussian_blur2d, spatial_gradient

from srtorch.core.checks import check_shape

__all__ = ["structure_tensor"]


def structure_tensor(
    image: torch.Tensor, sigma: float = 1.0, window: int = 7
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""Gaussian-weighted structure tensor of every channel of an image.

    :math:`A = \sum_{(m,n) \in N} w(m,n) \begin{bmatrix} I_x^2 & I_x I_y \\ I_x I_y & I_y^2 \end{bmatrix}`
    with normalised Sobel gradients (kornia ``spatial_gradient``, replicate padding) and a
    normalised Gaussian window (kornia ``gaussian_blur2d``, reflect padding), i.e. exactly the
    tensor inside ``kornia.feature.harris_response``.

    Convention:
        Channels are independent (one tensor per channel); ``(x, y)`` = (column, row).

    Args:
        image: ``(B, C, H, W)`` float tensor.
        sigma: standard deviation of the Gaussian window (pixels).
        window: odd window size of the weighting (pixels).

    Returns:
        ``(A_xx, A_xy, A_yy)``, each ``(B, C, H, W)`` in the dtype and device of ``image``.

    Raises:
        ShapeError: ``image`` is not 4-D.
        ValueError: ``window`` is not a positive odd integer or ``sigma <= 0``.

    Example:
        >>> img = torch.zeros(1, 1, 16, 16); img[..., 8:, 8:] = 1.0
        >>> axx, axy, ayy = structure_tensor(img)
        >>> axx.shape, bool(axx.max() > 0), bool(axx.min() >= 0)
        (torch.Size([1, 1, 16, 16]), True, True)
    """
    check_shape(image, "B C H W", name="image")
    if window < 1 or window % 2 != 1:
        raise ValueError(f"window must be a positive odd integer, got {window}")
    if sigma <= 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    g = spatial_gradient(image, mode="sobel", order=1, normalized=True)  # (B, C, 2, H, W)
    ix, iy = g[:, :, 0], g[:, :, 1]
    c = image.shape[1]
    prod = torch.cat([ix * ix, ix * iy, iy * iy], dim=1)  # one blur call for the three products
    blurred = gaussian_blur2d(prod, (window, window), (sigma, sigma))
    return blurred[:, :c], blurred[:, c : 2 * c], blurred[:, 2 * c :]
