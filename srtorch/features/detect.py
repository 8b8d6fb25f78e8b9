"""Front door of the feature stage: ``detect_keypoints(image, method=...)`` and ``DETECTORS``."""

from __future__ import annotations

import torch

from srtorch.core.checks import ShapeError, check_finite, check_tensor
from srtorch.core.registry import Registry
from srtorch.features.contrast_invariant import cift_response
from srtorch.features.harris import harris_response
from srtorch.features.nms import Keypoints, nms

__all__ = ["DETECTORS", "cornerness", "detect_keypoints", "to_gray"]

#: method name -> function ``(image (B, 1, H, W), mask, **options) -> response (B, 1, H, W)``.
DETECTORS: Registry = Registry("detector")


@DETECTORS.register("harris")
def _harris(image, mask=None, k: float = 0.04, sigma: float = 1.0, window: int = 7):
    return harris_response(image, k=k, sigma=sigma, window=window)


@DETECTORS.register("cift")
@DETECTORS.register("cift_area")
def _cift_area(image, mask=None, **options):
    return cift_response(image, mask=mask, **options).r_area


@DETECTORS.register("cift_max")
def _cift_max(image, mask=None, **options):
    return cift_response(image, mask=mask, **options).r_max


def to_gray(image: torch.Tensor) -> torch.Tensor:
    """Grey image ``(B, 1, H, W)`` from ``(B, 1|3, H, W)`` (Rec. 601 luma for RGB).

    Example:
        >>> to_gray(torch.ones(1, 3, 2, 2)).shape
        torch.Size([1, 1, 2, 2])
    """
    check_tensor(image, "image")
    if image.dim() != 4 or image.shape[1] not in (1, 3):
        raise ShapeError(f"image must have shape (B, 1|3, H, W), got {tuple(image.shape)}")
    if image.shape[1] == 1:
        return image
    wts = torch.tensor([0.299, 0.587, 0.114], device=image.device, dtype=image.dtype).view(1, 3, 1, 1)
    return (image * wts).sum(dim=1, keepdim=True)


def cornerness(image: torch.Tensor, method: str = "cift_area", mask=None, **options) -> torch.Tensor:
    """Cornerness map ``(B, 1, H, W)`` of ``method`` (a name in ``DETECTORS``).

    Example:
        >>> cornerness(torch.rand(1, 1, 16, 16), "harris").shape
        torch.Size([1, 1, 16, 16])
    """
    fn = DETECTORS[method]
    return fn(to_gray(image), mask=mask, **options)


def detect_keypoints(
    image: torch.Tensor,
    method: str = "cift_area",
    *,
    threshold_rel: float | None = 0.02,
    top_n: int | None = None,
    mask: torch.Tensor | None = None,
    border: int = 3,
    **options,
) -> list[Keypoints]:
    """Detect keypoints: cornerness of ``method`` then :func:`~srtorch.features.nms.nms`.

    Convention:
        ``image`` is ``(B, 1|3, H, W)`` (RGB is converted to luma); points are ``(x, y)``.

    Args:
        image: the image batch.
        method: a name in ``DETECTORS``.
        threshold_rel: NMS threshold as a fraction of the maximum (2 %), ``None`` for none.
        top_n: keep the ``top_n`` strongest maxima.
        mask: optional region ``(H, W)`` / ``(1|B, 1, H, W)``.
        border: no points closer than this to the edge.
        **options: passed to the response (e.g. ``gamma``, ``centres``, ``normalization``).

    Returns:
        One :class:`~srtorch.features.nms.Keypoints` per image.

    Raises:
        ValueError: unknown method, NaN input. ShapeError: wrong shape.

    Example:
        >>> img = torch.zeros(1, 1, 32, 32); img[..., 8:24, 8:24] = 0.2
        >>> len(detect_keypoints(img, "cift_area")[0])
        4
    """
    check_finite(check_tensor(image, "image"), "image")
    r = cornerness(image, method, mask=mask, **options)
    return nms(r, threshold_rel=threshold_rel, top_n=top_n, mask=mask, border=border)
