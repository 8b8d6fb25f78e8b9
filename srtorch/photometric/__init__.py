"""Photometric registration, camera response (CRF) estimation and HDR merging (SPEC section 4).

Front doors:

* :func:`estimate_crf` with ``method`` in :data:`CRF_METHODS` (``debevec``,
  ``mitsunaga``, ``mann``, ``emor``): a :class:`CameraResponse` (monotone per-channel
  inverse-response table ``E = g(z)`` and its inverse ``z = f(E)``, differentiable).
* :func:`select_hdr`: the response and merge chosen per bracket by leave-one-exposure-out
  (the default of ``srtorch hdr``); :func:`hdr_merge_deghost`: ghost-robust merge.
* :func:`hdr_merge`: certainty-weighted radiance map; :func:`predict_frame`;
  :func:`leave_one_exposure_out` (internal cross-validation of a response + merge weight).
* Noise model: :func:`response_log_variance` / :func:`level_log_variance` (per-level
  variance of the log-exposure estimate) and :func:`certainty_noise` (merge weight ``"noise"``).
* Intensity mapping functions: :func:`imf_from_comparagram`, :func:`imf_from_histograms`,
  :func:`imf_from_crf`, :func:`apply_imf`; affine model :func:`affine_photometric_fit`.
* Certainty functions: :func:`certainty` (``hat``, ``debevec``, ``crf``, ``uniform``).
* Tone mapping: :func:`tonemap_gamma`, :func:`tonemap_reinhard`.

Convention:
    Frames are encoded intensities on [0, 1], bursts ``(B, N, C, H, W)`` (a single
    bracket ``(N, C, H, W)`` is accepted), in any exposure order. Radiance is linear,
    in the units of the CRF per unit exposure time: ``z_j = f(radiance * t_j)``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from srtorch.core.registry import Registry
from srtorch.photometric.affine import affine_photometric_apply, affine_photometric_fit, valid_pixels
from srtorch.photometric.debevec1997 import crf_Debevec1997
from srtorch.photometric.emor import EMoR, crf_EMoR2004, load_emor, parse_emor_file, sample_emor_crfs
from srtorch.photometric.hdr_merge import (
    exposure_proximity,
    hdr_merge,
    hdr_merge_deghost,
    hdr_merge_linear,
    leave_one_exposure_out,
    predict_frame,
)
from srtorch.photometric.hdr_select import HDRChoice, default_candidates, fit_candidate, select_hdr
from srtorch.photometric.imf import (
    apply_imf,
    comparagram,
    imf_from_comparagram,
    imf_from_crf,
    imf_from_histograms,
)
from srtorch.photometric.lut import apply_lut, invert_lut, isotonic_regression, make_strictly_increasing
from srtorch.photometric.mann import crf_Mann2000, mann_response
from srtorch.photometric.mitsunaga1999 import crf_Mitsunaga1999, rough_exposure_times
from srtorch.photometric.noise import (
    certainty_noise,
    level_log_variance,
    response_log_variance,
    sensor_log_variance,
)
from srtorch.photometric.response import CameraResponse, crf_rmse_levels, simulate_exposures
from srtorch.photometric.tonemap import luminance, tonemap_gamma, tonemap_reinhard
from srtorch.photometric.weighting import (
    CERTAINTY_FUNCTIONS,
    certainty,
    certainty_crf_derivative,
    certainty_hat_Debevec1997,
    certainty_hat_Gevrekci2009,
    certainty_uniform,
    mapping_noise_weights,
)

__all__ = [
    "CERTAINTY_FUNCTIONS",
    "CRF_METHODS",
    "CameraResponse",
    "EMoR",
    "HDRChoice",
    "affine_photometric_apply",
    "affine_photometric_fit",
    "apply_imf",
    "apply_lut",
    "certainty",
    "certainty_crf_derivative",
    "certainty_hat_Debevec1997",
    "certainty_hat_Gevrekci2009",
    "certainty_noise",
    "certainty_uniform",
    "comparagram",
    "crf_Debevec1997",
    "crf_EMoR2004",
    "crf_Mann2000",
    "crf_Mitsunaga1999",
    "crf_rmse_levels",
    "default_candidates",
    "estimate_crf",
    "exposure_proximity",
    "fit_candidate",
    "hdr_merge",
    "hdr_merge_deghost",
    "hdr_merge_linear",
    "imf_from_comparagram",
    "imf_from_crf",
    "imf_from_histograms",
    "invert_lut",
    "isotonic_regression",
    "leave_one_exposure_out",
    "level_log_variance",
    "load_emor",
    "luminance",
    "make_strictly_increasing",
    "mann_response",
    "mapping_noise_weights",
    "parse_emor_file",
    "predict_frame",
    "response_log_variance",
    "rough_exposure_times",
    "sample_emor_crfs",
    "select_hdr",
    "sensor_log_variance",
    "simulate_exposures",
    "tonemap_gamma",
    "tonemap_reinhard",
    "valid_pixels",
]

#: name -> CRF estimator ``fn(burst, exposure_times, **options) -> CameraResponse``.
CRF_METHODS: Registry[Callable[..., CameraResponse]] = Registry("CRF method")
CRF_METHODS.add("debevec", crf_Debevec1997)
CRF_METHODS.add("mitsunaga", crf_Mitsunaga1999)
CRF_METHODS.add("mann", crf_Mann2000)
CRF_METHODS.add("emor", crf_EMoR2004)


def estimate_crf(
    burst: torch.Tensor,
    exposure_times: torch.Tensor | Sequence[float] | None = None,
    method: str = "debevec",
    **options,
) -> CameraResponse:
    """Estimate the camera response from a bracketed burst with one of :data:`CRF_METHODS`.

    Without ``exposure_times`` the relative times are estimated first (rough values
    from brightness, refined by Mitsunaga & Nayar); the returned response's
    ``exposure_times`` are then the ones it is consistent with.

    Args:
        burst: ``(B, N, C, H, W)`` or ``(N, C, H, W)`` registered frames on [0, 1].
        exposure_times: ``(N,)`` / ``(B, N)`` or ``None``.
        method: ``"debevec"``, ``"mitsunaga"``, ``"mann"`` or ``"emor"``.
        **options: passed to the estimator (unknown ones raise ``TypeError``).

    Example:
        >>> q = torch.exp(torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(0)) * 5 - 3)
        >>> t = [0.25, 1.0, 4.0]
        >>> burst = simulate_exposures(q, t, CameraResponse.gamma(2.2))
        >>> estimate_crf(burst, t, method="debevec").inverse_lut.shape
        torch.Size([3, 256])
        >>> estimate_crf(burst, t, method="robertson")
        Traceback (most recent call last):
        ...
        ValueError: unknown CRF method 'robertson'; choose one of: debevec, emor, mann, mitsunaga
    """
    fn = CRF_METHODS[method]
    if exposure_times is None and method != "mitsunaga":
        mn_opts = {k: options[k] for k in ("valid", "generator") if k in options}
        exposure_times = crf_Mitsunaga1999(burst, None, **mn_opts).exposure_times
        if exposure_times is None:
            raise ValueError("exposure times could not be estimated for several bursts at once; pass them")
    crf = fn(burst, exposure_times, **options)
    if crf.exposure_times is None and exposure_times is not None:
        t = torch.as_tensor(exposure_times)
        if t.dim() == 1:
            crf.exposure_times = t.to(crf.inverse_lut)
    return crf
