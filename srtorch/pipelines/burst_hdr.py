"""Joint super-resolution and dynamic-range enhancement in the irradiance domain (Gevrekci 2009, 3.12-3.14).

Each registered frame is taken back to radiance through the inverse camera
response, its gain and offset (eq. 3.13): ``r_i = (f⁻¹(z_i) − b_i) / a_i`` (here
``a_i = t_i``, the exposure time, ``b_i = 0`` unless given), and the
high-resolution radiance ``q`` minimises

``C(q) = ½ Σ_i (r_i − H_i q)ᵀ W_i (r_i − H_i q)``,  ``W_i = diag w(z_i)`` (3.14)

with the certainty of the observed intensities (saturated and black pixels carry
no radiance information). The initial estimate is a standard HDR merge
(:func:`srtorch.photometric.hdr_merge.hdr_merge`, Debevec & Malik, log domain,
hat weights) of the frames interpolated to the HR grid and warped onto the
reference. The radiance is normalised by the reference's largest measurable
value ``f⁻¹(1) / t_ref`` while solving, so every solver of
:data:`srtorch.solvers.SOLVERS` sees values of order 1. The output is the HR
radiance (write it as EXR) and a tone-mapped image (gamma 0.5, as in the
dissertation, or Reinhard); :func:`reference_tonal_range` renders it in the
reference's tonal range, where it competes with the intensity-domain SR (3.8).

Two certainties for that intensity-domain SR on exposure-diverse bursts live here
too, because both come from comparing (3.8) with the irradiance model (3.12):
:func:`saturation_ring_certainty` (the blur acts on radiance before the response, so
(3.8) fails next to clipped pixels) and :func:`mapping_noise_certainty` (a frame
mapped by a steep IMF is noisier in the reference's range).

Reference: M. Gevrekci, "Super resolution and dynamic range enhancement of image
sequences", PhD dissertation, Auburn University, 2009, eqs. 3.12-3.14.

Convention:
    Frames ``(N, C, h, w)`` on [0, 1]; ``H_ref_src`` ``(N, 3, 3)`` LR pixels;
    exposure times ``(N,)``; radiance in the CRF's exposure units per time unit
    (``z = f(q t)``), on the reference's HR grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import torch

from srtorch.core.checks import BurstError, check_choice, check_shape
from srtorch.core.memory import with_freed_memory_reuse
from srtorch.pipelines.settings import DEFAULT_SOLVER, DISSERTATION_SOLVER
from srtorch.pipelines.stages import _Fields

__all__ = [
    "EXPOSURE_PATHS",
    "BracketResult",
    "ExposurePathChoice",
    "IrradiancePSF",
    "IrradianceSR",
    "merge_exposure_bracket",
    "IRRADIANCE_LAM",
    "IRRADIANCE_LAM_RULE",
    "IRRADIANCE_PSF_FACTOR",
    "IRRADIANCE_PSF_SOURCE",
    "IRRADIANCE_SIGMAS",
    "calibrate_irradiance_psf",
    "choose_exposure_path",
    "estimate_crf_registered",
    "estimate_response_exposures",
    "irradiance_domain_sr",
    "irradiance_psf_loo",
    "mapping_noise_certainty",
    "merge_interpolated",
    "reference_range_sr",
    "reference_tonal_range",
    "saturation_ring_certainty",
    "warp_to_reference",
]


def warp_to_reference(
    frames: torch.Tensor, H_ref_src: torch.Tensor, out_size: tuple[int, int] | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Frames resampled on the reference grid: ``(warped (N, C, h, w), valid (N, 1, h, w) bool)``.

    ``warped_i(p) = frame_i(H_ref_src[i]⁻¹ p)`` (bilinear); ``H_ref_src`` on the grid of ``frames``.

    Example:
        >>> f = torch.arange(6.0).view(1, 1, 2, 3).repeat(2, 1, 1, 1)
        >>> H = torch.eye(3).repeat(2, 1, 1); H[1, 0, 2] = 1.0       # frame 1 pixel x is ref x + 1
        >>> w, m = warp_to_reference(f, H)
        >>> w[1, 0, 0].tolist(), m[1, 0, 0].tolist()
        ([0.0, 0.0, 1.0], [False, True, True])
    """
    from srtorch.operators.functional import warp_homography

    Hinv = torch.linalg.inv(H_ref_src.to(torch.float64)).to(dtype=frames.dtype, device=frames.device)
    size = out_size if out_size is not None else tuple(frames.shape[-2:])
    warped = warp_homography(frames, Hinv[:, None], size)[:, 0]
    ones = warp_homography(torch.ones_like(frames[:, :1]), Hinv[:, None], size)[:, 0]
    return warped, ones > 0.999


def reference_tonal_range(
    radiance: torch.Tensor, crf: Any, exposure_time: float, gain: float | None = None, offset: float = 0.0
) -> torch.Tensor:
    """Radiance rendered in a frame's tonal range: ``z = f(a q + b)`` on [0, 1] (3.4).

    With the reference's exposure this puts the joint SR + HDR result (3.12-3.14)
    where the intensity-domain SR (3.8) works, so the two compare on one footing.

    Args:
        radiance: ``(C, H, W)`` (or batched) radiance in the CRF's units per time unit.
        crf: the :class:`~srtorch.photometric.response.CameraResponse`.
        exposure_time: ``t`` of the frame whose tonal range is wanted.
        gain, offset: ``a`` and ``b`` of eq. 3.4 (default ``a = t``, ``b = 0``).

    Example:
        >>> from srtorch.photometric.response import CameraResponse
        >>> crf = CameraResponse.gamma(2.0, channels=1)
        >>> z = reference_tonal_range(torch.tensor([[[0.25, 4.0]]]), crf, 1.0)
        >>> [round(v, 3) for v in z.flatten().tolist()]
        [0.5, 1.0]
    """
    a = float(exposure_time) if gain is None else float(gain)
    if not a > 0:
        raise BurstError(f"the exposure time / gain must be > 0, got {a}")
    return crf.to(radiance.device)((a * radiance + offset).clamp_min(0)).clamp(0, 1)


