"""CFA sampling operator ``M(pattern)``: RGB -> Bayer mosaic (SPEC eq. 4.2).

Convention:
    Pattern named by its top-left 2x2 block (``"RGGB"``, ``"BGGR"``, ``"GRBG"``,
    ``"GBRG"``); channels R = 0, G = 1, B = 2; the masks are
    :func:`srtorch.core.cfa.cfa_masks` of the image size (origin at pixel (0, 0)).
"""

from __future__ import annotations

import torch

from srtorch.core.cfa import check_cfa
from srtorch.operators.base import LinearOperator
from srtorch.operators.functional.sampling import cfa_sample, cfa_sample_adjoint

__all__ = ["CFASample"]


class CFASample(LinearOperator):
    """``M``: ``(..., 3, h, w)`` -> ``(..., 1, h, w)``; the adjoint puts samples back in their channel.

    Example:
        >>> op = CFASample("RGGB")
        >>> op.A(torch.rand(2, 4, 3, 5, 6)).shape
        torch.Size([2, 4, 1, 5, 6])
    """

    def __init__(self, pattern: str) -> None:
        super().__init__()
        self.pattern = check_cfa(pattern)

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return cfa_sample(x, self.pattern)

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return cfa_sample_adjoint(y, self.pattern)

    def in_shape(self, y: torch.Tensor) -> tuple[int, ...]:
        return (*y.shape[:-3], 3, *y.shape[-2:])

    def extra_repr(self) -> str:
        return f"pattern={self.pattern!r}"
