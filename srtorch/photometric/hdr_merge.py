"""Merge a bracketed burst into a radiance map with certainty weights (1.14, 1.19, 1.23).

With the inverse response ``g = f^-1`` (:class:`CameraResponse`), every frame gives
an estimate ``g(z_j) / t_j`` of the radiance; the merge is their certainty-weighted
average, either of the logarithms (Debevec & Malik 1997, eq. 1.14) or of the values
(Mitsunaga & Nayar 1999, eq. 1.19; Mann 2000, eq. 1.23):

``ln q = sum_j w(z_j) (ln g(z_j) - ln t_j) / sum_j w(z_j)``  (``domain="log"``)

``q = sum_j w(z_j) g(z_j) / t_j / sum_j w(z_j)``  (``domain="linear"``)

Observations at levels where ``g`` is 0 or flat get weight 0. Pixels with zero
total weight (saturated or black in every frame) take the estimate
of the shortest exposure when bright, of the longest when dark, so the map is
never NaN. The result does not depend on the order of the frames.

Convention:
    Burst ``(B, N, C, H, W)`` encoded on [0, 1]; ``exposure_times`` ``(N,)`` or
    ``(B, N)``; radiance ``(B, C, H, W)`` linear, in the units of the CRF divided by
    the time unit: ``z_j = f(radiance * t_j)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from srtorch.core.checks import ShapeError, check_choice, check_shape
from srtorch.photometric._common import prepare_burst, prepare_valid
from srtorch.photometric.lut import apply_lut
from srtorch.photometric.response import CameraResponse
from srtorch.photometric.weighting import certainty

__all__ = ["hdr_merge", "predict_frame"]


def hdr_merge(
    burst: torch.Tensor,
    exposure_times: torch.Tensor | Sequence[float],
    crf: CameraResponse,
    *,
    weight: str | Callable[[torch.Tensor], torch.Tensor] = "hat",
    domain: str = "log",
    valid: torch.Tensor | None = None,
) -> torch.Tensor:
    """Certainty-weighted radiance map of a bracketed burst.

    Args:
        burst: ``(B, N, C, H, W)`` (or ``(N, C, H, W)``) registered frames on [0, 1], any order.
        exposure_times: ``(N,)`` or ``(B, N)`` exposure times, > 0.
        crf: the camera's response (``C`` channels), e.g. from :func:`estimate_crf`.
        weight: certainty ``w(z)``: ``"hat"`` (dissertation, Fig. 22), ``"debevec"``, ``"debevec_crf"``,
            ``"crf"`` (``g / g'``, Mitsunaga & Nayar / Mann), ``"uniform"`` or a callable.
        domain: ``"log"`` (Debevec) or ``"linear"`` averaging.
        valid: optional boolean mask broadcastable to the burst; masked
            observations get weight 0 (e.g. registration borders).

    Returns:
        ``(B, C, H, W)`` radiance, finite and > 0 wherever ``g > 0``.

    Raises:
        ShapeError: channel count differs from the CRF's. BurstError: fewer than 2 frames.

    Example:
        >>> crf = CameraResponse.gamma(2.2, channels=3)
        >>> q = torch.rand(1, 3, 8, 8) + 0.05
        >>> from srtorch.photometric.response import simulate_exposures
        >>> burst = simulate_exposures(q, [0.5, 1.0, 2.0], crf, levels=None)
        >>> torch.allclose(hdr_merge(burst, [0.5, 1.0, 2.0], crf), q, rtol=1e-3)
        True
    """
    burst, t = prepare_burst(burst, exposure_times)
    check_choice(domain, ["log", "linear"], "merge domain")
    if burst.shape[2] != crf.channels:
        raise ShapeError(f"burst has {burst.shape[2]} channels, the CRF {crf.channels}")
    v = prepare_valid(valid, burst)
    w = certainty(burst, weight, crf.inverse_lut)
    if v is not None:
        w = w * v.to(w.dtype)
    # levels where the inverse response is 0 or flat (a fit clamped or made monotone by a
    # running maximum) carry no information about the radiance
    g = crf.inverse_lut
    tiny = g[:, -1:] * 1e-6
    slope = torch.cat([g[:, 1:2] - g[:, :1], g[:, 2:] - g[:, :-2], g[:, -1:] - g[:, -2:-1]], 1)
    informative = ((g > tiny) & (slope > tiny * 1e-3)).to(w.dtype)
    w = w * apply_lut(burst, informative).eq(1).to(w.dtype)
    tt = t[:, :, None, None, None]
    if domain == "log":
        est = crf.log_inverse(burst) - torch.log(tt)
    else:
        est = crf.inverse(burst) / tt
    ws = w.sum(1)
    num = (w * est).sum(1)
    merged = num / ws.clamp_min(torch.finfo(w.dtype).tiny)
    # fallback where no frame is usable: shortest exposure if bright, longest if dark
    B = burst.shape[0]
    ar = torch.arange(B, device=burst.device)
    i_short = t.argmin(1)
    i_long = t.argmax(1)
    z_short = burst[ar, i_short]
    fb = torch.where(z_short > 0.5, est[ar, i_short], est[ar, i_long])
    merged = torch.where(ws > 0, merged, fb)
    return torch.exp(merged) if domain == "log" else merged


def predict_frame(
    radiance: torch.Tensor, exposure_time: float | torch.Tensor, crf: CameraResponse
) -> torch.Tensor:
    """What the camera would record: ``z = f(radiance * t)`` on [0, 1] (not quantised).

    Args:
        radiance: ``(B, C, H, W)`` radiance (units of the CRF per time unit).
        exposure_time: scalar or ``(B,)``.
        crf: the camera.

    Example:
        >>> crf = CameraResponse.gamma(2.0, channels=1)
        >>> round(predict_frame(torch.full((1, 1, 1, 1), 0.25), 1.0, crf).item(), 4)
        0.5
    """
    check_shape(radiance, "B C H W", name="radiance")
    t = torch.as_tensor(exposure_time, dtype=radiance.dtype, device=radiance.device)
    t = t.reshape(-1, 1, 1, 1) if t.dim() else t
    return crf(radiance * t)
