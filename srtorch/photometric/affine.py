"""Affine photometric model between registered frames: ``z_dst = alpha z_src + beta`` (3.3).

The linear model used in super-resolution under small photometric changes
(Gevrekci 2009, chapter III-B-1; Capel & Zisserman): a gain ``alpha`` and an
offset ``beta`` per channel, fitted by (weighted) least squares on co-located
pixels that are valid in both frames.

Convention:
    Frames are registered ``(B, C, H, W)`` encoded intensities on [0, 1]. Returns
    ``alpha, beta`` of shape ``(B, C)``. The model is applied without clipping.
"""

from __future__ import annotations

import torch

from srtorch.core.checks import ShapeError, check_finite, check_shape
from srtorch.core.dtypes import linalg_dtype

__all__ = ["affine_photometric_apply", "affine_photometric_fit", "valid_pixels"]


def valid_pixels(z: torch.Tensor, low: float = 5.0 / 255.0, high: float = 250.0 / 255.0) -> torch.Tensor:
    """Boolean mask of intensities strictly inside ``(low, high)`` (not black-clipped or saturated).

    Example:
        >>> valid_pixels(torch.tensor([0.0, 0.5, 1.0])).tolist()
        [False, True, False]
    """
    return (z > low) & (z < high)


def affine_photometric_fit(
    z_src: torch.Tensor,
    z_dst: torch.Tensor,
    mask: torch.Tensor | None = None,
    weight: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Least-squares gain and offset with ``z_dst ~ alpha z_src + beta``, per image and channel.

    ``min sum_p w_p (alpha z_src(p) + beta - z_dst(p))^2`` over pixels where ``mask``
    holds (default: both values in (5, 250)/255), solved in closed form.

    Args:
        z_src: ``(B, C, H, W)`` frame to convert.
        z_dst: ``(B, C, H, W)`` reference frame, registered to ``z_src``.
        mask: optional boolean ``(B, 1 or C, H, W)`` of usable pixels.
        weight: optional non-negative ``(B, 1 or C, H, W)`` weights.

    Returns:
        ``(alpha, beta)``, each ``(B, C)``.

    Raises:
        ShapeError: shapes differ. ValueError: NaN input, or fewer than 2 usable pixels.

    Example:
        >>> src = torch.rand(1, 3, 8, 8) * 0.5 + 0.1
        >>> a, b = affine_photometric_fit(src, 1.5 * src + 0.05)
        >>> torch.allclose(a, torch.full((1, 3), 1.5), atol=1e-4)
        True
        >>> torch.allclose(b, torch.full((1, 3), 0.05), atol=1e-4)
        True
    """
    check_shape(z_src, "B C H W", name="z_src")
    if z_dst.shape != z_src.shape:
        raise ShapeError(f"z_dst must have the shape of z_src {tuple(z_src.shape)}, got {tuple(z_dst.shape)}")
    check_finite(z_src, "z_src")
    check_finite(z_dst, "z_dst")
    dt = linalg_dtype(z_src)
    x = z_src.to(dt)
    y = z_dst.to(dt)
    m = valid_pixels(z_src) & valid_pixels(z_dst) if mask is None else mask.expand_as(x).bool()
    w = m.to(dt) if weight is None else m.to(dt) * weight.to(dt).expand_as(x)
    dims = (-2, -1)
    S = w.sum(dims)
    if bool((S <= 0).any()):
        raise ValueError("affine_photometric_fit: no usable (unsaturated, weighted) pixels in some channel")
    mx = (w * x).sum(dims) / S
    my = (w * y).sum(dims) / S
    cov = (w * (x - mx[..., None, None]) * (y - my[..., None, None])).sum(dims)
    var = (w * (x - mx[..., None, None]) ** 2).sum(dims)
    alpha = cov / var.clamp_min(torch.finfo(dt).tiny)
    beta = my - alpha * mx
    return alpha.to(z_src.dtype), beta.to(z_src.dtype)


def affine_photometric_apply(z: torch.Tensor, alpha: torch.Tensor, beta: torch.Tensor) -> torch.Tensor:
    """``alpha z + beta`` per image and channel (``alpha, beta`` of shape ``(B, C)``), not clipped.

    Example:
        >>> z = torch.ones(1, 2, 1, 1)
        >>> affine_photometric_apply(z, torch.tensor([[2.0, 3.0]]), torch.zeros(1, 2)).flatten().tolist()
        [2.0, 3.0]
    """
    check_shape(z, "B C H W", name="z")
    if alpha.shape != z.shape[:2] or beta.shape != z.shape[:2]:
        raise ShapeError(f"alpha and beta must have shape {tuple(z.shape[:2])}, got {tuple(alpha.shape)}")
    return alpha[..., None, None] * z + beta[..., None, None]