def mapping_noise_certainty(
    frames: torch.Tensor, imf: Any, weights: torch.Tensor, *, floor: float = 0.5, smooth: int = 9
) -> torch.Tensor:
    """Certainty ``W_i`` divided by the squared slope of frame i's IMF: ``w(z_i) / max(g_ri'(z_i), floor)²``.

    A frame mapped into the reference's tonal range by ``g_ri`` carries its noise and
    quantisation step scaled by the slope ``g_ri'(z_i)``: a dark frame brightened by a
    steep IMF is noisier there than the reference, a bright frame compressed by a flat
    one is cleaner. Weighting by ``1 / g'²`` is the inverse-variance (ML) weight of
    the mapped observations (the CRF-derivative certainties the dissertation cites
    for HDR [38], [56], here on the IMF); ``floor`` bounds the weight where the IMF
    is flat (``g' -> 0`` where it saturates). The slope is the IMF table's central
    difference, box-smoothed over ``smooth`` levels (estimated IMFs are staircases).

    Args:
        frames: ``(N, C, h, w)`` frames on [0, 1] (unmapped).
        imf: ``(N, C, L)`` IMF tables, or a
            :class:`~srtorch.pipelines.stages.PhotometricModel` with ``luts``.
        weights: ``(N, C|1, h, w)`` certainty to modulate (e.g. the hat).
        floor: smallest slope counted (> 0; 0.5 was best on held-out crops).
        smooth: odd box width in levels (1: none).

    Returns:
        ``(N, C, h, w)`` weights.

    Example:
        >>> lut = torch.stack([torch.linspace(0, 1, 256), torch.linspace(0, 1, 256).mul(2).clamp(max=1)])
        >>> z = torch.full((2, 1, 1, 1), 0.25)
        >>> W = mapping_noise_certainty(z, lut[:, None], torch.ones_like(z))   # slopes 1 and 2
        >>> [round(v, 4) for v in W.flatten().tolist()]
        [1.0, 0.25]
    """
    from srtorch.photometric.weighting import mapping_noise_weights

    luts = getattr(imf, "luts", imf)
    if not isinstance(luts, torch.Tensor) or luts.dim() != 3:
        raise BurstError("imf must be (N, C, L) IMF tables or a PhotometricModel with luts")
    s = check_shape(frames, "N C h w", name="frames")
    if luts.shape[0] != s["N"] or luts.shape[1] not in (1, s["C"]):
        raise BurstError(f"need IMF tables for {s['N']} frames x {s['C']} channels, got {tuple(luts.shape)}")
    if not floor > 0 or int(smooth) < 1 or int(smooth) % 2 == 0:
        raise ValueError(f"need floor > 0 and an odd smooth >= 1, got {floor}, {smooth}")
    w = mapping_noise_weights(frames, luts, floor=float(floor), smooth=int(smooth))
    return weights.to(frames.dtype) * w


def saturation_ring_certainty(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    weights: torch.Tensor,
    *,
    reference: int = 0,
    radius: int = 1,
    ring_weight: float = 0.0,
    threshold: float = 0.999,
) -> torch.Tensor:
    """Certainty ``W_i`` times a factor that drops the pixels next to the reference's clipped ones.

    Where the scene is brighter than the reference's range, the optics blur the
    *radiance* before the camera response (3.12): a pixel next to a clipped one
    gathers light from beyond the range, so every frame mapped into the
    reference's tonal range reads ``f(t_r C q)``, well above the ``C f(t_r q)`` of
    the intensity-domain model (3.8) (a bright halo around every highlight that no
    solver of (3.8) can undo). The pixels within ``radius`` LR pixels (Chebyshev)
    of a pixel clipped in the reference (per channel, ``z_r >= threshold``) get the
    factor ``ring_weight``; the mask is made on the reference's grid and warped
    into each frame, where every pixel the warped ring touches counts (so the ring
    is ~1.5 px wide in the other frames: a soft, bilinear factor, or radius 2, did
    worse on held-out crops). The clipped pixels themselves keep their certainty
    (the hat handles them).
    Not in the dissertation: a certainty for the blur-order mismatch of (3.8).

    Args:
        frames: ``(N, C, h, w)`` registered frames on [0, 1].
        H_ref_src: ``(N, 3, 3)`` LR homographies (frame -> reference).
        weights: ``(N, C|1, h, w)`` certainty to modulate (e.g. the hat).
        reference: the reference frame.
        radius: ring width in LR pixels (>= 1; 1 was best on held-out crops).
        ring_weight: factor in the ring on [0, 1] (0: drop).
        threshold: level counted as clipped.

    Returns:
        ``(N, C, h, w)`` weights.

    Example:
        >>> z = torch.full((2, 1, 5, 5), 0.5); z[:, :, 2, 2] = 1.0
        >>> W = saturation_ring_certainty(z, torch.eye(3).repeat(2, 1, 1), torch.ones_like(z))
        >>> W[1, 0, 1:4, 1:4].tolist()
        [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]]
    """
    import torch.nn.functional as Fn

    s = check_shape(frames, "N C h w", name="frames")
    check_shape(H_ref_src, "N 3 3", name="H_ref_src", N=s["N"])
    if int(radius) < 1 or not 0.0 <= ring_weight <= 1.0:
        raise ValueError(f"need radius >= 1 and 0 <= ring_weight <= 1, got {radius}, {ring_weight}")
    r = int(radius)
    sat = (frames[reference : reference + 1] >= threshold).to(frames.dtype)
    ring = Fn.max_pool2d(sat, 2 * r + 1, 1, r) - sat  # (1, C, h, w) on the reference's grid
    Hinv = torch.linalg.inv(H_ref_src.to(torch.float64))  # reference -> frame i
    ring_i, _ = warp_to_reference(ring.expand(s["N"], -1, -1, -1).contiguous(), Hinv)
    factor = torch.where(ring_i > 0.01, torch.full_like(ring_i, float(ring_weight)), torch.ones_like(ring_i))
    return weights.to(frames.dtype) * factor


def estimate_crf_registered(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    exposure_times: Sequence[float] | torch.Tensor,
    *,
    smoothness: float = 50.0,
    generator: torch.Generator | None = None,
):
    """Debevec-Malik CRF (:func:`srtorch.photometric.debevec1997.crf_Debevec1997`) of registered frames.

    The frames are warped onto the reference; pixels outside the overlap are excluded.

    Example:
        >>> from srtorch.photometric.response import CameraResponse, simulate_exposures
        >>> q = torch.exp(torch.rand(1, 1, 24, 24, generator=torch.Generator().manual_seed(0)) * 5 - 4)
        >>> z = simulate_exposures(q, [0.25, 1.0, 4.0], CameraResponse.gamma(2.2, 1))[0]
        >>> crf = estimate_crf_registered(z, torch.eye(3).repeat(3, 1, 1), [0.25, 1.0, 4.0])
        >>> crf.channels
        1
    """
    from srtorch.photometric.debevec1997 import crf_Debevec1997

    warped, valid = warp_to_reference(frames, H_ref_src)
    return crf_Debevec1997(warped, exposure_times, smoothness=smoothness, valid=valid, generator=generator)


