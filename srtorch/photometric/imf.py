"""Intensity mapping functions (IMF) between differently exposed frames (3.5).

Two frames of one scene with exposures ``a_i``, ``a_j`` relate through
``z_j = g_ji(z_i) = f(alpha_ji f^-1(z_i) + beta_ji)`` (Gevrekci 2009, 3.5). The IMF
can be estimated without the CRF:

* :func:`imf_from_histograms`: histogram specification, ``g = F_j^-1 o F_i`` with the
  cumulative histograms ``F`` (Grossberg & Nayar, "Determining the camera response
  from images: what is knowable?", PAMI 2003, doi:10.1109/TPAMI.2003.1240119). Needs no
  registration; valid when the frames see the same scene without heavy saturation.
* :func:`imf_from_comparagram`: from the joint histogram (comparagram, Mann 2000,
  doi:10.1109/83.855431) of registered frames: the count-weighted conditional mean of
  ``z_j`` for each level of ``z_i``, projected onto non-decreasing curves by
  weighted isotonic regression.
* :func:`imf_from_crf`: the exact IMF ``f(k f^-1(z))`` of a known camera and exposure ratio.

Convention:
    Frames are ``(B, C, H, W)`` encoded intensities on [0, 1]; an IMF is a
    non-decreasing ``(B, C, L)`` table (``(C, L)`` for :func:`imf_from_crf`) over the
    ``L`` levels ``k / (L - 1)``, applied with :func:`apply_imf` (linear interpolation,
    differentiable). The output is on [0, 1].
"""

from __future__ import annotations

import torch

from srtorch.core.checks import ShapeError, check_finite, check_shape
from srtorch.photometric.lut import apply_lut, invert_lut, isotonic_regression, make_strictly_increasing

__all__ = [
    "apply_imf",
    "comparagram",
    "imf_from_comparagram",
    "imf_from_crf",
    "imf_from_histograms",
    "quantize",
]


def quantize(z: torch.Tensor, levels: int = 256) -> torch.Tensor:
    """Integer level ``round(z (L - 1))`` of intensities on [0, 1] (clamped), as ``long``.

    Example:
        >>> quantize(torch.tensor([0.0, 0.5, 1.0, 1.2])).tolist()
        [0, 128, 255, 255]
    """
    return torch.round(z.clamp(0, 1) * (levels - 1)).long()


def _check_pair(z_src: torch.Tensor, z_dst: torch.Tensor) -> dict[str, int]:
    s = check_shape(z_src, "B C H W", name="z_src")
    if z_dst.shape != z_src.shape:
        raise ShapeError(f"z_dst must have the shape of z_src {tuple(z_src.shape)}, got {tuple(z_dst.shape)}")
    check_finite(z_src, "z_src")
    check_finite(z_dst, "z_dst")
    return s


def _histograms(z: torch.Tensor, levels: int, w: torch.Tensor) -> torch.Tensor:
    B, C = z.shape[:2]
    q = quantize(z, levels).reshape(B * C, -1)
    idx = q + levels * torch.arange(B * C, device=z.device)[:, None]
    h = torch.bincount(idx.reshape(-1), weights=w.reshape(-1), minlength=B * C * levels)
    return h.reshape(B, C, levels)


