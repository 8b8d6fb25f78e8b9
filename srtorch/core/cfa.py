"""Bayer colour-filter-array patterns, named by their top-left 2x2 block.

Convention:
    A pattern is named by its top-left 2x2 block read row by row: ``"RGGB"`` has
    red at (row 0, col 0), green at (0, 1) and (1, 0), blue at (1, 1). Channel
    indices are R = 0, G = 1, B = 2.

Other libraries name the same patterns differently; :data:`KORNIA_CFA` and
:data:`OPENCV_BAYER` give the mapping (tested against both libraries).
"""

from __future__ import annotations

from typing import Literal

import torch

from srtorch.core.checks import check_choice

__all__ = [
    "CFA_PATTERNS",
    "KORNIA_CFA",
    "OPENCV_BAYER",
    "CfaPattern",
    "cfa_channel_index",
    "cfa_masks",
    "check_cfa",
]

CfaPattern = Literal["RGGB", "BGGR", "GRBG", "GBRG"]
CFA_PATTERNS: tuple[str, ...] = ("RGGB", "BGGR", "GRBG", "GBRG")

#: srtorch name -> name of the member of ``kornia.color.CFA`` with the same layout.
#: kornia names a pattern by the 2x2 block starting at (1, 1): ``CFA.BG`` is RGGB.
KORNIA_CFA: dict[str, str] = {"RGGB": "BG", "BGGR": "RG", "GRBG": "GB", "GBRG": "GR"}

#: srtorch name -> OpenCV conversion code suffix of ``cv2.COLOR_Bayer??2BGR``.
#: OpenCV also names a pattern by its second row/column: ``COLOR_BayerBG2BGR`` is RGGB.
OPENCV_BAYER: dict[str, str] = {"RGGB": "BG", "BGGR": "RG", "GRBG": "GB", "GBRG": "GR"}

_CHANNEL = {"R": 0, "G": 1, "B": 2}


def check_cfa(pattern: str) -> str:
    """Return ``pattern`` upper-cased if it is a known Bayer pattern, else raise ``ValueError``.

    Example:
        >>> check_cfa("rggb")
        'RGGB'
        >>> check_cfa("RGBG")
        Traceback (most recent call last):
        ...
        ValueError: unknown CFA pattern 'RGBG'; choose one of: BGGR, GBRG, GRBG, RGGB
    """
    if not isinstance(pattern, str):
        raise TypeError(f"CFA pattern must be a string such as 'RGGB', got {type(pattern).__name__}")
    up = pattern.upper()
    if up not in CFA_PATTERNS:
        check_choice(pattern, CFA_PATTERNS, "CFA pattern")
    return up


def cfa_channel_index(pattern: str) -> tuple[tuple[int, int], tuple[int, int]]:
    """Channel index (R=0, G=1, B=2) at each position of the 2x2 block.

    Example:
        >>> cfa_channel_index("GRBG")
        ((1, 0), (2, 1))
    """
    p = check_cfa(pattern)
    return ((_CHANNEL[p[0]], _CHANNEL[p[1]]), (_CHANNEL[p[2]], _CHANNEL[p[3]]))


def cfa_masks(
    pattern: str,
    size: tuple[int, int],
    *,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
) -> torch.Tensor:
    """Binary sampling masks ``(3, H, W)`` of a Bayer pattern; they sum to one everywhere.

    Args:
        pattern: ``"RGGB"``, ``"BGGR"``, ``"GRBG"`` or ``"GBRG"``.
        size: ``(h, w)``, any sizes (odd included).
        device: device of the result.
        dtype: dtype of the result.

    Returns:
        ``(3, h, w)`` tensor, ``masks[c, y, x] = 1`` where channel ``c`` is sampled.

    Example:
        >>> m = cfa_masks("RGGB", (2, 3))
        >>> m[0]
        tensor([[1., 0., 1.],
                [0., 0., 0.]])
        >>> bool((m.sum(0) == 1).all())
        True
    """
    idx = cfa_channel_index(pattern)
    h, w = size
    ys = torch.arange(h, device=device) % 2
    xs = torch.arange(w, device=device) % 2
    block = torch.tensor(idx, device=device)
    chan = block[ys[:, None], xs[None, :]]
    masks = torch.stack([(chan == c) for c in range(3)]).to(dtype)
    return masks