def merge_interpolated(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    exposure_times: Sequence[float] | torch.Tensor,
    crf: Any,
    *,
    weight: str = "hat",
) -> torch.Tensor:
    """Standard HDR merge of the frames interpolated to the HR grid and warped onto the reference.

    Returns:
        ``(C, F h, F w)`` radiance (the initial estimate of the joint SR + HDR).

    Example:
        >>> from srtorch.photometric.response import CameraResponse
        >>> crf = CameraResponse.gamma(2.2, channels=1)
        >>> z = torch.full((2, 1, 4, 4), 0.5); z[1] = crf(crf.inverse(z[1]) * 2)
        >>> q = merge_interpolated(z, torch.eye(3).repeat(2, 1, 1), 2, [1.0, 2.0], crf)
        >>> q.shape, round(float(q.mean()), 4) == round(float(crf.inverse(torch.tensor([[[0.5]]]))), 4)
        (torch.Size([1, 8, 8]), True)
    """
    from srtorch.operators import scale_homography, upsample_to_hr
    from srtorch.photometric.hdr_merge import hdr_merge

    F = int(scale)
    up = upsample_to_hr(frames, F).clamp(0, 1)
    Hh = scale_homography(H_ref_src.to(torch.float64), F)
    warped, valid = warp_to_reference(up, Hh)
    return hdr_merge(warped[None], exposure_times, crf, weight=weight, valid=valid[None])[0]


@dataclass(frozen=True)
class IrradianceSR(_Fields):
    """What :func:`irradiance_domain_sr` (and :func:`reference_range_sr`) return.

    Attributes:
        radiance: ``(C, F h, F w)`` HR radiance (the response's units).
        tonemapped: ``(C, F h, F w)`` the radiance tone-mapped onto [0, 1].
        reference_range: ``(C, F h, F w)`` the radiance in the reference's tonal range on [0, 1]
            (:func:`reference_tonal_range`).
        x0_radiance: ``(C, F h, F w)`` the initial estimate (the merge of the interpolated frames).
        crf: the camera response used (given or estimated).
        sr: the solver's :class:`~srtorch.solvers._loop.SRResult` (normalised radiance).
        weights: ``(N, C, h, w)`` the final data weights (certainty x robust).
        robust_weights: ``(N, 1, h, w)`` robust weights (``robust=True``), else ``None``.
        robust_dropped: indices of the frames the robust stage rejected.
        scale: the radiance normalisation the solver ran at (not the SR factor).
        image: :func:`reference_range_sr`: ``reference_range`` (its output image); else ``None``.

    Reads by key too (``out["radiance"]``: a dict before 2026-12-18, session 7).
    """

    radiance: torch.Tensor
    tonemapped: torch.Tensor
    reference_range: torch.Tensor
    x0_radiance: torch.Tensor
    crf: Any
    sr: Any
    weights: torch.Tensor
    robust_weights: torch.Tensor | None = None
    robust_dropped: list[int] = field(default_factory=list)
    scale: float = 1.0
    image: torch.Tensor | None = None


def irradiance_domain_sr(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    exposure_times: Sequence[float] | torch.Tensor,
    *,
    crf: Any = None,
    reference: int = 0,
    method: str = DISSERTATION_SOLVER,
    weights: str = "hat",
    psf: Any = 1.0,
    gains: Sequence[float] | torch.Tensor | None = None,
    offsets: Sequence[float] | torch.Tensor | None = None,
    tonemap: str = "gamma",
    relative: bool = False,
    robust: bool = False,
    robust_options: dict[str, Any] | None = None,
    callback: Any = None,
    generator: torch.Generator | None = None,
    **sr_options: Any,
) -> IrradianceSR:
    """Joint SR + HDR (eqs. 3.12-3.14) of registered, differently exposed frames.

    Args:
        frames: ``(N, C, h, w)`` registered frames on [0, 1] (all used).
        H_ref_src: ``(N, 3, 3)`` finite LR homographies.
        scale: factor ``F``.
        exposure_times: ``(N,)`` exposure times ``t_i`` (> 0).
        crf: :class:`~srtorch.photometric.response.CameraResponse`; ``None``: estimated
            from the registered frames (Debevec-Malik).
        reference: reference frame (geometry; normalisation).
        method: any of :data:`srtorch.solvers.SOLVERS`.
        weights: certainty of the observed intensities: ``"hat"``, ``"debevec"`` or ``"unit"``.
        psf: Gaussian PSF sigma in LR pixels (or HR kernel, or ``None``).
        gains, offsets: ``a_i`` and ``b_i`` of eq. 3.13 (default ``a_i = t_i``, ``b_i = 0``).
        tonemap: ``"gamma"`` (0.5, dissertation) or ``"reinhard"``.
        relative: also weight each observation by ``1 / max(r_i, 0.01 r_max)²`` (relative
            errors, closer to a log-domain fit): a very bright region then does not ring
            into its dark surroundings (not in the dissertation; off by default).
        robust: robust IRLS weights (:mod:`srtorch.pipelines.robust`).
        robust_options: options of the robust stage.
        callback: per-iteration solver callback.
        generator: randomness for the CRF estimation.
        **sr_options: solver options.

    Returns:
        :class:`IrradianceSR`: ``radiance`` ``(C, F h, F w)``, ``tonemapped`` ``(C, F h, F w)`` on
        [0, 1], ``x0_radiance`` (the merge), ``crf``, ``sr`` (SRResult), ``weights``,
        ``robust_weights``, ``robust_dropped``, ``scale`` (the normalisation), ``reference_range``
        (the radiance in the reference's tonal range, :func:`reference_tonal_range`, on [0, 1]).

    Example:
        >>> from srtorch.photometric.response import CameraResponse
        >>> from srtorch.pipelines.synthetic import synthetic_photometric_burst
        >>> g = torch.Generator().manual_seed(0)
        >>> crf = CameraResponse.gamma(2.2, channels=1)
        >>> t = [0.25, 1.0, 4.0]
        >>> sb = synthetic_photometric_burst(torch.rand(1, 24, 24, generator=g) * 2, 2, t, crf, generator=g)
        >>> out = irradiance_domain_sr(sb.frames, sb.H_ref_src, 2, t, crf=crf, reference=0, max_iter=3)
        >>> out.radiance.shape, float(out.tonemapped.max()) <= 1.0
        (torch.Size([1, 24, 24]), True)
    """
    from srtorch.photometric.tonemap import tonemap_gamma, tonemap_reinhard
    from srtorch.pipelines.robust import sr_stage
    from srtorch.pipelines.stages import certainty_weights

    s = check_shape(frames, "N C h w", name="frames")
    N, C = s["N"], s["C"]
    check_choice(tonemap, ("gamma", "reinhard"), "tone map")
    dt, dev = frames.dtype, frames.device
    t = torch.as_tensor(exposure_times, dtype=dt).flatten().to(dev)
    if t.numel() != N or not bool((t > 0).all()):
        raise BurstError(f"need {N} positive exposure times, got {t.tolist()}")
    if crf is None:
        if N < 2:
            raise BurstError("estimating the CRF needs at least 2 differently exposed frames")
        crf = estimate_crf_registered(frames, H_ref_src, t, generator=generator)
    crf = crf.to(dev)
    if crf.channels != C:
        raise BurstError(f"the CRF has {crf.channels} channels, the frames {C}")
    a = t if gains is None else torch.as_tensor(gains, dtype=dt).flatten().to(dev)
    b = torch.zeros_like(a) if offsets is None else torch.as_tensor(offsets, dtype=dt).flatten().to(dev)
    r = (crf.inverse(frames) - b.view(N, 1, 1, 1)) / a.view(N, 1, 1, 1)
    norm = float(crf.inverse_lut[:, -1].max()) / float(a[reference])
    rn = r / norm
    W = certainty_weights(frames, weights)
    if relative:
        W = W / rn.clamp_min(0.01).pow(2)
        W = W / W.amax().clamp_min(torch.finfo(W.dtype).tiny) * 1e2
    q0 = merge_interpolated(frames, H_ref_src, scale, t, crf)
    x0 = (q0 / norm)[None]
    Hs = H_ref_src.to(dt)
    # residuals of dark frames are amplified in radiance: compare in the reference's intensities
    res, rw, rinfo = sr_stage(
        rn,
        Hs,
        scale,
        W,
        reference=reference,
        method=method,
        psf=psf,
        robust=robust and N > 1,
        robust_options=robust_options,
        x0=x0,
        callback=callback,
        **sr_options,
    )
    q = (res.x[0] * norm).clamp_min(0)
    tm = tonemap_gamma(q[None], 0.5) if tonemap == "gamma" else tonemap_reinhard(q[None])
    return IrradianceSR(
        radiance=q,
        tonemapped=tm[0].clamp(0, 1),
        reference_range=reference_tonal_range(q, crf, float(a[reference]), offset=float(b[reference])),
        x0_radiance=q0,
        crf=crf,
        sr=res,
        weights=W if rw is None else W * rw,
        robust_weights=rw,
        robust_dropped=[] if rw is None else list(rinfo["dropped"][0]),
        scale=norm,
    )


