"""Lookup tables on [0, 1]: differentiable apply, inverse, monotone projection.

Every photometric curve in srtorch (camera response, its inverse, intensity
mapping functions) is a per-channel table of ``K`` values sampled at the knots
``x_k = k / (K - 1)`` of the input range [0, 1] (``K = 256`` for 8-bit levels).
Between knots the curve is the linear interpolant, so applying it is
differentiable in both the input and the table values.

Convention:
    A table has shape ``(C, K)`` (one curve per channel, shared by the batch)
    or ``(B, C, K)`` (one per image). The input's channel axis is ``-3``
    (images ``(B, C, H, W)``, bursts ``(B, N, C, H, W)`` or a single ``(C, H, W)``).
    Inputs outside [0, 1] are clamped (the curve is held constant outside).
"""

from __future__ import annotations

import torch

from srtorch.core.checks import ShapeError, check_tensor

__all__ = ["apply_lut", "invert_lut", "isotonic_regression", "make_strictly_increasing"]


def _flatten(x: torch.Tensor, lut: torch.Tensor) -> tuple[torch.Tensor, tuple[int, ...], bool]:
    """Reshape ``x`` to ``(R, M)`` rows matching the rows of ``lut.reshape(R, K)``."""
    if x.dim() < 3:
        raise ShapeError(f"input must have a channel axis at -3 (C, H, W), got shape {tuple(x.shape)}")
    C = x.shape[-3]
    if lut.dim() == 2:
        if lut.shape[0] != C:
            raise ShapeError(f"table has {lut.shape[0]} channels, input has {C} (axis -3)")
        moved = x.movedim(-3, 0)
        return moved.reshape(C, -1), moved.shape, True
    if lut.dim() == 3:
        B = lut.shape[0]
        if x.dim() != 4 or x.shape[0] != B or lut.shape[1] != C:
            raise ShapeError(
                f"a (B, C, K) table needs an input (B, C, H, W) with B={B}, C={lut.shape[1]}, "
                f"got {tuple(x.shape)}"
            )
        return x.reshape(B * C, -1), x.shape, False
    raise ShapeError(f"table must have shape (C, K) or (B, C, K), got {tuple(lut.shape)}")


def _unflatten(y: torch.Tensor, shape: tuple[int, ...], moved: bool) -> torch.Tensor:
    return y.reshape(shape).movedim(0, -3) if moved else y.reshape(shape)


def apply_lut(x: torch.Tensor, lut: torch.Tensor) -> torch.Tensor:
    """Evaluate per-channel curves sampled on [0, 1] at ``x`` by linear interpolation.

    ``y = lut[c, k] (1 - t) + lut[c, k + 1] t`` with ``x (K - 1) = k + t``.

    Convention:
        ``x`` is on [0, 1] (clamped), channel axis ``-3``; ``lut`` is ``(C, K)`` or
        ``(B, C, K)`` with ``x`` of shape ``(B, C, H, W)``. Differentiable in ``x``
        (piecewise constant slope) and in ``lut``.

    Args:
        x: input values, any shape with channels at axis -3.
        lut: table values at the knots ``k / (K - 1)``.

    Returns:
        Tensor of the shape of ``x`` (dtype of ``lut`` and ``x`` promoted).

    Example:
        >>> lut = torch.linspace(0, 1, 256).pow(2.0)[None]       # y = x^2, 1 channel
        >>> round(float(apply_lut(torch.full((1, 1, 1), 0.5), lut).squeeze()), 4)
        0.25
    """
    check_tensor(x, "x")
    check_tensor(lut, "lut")
    K = lut.shape[-1]
    if K < 2:
        raise ShapeError(f"table needs at least 2 knots, got {K}")
    xf, shape, moved = _flatten(x, lut)
    L = lut.reshape(-1, K)
    t = xf.clamp(0, 1) * (K - 1)
    i0 = t.detach().floor().clamp(0, K - 2).long()
    frac = t - i0.to(t.dtype)
    y0 = torch.gather(L, 1, i0)
    y1 = torch.gather(L, 1, i0 + 1)
    return _unflatten(y0 + (y1 - y0) * frac, shape, moved)


