"""Pixel-grid geometry shared by the stages: homography displacement fields and bilinear sampling.

Convention (as everywhere in srtorch): pixel centres at integer coordinates, channel 0 of a field
is ``x`` (column), channel 1 is ``y``; ``H_ref_src`` maps frame pixels to reference pixels.

:func:`homography_flow` serves registration (:mod:`srtorch.registration.local`), the operators'
test fields (:func:`srtorch.operators.registry.random_test_flows`) and the merge
(:mod:`srtorch.solvers.wronski2019`); it lives here, below all of them. :func:`sample_bilinear`
and :func:`pixel_grid_to_normalized` are the two ways the stages turn pixel coordinates into
``grid_sample``'s ``align_corners=True`` grid; they round differently (``2 x / (w - 1) - 1``
against ``x · (2 / (w - 1)) - 1``, the second written in place), and each caller keeps the one it had
so that its results stay bit-identical.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from srtorch.core.checks import ShapeError, check_tensor

__all__ = ["homography_flow", "pixel_grid_to_normalized", "sample_bilinear"]


def homography_flow(H_ref_src: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Displacement field of homographies on the grid they act on: ``H p - p``.

    Args:
        H_ref_src: ``(..., 3, 3)`` homographies (``p_ref ~ H_ref_src p_src``).
        size: ``(h, w)`` of the grid of ``p`` (the frame's grid).

    Returns:
        ``(..., 2, h, w)``: frame pixel ``q`` shows the reference point ``q + flow[:, q]``
        (a ``flow_ref_src``). ``homography_flow(inverse(H_ref_src), size)`` is the
        ``flow_src_ref`` of a pure homography motion.

    Example:
        >>> H = torch.eye(3); H[0, 2] = 1.5
        >>> homography_flow(H, (2, 3))[:, 1, 2].tolist()
        [1.5, 0.0]
    """
    check_tensor(H_ref_src, "H_ref_src")
    if H_ref_src.shape[-2:] != (3, 3):
        raise ShapeError(f"H_ref_src must have shape (..., 3, 3), got {tuple(H_ref_src.shape)}")
    dt = H_ref_src.dtype if H_ref_src.dtype.is_floating_point else torch.float32
    if dt in (torch.float16, torch.bfloat16):
        dt = torch.float32
    H = H_ref_src.to(dt)
    h, w = size
    # separable terms: each entry is (row term (h, 1)) + (column term (1, w)), one full-size op apiece
    x = torch.arange(w, dtype=dt, device=H.device)
    y = torch.arange(h, dtype=dt, device=H.device)[:, None]
    Hx = H[..., None, None]  # (..., 3, 3, 1, 1)

    def row_col(i: int) -> torch.Tensor:
        return (Hx[..., i, 1, :, :] * y + Hx[..., i, 2, :, :]) + Hx[..., i, 0, :, :] * x

    d = row_col(2)
    tiny = d.abs() <= 1e-12
    if bool(tiny.any()):
        d = torch.where(tiny, torch.full_like(d, 1e-12), d)
    out = torch.empty(*H.shape[:-2], 2, h, w, dtype=dt, device=H.device)
    torch.div(row_col(0), d, out=out[..., 0, :, :]).sub_(x)
    torch.div(row_col(1), d, out=out[..., 1, :, :]).sub_(y)
    return out


def sample_bilinear(
    img: torch.Tensor, x: torch.Tensor, y: torch.Tensor, padding: str = "zeros"
) -> torch.Tensor:
    """Bilinear samples ``(B, C, H, W)`` of ``img`` ``(B, C, h, w)`` at pixel coordinates ``x``, ``y``
    ``(B, H, W)``.

    ``grid_sample(align_corners=True)`` with the grid ``2 x / max(w - 1, 1) - 1`` (cast to ``img``'s
    dtype); ``padding``: ``"zeros"`` (0 outside) or ``"border"`` (replicated).

    Example:
        >>> img = torch.arange(6.0).view(1, 1, 2, 3)
        >>> sample_bilinear(img, torch.tensor([[[0.5, 2.0]]]), torch.tensor([[[0.0, 1.0]]]))[0, 0].tolist()
        [[0.5, 5.0]]
    """
    h, w = img.shape[-2:]
    gx = 2 * x / max(w - 1, 1) - 1
    gy = 2 * y / max(h - 1, 1) - 1
    grid = torch.stack([gx, gy], dim=-1).to(img.dtype)
    return F.grid_sample(img, grid, mode="bilinear", padding_mode=padding, align_corners=True)


def pixel_grid_to_normalized(
    x: torch.Tensor, y: torch.Tensor, size: tuple[int, int], dtype: torch.dtype | None = None
) -> torch.Tensor:
    """``grid_sample`` grid ``(*x.shape, 2)`` (``align_corners=True``) of pixel coordinates ``x``, ``y``
    on an ``(h, w)`` image: ``x · (2 / max(w - 1, 1)) - 1``, written into one new tensor of ``dtype``
    (default ``x``'s).

    Example:
        >>> pixel_grid_to_normalized(torch.tensor([0.0, 2.0]), torch.tensor([1.0, 0.0]), (2, 3)).tolist()
        [[-1.0, 1.0], [1.0, -1.0]]
    """
    h, w = size
    grid = torch.empty(*x.shape, 2, dtype=x.dtype if dtype is None else dtype, device=x.device)
    torch.mul(x, 2.0 / max(w - 1, 1), out=grid[..., 0])
    torch.mul(y, 2.0 / max(h - 1, 1), out=grid[..., 1])
    return grid.sub_(1.0)