# ----------------------------------------------------------------------------- exposure-diverse default path
# (issue 14 item 4: the default ``enhance_burst`` output of an exposure-diverse burst, reference's range)

#: the floor of the irradiance-domain path's prior weight when the intensity path's ``lam="auto"`` is in
#: force (:data:`IRRADIANCE_LAM_RULE`). On held-out crops (Oxford graf and HDR+ with synthetic exposures,
#: noise 0.5/255; not Kodak) 3e-4 / 1e-3 / 3e-3 / the intensity noise law gave +3.80 / +4.32 / +4.17 /
#: +4.23 dB over bicubic; at noise 0.01 (the independent generator on cbsd68) a fixed 1e-3 was far too
#: weak (+0.15 dB against +1.35 with the noise law; ``benchmarks/results/photometric_sr.md``, session 5).
IRRADIANCE_LAM = 1e-3
#: ``"fixed"``: :data:`IRRADIANCE_LAM`; ``"auto"``: the intensity path's noise law
#: (:func:`~srtorch.pipelines.stages.resolve_lam` of the reference), at least :data:`IRRADIANCE_LAM`
IRRADIANCE_LAM_RULE = "auto"
#: where the irradiance path's PSF σ comes from under ``psf="auto"``: ``"loo"`` (default,
#: :func:`irradiance_psf_loo`: held-out frames predicted through the irradiance model, in their own
#: intensities), ``"intensity"`` (the pipeline's intensity-domain calibration,
#: :func:`~srtorch.pipelines.burst_sr.calibrate_psf`) or ``"radiance"`` (:func:`calibrate_irradiance_psf`).
#: On the held-out crops (true σ 0.65): ``"loo"`` chose 0.6 on 7 of 7, the best grid point for the
#: ground truth on all 7; ``"intensity"`` 0.45-0.75 (+3.11 dB); ``"radiance"`` 0.51-0.89 (+2.95 dB).
IRRADIANCE_PSF_SOURCE = "loo"
#: the σ grid (LR pixels) of :func:`irradiance_psf_loo`
IRRADIANCE_SIGMAS = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
#: the calibrated σ times this factor is the irradiance path's PSF under ``psf="auto"``
IRRADIANCE_PSF_FACTOR = 1.0
#: the CRF estimator of the exposure-diverse path (:data:`srtorch.photometric.CRF_METHODS`)
EXPOSURE_PATH_CRF = "debevec"
#: the paths :func:`choose_exposure_path` chooses between
EXPOSURE_PATHS = ("intensity", "irradiance")