def comparagram(
    z_src: torch.Tensor, z_dst: torch.Tensor, levels: int = 256, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Joint histogram ``J[b, c, u, v] = #{p : level(z_src) = u, level(z_dst) = v}``.

    Args:
        z_src, z_dst: registered ``(B, C, H, W)`` frames on [0, 1].
        levels: number of levels ``L``.
        mask: optional boolean ``(B, 1 or C, H, W)``; only these pixels count.

    Returns:
        ``(B, C, L, L)`` counts (dtype of ``z_src``).

    Example:
        >>> z = torch.rand(1, 1, 16, 16)
        >>> J = comparagram(z, z)
        >>> off_diagonal = J - torch.diag_embed(torch.diagonal(J, dim1=-2, dim2=-1))
        >>> bool(J.sum() == 256) and bool(off_diagonal.sum() == 0)
        True
    """
    _check_pair(z_src, z_dst)
    B, C = z_src.shape[:2]
    w = torch.ones_like(z_src) if mask is None else mask.expand_as(z_src).to(z_src.dtype)
    u = quantize(z_src, levels).reshape(B * C, -1)
    v = quantize(z_dst, levels).reshape(B * C, -1)
    base = torch.arange(B * C, device=z_src.device)[:, None] * (levels * levels)
    idx = (base + u * levels + v).reshape(-1)
    J = torch.bincount(idx, weights=w.reshape(-1), minlength=B * C * levels * levels)
    return J.reshape(B, C, levels, levels).to(z_src.dtype)


def imf_from_comparagram(
    z_src: torch.Tensor,
    z_dst: torch.Tensor,
    mask: torch.Tensor | None = None,
    levels: int = 256,
    min_count: float = 1.0,
) -> torch.Tensor:
    """Monotone IMF ``z_dst = g(z_src)`` from the comparagram of registered frames.

    For each source level ``u`` the conditional mean ``E[z_dst | level(z_src) = u]``
    is taken from the joint histogram; levels seen fewer than ``min_count`` times get
    weight 0; a count-weighted isotonic regression makes the curve non-decreasing and
    fills empty levels by interpolation.

    Args:
        z_src, z_dst: registered ``(B, C, H, W)`` frames on [0, 1].
        mask: optional boolean ``(B, 1 or C, H, W)`` of usable pixels (e.g. not
            misregistered); saturated pixels are part of the mapping and may stay.
        levels: number of table entries ``L``.
        min_count: minimum number of pixels for a level to count.

    Returns:
        ``(B, C, L)`` non-decreasing table on [0, 1].

    Example:
        >>> src = torch.rand(1, 3, 32, 32)
        >>> lut = imf_from_comparagram(src, src.sqrt())
        >>> bool((lut.diff() >= 0).all()), round(float(lut[0, 0, 64]), 2)            # sqrt(64/255)
        (True, 0.5)
    """
    J = comparagram(z_src, z_dst, levels, mask)
    v = torch.linspace(0, 1, levels, device=J.device, dtype=J.dtype)
    n = J.sum(-1)
    mean = (J * v).sum(-1) / n.clamp_min(1)
    w = torch.where(n >= min_count, n, torch.zeros_like(n))
    if bool((w.sum(-1) <= 0).any()):
        raise ValueError("imf_from_comparagram: a channel has no usable pixels")
    return isotonic_regression(mean, w).clamp(0, 1)


def imf_from_histograms(
    z_src: torch.Tensor,
    z_dst: torch.Tensor,
    mask: torch.Tensor | None = None,
    levels: int = 256,
) -> torch.Tensor:
    """Monotone IMF by histogram specification: ``g(u) = F_dst^-1(F_src(u))``.

    ``F`` are mid-bin cumulative histograms (``F(u) = (#{< u} + #{= u} / 2) / n``); the
    inverse interpolates linearly between levels. The frames need not be registered,
    but must show the same scene content (same pixel count in the mask).

    Args:
        z_src, z_dst: ``(B, C, H, W)`` frames on [0, 1].
        mask: optional boolean ``(B, 1 or C, H, W)`` of pixels to count in both.
        levels: number of table entries ``L``.

    Returns:
        ``(B, C, L)`` non-decreasing table on [0, 1].

    Example:
        >>> src = torch.rand(1, 1, 64, 64)
        >>> lut = imf_from_histograms(src, src ** 2)
        >>> abs(float(lut[0, 0, 128]) - (128 / 255) ** 2) < 0.02
        True
    """
    _check_pair(z_src, z_dst)
    w = torch.ones_like(z_src) if mask is None else mask.expand_as(z_src).to(z_src.dtype)
    hs = _histograms(z_src, levels, w)
    hd = _histograms(z_dst, levels, w)
    if bool((hs.sum(-1) <= 0).any()):
        raise ValueError("imf_from_histograms: a channel has no usable pixels")

    def mid_cdf(h: torch.Tensor) -> torch.Tensor:
        c = torch.cumsum(h, -1)
        return (c - 0.5 * h) / c[..., -1:]

    Fs = mid_cdf(hs)
    Fd = make_strictly_increasing(mid_cdf(hd), min_step=1e-9)
    B, C, L = Fs.shape
    # level of dst whose mid-CDF equals Fs(u); interpolating inside the dst table
    pos = invert_lut(Fs.reshape(B, C, L, 1), Fd)  # (B, C, L, 1) on [0, 1]
    return pos.reshape(B, C, L).clamp(0, 1)


def imf_from_crf(crf: torch.nn.Module, ratio: float | torch.Tensor, offset: float = 0.0) -> torch.Tensor:
    """Exact IMF of a known camera: ``g(z) = f(ratio * f^-1(z) + offset)`` on the CRF's levels (3.5).

    Args:
        crf: a :class:`~srtorch.photometric.response.CameraResponse`.
        ratio: exposure ratio ``alpha = a_dst / a_src`` (scalar or ``(C,)``).
        offset: ``beta`` in the CRF's exposure units.

    Returns:
        ``(C, L)`` table on [0, 1].

    Example:
        >>> from srtorch.photometric.response import CameraResponse
        >>> lut = imf_from_crf(CameraResponse.gamma(2.0, channels=1), 4.0)      # z -> min(2 z, 1)
        >>> [round(float(lut[0, k]), 3) for k in (51, 200)]
        [0.4, 1.0]
    """
    g = crf.inverse_lut
    r = torch.as_tensor(ratio, dtype=g.dtype, device=g.device).reshape(-1, 1)
    E = r * g + offset
    return crf(E[:, :, None]).squeeze(-1)


def apply_imf(z: torch.Tensor, lut: torch.Tensor) -> torch.Tensor:
    """Map intensities through an IMF table (:func:`~srtorch.photometric.lut.apply_lut`).

    Example:
        >>> lut = torch.linspace(0, 1, 256).pow(2)[None, None]
        >>> round(apply_imf(torch.full((1, 1, 1, 1), 0.5), lut).item(), 4)
        0.25
    """
    return apply_lut(z, lut)
