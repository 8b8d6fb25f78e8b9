"""Point-spread-function blur with a stated border mode, and its exact adjoint (functional core).

Convention:
    ``blur(x, psf)`` is a true convolution of every channel with the PSF,
    ``y(p) = sum_q psf[q] * x(p + c - q)`` with the PSF origin ``c = (kh // 2, kw // 2)``
    (the centre for odd sizes), output the size of the input. Outside the image,
    ``x`` is extended by the border mode:

    * ``"zero"``: zero (the adjoint is the correlation with the PSF, cropped);
    * ``"reflect"``: mirror without repeating the edge pixel (numpy ``reflect``),
      periodically, so any PSF size works on any image size;
    * ``"replicate"``: the nearest edge pixel;
    * ``"circular"``: periodic.

    The padding is a linear index map, and the adjoint folds the padded border
    back onto the pixels it copied (exact in every mode).
"""

from __future__ import annotations

import math
from typing import Literal

import torch
import torch.nn.functional as F

from srtorch.core.checks import ShapeError, check_choice, check_tensor

__all__ = [
    "BORDER_MODES",
    "BorderMode",
    "blur",
    "blur_adjoint",
    "blur_decimate",
    "blur_decimate_adjoint",
    "gaussian_psf",
]

BorderMode = Literal["zero", "reflect", "replicate", "circular"]
BORDER_MODES: tuple[str, ...] = ("zero", "reflect", "replicate", "circular")


def gaussian_psf(
    sigma: float | torch.Tensor | tuple[float, float],
    size: int | tuple[int, int] | None = None,
    *,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
) -> torch.Tensor:
    """Sampled, normalised Gaussian PSF ``(kh, kw)`` (sums to one).

    Args:
        sigma: standard deviation in pixels, a scalar (also a tensor, which keeps
            the PSF differentiable in ``sigma``) or ``(sigma_y, sigma_x)``.
        size: kernel size (odd recommended); default ``2 * ceil(3 * sigma) + 1``.
        dtype: dtype (default: that of a tensor ``sigma``, else float32).
        device: device (default: that of a tensor ``sigma``).

    Returns:
        ``(kh, kw)`` kernel, ``psf[i, j] ∝ exp(-((i - ci)² / (2 σy²) + (j - cj)² / (2 σx²)))``
        with the centre ``c = (k - 1) / 2``.

    Raises:
        ValueError: ``sigma <= 0`` or a size below 1.

    Example:
        >>> k = gaussian_psf(1.0, 5)
        >>> k.shape, round(float(k.sum()), 6), bool(k[2, 2] == k.max())
        (torch.Size([5, 5]), 1.0, True)
    """
    if isinstance(sigma, torch.Tensor):
        s = sigma.reshape(-1)
        dtype = dtype or (sigma.dtype if sigma.is_floating_point() else torch.float32)
        device = device if device is not None else sigma.device
        s = s.to(dtype=dtype, device=device)
        sy, sx = (s[0], s[0]) if s.numel() == 1 else (s[0], s[1])
        smax = float(s.detach().max())
        smin = float(s.detach().min())
    else:
        sy, sx = (sigma, sigma) if not isinstance(sigma, (tuple, list)) else sigma
        smax, smin = max(sy, sx), min(sy, sx)
        dtype = dtype or torch.float32
    if not smin > 0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    if size is None:
        size = 2 * math.ceil(3 * smax) + 1
    kh, kw = (size, size) if isinstance(size, int) else size
    if kh < 1 or kw < 1:
        raise ValueError(f"PSF size must be >= 1, got {size}")
    iy = torch.arange(kh, dtype=dtype, device=device) - (kh - 1) / 2
    ix = torch.arange(kw, dtype=dtype, device=device) - (kw - 1) / 2
    gy = torch.exp(-(iy**2) / (2 * sy**2))
    gx = torch.exp(-(ix**2) / (2 * sx**2))
    k = gy[:, None] * gx[None, :]
    return k / k.sum()


def _border_index(n: int, before: int, after: int, mode: str, device) -> torch.Tensor:
    """Index into ``range(n)`` of every position of the padded axis ``[-before, n + after)``."""
    i = torch.arange(-before, n + after, device=device)
    if mode == "replicate":
        return i.clamp(0, n - 1)
    if mode == "circular":
        return i.remainder(n)
    # reflect (no edge repeat), periodic with period 2 (n - 1)
    if n == 1:
        return torch.zeros_like(i)
    period = 2 * (n - 1)
    r = i.remainder(period)
    return torch.where(r >= n, period - r, r)