def invert_lut(y: torch.Tensor, lut: torch.Tensor) -> torch.Tensor:
    """Invert strictly increasing per-channel curves: find ``x`` in [0, 1] with ``lut(x) = y``.

    The inverse of the piecewise-linear curve of :func:`apply_lut`, found with
    ``torch.searchsorted`` (no Python loop); values below ``lut[..., 0]`` give 0 and
    above ``lut[..., -1]`` give 1. Differentiable in ``y`` and ``lut``.

    Convention:
        As :func:`apply_lut`; ``lut`` must be non-decreasing along its last axis
        (flat runs map to their first knot).

    Example:
        >>> lut = torch.linspace(0, 1, 256).pow(2.0)[None]
        >>> round(float(invert_lut(torch.full((1, 1, 1), 0.25), lut).squeeze()), 4)
        0.5
    """
    check_tensor(y, "y")
    check_tensor(lut, "lut")
    K = lut.shape[-1]
    yf, shape, moved = _flatten(y, lut)
    L = lut.reshape(-1, K)
    yc = yf.to(L.dtype) if not yf.is_floating_point() else yf
    i1 = torch.searchsorted(L.detach().contiguous(), yc.detach().contiguous()).clamp(1, K - 1)
    i0 = i1 - 1
    y0 = torch.gather(L, 1, i0)
    y1 = torch.gather(L, 1, i1)
    frac = ((yc - y0) / (y1 - y0).clamp_min(torch.finfo(L.dtype).tiny)).clamp(0, 1)
    x = (i0.to(frac.dtype) + frac) / (K - 1)
    return _unflatten(x, shape, moved)


def make_strictly_increasing(lut: torch.Tensor, min_step: float = 1e-6) -> torch.Tensor:
    """Project curves onto strictly increasing ones (running maximum plus a tiny ramp).

    ``out[k] = max(lut[..k]) + k * min_step * span / K``, where ``span`` is the
    curve's range. (The ramp can vanish in rounding for low-precision dtypes;
    :func:`invert_lut` only needs non-decreasing tables.)

    Example:
        >>> out = make_strictly_increasing(torch.tensor([[0.0, 0.5, 0.4, 1.0]]))
        >>> bool((out.diff() > 0).all())
        True
    """
    m = torch.cummax(lut, dim=-1).values
    span = (m[..., -1:] - m[..., :1]).abs().clamp_min(1e-12)
    ramp = torch.arange(lut.shape[-1], device=lut.device, dtype=lut.dtype) * (min_step / lut.shape[-1])
    return m + ramp * span


def isotonic_regression(y: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Weighted least-squares non-decreasing fit along the last axis (pool adjacent violators).

    Solves ``min_m sum_k w_k (m_k - y_k)^2`` s.t. ``m_0 <= m_1 <= ...`` for each row.
    Entries with zero weight are filled by linear interpolation of the fit at their
    weighted neighbours (held constant beyond the first / last). The pooling loop
    runs over the ``K`` knots of each row (never over pixels), on the CPU in float64;
    the result is returned on ``y``'s device and dtype (not differentiable).

    Example:
        >>> isotonic_regression(torch.tensor([[1.0, 3.0, 2.0, 4.0]])).tolist()
        [[1.0, 2.5, 2.5, 4.0]]
    """
    import numpy as np

    K = y.shape[-1]
    w = torch.ones_like(y) if weight is None else weight.to(y.dtype).expand_as(y)
    Y = y.detach().reshape(-1, K).double().cpu().numpy()
    W = w.detach().reshape(-1, K).double().cpu().clamp_min(0).numpy()
    out = np.empty_like(Y)
    knots = np.arange(K, dtype=np.float64)
    for r in range(Y.shape[0]):
        keep = W[r] > 0
        if not keep.any():
            out[r] = np.maximum.accumulate(Y[r])
            continue
        vals: list[float] = []
        wts: list[float] = []
        cnt: list[int] = []
        for v, wt in zip(Y[r][keep].tolist(), W[r][keep].tolist()):
            vals.append(v)
            wts.append(wt)
            cnt.append(1)
            while len(vals) > 1 and vals[-2] > vals[-1]:
                w2 = wts[-2] + wts[-1]
                vals[-2] = (vals[-2] * wts[-2] + vals[-1] * wts[-1]) / w2
                wts[-2] = w2
                cnt[-2] += cnt[-1]
                del vals[-1], wts[-1], cnt[-1]
        fit = np.repeat(np.asarray(vals), np.asarray(cnt))
        out[r] = np.interp(knots, knots[keep], fit)
    res = torch.from_numpy(out).reshape(y.shape)
    return res.to(device=y.device, dtype=y.dtype)
