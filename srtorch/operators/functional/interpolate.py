"""Interpolation of a low-resolution image onto the high-resolution grid (initial SR estimate).

Convention:
    Consistent with the decimation ``D(F)``: low-resolution pixel ``i`` sits at
    high-resolution pixel ``F i`` (offset 0, ``align_corners=True`` pixel centres),
    so the HR pixel ``p`` reads the LR image at ``p / F``. HR pixels beyond the last
    LR pixel (``p > F (h - 1)``) are extrapolated by replicating the border
    (``padding_mode="border"``), and so are the bicubic taps that fall outside.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

from srtorch.core.checks import ShapeError, check_choice, check_tensor
from srtorch.operators.functional.sampling import check_factor

__all__ = ["upsample_to_hr"]


def _axis(n_hr: int, n_lr: int, factor: int, dtype, device) -> torch.Tensor:
    p = torch.arange(n_hr, dtype=dtype, device=device) / factor  # LR coordinate
    if n_lr == 1:
        return torch.zeros_like(p)
    return p * (2.0 / (n_lr - 1)) - 1.0


def upsample_to_hr(
    lr: torch.Tensor,
    factor: int,
    mode: Literal["bicubic", "bilinear", "nearest"] = "bicubic",
    hr_size: tuple[int, int] | None = None,
) -> torch.Tensor:
    """Interpolate ``lr`` onto the HR grid with LR pixel ``i`` at HR pixel ``F i``.

    This is the initial estimate ``x⁽⁰⁾`` of the SR solvers and the bicubic baseline.

    Convention:
        See the module docstring (offset-0 grid, border replicated). ``F = 1`` with
        the default size returns a copy of ``lr``.

    Args:
        lr: ``(..., C, h, w)`` image(s), e.g. ``(B, C, h, w)`` or a burst ``(B, N, C, h, w)``.
        factor: integer ``F >= 1``.
        mode: ``"bicubic"`` (Keys, a = -0.75, as torch), ``"bilinear"`` or ``"nearest"``.
        hr_size: ``(H, W)`` of the result; default ``(F h, F w)``. Use the size of
            the HR image when it is not a multiple of ``F`` (LR size ``ceil(H / F)``).

    Returns:
        ``(..., C, H, W)``, same dtype and device. Not clipped (bicubic overshoots).

    Example:
        >>> lr = torch.tensor([[[[0.0, 2.0], [4.0, 6.0]]]])
        >>> upsample_to_hr(lr, 2, "bilinear")[0, 0]
        tensor([[0., 1., 2., 2.],
                [2., 3., 4., 4.],
                [4., 5., 6., 6.],
                [4., 5., 6., 6.]])
    """
    check_tensor(lr, "lr")
    Fk = check_factor(factor)
    check_choice(mode, ("bicubic", "bilinear", "nearest"), "interpolation mode")
    if lr.ndim < 3:
        raise ShapeError(f"lr must have shape (..., C, h, w), got {tuple(lr.shape)}")
    *lead, C, h, w = lr.shape
    H, W = hr_size if hr_size is not None else (Fk * h, Fk * w)
    if -(-H // Fk) != h or -(-W // Fk) != w:
        raise ShapeError(f"HR size {(H, W)} does not decimate by {Fk} to the LR size {(h, w)}")
    dt = lr.dtype if lr.is_floating_point() else torch.float32
    x = lr.reshape(-1, C, h, w).to(dt)
    gy = _axis(H, h, Fk, dt, lr.device)
    gx = _axis(W, w, Fk, dt, lr.device)
    grid = torch.stack(torch.meshgrid(gx, gy, indexing="xy"), dim=-1)  # (H, W, 2) as (x, y)
    grid = grid[None].expand(x.shape[0], H, W, 2)
    out = F.grid_sample(x, grid, mode=mode, padding_mode="border", align_corners=True)
    return out.reshape(*lead, C, H, W)
