"""Decimation operator ``D(F)``: keep HR pixel ``(F i, F j)`` for LR pixel ``(i, j)``.

Convention:
    Offset-0 decimation (LR pixel ``i`` at HR pixel ``F i``, ``H_hr = S H_lr S^-1``,
    ``S = diag(F, F, 1)``), LR size ``ceil(H / F)``. The adjoint is zero insertion
    onto the HR grid, whose size the operator must know (``hr_size``).
"""

from __future__ import annotations

import torch

from srtorch.operators.base import LinearOperator
from srtorch.operators.functional.sampling import check_factor, decimate, decimate_adjoint

__all__ = ["Downsample"]


class Downsample(LinearOperator):
    """``D``: ``(..., H, W)`` -> ``(..., ceil(H/F), ceil(W/F))``; ``F = 1`` is the identity.

    Args:
        factor: integer ``F >= 1`` (``2.5`` is rejected, not truncated).
        hr_size: ``(H, W)`` of the input, needed by the adjoint when ``H`` or ``W``
            is not a multiple of ``F``; default ``None`` means ``(F h, F w)``.

    Raises:
        ValueError: ``factor`` is not an integer >= 1.

    Example:
        >>> op = Downsample(2, (5, 6))
        >>> op.A(torch.rand(1, 1, 5, 6)).shape, op.A_adjoint(torch.rand(1, 1, 3, 3)).shape
        (torch.Size([1, 1, 3, 3]), torch.Size([1, 1, 5, 6]))
    """

    def __init__(self, factor: int, hr_size: tuple[int, int] | None = None) -> None:
        super().__init__()
        self.factor = check_factor(factor)
        self.hr_size = None if hr_size is None else (int(hr_size[0]), int(hr_size[1]))

    def _hr(self, y: torch.Tensor) -> tuple[int, int]:
        if self.hr_size is not None:
            return self.hr_size
        return (self.factor * y.shape[-2], self.factor * y.shape[-1])

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return decimate(x, self.factor)

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return decimate_adjoint(y, self.factor, self._hr(y))

    def in_shape(self, y: torch.Tensor) -> tuple[int, ...]:
        return (*y.shape[:-2], *self._hr(y))

    def extra_repr(self) -> str:
        return f"factor={self.factor}, hr_size={self.hr_size}"
