"""Per-pixel diagonal weighting ``W = diag(w)`` (e.g. the certainty weights ``W_i`` of eq. 3.8)."""

from __future__ import annotations

import torch

from srtorch.core.checks import check_tensor
from srtorch.operators.base import LinearOperator

__all__ = ["PixelWeight"]


class PixelWeight(LinearOperator):
    """``A y = w * y`` (broadcast); self-adjoint.

    Args:
        w: weights broadcastable to the data, e.g. ``(B, N, C, h, w)`` or ``(B, N, 1, h, w)``.
            May require grad.

    Example:
        >>> op = PixelWeight(torch.tensor([0.0, 0.5, 1.0]))
        >>> op.A(torch.ones(2, 3))
        tensor([[0.0000, 0.5000, 1.0000],
                [0.0000, 0.5000, 1.0000]])
    """

    def __init__(self, w: torch.Tensor) -> None:
        super().__init__()
        check_tensor(w, "w")
        self.register_buffer("w", w)

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return x * self.w.to(device=x.device, dtype=x.dtype)

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return y * self.w.to(device=y.device, dtype=y.dtype)

    def in_shape(self, y: torch.Tensor) -> tuple[int, ...]:
        return tuple(y.shape)
