"""Harris corner response (Harris & Stephens, "A combined corner and edge detector", 1988).

Used as in Gevrekci 2009, chapter II-B (eq. 2.1, 2.2): ``R = det A - k (trace A)^2`` with
the Gaussian-weighted structure tensor ``A`` (sigma = 1, 7x7 window), ``k = 0.04``.
"""

from __future__ import annotations

import torch
from torch import nn

from srtorch.core.checks import check_shape
from srtorch.features.structure_tensor import structure_tensor

__all__ = ["Harris", "harris_response"]


def harris_response(
    image: torch.Tensor, k: float = 0.04, sigma: float = 1.0, window: int = 7
) -> torch.Tensor:
    r"""Harris cornerness :math:`R = \det A - k\,(\operatorname{tr} A)^2` of every channel.

    Identical to ``kornia.feature.harris_response(image, k)`` for the defaults (tested); the
    response is *not* clamped (edges give negative values).

    Convention:
        ``(B, C, H, W)`` in, ``(B, C, H, W)`` out; device and dtype follow the input.
        Under an affine intensity change ``a I + b`` the response scales by ``a^4``.

    Args:
        image: ``(B, C, H, W)`` float image (usually ``C = 1``).
        k: Harris constant (the dissertation's value is lost in the text; 0.04 is the usual one).
        sigma: Gaussian window standard deviation.
        window: odd window size.

    Returns:
        ``(B, C, H, W)`` response.

    Example:
        >>> img = torch.zeros(1, 1, 21, 21); img[..., 10:, 10:] = 1.0
        >>> r = harris_response(img)
        >>> divmod(int(r.flatten().argmax()), 21)  # strongest response next to the corner
        (10, 10)
    """
    check_shape(image, "B C H W", name="image")
    axx, axy, ayy = structure_tensor(image, sigma=sigma, window=window)
    det = axx * ayy - axy * axy
    tr = axx + ayy
    return det - k * tr * tr


class Harris(nn.Module):
    """Module shell of :func:`harris_response` (holds ``k``, ``sigma``, ``window``).

    Example:
        >>> Harris()(torch.rand(2, 1, 16, 16)).shape
        torch.Size([2, 1, 16, 16])
    """

    def __init__(self, k: float = 0.04, sigma: float = 1.0, window: int = 7) -> None:
        super().__init__()
        self.k, self.sigma, self.window = k, sigma, window

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return harris_response(image, self.k, self.sigma, self.window)