def estimate_response_exposures(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    reference: int = 0,
    exposure_times: Sequence[float] | None = None,
    *,
    method: str = EXPOSURE_PATH_CRF,
    generator: torch.Generator | None = None,
):
    """Camera response and relative exposure times of a registered burst: ``(crf, times)``.

    The frames are warped onto the reference (:func:`warp_to_reference`); without ``exposure_times``
    (EXIF), the relative times come from :func:`srtorch.photometric.estimate_crf` (rough ratios from
    brightness refined by Mitsunaga & Nayar), then the response from ``method``. ``times`` is a list
    with the reference's time at 1 (given times are rescaled the same way).

    Raises:
        BurstError: an exposure time that is not finite and positive, or all times equal (no
            exposure diversity to build a response from).

    Example:
        >>> from srtorch.photometric.response import CameraResponse, simulate_exposures
        >>> q = torch.exp(torch.rand(1, 1, 32, 32, generator=torch.Generator().manual_seed(0)) * 5 - 4)
        >>> z = simulate_exposures(q, [1.0, 0.25, 4.0], CameraResponse.gamma(2.2, 1))[0]
        >>> crf, t = estimate_response_exposures(z, torch.eye(3).repeat(3, 1, 1))
        >>> [round(v * 4) / 4 for v in t]   # to the nearest quarter
        [1.0, 0.25, 4.0]
    """
    from srtorch.photometric import estimate_crf

    s = check_shape(frames, "N C h w", name="frames")
    if s["N"] < 2:
        raise BurstError("estimating a camera response needs at least 2 frames")
    warped, valid = warp_to_reference(frames, H_ref_src)
    crf = estimate_crf(warped, exposure_times, method=method, valid=valid, generator=generator)
    t = crf.exposure_times if exposure_times is None else torch.as_tensor(exposure_times, dtype=torch.float64)
    t = None if t is None else torch.as_tensor(t, dtype=torch.float64).flatten().cpu()
    if t is None or t.numel() != s["N"] or not bool(torch.isfinite(t).all() & (t > 0).all()):
        raise BurstError(
            f"the exposure times could not be estimated (got {None if t is None else t.tolist()})"
        )
    t = t / t[reference]
    if float(t.max() / t.min()) < 1.02:
        raise BurstError("the frames' exposure times are all equal: no response can be estimated")
    return crf, [float(v) for v in t]


def reference_range_sr(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    exposure_times: Sequence[float],
    crf: Any,
    *,
    reference: int = 0,
    method: str = DEFAULT_SOLVER,
    psf: Any = 1.0,
    robust: bool = False,
    robust_options: dict[str, Any] | None = None,
    callback: Any = None,
    **sr_options: Any,
) -> IrradianceSR:
    """Irradiance-domain SR (:func:`irradiance_domain_sr`, hat certainty) rendered in the reference's range.

    The output ``image`` is ``f(t_ref q)`` clipped to [0, 1] (:func:`reference_tonal_range`): the same
    tonal range as the reference frame and the intensity-domain SR (3.8), but with the blur acting on
    radiance before the response (3.12), as in a camera. Returns :func:`irradiance_domain_sr`'s
    :class:`IrradianceSR` with ``image`` set.

    Example:
        >>> from srtorch.photometric.response import CameraResponse
        >>> from srtorch.pipelines.synthetic import synthetic_photometric_burst
        >>> g = torch.Generator().manual_seed(0)
        >>> crf = CameraResponse.gamma(2.2, channels=1)
        >>> q = torch.rand(1, 24, 24, generator=g)
        >>> sb = synthetic_photometric_burst(q, 2, [1.0, 0.5, 2.0], crf, generator=g)
        >>> out = reference_range_sr(sb.frames, sb.H_ref_src, 2, [1.0, 0.5, 2.0], crf, max_iter=3)
        >>> out.image.shape
        torch.Size([1, 24, 24])
    """
    out = irradiance_domain_sr(
        frames, H_ref_src, scale, exposure_times, crf=crf, reference=reference, method=method, psf=psf,
        robust=robust, robust_options=robust_options, callback=callback, **sr_options,
    )  # fmt: skip
    return replace(out, image=out.reference_range)


def calibrate_irradiance_psf(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    exposure_times: Sequence[float],
    crf: Any,
    *,
    reference: int = 0,
    lam: float = IRRADIANCE_LAM,
    **options: Any,
):
    """The PSF σ of the irradiance-domain path, by leave-one-frame-out prediction *in radiance*.

    :func:`srtorch.pipelines.calibrate.calibrate_burst` on the frames taken to normalised radiance
    (``f⁻¹(z_i) / t_i``, as :func:`irradiance_domain_sr` solves), hat certainty, the pipeline's default
    solver at ``lam``: where the optics blur radiance before the response, the intensity-domain
    calibration (3.8's model) is biased (on held-out graf crops it chose 0.52 for a true 0.65;
    in radiance 0.68-0.70). Returns the :class:`~srtorch.pipelines.calibrate.Calibration`.
    """
    from srtorch.pipelines.calibrate import calibrate_burst
    from srtorch.pipelines.stages import DEFAULT_SOLVER_OPTIONS, certainty_weights

    t = torch.as_tensor(exposure_times, dtype=frames.dtype).flatten().to(frames.device)
    crf = crf.to(frames.device)
    r = crf.inverse(frames) / t.view(-1, 1, 1, 1)
    norm = float(crf.inverse_lut[:, -1].max()) / float(t[reference])
    W = certainty_weights(frames, "hat")
    opts = {**DEFAULT_SOLVER_OPTIONS, "lam": float(lam), **options}
    return calibrate_burst(r / norm, H_ref_src.to(frames.dtype), scale, reference=reference, weights=W,
                           method=DEFAULT_SOLVER, **opts)  # fmt: skip


