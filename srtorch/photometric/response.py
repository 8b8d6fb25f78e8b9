"""The camera response function (CRF) as a monotone per-channel lookup table.

A :class:`CameraResponse` holds the inverse response ``g = f^-1`` sampled at the
``K`` intensity levels ``z_k = k / (K - 1)`` (``K = 256`` for 8-bit frames):
``E = g(z)`` is the exposure ``E = q * t`` (radiance times exposure time) that
produces the encoded value ``z``. Every CRF estimator of :mod:`srtorch.photometric`
returns one, so that the merge, the frame prediction ``z = f(q t)`` and the JSON
export work the same for all of them.

Convention:
    ``z`` is the camera's encoded intensity on [0, 1] (clamped), channel axis -3.
    ``E`` is linear exposure in the units of the estimator (any common scale:
    ``radiance = g(z) / t`` is then in the same units, and
    ``z = f(radiance * t)``). The table is non-decreasing and non-negative.
    ``f(E)`` saturates: below ``g(0)`` it returns 0, above ``g(1)`` it returns 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from srtorch.core.checks import ShapeError, check_finite, check_tensor
from srtorch.photometric.lut import apply_lut, invert_lut, make_strictly_increasing

__all__ = ["CameraResponse", "crf_rmse_levels", "simulate_exposures"]


class CameraResponse(nn.Module):
    """Inverse camera response ``E = g(z)`` as a ``(C, K)`` table, with its inverse ``z = f(E)``.

    Args:
        inverse_lut: ``(C, K)`` values of ``g`` at ``z = k / (K - 1)``; made
            non-decreasing (running maximum) and clamped at 0 here.
        exposure_times: optional ``(N,)`` exposure times the table is consistent with
            (those an estimator used or refined), in the caller's units.
        method: name of the estimator that produced it (for reports).

    Example:
        >>> crf = CameraResponse.gamma(2.2, channels=3)
        >>> z = torch.full((3, 1, 1), 0.5)
        >>> torch.allclose(crf(crf.inverse(z)), z, atol=1e-5)
        True
    """

    def __init__(
        self,
        inverse_lut: torch.Tensor,
        exposure_times: torch.Tensor | Sequence[float] | None = None,
        method: str = "",
    ) -> None:
        super().__init__()
        check_tensor(inverse_lut, "inverse_lut")
        if inverse_lut.dim() != 2 or inverse_lut.shape[-1] < 2:
            raise ShapeError(
                f"inverse_lut must have shape (C, K) with K >= 2, got {tuple(inverse_lut.shape)}"
            )
        check_finite(inverse_lut, "inverse_lut")
        lut = inverse_lut if inverse_lut.is_floating_point() else inverse_lut.float()
        self.register_buffer("inverse_lut", torch.cummax(lut.clamp_min(0), dim=-1).values)
        if exposure_times is not None:
            exposure_times = torch.as_tensor(exposure_times, dtype=lut.dtype, device=lut.device)
        self.exposure_times = exposure_times
        self.method = method
        #: optional ``(C, K)`` variance of ``ln g(z) - ln t`` per level (noise model of the
        #: bracket it was fitted to, e.g. from :func:`~srtorch.photometric.crf_Debevec1997`);
        #: used by the merge weight ``"noise"``.
        self.log_variance: torch.Tensor | None = None

    @property
    def channels(self) -> int:
        """Number of channels ``C``."""
        return self.inverse_lut.shape[0]

    @property
    def levels(self) -> int:
        """Number of intensity levels ``K``."""
        return self.inverse_lut.shape[1]

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        """``E = g(z)``: exposure of encoded intensities ``z`` (channels at axis -3)."""
        return apply_lut(z, self.inverse_lut.to(z.dtype) if z.is_floating_point() else self.inverse_lut)

    def log_inverse(self, z: torch.Tensor, eps: float | None = None) -> torch.Tensor:
        """``ln g(z)``, with ``g`` floored at ``eps`` (default: 1e-6 of ``g(1)``)."""
        lut = self.inverse_lut
        floor = lut[:, -1:] * 1e-6 if eps is None else torch.full_like(lut[:, -1:], eps)
        log_lut = torch.log(torch.maximum(lut, floor))  # interpolate ln g between knots
        return apply_lut(z, log_lut.to(z.dtype) if z.is_floating_point() else log_lut)

    def forward(self, E: torch.Tensor) -> torch.Tensor:
        """``z = f(E)``: the response (encoded intensity on [0, 1]) of exposures ``E``."""
        return invert_lut(E, self.inverse_lut.to(E.dtype) if E.is_floating_point() else self.inverse_lut)

    def response_lut(self, samples: int = 1024) -> tuple[torch.Tensor, torch.Tensor]:
        """``(E_grid (C, samples), z (C, samples))``: the response sampled on ``[0, g(1)]``."""
        g1 = self.inverse_lut[:, -1:]
        E = torch.linspace(0, 1, samples, device=g1.device, dtype=g1.dtype)[None] * g1
        return E, self.forward(E[:, :, None]).squeeze(-1)

    def scaled(self, s: float | torch.Tensor) -> CameraResponse:
        """The same camera with exposures in other units: ``g'(z) = s g(z)``."""
        out = CameraResponse(self.inverse_lut * s, self.exposure_times, self.method)
        out.log_variance = self.log_variance  # a change of units leaves ln-variances unchanged
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description: ``inverse_response`` (per channel, ``K`` values of ``g``)."""
        out: dict[str, Any] = {
            "method": self.method,
            "levels": self.levels,
            "inverse_response": self.inverse_lut.detach().double().cpu().tolist(),
        }
        if self.exposure_times is not None:
            out["exposure_times"] = self.exposure_times.detach().double().cpu().tolist()
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any], dtype: torch.dtype = torch.float32) -> CameraResponse:
        """Inverse of :meth:`to_dict`."""
        if "inverse_response" not in d:
            raise ValueError("CRF description has no 'inverse_response' entry")
        lut = torch.tensor(d["inverse_response"], dtype=dtype)
        if lut.dim() == 1:
            lut = lut[None]
        return cls(lut, d.get("exposure_times"), d.get("method", ""))

    @classmethod
    def from_response(
        cls, E: torch.Tensor, f: torch.Tensor, levels: int = 256, method: str = ""
    ) -> CameraResponse:
        """Tabulate ``g = f^-1`` from samples ``z = f(E)``: ``E`` ``(K0,)`` or ``(C, K0)``, ``f`` ``(C, K0)``.

        ``f`` must be non-decreasing (it is made strictly increasing here).

        Example:
            >>> E = torch.linspace(0, 1, 1024)
            >>> crf = CameraResponse.from_response(E, E.sqrt()[None])
            >>> round(float(crf.inverse_lut[0, 128]), 3)                   # (128/255)^2
            0.252
        """
        f = make_strictly_increasing(f)
        E = E.expand_as(f)
        z = torch.linspace(0, 1, levels, device=f.device, dtype=f.dtype)
        # g(z) = interpolate E at the fractional position of z along f
        pos = invert_lut(z.expand(f.shape[0], levels)[:, :, None], f).squeeze(-1)  # in [0, 1]
        g = apply_lut(pos[:, :, None], E).squeeze(-1)
        return cls(g, method=method)

    @classmethod
    def gamma(cls, gamma: float = 2.2, channels: int = 3, levels: int = 256, **kw: Any) -> CameraResponse:
        """The power-law camera ``z = E^(1/gamma)``, ``g(z) = z^gamma``."""
        z = torch.linspace(0, 1, levels, **kw)
        return cls(z.pow(gamma).expand(channels, levels).clone(), method=f"gamma{gamma:g}")


def simulate_exposures(
    radiance: torch.Tensor,
    exposure_times: torch.Tensor | Sequence[float],
    crf: CameraResponse,
    *,
    noise_std: float = 0.0,
    levels: int | None = 256,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """Photograph a radiance map at several exposure times: ``z_j = Q(f(q t_j) + n)``.

    Args:
        radiance: ``(B, C, H, W)`` linear radiance ``q`` (>= 0).
        exposure_times: ``(N,)`` or ``(B, N)`` exposure times ``t_j``.
        crf: the camera (``C`` channels).
        noise_std: std of additive Gaussian noise on the encoded [0, 1] values.
        levels: quantise to this many levels (``None``: keep floats).
        generator: randomness for the noise.

    Returns:
        Burst ``(B, N, C, H, W)`` of encoded intensities on [0, 1].

    Example:
        >>> q = torch.rand(1, 3, 4, 5)
        >>> simulate_exposures(q, [0.5, 1.0, 2.0], CameraResponse.gamma()).shape
        torch.Size([1, 3, 3, 4, 5])
    """
    from srtorch.core.checks import check_shape

    s = check_shape(radiance, "B C H W", name="radiance")
    t = torch.as_tensor(exposure_times, dtype=radiance.dtype, device=radiance.device)
    if t.dim() == 1:
        t = t.expand(s["B"], -1)
    if t.dim() != 2 or t.shape[0] != s["B"]:
        raise ShapeError(f"exposure_times must have shape (N,) or (B, N), got {tuple(t.shape)}")
    E = radiance[:, None] * t[:, :, None, None, None]
    z = crf(E)
    if noise_std > 0:
        z = z + noise_std * torch.randn(z.shape, generator=generator, dtype=z.dtype).to(z.device)
    z = z.clamp(0, 1)
    if levels is not None:
        z = torch.round(z * (levels - 1)) / (levels - 1)
    return z


def crf_rmse_levels(
    est: CameraResponse,
    true: CameraResponse,
    low: float = 5.0 / 255.0,
    high: float = 250.0 / 255.0,
) -> float:
    """Scale-invariant CRF error in gray levels (0..255), averaged over channels.

    A bracket determines the inverse response only up to a factor (``s g`` with
    ``q / s`` fits the same frames), so ``s`` is fitted first (median of
    ``ln g_true - ln g_est`` over the levels in ``(low, high)``); the error is the RMSE
    of ``255 (f_est(g_true(z) / s) - z)`` over those levels: how far, in gray levels,
    the estimated camera would render the exposures that the true camera renders as
    ``z``.

    Example:
        >>> crf_rmse_levels(CameraResponse.gamma(2.2).scaled(3.0), CameraResponse.gamma(2.2)) < 1e-2
        True
    """
    K = true.levels
    z = torch.linspace(0, 1, K, dtype=torch.float64)
    sel = (z > low) & (z < high)
    ge = est.inverse_lut.double().cpu()
    gt = true.inverse_lut.double().cpu()
    if ge.shape != gt.shape:
        raise ShapeError(f"CRFs differ in shape: {tuple(ge.shape)} vs {tuple(gt.shape)}")
    floor_e = ge[:, -1:] * 1e-12
    floor_t = gt[:, -1:] * 1e-12
    lr = torch.log(torch.maximum(gt[:, sel], floor_t)) - torch.log(torch.maximum(ge[:, sel], floor_e))
    log_s = lr.median(1, keepdim=True).values
    E = gt[:, sel] / torch.exp(log_s)
    est64 = CameraResponse(ge)
    zhat = est64(E[:, :, None]).squeeze(-1)
    return float(((zhat - z[sel]) * 255).pow(2).mean().sqrt())