def _pads(psf: torch.Tensor) -> tuple[int, int, int, int]:
    kh, kw = psf.shape[-2:]
    # correlation with the flipped kernel: origin of the flipped kernel is k - 1 - k // 2
    return kh - 1 - kh // 2, kh // 2, kw - 1 - kw // 2, kw // 2


def _pad(x: torch.Tensor, pads: tuple[int, int, int, int], mode: str) -> torch.Tensor:
    top, bottom, left, right = pads
    if mode == "zero":
        return F.pad(x, (left, right, top, bottom))
    H, W = x.shape[-2:]
    rows = _border_index(H, top, bottom, mode, x.device)
    cols = _border_index(W, left, right, mode, x.device)
    return x[..., rows[:, None], cols[None, :]]


def _fold_axis(z: torch.Tensor, dim: int, n: int, before: int, after: int, mode: str) -> torch.Tensor:
    """Adjoint of padding one axis: keep the centre and add the border strips to their sources."""
    core = z.narrow(dim, before, n)
    if before == 0 and after == 0:
        return core
    idx = _border_index(n, before, after, mode, z.device)
    strips = []
    if before:
        strips.append((z.narrow(dim, 0, before), idx[:before]))
    if after:
        strips.append((z.narrow(dim, before + n, after), idx[before + n :]))
    out = core
    for s, ix in strips:
        out = out.index_add(dim, ix, s)
    return out


def _unpad(
    z: torch.Tensor, size: tuple[int, int], pads: tuple[int, int, int, int], mode: str
) -> torch.Tensor:
    top, bottom, left, right = pads
    H, W = size
    if mode == "zero":
        return z[..., top : top + H, left : left + W]
    z = _fold_axis(z, z.ndim - 2, H, top, bottom, mode)
    return _fold_axis(z, z.ndim - 1, W, left, right, mode)


def _padded_conv(
    x: torch.Tensor, wts: torch.Tensor, pads: tuple[int, int, int, int], border: str, stride: int
) -> torch.Tensor:
    """Grouped convolution of the padded ``x``; symmetric zero padding is left to the convolution."""
    top, bottom, left, right = pads
    if border == "zero" and top == bottom and left == right:
        return F.conv2d(x, wts, stride=stride, padding=(top, left), groups=x.shape[1])
    return F.conv2d(_pad(x, pads, border), wts, stride=stride, groups=x.shape[1])


def _check(x: torch.Tensor, psf: torch.Tensor, border: str, name: str) -> int:
    check_tensor(x, name)
    check_tensor(psf, "psf")
    check_choice(border, BORDER_MODES, "border mode")
    if x.ndim < 3:
        raise ShapeError(f"{name} must have shape (..., C, H, W), got {tuple(x.shape)}")
    C = x.shape[-3]
    if psf.ndim == 2:
        return C
    if psf.ndim == 3 and psf.shape[0] in (1, C):
        return C
    raise ShapeError(f"psf must have shape (kh, kw) or (C, kh, kw) with C = {C}, got {tuple(psf.shape)}")


def _weights(psf: torch.Tensor, C: int, L: int, dtype, device) -> torch.Tensor:
    k = psf.to(dtype=dtype, device=device)
    if k.ndim == 2:
        k = k[None]
    k = k.expand(C, *k.shape[-2:]).flip(-1, -2)  # conv2d correlates: flip for a true convolution
    return k.repeat(L, 1, 1)[:, None]  # (L * C, 1, kh, kw)


def blur(x: torch.Tensor, psf: torch.Tensor, border: BorderMode = "zero") -> torch.Tensor:
    """Convolve every channel (and every leading item) with ``psf``; same size out.

    Convention:
        See the module docstring (true convolution, origin ``k // 2``, border mode).

    Args:
        x: ``(..., C, H, W)``; any leading dimensions (batch, frames).
        psf: ``(kh, kw)`` shared by all channels, or ``(C, kh, kw)`` per channel.
        border: ``"zero"``, ``"reflect"``, ``"replicate"`` or ``"circular"``.

    Returns:
        Tensor of the shape of ``x``.

    Example:
        >>> x = torch.zeros(1, 1, 5, 5); x[0, 0, 2, 2] = 1
        >>> psf = torch.tensor([[0.0, 0, 0], [0, 0.5, 0.5], [0, 0, 0]])
        >>> blur(x, psf)[0, 0, 2]  # impulse response is the PSF itself
        tensor([0.0000, 0.0000, 0.5000, 0.5000, 0.0000])
    """
    C = _check(x, psf, border, "x")
    lead = x.shape[:-3]
    H, W = x.shape[-2:]
    L = math.prod(lead)
    wts = _weights(psf, C, L, x.dtype, x.device)
    pads = _pads(psf)
    y = _padded_conv(x.reshape(1, L * C, H, W), wts, pads, border, 1)
    return y.reshape(*lead, C, H, W)


