"""Explicit dtype promotion: the one place where srtorch changes a dtype on purpose.

Convention:
    Device and dtype follow the input everywhere. Half precision (float16 /
    bfloat16) is promoted to float32 only for linear algebra (solves, SVD, least
    squares) through :func:`linalg_dtype`, and the result is cast back.
"""

from __future__ import annotations

import torch

__all__ = ["float_dtype", "linalg_dtype"]


def float_dtype(x: torch.Tensor) -> torch.dtype:
    """The floating dtype computations on ``x`` use: its own if floating, else float32.

    Example:
        >>> float_dtype(torch.zeros(2, dtype=torch.uint8))
        torch.float32
        >>> float_dtype(torch.zeros(2, dtype=torch.float64))
        torch.float64
    """
    return x.dtype if x.is_floating_point() else torch.float32


def linalg_dtype(x: torch.Tensor) -> torch.dtype:
    """Dtype for linear algebra on ``x``: float32 for half types, else ``float_dtype(x)``.

    Example:
        >>> linalg_dtype(torch.zeros(2, dtype=torch.float16))
        torch.float32
    """
    dt = float_dtype(x)
    return torch.float32 if dt in (torch.float16, torch.bfloat16) else dt
