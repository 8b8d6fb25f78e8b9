"""Homography warp operator ``W(H_ref_src)``: reference HR image -> one warped copy per frame.

Convention:
    ``frame_k(p) = x(H_ref_src[k] p)``, bilinear (or bicubic), zero outside, pixel centres at
    integer coordinates (kornia ``warp_perspective(x, inverse(H), align_corners=True)``).
    ``H_ref_src`` is in the pixel coordinates of the grid the operator acts on (the
    HR grid inside :func:`~srtorch.operators.burst_operator`; convert LR-pixel
    homographies with :func:`~srtorch.operators.scale_homography`).
"""

from __future__ import annotations

import weakref

import torch

from srtorch.core.checks import ShapeError, check_shape
from srtorch.operators.base import LinearOperator
from srtorch.operators.functional.warp import (
    Interpolation,
    check_interpolation,
    homography_grid,
    identity_frames,
    normalize_homographies,
    warp_adjoint_chunks,
    warp_adjoint_with_grid,
    warp_chunks,
    warp_with_grid,
)

__all__ = ["Warp"]

#: grids alive in some Warp, by content of (H, sizes, dtype, device): operators rebuilt for the
#: same homographies (one per solve of an IRLS loop, one per solver call) share one grid
_GRIDS: dict[tuple, tuple[weakref.ref, torch.Tensor | None]] = {}


def _shared_grid(
    H: torch.Tensor, hr_size: tuple[int, int], out_size: tuple[int, int], dtype: torch.dtype
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``(grid, identity mask)`` for ``H``, reusing a grid another live operator already holds.

    Only weak references are kept: a grid is freed with the last operator that uses it.
    """
    key = (
        tuple(H.detach().flatten().tolist()),
        tuple(H.shape),
        hr_size,
        tuple(out_size),
        H.dtype,
        dtype,
        str(H.device),
    )
    hit = _GRIDS.get(key)
    if hit is not None:
        g = hit[0]()
        if g is not None:
            return g, hit[1]
    with torch.no_grad():
        g = homography_grid(H, hr_size, out_size, dtype=dtype)
        ident = identity_frames(H, hr_size, out_size)
    for k in [k for k, v in _GRIDS.items() if v[0]() is None]:
        del _GRIDS[k]
    _GRIDS[key] = (weakref.ref(g), ident)
    return g, ident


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
        frame_chunks: how many groups of frames one shared homography batch is cut into
            for :meth:`A_chunks` / :meth:`A_adjoint_chunks` (``None``: automatic, see
            :meth:`chunks`). ``grid_sample`` parallelises over its batch only, so a
            single image warped into ``N`` frames would otherwise run on one thread.
        interpolation: ``"bilinear"`` (default, 2x2 taps) or ``"bicubic"`` (4x4 taps,
            ``grid_sample``'s cubic convolution with ``a = -0.75``); the adjoint uses the
            same kernel, so it stays exact either way.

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
        frame_chunks: int | None = None,
        interpolation: Interpolation = "bilinear",
    ) -> None:
        super().__init__()
        self.register_buffer("H_ref_src", normalize_homographies(H_ref_src))
        self.hr_size = (int(hr_size[0]), int(hr_size[1]))
        self.out_size = tuple(out_size) if out_size is not None else self.hr_size
        self.cache_grid = cache_grid
        self.frame_chunks = frame_chunks
        self.interpolation = check_interpolation(interpolation)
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
            self._grid_cache = (key, _shared_grid(H, self.hr_size, self.out_size, dtype))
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
        return warp_with_grid(
            x, grid, self.n_frames, ident, channel_major=True, interpolation=self.interpolation
        )

    def chunks(self, x: torch.Tensor) -> int:
        """Frame groups ``T`` for an input like ``x``: a divisor of ``N``, at most the torch threads.

        ``1`` (no split) for batched inputs (``grid_sample`` already runs over the
        batch), off the CPU, or when ``N`` has no suitable divisor. The result does not
        depend on ``T`` except for the summation order of the adjoint.
        """
        N = self.n_frames
        if self.frame_chunks is not None:
            t = int(self.frame_chunks)
            if t < 1 or N % t:
                raise ValueError(f"frame_chunks must divide the {N} frames, got {t}")
            return t if x.shape[0] == 1 else 1
        if x.shape[0] != 1 or x.device.type != "cpu":
            return 1
        t = min(torch.get_num_threads(), N)
        while t > 1 and N % t:
            t -= 1
        return max(t, 1)

    def A_chunks(self, x: torch.Tensor, chunks: int) -> torch.Tensor:  # noqa: N802
        """``A x`` in the layout ``(B T, C, N / T, h, w)`` (frame ``k`` at ``[k // (N/T), :, k % (N/T)]``).

        ``T = chunks`` (from :meth:`chunks`; ``T = 1`` is :meth:`A_channel_major`).
        """
        if chunks == 1:
            return self.A_channel_major(x)
        check_shape(x, "B C H W", name="x", B=1, H=self.hr_size[0], W=self.hr_size[1])
        grid, ident = self.grid(x.dtype, x.device)
        return warp_chunks(x, grid, self.n_frames, chunks, ident, interpolation=self.interpolation)

    def A_adjoint_chunks(  # noqa: N802
        self, z: torch.Tensor, chunks: int, *, overwrite: bool = False
    ) -> torch.Tensor:
        """Adjoint of :meth:`A_chunks`: ``(B T, C, N / T, h, w)`` -> ``(B, C, H, W)``.

        ``overwrite=True`` lets it zero the identity frames of ``z`` in place (a tensor
        the caller owns and no longer needs) instead of copying it.
        """
        N, T = self.n_frames, chunks
        check_shape(z, "BT C n h w", name="z", n=N // T, h=self.out_size[0], w=self.out_size[1])
        grid, ident = self.grid(z.dtype, z.device)
        if T == 1 and grid.shape[0] not in (1, z.shape[0]):
            raise ShapeError(f"z has {z.shape[0]} batch items but H_ref_src has {grid.shape[0]}")
        return warp_adjoint_chunks(
            z, grid, self.hr_size, T, ident, overwrite=overwrite, interpolation=self.interpolation
        )

    def A_adjoint(self, y: torch.Tensor) -> torch.Tensor:  # noqa: N802
        check_shape(y, "B N C h w", name="y", N=self.n_frames, h=self.out_size[0], w=self.out_size[1])
        grid, ident = self.grid(y.dtype, y.device)
        if grid.shape[0] not in (1, y.shape[0]):
            raise ShapeError(f"y has {y.shape[0]} batch items but H_ref_src has {grid.shape[0]}")
        return warp_adjoint_with_grid(y, grid, self.hr_size, ident, interpolation=self.interpolation)

    def in_shape(self, y: torch.Tensor) -> tuple[int, ...]:
        return (y.shape[0], y.shape[2], *self.hr_size)