def blur_adjoint(y: torch.Tensor, psf: torch.Tensor, border: BorderMode = "zero") -> torch.Tensor:
    """Exact adjoint of :func:`blur` (correlation with the PSF, border folded back).

    Example:
        >>> x = torch.rand(2, 3, 7, 6, dtype=torch.float64)
        >>> y = torch.rand(2, 3, 7, 6, dtype=torch.float64)
        >>> k = torch.rand(3, 5, 4, dtype=torch.float64)
        >>> lhs = (blur(x, k, "reflect") * y).sum()
        >>> bool(torch.isclose(lhs, (x * blur_adjoint(y, k, "reflect")).sum(), rtol=1e-12))
        True
    """
    C = _check(y, psf, border, "y")
    lead = y.shape[:-3]
    H, W = y.shape[-2:]
    L = math.prod(lead)
    wts = _weights(psf, C, L, y.dtype, y.device)
    pads = _pads(psf)
    z = F.conv_transpose2d(y.reshape(1, L * C, H, W), wts, groups=L * C)
    return _unpad(z, (H, W), pads, border).reshape(*lead, C, H, W)


def blur_decimate(
    x: torch.Tensor, psf: torch.Tensor, factor: int, border: BorderMode = "zero"
) -> torch.Tensor:
    """``D(F) · blur``: the blur evaluated only at the kept pixels ``(F i, F j)`` (a strided convolution).

    Equal to ``decimate(blur(x, psf, border), factor)`` and faster by ``F²``.

    Args:
        x: ``(..., C, H, W)``.
        psf: ``(kh, kw)`` or ``(C, kh, kw)``.
        factor: integer ``F >= 1``.
        border: border mode of the blur.

    Returns:
        ``(..., C, ceil(H / F), ceil(W / F))``.

    Example:
        >>> x = torch.rand(1, 2, 7, 6)
        >>> k = gaussian_psf(1.0, 5)
        >>> torch.allclose(blur_decimate(x, k, 2), blur(x, k)[..., ::2, ::2], atol=1e-6)
        True
    """
    C = _check(x, psf, border, "x")
    lead = x.shape[:-3]
    H, W = x.shape[-2:]
    L = math.prod(lead)
    wts = _weights(psf, C, L, x.dtype, x.device)
    y = _padded_conv(x.reshape(1, L * C, H, W), wts, _pads(psf), border, factor)
    return y.reshape(*lead, C, *y.shape[-2:])


def blur_decimate_adjoint(
    y: torch.Tensor,
    psf: torch.Tensor,
    factor: int,
    hr_size: tuple[int, int],
    border: BorderMode = "zero",
) -> torch.Tensor:
    """Exact adjoint of :func:`blur_decimate` (zero insertion, correlation, border fold in one step).

    Args:
        y: ``(..., C, h, w)`` with ``h = ceil(H / F)``, ``w = ceil(W / F)``.
        psf: as in the forward map.
        factor: ``F``.
        hr_size: ``(H, W)`` of the high-resolution image.
        border: as in the forward map.

    Returns:
        ``(..., C, H, W)``.
    """
    C = _check(y, psf, border, "y")
    lead = y.shape[:-3]
    h, w = y.shape[-2:]
    H, W = hr_size
    L = math.prod(lead)
    wts = _weights(psf, C, L, y.dtype, y.device)
    pads = _pads(psf)
    kh, kw = psf.shape[-2:]
    top, bottom, left, right = pads
    # conv_transpose2d returns (h - 1) F - 2 p + k + output_padding; H - 1 - (h - 1) F lies
    # in [0, F - 1] because h = ceil(H / F)
    op_h, op_w = H - 1 - (h - 1) * factor, W - 1 - (w - 1) * factor
    if border == "zero" and top == bottom and left == right:
        # symmetric zero border: the transposed convolution crops it itself (contiguous output)
        z = F.conv_transpose2d(
            y.reshape(1, L * C, h, w),
            wts,
            stride=factor,
            padding=(top, left),
            groups=L * C,
            output_padding=(op_h, op_w),
        )
        return z.reshape(*lead, C, H, W)
    Hp, Wp = H + kh - 1, W + kw - 1
    # without padding the output is the padded HR size (h - 1) F + k + output_padding
    z = F.conv_transpose2d(
        y.reshape(1, L * C, h, w), wts, stride=factor, groups=L * C, output_padding=(op_h, op_w)
    )
    assert z.shape[-2:] == (Hp, Wp)
    return _unpad(z, (H, W), pads, border).reshape(*lead, C, H, W)
