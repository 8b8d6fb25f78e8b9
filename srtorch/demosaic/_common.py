"""Shared building blocks of the demosaicking methods: validation, CFA masks, convolutions.

Convention:
    Mosaics are ``(B, 1, H, W)`` floats, full-colour images ``(B, 3, H, W)`` (R, G, B), values
    in [0, 1] (any range works: the methods are not clipped). A CFA pattern is named by its
    top-left 2x2 block (``"RGGB"``). Borders use ``reflect`` padding (the sample at -1 mirrors
    the one at +1), which keeps the Bayer parity: a padded mosaic is a mosaic of the same
    pattern, so linear methods stay exact on constant colours up to the border.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from srtorch.core.cfa import cfa_masks, check_cfa
from srtorch.core.checks import ShapeError, check_finite, check_shape

__all__ = [
    "DEFAULT_METHOD",
    "MIN_SIZE",
    "check_mosaic",
    "col_masks",
    "colour_difference_rb",
    "conv2d_same",
    "conv_h",
    "conv_v",
    "in_strips",
    "masks_for",
    "mosaic",
    "row_masks",
    "sym_valid",
]

#: The single-frame default, named here only: the method of :func:`srtorch.demosaic.demosaic`
#: and ``srtorch demosaic``, the start (``init``) of the POCS methods and of multi-frame
#: demosaicking, and so the start of the raw path (DSR, OSR). Chosen by the rule of
#: ``benchmarks/demosaic_sets.py``: the best mean CPSNR over Kodak-24 and CBSD68 among
#: srtorch's methods, at or above every peer on each set (benchmarks/results/demosaic.md).
DEFAULT_METHOD = "zhang2005"

#: smallest height and width the methods accept (9-tap a-trous filters with reflect padding).
MIN_SIZE = 5


def check_mosaic(x: torch.Tensor, name: str = "mosaic") -> dict[str, int]:
    """Validate a ``(B, 1, H, W)`` floating-point mosaic; return its sizes."""
    sizes = check_shape(x, "B 1 H W", name=name)
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor (values in [0, 1]), got {x.dtype}")
    if sizes["H"] < MIN_SIZE or sizes["W"] < MIN_SIZE:
        raise ShapeError(f"{name} must be at least {MIN_SIZE}x{MIN_SIZE} pixels, got {tuple(x.shape)}")
    check_finite(x, name)
    return sizes


def masks_for(x: torch.Tensor, pattern: str) -> torch.Tensor:
    """CFA masks ``(1, 3, H, W)`` for the spatial size, device and dtype of ``x``."""
    h, w = x.shape[-2:]
    block = cfa_masks(check_cfa(pattern), (2, 2), device=x.device, dtype=x.dtype)
    return block.repeat(1, (h + 1) // 2, (w + 1) // 2)[None, :, :h, :w]


def row_masks(x: torch.Tensor, pattern: str) -> tuple[torch.Tensor, torch.Tensor]:
    """``(1, 1, H, W)`` masks of the rows that hold red samples and of those that hold blue ones."""
    m = masks_for(x, pattern)
    red_rows = m[:, 0:1].amax(dim=-1, keepdim=True).expand_as(m[:, 0:1])
    blue_rows = m[:, 2:3].amax(dim=-1, keepdim=True).expand_as(m[:, 2:3])
    return red_rows, blue_rows


def col_masks(x: torch.Tensor, pattern: str) -> tuple[torch.Tensor, torch.Tensor]:
    """``(1, 1, H, W)`` masks of the columns that hold red samples and of those that hold blue ones."""
    m = masks_for(x, pattern)
    red_cols = m[:, 0:1].amax(dim=-2, keepdim=True).expand_as(m[:, 0:1])
    blue_cols = m[:, 2:3].amax(dim=-2, keepdim=True).expand_as(m[:, 2:3])
    return red_cols, blue_cols


_K_RB = torch.tensor([[1.0, 2.0, 1.0], [2.0, 4.0, 2.0], [1.0, 2.0, 1.0]], dtype=torch.float64) / 4


def colour_difference_rb(mosaic: torch.Tensor, green: torch.Tensor, pattern: str) -> torch.Tensor:
    """Red and blue from a full green plane by bilinear interpolation of ``R - G`` and ``B - G``.

    Args:
        mosaic: ``(B, 1, H, W)`` mosaic.
        green: ``(B, 1, H, W)`` interpolated green (equal to the samples at green sites).
        pattern: CFA pattern.

    Returns:
        ``(B, 3, H, W)`` image; the red and blue samples are kept.
    """
    m = masks_for(mosaic, pattern)
    d = (mosaic - green) * m[:, 0::2]  # (B, 2, H, W): sparse R - G and B - G
    # _K_RB is separable, [1, 2, 1] / 2 along each axis: two 'valid' passes on one padding
    dp = F.pad(d, (1, 1, 1, 1), mode="reflect")
    rb = green + sym_valid(sym_valid(dp, [1.0, 0.5], -1), [1.0, 0.5], -2)
    rb = torch.where(m[:, 0::2] > 0, mosaic.expand_as(rb), rb)
    return torch.cat([rb[:, 0:1], green, rb[:, 1:2]], dim=1)


def mosaic(rgb: torch.Tensor, pattern: str = "RGGB") -> torch.Tensor:
    """Sample a full-colour image with a Bayer CFA.

    Convention:
        Pattern named by its top-left 2x2 block; ``mosaic[y, x] = rgb[c(y, x), y, x]``.

    Args:
        rgb: ``(B, 3, H, W)`` image.
        pattern: ``"RGGB"``, ``"BGGR"``, ``"GRBG"`` or ``"GBRG"``.

    Returns:
        ``(B, 1, H, W)`` mosaic, same device and dtype as ``rgb``.

    Example:
        >>> rgb = torch.stack([torch.full((2, 2), v) for v in (0.1, 0.5, 0.9)])[None]
        >>> mosaic(rgb, "RGGB")[0, 0]
        tensor([[0.1000, 0.5000],
                [0.5000, 0.9000]])
    """
    check_shape(rgb, "B 3 H W", name="rgb")
    return (rgb * masks_for(rgb, pattern)).sum(dim=1, keepdim=True)


def _depthwise(x: torch.Tensor, k: torch.Tensor, pad: tuple[int, int, int, int], mode: str) -> torch.Tensor:
    b, c, h, w = x.shape
    k = k.to(device=x.device, dtype=x.dtype)
    xp = F.pad(x.reshape(b * c, 1, h, w), pad, mode=mode) if any(pad) else x.reshape(b * c, 1, h, w)
    return F.conv2d(xp, k[None, None]).reshape(b, c, h, w)


def conv2d_same(x: torch.Tensor, k: torch.Tensor, mode: str = "reflect") -> torch.Tensor:
    """Correlate every channel of ``x`` with the odd-sized 2-D kernel ``k`` (same size output).

    ``mode`` is the ``torch.nn.functional.pad`` mode (``"reflect"`` or ``"constant"``).
    """
    kh, kw = k.shape
    return _depthwise(x, k, (kw // 2, kw // 2, kh // 2, kh // 2), mode)


def _shifted_sum(x: torch.Tensor, k: torch.Tensor, dim: int, mode: str) -> torch.Tensor:
    # 1-D correlation as a sum of shifted copies (skips zero taps): several times faster on
    # the CPU than conv2d with one input channel, and the same on CUDA.
    taps = k.tolist()
    p = len(taps) // 2
    n = x.shape[dim]
    pad = (p, p, 0, 0) if dim == -1 else (0, 0, p, p)
    xp = F.pad(x, pad, mode=mode)
    out = None
    for i, c in enumerate(taps):
        if c == 0.0:
            continue
        term = xp.narrow(dim, i, n) * c
        out = term if out is None else out + term
    return out if out is not None else torch.zeros_like(x)


def conv_h(x: torch.Tensor, k: torch.Tensor, mode: str = "reflect") -> torch.Tensor:
    """Correlate every row of ``x`` with the odd-length 1-D kernel ``k``."""
    return _shifted_sum(x, k, -1, mode)


def conv_v(x: torch.Tensor, k: torch.Tensor, mode: str = "reflect") -> torch.Tensor:
    """Correlate every column of ``x`` with the odd-length 1-D kernel ``k``."""
    return _shifted_sum(x, k, -2, mode)


def sym_valid(x: torch.Tensor, half: list[float], dim: int) -> torch.Tensor:
    """'Valid' correlation along ``dim`` with the symmetric taps ``[c0, c1, ..., cr]`` (centre first).

    The output is ``2 r`` shorter along ``dim``. Written as fused in-place multiply-adds on one
    output buffer (no temporaries), which is what makes the POCS methods fast on the CPU.
    """
    r = len(half) - 1
    n = x.shape[dim] - 2 * r
    out = x.narrow(dim, r, n) * half[0]
    for k in range(1, r + 1):
        if half[k] != 0.0:
            out.add_(x.narrow(dim, r - k, n), alpha=half[k])
            out.add_(x.narrow(dim, r + k, n), alpha=half[k])
    return out


#: target number of pixels of one strip of :func:`in_strips` (keeps the working set in cache).
STRIP_PIXELS = 1 << 16


def in_strips(
    fn, tensors: list[torch.Tensor], halo: int, pixels: int | None = None, *, any_threads: bool = False
) -> torch.Tensor:
    """Apply a local, shift-equivariant ``fn(*tensors) -> (B, C, H, W)`` in horizontal strips.

    Each strip carries ``halo`` extra rows on both sides (cut off afterwards), so the result equals
    ``fn(*tensors)`` exactly when ``fn``'s output at a pixel depends only on inputs within ``halo``
    rows and ``fn`` pads with ``reflect`` at the image border. Strips start on even rows, so a
    strip of a mosaic is a mosaic of the same CFA pattern. Small images are done in one call.
    On the CPU with one intra-op thread this keeps the intermediate planes in cache (and out of
    fresh page-faulted allocations): ~1.8x faster for the POCS methods. With more threads (each
    op a parallel region: many small ones cost more than they gain, 4x slower measured on a
    contended machine) and on other devices ``fn`` runs once on the whole image, unless
    ``any_threads`` (strips at any thread count on the CPU).
    """
    h, w = tensors[0].shape[-2:]
    halo = halo + (halo % 2)
    rows = max(2 * halo, 8, (STRIP_PIXELS if pixels is None else pixels) // max(w, 1))
    rows += rows % 2
    many_threads = torch.get_num_threads() > 1 and not any_threads
    if tensors[0].device.type != "cpu" or many_threads or h <= rows + 2 * halo:
        return fn(*tensors)
    outs = []
    for a in range(0, h, rows):
        b = min(a + rows, h)
        lo, hi = max(a - halo, 0), min(b + halo, h)
        if hi - lo < MIN_SIZE:  # tiny last strip: extend it upwards (even start kept)
            lo = max(hi - MIN_SIZE - (hi - MIN_SIZE) % 2, 0)
        out = fn(*[t[..., lo:hi, :] for t in tensors])
        outs.append(out[..., a - lo : b - lo, :])
    return torch.cat(outs, dim=-2)