@dataclass(frozen=True)
class IrradiancePSF(_Fields):
    """What :func:`irradiance_psf_loo` returns: the chosen σ and the held-out prediction errors.

    Attributes:
        psf_sigma: the chosen PSF σ (LR pixels; the minimum of ``errors``, refined by a parabola).
        sigmas: the σ tried; ``errors``: the mean held-out error at each.
        crops: the crop corners; ``crop``: their side; ``heldout``: the frames held out.

    Reads by key too (``r["psf_sigma"]``: a dict before 2026-12-18, session 7).
    """

    psf_sigma: float
    sigmas: list[float]
    errors: list[float]
    crops: list[Any]
    crop: int
    heldout: list[int]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready report (what the dict held)."""
        return {k: getattr(self, k) for k in self.keys()}


def irradiance_psf_loo(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    exposure_times: Sequence[float],
    crf: Any,
    *,
    reference: int = 0,
    sigmas: Sequence[float] = IRRADIANCE_SIGMAS,
    lam: float = IRRADIANCE_LAM,
    crop: int = 64,
    n_crops: int = 2,
    n_heldout: int = 3,
    method: str = DEFAULT_SOLVER,
    **options: Any,
) -> IrradiancePSF:
    """The irradiance path's PSF σ by leave-one-frame-out prediction through its own model.

    On ``n_crops`` textured crops, each of ``n_heldout`` frames spread over the burst (never the
    reference) is held out in turn; for every σ of ``sigmas`` the irradiance-domain SR
    (:func:`irradiance_domain_sr`, the pipeline's default solver at ``lam``) of the other frames
    predicts it as the camera wrote it, ``f(t_j D C W_j q)``; the error is the hat-weighted squared
    difference with the real frame after a per-channel cubic tone correction (:func:`_tone_fit`).
    The σ with the least error, refined by a parabola through its neighbours, is returned.

    Returns:
        :class:`IrradiancePSF` (``psf_sigma``, ``sigmas``, ``errors``, ``crops``, ``crop``, ``heldout``).

    Raises:
        BurstError: fewer than 3 frames, or no held-out pixel explained by the others.

    Example:
        >>> from srtorch.pipelines.synthetic import synthetic_photometric_burst, textured_scene
        >>> from srtorch.photometric.response import CameraResponse
        >>> g = torch.Generator().manual_seed(0)
        >>> crf = CameraResponse.gamma(2.2, channels=1)
        >>> t = [1.0, 0.5, 2.0, 1.0]
        >>> sb = synthetic_photometric_burst(textured_scene(g, 1, 64), 2, t, crf, psf_sigma=0.6, generator=g)
        >>> r = irradiance_psf_loo(sb.frames, sb.H_ref_src, 2, t, crf, crop=24, n_crops=1, n_heldout=1)
        >>> len(r.errors), 0.3 <= r.psf_sigma <= 0.9
        (7, True)
    """
    from srtorch.pipelines.calibrate import _parabola_min, choose_crops, crop_burst
    from srtorch.pipelines.stages import DEFAULT_SOLVER_OPTIONS, certainty_weights
    from srtorch.solvers.frontdoor import _psf_kernel, _psf_margin, coverage_mask, make_operator

    s = check_shape(frames, "N C h w", name="frames")
    N = s["N"]
    if N < 3:
        raise BurstError("calibrating the irradiance path's PSF needs at least 3 frames")
    sig = sorted({float(v) for v in sigmas})
    if not sig or not all(v > 0 for v in sig):
        raise ValueError(f"sigmas must be PSF widths > 0 (LR pixels), got {list(sigmas)}")
    c = int(min(crop, s["h"], s["w"]))
    corners = choose_crops(frames[reference], c, n_crops)
    y, Hc, _ = crop_burst(frames, H_ref_src, corners, c, reference)
    others = [i for i in range(N) if i != reference]
    nh = max(1, min(n_heldout, N - 2))
    held = sorted({others[int((k + 0.5) * len(others) / nh)] for k in range(nh)})
    t = [float(v) for v in exposure_times]
    dt, dev = frames.dtype, frames.device
    opts = {**DEFAULT_SOLVER_OPTIONS, "lam": float(lam), **options}
    hr = (scale * c, scale * c)
    kmax = _psf_kernel(max(sig), scale, dt, dev)
    errors = []
    for sv in sig:
        e = d = 0.0
        for ci in range(len(corners)):
            for j in held:
                keep = [i for i in range(N) if i != j]
                o = irradiance_domain_sr(
                    y[ci, keep], Hc[ci, keep].to(dt), scale, [t[i] for i in keep], crf=crf,
                    reference=keep.index(reference), method=method, psf=sv, **opts,
                )  # fmt: skip
                Hj = Hc[ci, j : j + 1].to(dt)
                op = make_operator(Hj, scale, sv, hr, dtype=dt, device=dev)
                p = crf((t[j] * op.A(o.radiance[None])[0, 0]).clamp_min(0)).clamp(0, 1)
                z = y[ci, j]
                cov = coverage_mask(Hj[None], (c, c), hr, scale, _psf_margin(kmax))[0, 0]
                w = certainty_weights(z[None], "hat")[0] * cov.to(dt)
                e += float((w * (_tone_fit(p, z, w) - z).square()).sum())
                d += float(w.sum())
        if not d > 0:
            raise BurstError("irradiance PSF calibration: no held-out pixel is explained by the other frames")
        errors.append(e / d)
    k = min(range(len(sig)), key=lambda i: errors[i])
    best = _parabola_min(sig, errors, k)
    return IrradiancePSF(psf_sigma=best, sigmas=sig, errors=errors, crops=corners, crop=c, heldout=held)


def _tone_fit(p: torch.Tensor, z: torch.Tensor, w: torch.Tensor, degree: int = 3) -> torch.Tensor:
    """``p`` after the per-channel polynomial of ``degree`` that best maps it onto ``z`` (weights ``w``).

    Absorbs a global tonal error of a prediction (an estimated response or IMF a few levels off), so
    the held-out comparison scores where the detail is, alike for every path.
    """
    C = p.shape[0]
    out = torch.empty_like(p)
    for ch in range(C):
        pc, zc, wc = (
            p[ch].flatten().double(),
            z[ch].flatten().double(),
            w[min(ch, w.shape[0] - 1)].flatten().double(),
        )
        V = torch.stack([pc**k for k in range(degree + 1)], 1)
        sw = wc.sqrt()[:, None]
        coef = torch.linalg.lstsq(V * sw, zc[:, None] * sw).solution
        out[ch] = (V @ coef).view_as(p[ch]).to(p.dtype)
    return out


@dataclass(frozen=True)
class ExposurePathChoice(_Fields):
    """What :func:`choose_exposure_path` returns: the path whose model predicts held-out frames better.

    Attributes:
        path: ``"intensity"`` or ``"irradiance"``.
        errors: ``{path: mean held-out error}``.
        heldout: the frames held out; ``crops``: the crop corners; ``crop``: their side.

    Reads by key too (``r["path"]``: a dict before 2026-12-18, session 7).
    """

    path: str
    errors: dict[str, float]
    heldout: list[int]
    crops: list[Any]
    crop: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready report (what the dict held)."""
        return {k: getattr(self, k) for k in self.keys()}


def choose_exposure_path(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    model: Any,
    exposure_times: Sequence[float],
    crf: Any,
    *,
    reference: int = 0,
    psf: Any = 1.0,
    irradiance_psf: Any = "same",
    intensity_options: dict[str, Any],
    irradiance_options: dict[str, Any],
    method: str = DEFAULT_SOLVER,
    crop: int = 96,
    n_crops: int = 2,
    n_heldout: int = 2,
) -> ExposurePathChoice:
    """Which model predicts unseen frames better: intensity domain (3.8) or irradiance domain (3.12)?

    Leave-one-frame-out, with no ground truth: on ``n_crops`` textured crops
    (:func:`srtorch.pipelines.calibrate.choose_crops`), each of ``n_heldout`` frames (those whose
    exposure is closest to the reference's, never the reference) is held out in turn, both paths
    reconstruct from the other frames (one plain solve each, no robust stage), and the reconstruction
    predicts the held-out frame *as the camera wrote it*: intensity path ``g_jr⁻¹(D C W_j x)`` (its IMF
    inverted), irradiance path ``f(t_j D C W_j q)``. The error is the hat-weighted mean squared
    difference with the real frame over the pixels the model explains (the same pixels for both),
    after a per-channel cubic tone correction fitted to each prediction (:func:`_tone_fit`): the
    criterion scores the detail, not a global tonal error of a few levels (an estimated response is
    less consistent with the frames' own IMFs, which would otherwise decide).

    Args:
        frames: ``(N, C, h, w)`` registered frames (all used), ``N >= 3``.
        H_ref_src: ``(N, 3, 3)`` LR homographies.
        scale: factor ``F``.
        model: the :class:`~srtorch.pipelines.stages.PhotometricModel` (IMFs) of the intensity path.
        exposure_times, crf: relative times and response of the irradiance path.
        reference: the reference frame.
        psf: the PSF of the intensity path; ``irradiance_psf``: the irradiance path's (``"same"``: ``psf``).
        intensity_options, irradiance_options: solver options of each path (numeric ``lam``).
        method: the solver of both.
        crop, n_crops, n_heldout: the held-out design.

    Returns:
        :class:`ExposurePathChoice` (``path``, ``errors``: ``{path: mse}``, ``heldout``, ``crops``, ``crop``).

    Raises:
        BurstError: fewer than 3 frames, or no held-out pixel explained by the others.
    """
    from srtorch.photometric.lut import invert_lut
    from srtorch.pipelines.calibrate import choose_crops, crop_burst
    from srtorch.pipelines.stages import PhotometricModel, certainty_weights, intensity_domain_sr
    from srtorch.solvers.frontdoor import _psf_kernel, _psf_margin, coverage_mask, make_operator

    s = check_shape(frames, "N C h w", name="frames")
    N = s["N"]
    if N < 3:
        raise BurstError("choosing the exposure path needs at least 3 frames (one held out, two to fit)")
    c = int(min(crop, s["h"], s["w"]))
    corners = choose_crops(frames[reference], c, n_crops)
    y, Hc, _ = crop_burst(frames, H_ref_src, corners, c, reference)
    t = [float(v) for v in exposure_times]
    lt = torch.tensor(t, dtype=torch.float64).log()
    order = sorted((i for i in range(N) if i != reference), key=lambda i: abs(float(lt[i] - lt[reference])))
    held = order[: max(1, min(n_heldout, N - 2))]
    luts = model.luts
    dt, dev = frames.dtype, frames.device
    psf_r = psf if isinstance(irradiance_psf, str) else irradiance_psf
    k = _psf_kernel(psf, scale, dt, dev)
    err = {p: 0.0 for p in EXPOSURE_PATHS}
    den = 0.0
    for ci in range(len(corners)):
        for j in held:
            keep = [i for i in range(N) if i != j]
            yk, Hk = y[ci, keep], Hc[ci, keep]
            ref_k = keep.index(reference)
            pm = PhotometricModel("imf", luts=luts[keep], reference=ref_k)
            res = intensity_domain_sr(
                yk, Hk, scale, reference=ref_k, photometric=pm, weights="hat", method=method, psf=psf,
                **intensity_options,
            ).sr  # fmt: skip
            hdr = irradiance_domain_sr(
                yk, Hk, scale, [t[i] for i in keep], crf=crf, reference=ref_k, method=method, psf=psf_r,
                **irradiance_options,
            )  # fmt: skip
            Hj = Hc[ci, j : j + 1]
            op = make_operator(Hj, scale, psf, (scale * c, scale * c), dtype=dt, device=dev)
            op_r = make_operator(Hj, scale, psf_r, (scale * c, scale * c), dtype=dt, device=dev)
            z = y[ci, j]
            p_int = invert_lut(op.A(res.x)[0, 0].clamp(0, 1), luts[j].to(dt))
            q = hdr.radiance[None]
            p_irr = crf((t[j] * op_r.A(q)[0, 0]).clamp_min(0)).clamp(0, 1)
            kk = k if k is not None else _psf_kernel(psf_r, scale, dt, dev)
            cov = coverage_mask(Hj[None].to(dt), (c, c), (scale * c, scale * c), scale, _psf_margin(kk))[0, 0]
            w = certainty_weights(z[None], "hat")[0] * cov.to(dt)
            err["intensity"] += float((w * (_tone_fit(p_int, z, w) - z).square()).sum())
            err["irradiance"] += float((w * (_tone_fit(p_irr, z, w) - z).square()).sum())
            den += float(w.sum())
    if not den > 0:
        raise BurstError("choosing the exposure path: no held-out pixel is explained by the other frames")
    errors = {p: e / den for p, e in err.items()}
    path = min(EXPOSURE_PATHS, key=lambda p: errors[p])
    return ExposurePathChoice(path=path, errors=errors, heldout=held, crops=corners, crop=c)


# ------------------------------------------------------------------------- the bracket merge (srtorch hdr)


@dataclass
class BracketResult:
    """What :func:`merge_exposure_bracket` returns: the radiance map and how it was made.

    Attributes:
        radiance: ``(C, h, w)`` radiance (``radiance * t = g(z)``, the response's units), float.
        crf: the camera response (``None`` for raw frames: linear).
        exposure_times: ``(N,)`` the times used (given, EXIF or estimated ratios).
        exposure_source: where they came from.
        weight: the merge weight used (``"linear raw"`` for raw frames).
        reference: the reference frame asked for ``deghost`` / ``align`` (``None``: each stage's own).
        selection: ``method="auto"``: :meth:`srtorch.photometric.HDRChoice.to_dict`, else ``None``.
        alignment: ``align=True``: reference, per-frame status and ``H_ref_src``, else ``None``.
    """

    radiance: torch.Tensor
    crf: Any
    exposure_times: torch.Tensor
    exposure_source: str
    weight: str
    reference: int | None = None
    selection: Any = None
    alignment: dict[str, Any] | None = None


def _align_bracket(frames, valid, reference, generator):
    """Register the frames to the reference (exposure-aware), warp them; frames that fail are an error."""
    from srtorch.registration import register_burst

    reg = register_burst(frames, reference, generator=generator)
    if not bool(reg.valid.all()):
        bad = [f"{i}: {s}" for i, s in enumerate(reg.status) if not bool(reg.valid[i])]
        raise BurstError("align: could not register frame(s) " + "; ".join(bad))
    warped, inside = warp_to_reference(frames, reg.H_ref_src.to(frames.dtype))
    # the 8-bit levels are kept where no resampling happened; elsewhere values are interpolated
    v = (
        inside
        if valid is None
        else (inside & warp_to_reference(valid.to(frames.dtype), reg.H_ref_src)[0].gt(0.999))
    )
    report = {
        "reference": int(reg.reference),
        "status": list(reg.status),
        "H_ref_src": reg.H_ref_src.double().cpu().tolist(),
    }
    return warped.clamp(0, 1), v, report


@with_freed_memory_reuse
def merge_exposure_bracket(
    frames: torch.Tensor,
    exposure_times: Sequence[float] | torch.Tensor | None = None,
    *,
    method: str = "auto",
    weight: str | None = None,
    deghost: bool = False,
    align: bool = False,
    reference: int | None = None,
    valid: torch.Tensor | None = None,
    preset: str | None = None,
    samples: int | None = None,
    smoothness: float | None = None,
    raw: bool = False,
    seed: int = 0,
) -> BracketResult:
    """Merge a bracket of differently exposed frames into one radiance map (what ``srtorch hdr`` runs).

    Steps: exposure times (given, else Mitsunaga-Nayar ratios) -> ``align`` (register and warp onto the
    reference) -> the camera response (``method="auto"``: response and merge weight chosen by
    leave-one-exposure-out, :func:`srtorch.photometric.select_hdr`; else
    :func:`srtorch.photometric.estimate_crf`) -> the merge (:func:`srtorch.photometric.hdr_merge`, or
    :func:`~srtorch.photometric.hdr_merge_deghost` with ``deghost``). Raw (linear) frames: the shot +
    read noise merge :func:`srtorch.photometric.hdr_merge_linear`, no response.

    Args:
        frames: ``(N, C, h, w)`` on [0, 1] (raw: normalised mosaics ``(N, 1, h, w)``).
        exposure_times: ``(N,)`` seconds, or ``None`` (estimated ratios; raw frames need them).
        method: ``"auto"``, ``"debevec"``, ``"mitsunaga"``, ``"mann"``, ``"emor"``.
        weight: merge certainty (default: chosen with ``auto``, else ``"debevec_crf"``).
        deghost: keep the reference's content where a frame disagrees beyond the noise model.
        align: register hand-held frames first.
        reference: reference of ``deghost`` / ``align``; ``None``: each stage's own choice (``align``: the
            middle of the tonal order, :func:`srtorch.registration.register_burst`; ``deghost``: the frame
            with the most well-exposed pixels, :func:`srtorch.photometric.hdr_merge_deghost`).
        valid: ``(N, 1, h, w)`` pixels to use (e.g. not a border colour), or ``None``.
        preset: ``"opencv"``: OpenCV's ``CalibrateDebevec`` + ``MergeDebevec`` (``method="debevec"``).
        samples, smoothness: options of the response fit.
        raw: the frames are linear raw mosaics.
        seed: seed of the pixel sampling and of the registration's RANSAC.

    Returns:
        :class:`BracketResult`.

    Example:
        >>> q = torch.rand(1, 3, 16, 16, generator=torch.Generator().manual_seed(0))
        >>> t = torch.tensor([0.5, 1.0, 2.0])
        >>> z = (q * t.view(3, 1, 1, 1)).clamp(0, 1) ** (1 / 2.2)
        >>> out = merge_exposure_bracket(z, t, method="debevec", samples=200)
        >>> out.radiance.shape, out.exposure_source, out.reference
        (torch.Size([3, 16, 16]), 'given', None)
    """
    from srtorch.photometric import (
        crf_Mitsunaga1999,
        estimate_crf,
        hdr_merge,
        hdr_merge_deghost,
        hdr_merge_linear,
        select_hdr,
    )

    check_shape(frames, "N C H W", name="frames")
    t = None
    if exposure_times is not None:  # a tensor keeps its dtype (the raw merge's times are float64)
        t = (
            exposure_times
            if isinstance(exposure_times, torch.Tensor)
            else torch.tensor(exposure_times, dtype=frames.dtype)
        )
        t = t.to(frames.device)
    if t is not None and t.dim() == 1 and t.shape[0] != frames.shape[0]:
        raise BurstError(f"{t.shape[0]} exposure times for {frames.shape[0]} frames")
    if raw:
        if t is None:
            raise BurstError("raw frames need exposure times (given or EXIF); none were found")
        t = t.to(torch.float64)
        radiance = hdr_merge_linear(frames, t)[0]
        return BracketResult(radiance, None, t, "given", "linear raw")
    source = "given" if t is not None else "estimated (Mitsunaga-Nayar ratios, median frame = 1)"
    ref = None if reference is None else int(reference)
    alignment = None
    if align:
        frames, valid, alignment = _align_bracket(frames, valid, ref, torch.Generator().manual_seed(seed))
    if method == "auto" and t is None:  # on the aligned frames
        g = torch.Generator().manual_seed(seed)
        t = crf_Mitsunaga1999(frames, None, valid=valid, generator=g).exposure_times
    if method == "auto":
        if smoothness is not None:
            raise ValueError("smoothness applies to method debevec or emor (auto chooses it)")
        ch = select_hdr(frames, t, valid=valid, samples=samples or 4096, seed=seed)
        crf, w, selection = ch.crf, weight or ch.weight, ch
    else:
        opts: dict[str, Any] = {"generator": torch.Generator().manual_seed(seed)} if method != "mann" else {}
        if smoothness is not None:
            if method not in ("debevec", "emor"):
                raise ValueError("smoothness applies to method debevec or emor")
            opts["smoothness"] = smoothness
        if samples is not None:
            if method == "mann":
                raise ValueError("samples does not apply to method mann (it uses all pixels)")
            opts["samples"] = samples
        if valid is not None:
            opts["valid"] = valid
        if preset is not None:
            opts["preset"] = preset
            opts.pop("generator", None)  # OpenCV's grid: no randomness
        crf = estimate_crf(frames, t, method=method, **opts)
        t = crf.exposure_times if crf.exposure_times is not None else t
        w, selection = weight or "debevec_crf", None
    if deghost:
        radiance = hdr_merge_deghost(frames, t, crf, reference=ref, weight=w, valid=valid)[0]
    elif method == "auto":
        radiance = hdr_merge(frames, t, crf, weight=w, valid=valid)[0]
    else:
        radiance = hdr_merge(frames, t, crf, weight=w, valid=valid, preset=preset)[0]
    return BracketResult(radiance, crf, t, source, w if preset is None else f"{preset} preset", ref,
                         selection, alignment)  # fmt: skip
