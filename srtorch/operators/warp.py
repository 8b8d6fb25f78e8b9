"""Homography warp operator ``W(H_ref_src)``: reference HR image -> one warped copy per frame.

Convention:
    ``frame_k(p) = x(H_ref_src[k] p)``, bilinear, zero outside, pixel centres at
    integer coordinates (kornia ``warp_perspective(x, inverse(H), align_corners=True)``).
    ``H_ref_src`` is in the pixel coordinates of the grid the operator acts on (the
    HR grid inside :func:`~srtorch.operators.burst_operator`; convert LR-pixel
    homographies with :func:`~srtorch.operators.scale_homography`).
"""

from __future__ import annotations

import torch

from srtorch.core.checks import ShapeError, check_shape
from srtorch.operators.base import LinearOperator
from srtorch.operators.functional.warp import (
    homography_grid,
    identity_frames,
    normalize_homographies,
    warp_adjoint_with_grid,
    warp_with_grid,
)

__all__ = ["Warp"]


class Warp(LinearOperator):
    """``W``: ``(B, C, H, W)`` -> ``(B, N, C, h, w)``, the exact adjoint scatters back and sums frames.

    Args:
        H_ref_src: ``(B, N, 3, 3)`` or ``(N, 3, 3)`` homographies (frame pixels ->
            reference pixels). May require grad (differentiable in ``H``).
        hr_size: ``(H, W)`` of the reference image (input).
        out_size: ``(h, w)`` of each frame; default ``hr_size``.
        cache_grid: keep the sampling grid between calls (``2 N h w`` numbers) while
            ``H_ref_src`` is unchanged and not being differentiated; solvers call
            ``A`` / ``A_adjoint`` many times with the same homographies.

    Example:
        >>> H = torch.eye(3).repeat(2, 1, 1); H[1, 0, 2] = 0.5
        >>> op = Warp(H, (4, 6))
        >>> op.A(torch.rand(1, 3, 4, 6)).shape
        torch.Size([1, 2, 3, 4, 6])
    """

    def __init__(
        self,
        H_ref_src: torch.Tensor,
        hr_size: tuple[int, int],
        out_size: tuple[int, int] | None = None,
        *,
        cache_grid: bool = True,
    ) -> None:
        super().__init__()
        self.register_buffer("H_ref_src", normalize_homographies(H_ref_src))
        self.hr_size = (int(hr_size[0]), int(hr_size[1]))
        self.out_size = tuple(out_size) if out_size is not None else self.hr_size
        self.cache_grid = cache_grid
        self._grid_cache: tuple[tuple, tuple[torch.Tensor, torch.Tensor | None]] | None = None

    def grid(self, dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The ``grid_sample`` grid ``(B_H, N h, w, 2)`` and the identity-frame mask (cached when allowed)."""
        H = self.H_ref_src.to(device)
        differentiating = H.requires_grad and torch.is_grad_enabled()
        if not self.cache_grid or differentiating:
            g = homography_grid(H, self.hr_size, self.out_size, dtype=dtype)
            return g, identity_frames(H, self.hr_size, self.out_size)
        key = (self.H_ref_src.data_ptr(), self.H_ref_src._version, H.device, H.dtype, dtype)
        if self._grid_cache is None or self._grid_cache[0] != key:
            with torch.no_grad():
                g = homography_grid(H, self.hr_size, self.out_size, dtype=dtype)
                ident = identity_frames(H, self.hr_size, self.out_size)
            self._grid_cache = (key, (g, ident))
        return self._grid_cache[1]

    def _apply(self, fn, recurse=True):  # .to() / .cuda() / .double(): drop the cached grid
        self._grid_cache = None
        return super()._apply(fn, recurse)

    @property
    def n_frames(self) -> int:
        return self.H_ref_src.shape[1]

    def A(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        return self.A_channel_major(x).transpose(1, 2)

    def A_channel_major(self, x: torch.Tensor) -> torch.Tensor:  # noqa: N802
        """``A x`` in the contiguous layout ``(B, C, N, h, w)`` (``A(x)`` is its transpose view)."""
        check_shape(x, "B C H W", name="x", H=self.hr_size[0], W=self.hr_size[1])
        grid, ident = self.grid(x.dtype, x.device)
        if grid.shape[0] != x.shape[0]:
            if grid.shape[0] != 1:
                raise ShapeError(f"x has {x.shape[0]} batch items but H_ref_src has {grid.shape[0]}")
            grid = grid.expand(x.shape[0], *grid.shape[1:])
        return warp_with_grid(x, grid, self.n_frames, ident, channel_major=True)

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:  # noqa: N802
        check_shape(y, "B N C h w", name="y", N=self.n_frames, h=self.out_size[0], w=self.out_size[1])
        grid, ident = self.grid(y.dtype, y.device)
        if grid.shape[0] not in (1, y.shape[0]):
            raise ShapeError(f"y has {y.shape[0]} batch items but H_ref_src has {grid.shape[0]}")
        return warp_adjoint_with_grid(y, grid, self.hr_size, ident)

    def in_shape(self, y: torch.Tensor) -> tuple[int, ...]:
        return (y.shape[0], y.shape[2], *self.hr_size)
