"""Non-maxima suppression of cornerness maps into keypoints (Gevrekci 2009, chapter II-D).

Responses below ``threshold_rel`` times the maximum (2 % in the dissertation) are dropped and
the 3x3 local maxima of the rest are kept; alternatively the ``top_n`` strongest local maxima.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from srtorch.core.checks import ShapeError, check_shape

__all__ = ["Keypoints", "nms", "prepare_mask"]


@dataclass
class Keypoints:
    """Keypoints of one image.

    Attributes:
        points: ``(K, 2)`` float ``(x, y)`` pixel coordinates (integer-valued after NMS).
        scores: ``(K,)`` response at each point, strongest first.
    """

    points: torch.Tensor
    scores: torch.Tensor

    def __len__(self) -> int:
        return int(self.points.shape[0])


def prepare_mask(mask: torch.Tensor | None, b: int, h: int, w: int, device) -> torch.Tensor | None:
    """Broadcast a mask given as ``(H, W)``, ``(1|B, 1, H, W)`` to a bool ``(B, 1, H, W)``."""
    if mask is None:
        return None
    if mask.dim() == 2:
        mask = mask[None, None]
    if mask.dim() == 3:
        mask = mask[:, None]
    if mask.dim() != 4 or mask.shape[1] != 1 or mask.shape[-2:] != (h, w) or mask.shape[0] not in (1, b):
        raise ShapeError(
            f"mask must be (H, W) or (1|B, 1, H, W) with H, W = {h}, {w}, got {tuple(mask.shape)}"
        )
    return (mask > 0.5 if mask.is_floating_point() else mask.bool()).to(device).expand(b, 1, h, w)


def nms(
    response: torch.Tensor,
    threshold_rel: float | None = 0.02,
    top_n: int | None = None,
    mask: torch.Tensor | None = None,
    border: int = 3,
) -> list[Keypoints]:
    """Keypoints from a cornerness map: 3x3 local maxima above a relative threshold, or the top N.

    A pixel is kept if it equals the maximum of its 3x3 neighbourhood, lies inside ``mask``
    and at least ``border`` pixels from the image edge, and its response is positive and at
    least ``threshold_rel * max`` (max over the masked, bordered region of that image). With
    ``top_n`` the ``top_n`` strongest surviving maxima are returned (set ``threshold_rel=None``
    to rank all positive maxima). Not differentiable (it selects).

    Convention:
        Points are ``(x, y)`` = (column, row) at pixel centres.

    Args:
        response: ``(B, 1, H, W)`` cornerness.
        threshold_rel: relative threshold (fraction of the maximum), ``None`` for none.
        top_n: keep at most this many points per image (strongest first).
        mask: optional ``(H, W)`` or ``(1|B, 1, H, W)`` region where points may lie.
        border: pixels at each edge where no point is reported.

    Returns:
        One :class:`Keypoints` per image, sorted by decreasing score.

    Raises:
        ShapeError: ``response`` or ``mask`` has the wrong shape.
        ValueError: ``top_n < 1`` or ``threshold_rel`` outside [0, 1].

    Example:
        >>> r = torch.zeros(1, 1, 9, 9); r[0, 0, 4, 6] = 1.0; r[0, 0, 2, 2] = 0.01
        >>> kp = nms(r, threshold_rel=0.02, border=1)[0]
        >>> kp.points.tolist()
        [[6.0, 4.0]]
    """
    s = check_shape(response, "B 1 H W", name="response")
    b, h, w = s["B"], s["H"], s["W"]
    if top_n is not None and top_n < 1:
        raise ValueError(f"top_n must be >= 1, got {top_n}")
    if threshold_rel is not None and not 0.0 <= threshold_rel <= 1.0:
        raise ValueError(f"threshold_rel must be in [0, 1], got {threshold_rel}")
    r = response.detach()
    valid = torch.zeros_like(r, dtype=torch.bool)
    valid[..., border : h - border, border : w - border] = True
    m = prepare_mask(mask, b, h, w, r.device)
    if m is not None:
        valid &= m
    neg = torch.finfo(r.dtype).min
    rv = torch.where(valid, r, torch.full_like(r, neg))
    local_max = F.max_pool2d(rv, 3, stride=1, padding=1)
    keep = valid & (rv == local_max) & (r > 0)
    if threshold_rel is not None:
        rmax = rv.flatten(1).amax(dim=1).view(b, 1, 1, 1)
        keep &= r >= threshold_rel * rmax
    out = []
    for i in range(b):  # variable number of points per image
        yy, xx = torch.nonzero(keep[i, 0], as_tuple=True)
        sc = r[i, 0, yy, xx]
        order = torch.argsort(sc, descending=True, stable=True)
        if top_n is not None:
            order = order[:top_n]
        pts = torch.stack([xx[order], yy[order]], dim=1).to(r.dtype)
        out.append(Keypoints(pts, sc[order]))
    return out
