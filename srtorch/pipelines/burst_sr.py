"""Super-resolution under photometric diversity: the intensity-domain pipeline (Gevrekci 2009, Table 3).

Enhance the reference frame ``z_r`` of a burst whose frames may differ in
exposure. After geometric registration, every frame ``z_i`` is mapped into the
reference's tonal range by its intensity mapping function ``g_ri`` (estimated on
the registered overlap from the comparagram; no camera response is needed), and
the weighted cost (eq. 3.8)

``C(x) = ½ Σ_i (g_ri(z_i) − H_i x)ᵀ W_i (g_ri(z_i) − H_i x)``,  ``W_i = diag w(z_i)``

is minimised from the interpolated reference, by the dissertation's steepest descent
with the exact line search (eqs. 3.9-3.11, ``method="sd"``) or, by default, by
preconditioned conjugate gradients with a Gaussian-MRF prior whose weight follows the
reference's estimated noise variance (:data:`DEFAULT_SOLVER`, :data:`DEFAULT_SOLVER_OPTIONS`,
``lam="auto"``: :func:`resolve_lam`; fewer operator applications, better results on the
benchmarks). ``w`` is the dissertation's
certainty (Fig. 22: 0 at the ends of the range, 1 between 15 and 240 of 255), so
saturated and black pixels, whose mapping is not invertible, do not pull the
estimate (with unit weights they wash colours out, Fig. 28). Any solver of
:data:`srtorch.solvers.SOLVERS` can be used with the same weights.

:func:`enhance_burst` is the front door: registration -> photometric detection
and estimation -> certainty weights -> robust weights (:mod:`.robust`) -> SR, or
joint SR + HDR in the irradiance domain (:mod:`.burst_hdr`). Every stage is a
public function usable on its own; they live in :mod:`.stages` (which both front doors build on)
and are re-exported here. :func:`enhance_burst` runs inside
:func:`srtorch.core.memory.reuse_freed_memory` (glibc keeps freed CPU memory for the next tensors
instead of a page fault per page of every large temporary; the same values, bit for bit;
``SRTORCH_HEAP_REUSE=0`` turns it off).

Reference: M. Gevrekci, "Super resolution and dynamic range enhancement of image
sequences", PhD dissertation, Auburn University, 2009, chapter III-C, Table 3.

Convention:
    Frames ``(N, C, h, w)`` on [0, 1]; ``H_ref_src`` ``(N, 3, 3)`` in LR pixels maps
    frame pixels to reference pixels; IMF tables ``(N, C, L)`` map frame ``i``'s
    intensities to the reference's; the output ``(C, F h, F w)`` lies on the
    reference's HR grid (LR pixel ``i`` centred at HR ``F i + (F - 1) / 2``, the standard grid).
"""

from __future__ import annotations

import math
import numbers
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from srtorch.core.checks import BurstError, ShapeError, check_choice, check_finite, check_shape
from srtorch.core.memory import with_freed_memory_reuse
from srtorch.pipelines.settings import (
    DEFAULT_SOLVER,
    FALLBACK_PSF_SIGMA,
    HANDHELD,
    HDR_SOLVER,
    SINGLE_FRAME_WARNING,
)
from srtorch.pipelines.stages import (  # the stages live in .stages; re-exported here (public API)
    AUTO_LAM,
    CALIBRATION_KEYS,
    DEFAULT_CALIBRATION_OPTIONS,
    DEFAULT_ROBUST_OPTIONS,
    DEFAULT_SOLVER_OPTIONS,
    MAPPED_NOISE_WEIGHTS,
    MIN_CALIBRATION_FRAMES,
    PHOTOMETRIC_MODES,
    WEIGHT_KINDS,
    FrameRegistration,
    IntensitySR,
    PhotometricModel,
    ReferenceUnusable,
    _check_lam,
    auto_lam,
    calibration_skip_reason,
    certainty_weights,
    data_weights,
    detect_exposure_differences,
    estimate_noise_sigma,
    estimate_photometric,
    intensity_domain_sr,
    overlap_with_reference,
    register_frames,
    resolve_lam,
    solver_lam,
)

__all__ = [
    "DEFAULT_ROBUST_OPTIONS",
    "DEFAULT_SOLVER",
    "DEFAULT_SOLVER_OPTIONS",
    "HANDHELD",
    "HDR_SOLVER",
    "PHOTOMETRIC_MODES",
    "SINGLE_FRAME_WARNING",
    "WEIGHT_KINDS",
    "AUTO_LAM",
    "CALIBRATION_KEYS",
    "DEFAULT_CALIBRATION_OPTIONS",
    "MAPPED_NOISE_WEIGHTS",
    "MIN_CALIBRATION_FRAMES",
    "FALLBACK_PSF_SIGMA",
    "EnhanceResult",
    "FrameRegistration",
    "IntensitySR",
    "PhotometricModel",
    "ReferenceUnusable",
    "auto_lam",
    "calibrate_psf",
    "calibration_skip_reason",
    "certainty_weights",
    "data_weights",
    "detect_exposure_differences",
    "enhance_burst",
    "estimate_noise_sigma",
    "estimate_photometric",
    "intensity_domain_sr",
    "overlap_with_reference",
    "register_frames",
    "resolve_lam",
    "single_frame_sr",
    "solver_lam",
]


@dataclass
class EnhanceResult:
    """What :func:`enhance_burst` returns: the image and every intermediate.

    Attributes:
        image: ``(C, F h, F w)`` result on [0, 1] (intensity domain: in the reference's
            tonal range; with ``hdr=True``: the tone-mapped radiance).
        radiance: ``(C, F h, F w)`` HR radiance (``hdr=True``), else ``None``.
        bicubic: ``(C, F h, F w)`` bicubic interpolation of the reference (baseline).
        reference: reference frame index (in the input burst).
        H_ref_src: ``(N, 3, 3)`` homographies of all input frames (NaN where failed).
        status: per-frame registration status.
        frames_used: input indices of the frames that entered the solver.
        frames_dropped: ``[{"index", "path", "reason"}]`` for the frames left out.
        photometric: the photometric model applied (``"none"``, ``"affine"``, ``"imf"``,
            ``"irradiance"``).
        detection: how ``photometric="auto"`` decided (source, ratios).
        model: the :class:`PhotometricModel` (intensity domain), else ``None``.
        crf: the camera response (``hdr=True``), else ``None``.
        exposure_times: exposure times used (``hdr=True`` or EXIF), else ``None``.
        weights: ``(N_used, C|1, h, w)`` final data weights (certainty x robust; exposure-diverse: x the IMF
            noise weights, :func:`data_weights`).
        robust_weights: ``(N_used, 1, h, w)`` robust weights (``robust=True``), else ``None``.
        method: the solver.
        history: the solver's cost history (last robust round).
        sr_info: the solver's ``SRResult.to_dict()``.
        timings: seconds per stage.
        lam: the ``lam`` the solver ran with (``lam="auto"`` resolved; without a ``lam`` option,
            the solver's own numeric default); ``None`` when the solver has no numeric default
            (``map_gmrf`` chooses its own inside) or ``lam`` was a tensor.
        noise_sigma: the noise estimate ``σ̂`` behind ``lam="auto"``, else ``None``.
        psf_sigma: the Gaussian PSF σ (LR pixels) the solver ran with (``psf="auto"`` resolved;
            ``0``: no optical blur), ``None`` for an explicit kernel.
        calibration: ``psf="auto"``: :meth:`srtorch.pipelines.calibrate.Calibration.to_dict` (the
            chosen σ, λ and the prediction-error curves), or ``{"skipped": reason}`` where the burst
            was too small (:func:`calibration_skip_reason`); ``None`` for an explicit ``psf``.
        warnings: what the user should know about this result (one frame: :data:`SINGLE_FRAME_WARNING`;
            one usable frame left).
        path_choice: the default solver's path (``path=``, :mod:`srtorch.pipelines.choose`): the
            path taken and, with ``path="auto"``, every candidate's held-out prediction error and
            the reason (:meth:`~srtorch.pipelines.choose.PathStage.to_dict`); ``None`` otherwise.
    """

    image: torch.Tensor
    radiance: torch.Tensor | None
    bicubic: torch.Tensor
    reference: int
    H_ref_src: torch.Tensor
    status: list[str]
    frames_used: list[int]
    frames_dropped: list[dict[str, Any]]
    photometric: str
    detection: dict[str, Any] = field(default_factory=dict)
    model: PhotometricModel | None = None
    crf: Any = None
    exposure_times: list[float] | None = None
    weights: torch.Tensor | None = None
    robust_weights: torch.Tensor | None = None
    method: str = DEFAULT_SOLVER
    history: dict[str, list[float]] = field(default_factory=dict)
    sr_info: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    lam: float | None = None
    noise_sigma: float | None = None
    psf_sigma: float | None = None
    calibration: dict[str, Any] | None = None
    warnings: list[str] = field(default_factory=list)
    path_choice: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready report (no images)."""
        H = self.H_ref_src.double().cpu()
        return {
            "reference": self.reference,
            "output_size_hw": list(self.image.shape[-2:]),
            "method": self.method,
            "photometric": self.photometric,
            "detection": self.detection,
            "photometric_model": None if self.model is None else self.model.to_dict(),
            "crf": None if self.crf is None else self.crf.to_dict(),
            "exposure_times": self.exposure_times,
            "registration_status": list(self.status),
            "H_ref_src": [[[v if math.isfinite(v) else None for v in row] for row in h] for h in H.tolist()],
            "frames_used": list(self.frames_used),
            "frames_dropped": list(self.frames_dropped),
            "robust": self.robust_weights is not None,
            "robust_mean_weight": None
            if self.robust_weights is None
            else [float(v) for v in self.robust_weights.flatten(1).mean(1)],
            "cost_history": [float(c) for c in self.history.get("cost", [])],
            "solver": self.sr_info,
            "lam": self.lam,
            "noise_sigma": self.noise_sigma,
            "psf_sigma": self.psf_sigma,
            "calibration": self.calibration,
            "warnings": list(self.warnings),
            "path": self.path_choice,
            "timings_s": {k: round(v, 4) for k, v in self.timings.items()},
        }


# ----------------------------------------------------------------------------- front door


def _plain(options: dict[str, Any]) -> dict[str, Any]:
    """The JSON-ready solver options (tensors and callables left out)."""
    return {k: v for k, v in options.items() if isinstance(v, (int, float, str, bool, type(None)))}


def _as_frames(burst: Any) -> tuple[torch.Tensor, list[float | None] | None, list[str]]:
    from srtorch.io import Burst

    if isinstance(burst, Burst):
        return burst.frames, list(burst.exposure_s), list(burst.paths)
    if isinstance(burst, torch.Tensor):
        x = burst[0] if burst.dim() == 5 and burst.shape[0] == 1 else burst
        if x.dim() != 4:
            raise ShapeError(
                f"burst must be a Burst or a (N, C, h, w) tensor, got shape {tuple(burst.shape)}"
            )
        return x, None, [""] * x.shape[0]
    raise TypeError(f"burst must be an srtorch.io.Burst or a tensor, got {type(burst).__name__}")


#: ``HANDHELD`` (:mod:`srtorch.pipelines.settings`): ``method`` of :func:`enhance_burst` that merges by
#: kernel regression (:func:`srtorch.solvers.wronski2019.merge_Wronski2019`) instead of solving


def _enhance_handheld(frames, used, fv, Hv, F, ref, pm, weights, robust, options, *, base, timings, t0):
    """The ``method="handheld"`` branch of :func:`enhance_burst`: photometric mapping, then the merge."""
    from srtorch.solvers.wronski2019 import merge_Wronski2019

    t2 = time.perf_counter()
    opts = dict(options)
    flow, conf = opts.pop("flow", None), opts.pop("confidence", None)
    n = frames.shape[0]
    for name, v in (("flow", flow), ("confidence", conf)):
        if v is not None and (v.ndim != 4 or v.shape[0] != n):
            raise ShapeError(f"{name} must have one entry per input frame ({n}), got {tuple(v.shape)}")
    if pm.model != "none":  # exposure-diverse: clipped samples do not count
        c = certainty_weights(fv, weights).mean(1, keepdim=True)
        conf = c if conf is None else conf[used].to(c) * c
    elif conf is not None:
        conf = conf[used]
    out = merge_Wronski2019(
        pm.apply(fv), F, reference=ref, robust=robust and len(used) > 1, confidence=conf,
        **({"flow": flow[used]} if flow is not None else {"H_ref_src": Hv.to(fv.dtype)}), **opts,
    )  # fmt: skip
    timings["merge"] = time.perf_counter() - t2
    timings["total"] = time.perf_counter() - t0
    return EnhanceResult(
        image=out.image.clamp(0, 1), radiance=None, frames_used=used, weights=None,
        robust_weights=out.robustness if robust and len(used) > 1 else None, method=HANDHELD,
        sr_info={**out.to_dict(), "options": _plain(opts),
                 "motion": "flow" if flow is not None else "homography"},
        timings=timings, **base,
    )  # fmt: skip


def _psf_sigma_of(psf: Any) -> float | None:
    """The σ (LR pixels) of a ``psf`` argument: a number, ``0`` for ``None``, ``None`` for a kernel."""
    if psf is None:
        return 0.0
    return float(psf) if isinstance(psf, numbers.Real) else None


def _calibration_stage(
    fv, Hv, F, ref, model_fn, weights, lam, sr_options, calibration_options, timings
) -> tuple[Any, Any, str | None, Any]:
    """``psf="auto"`` inside :func:`enhance_burst`: ``(psf, Calibration | None, skip reason, lam)``.

    Bursts :func:`calibration_skip_reason` refuses get :data:`FALLBACK_PSF_SIGMA`; the others
    :func:`calibrate_psf` with the photometric model ``model_fn()`` (built only when calibrating).
    The stage's time goes into ``timings["calibration"]``.
    """
    tc = time.perf_counter()
    cal, lam_cal = None, lam
    skipped = calibration_skip_reason(fv, calibration_options)
    if skipped is not None:
        psf = FALLBACK_PSF_SIGMA
    else:
        cal, lam_cal = calibrate_psf(
            fv, Hv, F, reference=ref, model=model_fn(), weights=weights, lam=lam,
            interpolation=sr_options.get("interpolation", "bilinear"), **(calibration_options or {}),
        )  # fmt: skip
        psf = cal.psf
    timings["calibration"] = time.perf_counter() - tc
    return psf, cal, skipped, lam_cal


def calibrate_psf(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    *,
    reference: int = 0,
    model: PhotometricModel | None = None,
    weights: str = "hat",
    lam: Any = "auto",
    interpolation: str = "bilinear",
    **options: Any,
) -> tuple[Any, Any]:
    """``psf="auto"`` of the pipeline: ``(Calibration, lam)`` for registered, used frames.

    The frames are mapped into the reference's tonal range by ``model`` and weighted by their
    certainty, then :func:`srtorch.pipelines.calibrate.calibrate_burst` runs with the default solver
    (:data:`DEFAULT_SOLVER` with :data:`DEFAULT_SOLVER_OPTIONS`, ``lam`` resolved by :func:`resolve_lam`
    times ``lam_scale``, whatever solver runs afterwards: the PSF belongs to the camera) and
    :data:`DEFAULT_CALIBRATION_OPTIONS` updated by ``options``. The ``lam`` returned is the calibrated
    weight when ``lam="auto"`` and ``lam_factors`` is set, else ``lam`` unchanged.

    With ``lam="auto"`` two options shape the criterion's prior weight (the final solve keeps the noise
    law): ``lam_cap=False`` takes the noise law without its upper clip (``AUTO_LAM["hi"]`` bounds the final
    solve's smoothing; the criterion's weight keeps following the noise variance above it), and
    ``lam_noise_ref=s`` multiplies ``lam_scale`` by ``σ̂ / s`` (clipped to ``[¼, 4]``; ``σ̂`` the
    reference's noise estimate): the fraction of the MAP weight the criterion's solves use grows with the
    noise. The effective fraction is :attr:`Calibration.lam_scale`.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> cal, lam = calibrate_psf(torch.rand(3, 1, 24, 24, generator=g), torch.eye(3).repeat(3, 1, 1), 2,
        ...                          crop=16, n_crops=1, sigmas=(0.0, 0.5))
        >>> cal.sigmas, lam
        ([0.0, 0.5], 'auto')
    """
    from srtorch.pipelines.calibrate import calibrate_burst

    bad = sorted(set(options) - set(CALIBRATION_KEYS))
    if bad:
        raise TypeError(f"unknown calibration option(s) {bad}; valid: {', '.join(CALIBRATION_KEYS)}")
    opts = {**DEFAULT_CALIBRATION_OPTIONS, **options}
    mapped = frames if model is None else model.apply(frames)
    W = data_weights(frames, weights, model)
    lam_cap = opts.pop("lam_cap", True)
    noise_ref = opts.pop("lam_noise_ref", None)
    if opts.pop("motion_crops", False):  # crops where the homographies explain the burst
        opts["crop_weight"] = motion_explained_map(mapped, H_ref_src, reference, W)
    scale_l = float(opts.pop("lam_scale"))
    if not (math.isfinite(scale_l) and scale_l > 0):
        raise ValueError(f"lam_scale must be a positive number, got {scale_l}")
    if lam is None or (isinstance(lam, str) and lam == "auto"):
        s_hat = estimate_noise_sigma(frames[reference])
        lam_num = auto_lam(s_hat, hi=None if lam_cap else math.inf)
        if noise_ref is not None:
            if not (isinstance(noise_ref, (int, float)) and math.isfinite(noise_ref) and noise_ref > 0):
                raise ValueError(f"lam_noise_ref must be a positive number or None, got {noise_ref!r}")
            scale_l = scale_l * min(max(s_hat / float(noise_ref), 0.25), 4.0)
    else:
        lam_num, _ = resolve_lam(lam, frames[reference])
    if not isinstance(lam, str):
        opts["lam_factors"] = opts["lam_grid"] = None  # an explicit weight is kept
    solver_opts = {**DEFAULT_SOLVER_OPTIONS, "lam": lam_num * scale_l, "interpolation": interpolation}
    cal = calibrate_burst(
        mapped, H_ref_src.to(frames.dtype), scale, reference=reference, weights=W,
        method=DEFAULT_SOLVER, **opts, **solver_opts,
    )  # fmt: skip
    cal.lam_scale = scale_l
    if cal.lam_source == "loo":  # back to the final solve's scale
        cal.lam = cal.lam / scale_l
        return cal, cal.lam
    return cal, lam


def explained_map(
    weights: torch.Tensor, H_ref_src: torch.Tensor, reference: int = 0, *, reduce: str = "min"
) -> torch.Tensor:
    """How well the homographies explain the burst at each reference pixel, ``(h, w)`` in [0, 1].

    ``weights`` ``(N, 1, h, w)`` are per-frame agreement weights on each frame's own grid (e.g.
    :func:`srtorch.pipelines.robust.reference_difference_weights`: 0 where the frame disagrees with the
    reference warped into it, an independently moving object); each is sampled at the reference pixels
    (through ``H_ref_src⁻¹``) and the non-reference frames that see the pixel are reduced (``"min"``,
    the default: explained only where every frame agrees, as an object that moves little in some frames
    still disagrees in the others; or ``"mean"``); 1 where no frame sees it.

    Example:
        >>> w = torch.ones(3, 1, 8, 8); w[1:, :, 2:4, 2:4] = 0  # frames 1, 2 disagree on a square
        >>> m = explained_map(w, torch.eye(3).repeat(3, 1, 1))
        >>> float(m[3, 3]), float(m[6, 6])
        (0.0, 1.0)
    """
    from srtorch.operators.functional.warp import warp_homography

    N, _, h, w = weights.shape
    others = [i for i in range(N) if i != reference]
    if not others:
        return torch.ones(h, w, dtype=weights.dtype, device=weights.device)
    Hinv = torch.linalg.inv(H_ref_src[others].to(torch.float64)).to(weights.dtype)
    x = torch.cat([weights[others, :1], torch.ones_like(weights[others, :1])], 1)  # (n, 2, h, w)
    out = torch.cat([warp_homography(x[i : i + 1], Hinv[i : i + 1]) for i in range(len(others))], 1)[0]
    check_choice(reduce, ("min", "mean"), "reduce")
    seen = out[:, 1] > 0.999
    if reduce == "min":
        return torch.where(seen, out[:, 0], torch.ones_like(out[:, 0])).amin(0).clamp(0, 1)
    num, cnt = (out[:, 0] * seen).sum(0), seen.sum(0).to(out.dtype)
    return torch.where(cnt > 0.5, num / cnt.clamp(min=1e-6), torch.ones_like(num)).clamp(0, 1)


def single_frame_sr(
    frame: torch.Tensor,
    scale: int,
    *,
    method: str = DEFAULT_SOLVER,
    psf: Any = "auto",
    callback: Any = None,
    **sr_options: Any,
) -> EnhanceResult:
    """:func:`enhance_burst` of one frame: the same solver and options, no certainty or robust weights.

    One frame carries no sub-pixel information: the solve is deblurring plus interpolation
    (:func:`srtorch.solvers.super_resolve` with ``lam="auto"`` resolved on the frame), with the
    fallback PSF for ``psf="auto"`` (:data:`FALLBACK_PSF_SIGMA`: nothing can be held out) and
    :data:`SINGLE_FRAME_WARNING` in :attr:`EnhanceResult.warnings`.

    Args:
        frame: ``(1, C, h, w)`` on [0, 1].
        scale: integer factor ``F``.
        method: solver name (:data:`srtorch.solvers.SOLVERS`).
        psf: ``"auto"``, a Gaussian σ (LR pixels), an HR kernel or ``None``.
        callback: the solver's per-iteration callback.
        **sr_options: solver options (``tile_callback`` included).

    Example:
        >>> out = single_frame_sr(torch.rand(1, 1, 8, 8), 2, max_iter=1)
        >>> out.image.shape, out.method, out.psf_sigma, out.warnings == [SINGLE_FRAME_WARNING]
        (torch.Size([1, 16, 16]), 'cg', 1.0, True)
    """
    from srtorch.operators import upsample_to_hr
    from srtorch.solvers import super_resolve

    t0 = time.perf_counter()
    check_shape(frame, "1 C H W", name="frame")
    if isinstance(psf, str):
        psf = FALLBACK_PSF_SIGMA
    opts, lam, sigma = solver_lam(method, sr_options, frame[0])
    H = torch.eye(3, dtype=torch.float64, device=frame.device)[None]
    res = super_resolve(frame[None], H.to(frame.dtype), scale, psf=psf, method=method, reference=0,
                        callback=callback, **opts)  # fmt: skip
    lam_f = float(lam) if isinstance(lam, numbers.Real) else None
    return EnhanceResult(
        image=res.x[0].clamp(0, 1), radiance=None, bicubic=upsample_to_hr(frame, scale)[0].clamp(0, 1),
        reference=0, H_ref_src=H, status=["reference"], frames_used=[0], frames_dropped=[],
        photometric="none", detection={"photometric": False, "source": "single frame", "ratios": [1.0]},
        method=method, history=res.history,
        sr_info={**res.to_dict(), "options": _plain(sr_options), "lam": lam_f, "noise_sigma": sigma,
                 "path": "single frame"},
        timings={"sr": time.perf_counter() - t0, "total": time.perf_counter() - t0}, lam=lam_f,
        noise_sigma=sigma, psf_sigma=_psf_sigma_of(psf), calibration={"skipped": "one frame"},
        warnings=[SINGLE_FRAME_WARNING],
    )  # fmt: skip


@with_freed_memory_reuse
def enhance_burst(
    burst: Any,
    scale: int,
    *,
    reference: int | None = None,
    method: str | None = None,
    photometric: str = "auto",
    weights: str = "hat",
    hdr: bool = False,
    homographies: torch.Tensor | None = None,
    robust: bool = True,
    psf: Any = "auto",
    exposure_s: Sequence[float] | None = None,
    crf: Any = None,
    robust_options: dict[str, Any] | None = None,
    calibration_options: dict[str, Any] | None = None,
    registration_options: dict[str, Any] | None = None,
    exposure_path: str = "intensity",
    path: str = "auto",
    path_options: dict[str, Any] | None = None,
    callback: Any = None,
    generator: torch.Generator | None = None,
    **sr_options: Any,
) -> EnhanceResult:
    """Enhance a burst into one HR image: register, map photometrically, weight, super-resolve.

    Args:
        burst: :class:`srtorch.io.Burst` or ``(N, C, h, w)`` tensor on [0, 1].
        scale: integer factor ``F``.
        reference: reference frame (default 0; with ``hdr=True`` and known exposures,
            the middle exposure).
        method: solver name (:data:`srtorch.solvers.SOLVERS`), run with its own defaults, or
            ``"handheld"`` (:data:`HANDHELD`): kernel-regression merge (Wronski et al. 2019,
            :func:`srtorch.solvers.wronski2019.merge_Wronski2019`; ``**sr_options`` are its
            options, e.g. ``flow=`` / ``confidence=`` ``(N, ., h, w)`` from local alignment;
            no PSF, no solver);
            ``None`` (default): :data:`DEFAULT_SOLVER` with :data:`DEFAULT_SOLVER_OPTIONS`
            (and :data:`DEFAULT_ROBUST_OPTIONS`), or ``"sd"`` with ``hdr=True``. The
            dissertation's solver is ``"sd"`` (the default before 2026-12-13, session 3).
        photometric: ``"auto"`` (detect exposure differences, then ``"imf"`` or
            ``"none"``), ``"none"``, ``"affine"`` or ``"imf"``. Ignored with ``hdr=True``.
        weights: certainty ``"hat"`` (dissertation), ``"unit"`` or ``"debevec"``.
        hdr: joint SR + HDR in the irradiance domain (:mod:`srtorch.pipelines.burst_hdr`);
            needs exposure times (EXIF, ``exposure_s``) and a CRF (``crf``, or estimated).
        homographies: ``(N, 3, 3)`` LR ``H_ref_src`` to skip registration.
        robust: down-weight regions that disagree with the model (:mod:`.robust`).
        psf: ``"auto"`` (default): the Gaussian PSF σ is chosen per burst by leave-one-frame-out
            prediction (:func:`calibrate_psf`, :mod:`srtorch.pipelines.calibrate`; bursts too small to
            calibrate, :func:`calibration_skip_reason`: :data:`FALLBACK_PSF_SIGMA`); a Gaussian PSF
            sigma in LR pixels, an HR kernel, or ``None`` (no optical blur). The σ used and the
            calibration's curves are in the result (:attr:`EnhanceResult.psf_sigma`, ``calibration``).
        exposure_s: exposure times overriding the burst's.
        crf: :class:`~srtorch.photometric.response.CameraResponse` for ``hdr=True``.
        robust_options, registration_options: options of those stages.
        calibration_options: options of ``psf="auto"`` (:data:`DEFAULT_CALIBRATION_OPTIONS`;
            ``sigmas``, ``lam_factors``, ``crop``, ``n_crops``, ``n_heldout``, ``refine`` of
            :func:`~srtorch.pipelines.calibrate.calibrate_burst`).
        exposure_path: exposure-diverse bursts under ``photometric="auto"``:
            ``"intensity"`` (default): the intensity-domain SR (3.8, IMF + certainty);
            ``"auto"``: the irradiance-domain SR rendered in the reference's range,
            ``f(t_ref q)`` (3.12; response and relative exposures estimated from the registered burst,
            EXIF times used when known; with ``psf="auto"`` its PSF σ chosen by predicting held-out
            frames through the irradiance model, :func:`srtorch.pipelines.burst_hdr.irradiance_psf_loo`),
            falling back to the intensity path where the response cannot be estimated or fewer than
            3 frames are usable; ``"irradiance"``: that path without the fallback reasons;
            ``"loo"``: whichever predicts held-out frames better
            (:func:`srtorch.pipelines.burst_hdr.choose_exposure_path`; experimental: on held-out crops
            it chose the worse path on 5 of 7). Not the default: on Kodak (6 photos, x2) ``"auto"`` gave
            +1.84 dB over bicubic against +1.03, but on the independent generator's cbsd68 bursts
            +1.35 against +1.55, it removes less of a moving object, and costs ~3x the CPU
            (``benchmarks/results/photometric_sr.md``, session 5). The path, the reason, the exposure
            times and the σ are in ``detection["exposure_path"]``. Equal exposures: unaffected.
        path: with the default solver (``method=None``, intensity domain) the reconstruction path
            (:mod:`srtorch.pipelines.choose`): ``"auto"`` (default): chosen per burst by
            leave-one-frame-out prediction (:func:`~srtorch.pipelines.choose.choose_path`) among
            :data:`~srtorch.pipelines.choose.DEFAULT_CANDIDATES`: ``"map"`` (the default solver),
            ``"handheld"`` (the kernel-regression merge), ``"map_blend"`` (the solver's estimate, the
            merge where the robust weights left only the reference) and their local-alignment
            versions ``"handheld_local"`` / ``"map_blend_local"`` / ``"map_local"``, ``"map_edge"`` /
            ``"map_edge_local"`` (edge prior, ``choose.MAP_EDGE_OPTIONS``); or one of ``PATHS`` forced; the
            path and the candidates' errors: :attr:`EnhanceResult.path_choice`. Ignored with a ``method``.
        path_options: options of ``path="auto"`` (``candidates``, ``margin``, ``crop``, ``motion_crop``,
            ``n_crops``, ``n_heldout``, ``score``, ``handheld_options``).
        callback: per-iteration solver callback ``(k, x, info)``.
        generator: randomness of the registration (RANSAC).
        **sr_options: solver options (``max_iter``, ``lam``, ...). ``lam="auto"`` (the
            default solver's) sets the prior weight from the reference frame's noise
            (:func:`resolve_lam`, :data:`AUTO_LAM`); the result records the weight used and
            ``σ̂`` (:attr:`EnhanceResult.lam`, ``noise_sigma``). Intensity domain only.

    Returns:
        :class:`EnhanceResult`.

    Raises:
        BurstError: fewer than 2 frames, bad reference, or the reference failed.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> from srtorch.pipelines.synthetic import synthetic_photometric_burst
        >>> q = torch.rand(3, 32, 32, generator=g)
        >>> sb = synthetic_photometric_burst(q, 2, [1.0, 0.5, 2.0], generator=g)
        >>> out = enhance_burst(sb.frames, 2, homographies=sb.H_ref_src, max_iter=3)
        >>> out.image.shape, out.photometric, out.frames_used
        (torch.Size([3, 32, 32]), 'imf', [0, 1, 2])
    """
    F, method, sr_options, robust_options, default_path = _check_job(
        scale, method, photometric, weights, hdr, psf, exposure_path, path, sr_options, robust_options
    )
    frames, exif_t, paths = _check_frames(burst, hdr, method)
    n = frames.shape[0]
    if n < 2:
        return single_frame_sr(frames, F, method=method, psf=psf, callback=callback, **sr_options)
    times = list(exposure_s) if exposure_s is not None else exif_t
    if times is not None and len(times) != n:
        raise ShapeError(f"exposure_s has {len(times)} entries for {n} frames")
    ref0 = _default_reference(reference, hdr, times)
    reg = _registration_stage(frames, F, paths, times, ref0, homographies, generator, registration_options)
    if hdr:
        return _hdr_branch(
            reg, method, weights, psf, crf, robust, robust_options, callback, sr_options, calibration_options
        )
    detection, mode, pm = _photometric_stage(reg, photometric)
    if method == HANDHELD:
        return _enhance_handheld(
            reg.frames, reg.used, reg.fv, reg.Hv, F, reg.ref, pm, weights, robust, sr_options,
            base=reg.base(mode, detection, pm), timings=reg.timings, t0=reg.t0,
        )  # fmt: skip
    psf, cal, skipped, sr_options, cal_sigma = _psf_stage(
        reg, pm, psf, weights, method, sr_options, calibration_options
    )
    if photometric == "auto" and mode == "imf" and exposure_path != "intensity":
        # exposure-diverse burst: the irradiance-domain path where it predicts held-out frames better
        choice, irr = _exposure_diverse_path(
            reg.fv, reg.Hv, F, reg.ref, reg.tv, pm, psf, method, sr_options, exposure_path, robust,
            robust_options, callback, generator, reg.timings, cal is not None,
        )  # fmt: skip
        detection = {**detection, "exposure_path": choice}
        if irr is not None:
            return _irradiance_result(
                reg, irr, choice, detection, pm, method, psf, _calibration_report(cal, skipped)
            )
    return _intensity_branch(
        reg,
        _Solve(pm, mode, detection, weights, method, psf, robust, robust_options, callback, sr_options),
        cal_sigma=cal_sigma,
        calibration=_calibration_report(cal, skipped),
        path=path if default_path else None,
        path_options=path_options,
        skipped=skipped,
    )


def _check_job(
    scale, method, photometric, weights, hdr, psf, exposure_path, path, sr_options, robust_options
):
    """The option checks of :func:`enhance_burst` and its defaults filled in:
    ``(F, method, sr_options, robust_options, default_path)``."""
    from srtorch.operators import check_factor

    check_choice(photometric, PHOTOMETRIC_MODES, "photometric mode")
    check_choice(weights, WEIGHT_KINDS, "weights")
    check_choice(exposure_path, EXPOSURE_PATH_CHOICES, "exposure path")
    from srtorch.pipelines.choose import PATH_CHOICES

    check_choice(path, PATH_CHOICES, "path")
    from srtorch.solvers import SOLVERS

    default_path = method is None and not hdr
    if method is None and not hdr:
        method = DEFAULT_SOLVER
        sr_options = {**DEFAULT_SOLVER_OPTIONS, **sr_options}
        robust_options = {**DEFAULT_ROBUST_OPTIONS, **(robust_options or {})}
        if sr_options["lam"] is None:
            raise ValueError("lam=None: the default solver needs a number >= 0 or 'auto' (the default)")
    elif method is None:
        method = HDR_SOLVER
    if method == HANDHELD and hdr:
        raise ValueError("method='handheld' merges in the intensity domain; it does not take hdr=True")
    if method != HANDHELD:
        SOLVERS[method]
    if isinstance(psf, str):
        check_choice(psf, ("auto",), "psf")
    _check_lam(sr_options.get("lam"))
    if hdr and isinstance(sr_options.get("lam"), str):
        raise ValueError("lam='auto' is calibrated for the intensity domain; give a number with hdr=True")
    return check_factor(scale), method, sr_options, robust_options, default_path


def _check_frames(
    burst: Any, hdr: bool, method: str
) -> tuple[torch.Tensor, list[float | None] | None, list[str]]:
    """The burst's frames, EXIF exposure times and paths, checked (floating, finite, enough frames)."""
    frames, exif_t, paths = _as_frames(burst)
    if not frames.is_floating_point():
        raise TypeError(f"frames must be floating on [0, 1], got {frames.dtype}")
    check_finite(frames, "burst")
    n = frames.shape[0]
    if n < 2 and (hdr or method == HANDHELD):
        what = "hdr=True" if hdr else "method='handheld'"
        raise BurstError(f"{what} needs a burst of at least 2 frames, got {n}")
    return frames, exif_t, paths


def _psf_stage(reg, pm, psf, weights, method, sr_options, calibration_options):
    """``psf="auto"`` of the intensity domain: ``(psf, calibration, skip reason, sr_options, σ̂ or None)``;
    with ``lam="auto"`` and a calibrated weight, the default solver runs at that weight. An explicit
    ``psf`` passes through: ``(psf, None, None, sr_options, None)``."""
    if not isinstance(psf, str):
        return psf, None, None, sr_options, None
    lam_req = sr_options.get("lam")
    psf, cal, skipped, lam_cal = _calibration_stage(
        reg.fv,
        reg.Hv,
        reg.F,
        reg.ref,
        lambda: pm,
        weights,
        "auto" if lam_req is None else lam_req,
        sr_options,
        calibration_options,
        reg.timings,
    )
    cal_sigma = None
    calibrated_lam = cal is not None and isinstance(lam_req, str) and not isinstance(lam_cal, str)
    if calibrated_lam and method == DEFAULT_SOLVER:
        sr_options = {**sr_options, "lam": lam_cal}
        cal_sigma = estimate_noise_sigma(reg.fv[reg.ref])
    return psf, cal, skipped, sr_options, cal_sigma


@dataclass
class _Registered:
    """The burst after :func:`_registration_stage`: what every later step of :func:`enhance_burst` reads."""

    frames: torch.Tensor
    F: int
    paths: list[str]
    reference: int
    H: torch.Tensor
    status: list[str]
    used: list[int]
    dropped: list[dict[str, Any]]
    tv: list[float] | None
    bicubic: torch.Tensor
    timings: dict[str, float]
    t0: float

    @property
    def fv(self) -> torch.Tensor:
        return self.frames[self.used]

    @property
    def Hv(self) -> torch.Tensor:
        return self.H[self.used]

    @property
    def ref(self) -> int:
        """The reference's index among the used frames."""
        return self.used.index(self.reference)

    def reject(self, rdrop: Sequence[int]) -> list[int]:
        """Record the used frames the robust stage rejected; the input indices of those kept."""
        for i in rdrop:
            self.dropped.append(
                {
                    "index": self.used[i],
                    "path": self.paths[self.used[i]],
                    "reason": "rejected: disagrees with the model",
                }
            )
        return [self.used[i] for i in range(len(self.used)) if i not in rdrop]

    def base(self, mode: str, detection: dict[str, Any], pm: PhotometricModel | None) -> dict[str, Any]:
        """The :class:`EnhanceResult` fields every branch shares."""
        return dict(
            bicubic=self.bicubic.clamp(0, 1),
            reference=self.reference,
            H_ref_src=self.H,
            status=self.status,
            frames_dropped=self.dropped,
            photometric=mode,
            detection=detection,
            model=pm,
            exposure_times=None if self.tv is None else [float(t) for t in self.tv],
        )

    def finish(self) -> dict[str, float]:
        self.timings["total"] = time.perf_counter() - self.t0
        return self.timings


def _default_reference(reference: int | None, hdr: bool, times: Sequence[float | None] | None) -> int:
    """``reference=None``: frame 0; with ``hdr=True`` and every exposure time known, the middle exposure."""
    if reference is not None:
        return reference
    if hdr and times is not None and all(t is not None and t > 0 for t in times):
        order = sorted(range(len(times)), key=lambda i: times[i])
        return order[(len(times) - 1) // 2]
    return 0


def _registration_stage(frames, F, paths, times, reference, homographies, generator, options) -> _Registered:
    """Register (or take the given homographies), leave out the frames that failed."""
    from srtorch.operators import upsample_to_hr

    n = frames.shape[0]
    if not 0 <= reference < n:
        raise BurstError(f"reference {reference} is not a frame index (0..{n - 1})")
    known_t = times is not None and all(t is not None and t > 0 for t in times)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    H, valid, status = register_frames(
        frames, reference, homographies, generator=generator, **(options or {})
    )
    timings["registration"] = time.perf_counter() - t0
    if not bool(valid[reference]):
        raise ReferenceUnusable(f"the reference frame {reference} is not usable")
    used = [i for i in range(n) if bool(valid[i])]
    dropped = [{"index": i, "path": paths[i], "reason": status[i]} for i in range(n) if not bool(valid[i])]
    return _Registered(
        frames=frames,
        F=F,
        paths=paths,
        reference=reference,
        H=H,
        status=status,
        used=used,
        dropped=dropped,
        tv=[times[i] for i in used] if known_t else None,
        bicubic=upsample_to_hr(frames[reference : reference + 1], F)[0],
        timings=timings,
        t0=t0,
    )


def _calibration_report(cal: Any, skipped: str | None) -> dict[str, Any] | None:
    """:attr:`EnhanceResult.calibration` of ``psf="auto"`` (``None`` for an explicit PSF)."""
    if cal is not None:
        return cal.to_dict()
    return None if skipped is None else {"skipped": skipped}


def _photometric_stage(reg: _Registered, photometric: str) -> tuple[dict[str, Any], str, PhotometricModel]:
    """Detect exposure differences (``photometric="auto"``), fit the model: ``(detection, mode, model)``."""
    t1 = time.perf_counter()
    if len(reg.used) == 1:
        detection = {"photometric": False, "source": "single frame", "ratios": [1.0]}
        mode = "none"
    else:
        detection = detect_exposure_differences(reg.fv, reg.Hv, reg.ref, reg.tv)
        mode = photometric if photometric != "auto" else ("imf" if detection["photometric"] else "none")
    pm = estimate_photometric(reg.fv, reg.Hv, reg.ref, mode)
    reg.timings["photometric"] = time.perf_counter() - t1
    return detection, mode, pm


def _hdr_branch(
    reg, method, weights, psf, crf, robust, robust_options, callback, sr_options, calibration_options
):
    """``hdr=True``: joint SR + HDR in the irradiance domain (:mod:`srtorch.pipelines.burst_hdr`)."""
    from srtorch.pipelines.burst_hdr import irradiance_domain_sr

    if reg.tv is None:
        raise BurstError("hdr=True needs the exposure time of every frame (EXIF, or exposure_s=...)")
    fv, Hv, ref = reg.fv, reg.Hv, reg.ref
    cal = skipped = None
    if isinstance(psf, str):
        # the PSF is geometric: calibrate on the frames mapped into the reference's range
        psf, cal, skipped, _ = _calibration_stage(
            fv,
            Hv,
            reg.F,
            ref,
            lambda: estimate_photometric(fv, Hv, ref, "imf"),
            weights,
            "auto",
            sr_options,
            calibration_options,
            reg.timings,
        )
    t1 = time.perf_counter()
    out = irradiance_domain_sr(
        fv,
        Hv,
        reg.F,
        reg.tv,
        crf=crf,
        reference=ref,
        method=method,
        weights=weights,
        psf=psf,
        robust=robust and len(reg.used) > 1,
        robust_options=robust_options,
        callback=callback,
        **sr_options,
    )
    reg.timings["sr_hdr"] = time.perf_counter() - t1
    timings = reg.finish()
    res = out.sr
    kept = reg.reject(out.robust_dropped)
    return EnhanceResult(
        **{**reg.base("irradiance", {"source": "hdr"}, None), "exposure_times": [float(t) for t in reg.tv]},
        image=out.tonemapped,
        radiance=out.radiance,
        frames_used=kept,
        crf=out.crf,
        weights=out.weights,
        robust_weights=out.robust_weights,
        method=method,
        history=res.history,
        sr_info={**res.to_dict(), "options": _plain(sr_options)},
        timings=timings,
        lam=float(sr_options["lam"]) if isinstance(sr_options.get("lam"), numbers.Real) else None,
        psf_sigma=_psf_sigma_of(psf),
        calibration=_calibration_report(cal, skipped),
    )


def _irradiance_result(reg, irr, choice, detection, pm, method, psf, calibration) -> EnhanceResult:
    """The result of an exposure-diverse burst's irradiance-domain path (in the reference's range)."""
    timings = reg.finish()
    kept = reg.reject(irr.robust_dropped)
    return EnhanceResult(
        **{**reg.base("irradiance", detection, pm), "exposure_times": choice["exposure_times"]},
        image=irr.image,
        radiance=irr.radiance,
        frames_used=kept,
        crf=irr.crf,
        weights=irr.weights,
        robust_weights=irr.robust_weights,
        method=method,
        history=irr.sr.history,
        sr_info={**irr.sr.to_dict(), "options": _plain(choice["options"])},
        timings=timings,
        lam=choice["lam"],
        psf_sigma=_psf_sigma_of(psf) if "psf_sigma" not in choice else choice["psf_sigma"],
        calibration=calibration,
    )


@dataclass(frozen=True)
class _Solve:
    """How the intensity-domain branch of :func:`enhance_burst` solves (after the photometric stage)."""

    pm: PhotometricModel
    mode: str
    detection: dict[str, Any]
    weights: str
    method: str
    psf: Any
    robust: bool
    robust_options: dict[str, Any] | None
    callback: Any
    sr_options: dict[str, Any]


def _intensity_branch(
    reg: _Registered,
    job: _Solve,
    *,
    cal_sigma: float | None,
    calibration: dict[str, Any] | None,
    path: str | None = None,
    path_options: dict[str, Any] | None = None,
    skipped: str | None = None,
) -> EnhanceResult:
    """The intensity-domain SR (3.8) of the used frames mapped into the reference's range; with
    ``path`` (the default solver), the reconstruction path chosen by :mod:`srtorch.pipelines.choose`."""
    j, sr_options, stage = job, job.sr_options, None
    if path is not None:  # the path of the default solver (srtorch.pipelines.choose)
        stage = _path_stage(reg.fv, reg.Hv, reg.F, reg.ref, j.pm, j.weights, j.psf, j.method, sr_options,
                            j.robust, j.robust_options, path, path_options, reg.timings, skipped)  # fmt: skip
        if stage.sr_options:  # map_edge: the edge-preserving prior in the final solve
            sr_options = {**sr_options, **stage.sr_options}
        if stage.x0 is not None:
            sr_options = {**sr_options, "x0": stage.x0}
        elif not stage.path.startswith("map"):
            out = _enhance_handheld(
                reg.frames, reg.used, reg.fv, reg.Hv, reg.F, reg.ref, j.pm, j.weights, j.robust,
                {} if stage.flow is None else {"flow": _per_input(stage.flow, reg.used, reg.frames.shape[0])},
                base=reg.base(j.mode, j.detection, j.pm), timings=reg.timings, t0=reg.t0,
            )  # fmt: skip
            out.path_choice, out.calibration = stage.to_dict(), calibration
            out.psf_sigma = _psf_sigma_of(j.psf)
            return out
    t2 = time.perf_counter()
    if stage is not None and stage.path in ("map_local", "map_edge_local"):  # the solver through the flow
        ex = _map_local(stage, reg.fv, reg.Hv, reg.F, reg.ref, j.pm, j.weights, j.psf, j.method, sr_options)
    else:
        ex = intensity_domain_sr(
            reg.fv,
            reg.Hv,
            reg.F,
            reference=reg.ref,
            photometric=j.pm,
            weights=j.weights,
            method=j.method,
            psf=j.psf,
            robust=j.robust and len(reg.used) > 1,
            robust_options=j.robust_options,
            callback=j.callback,
            **sr_options,
        )
    res = ex.sr
    if stage is not None and stage.merged is not None:  # map_blend*: the merge where only the reference is
        from srtorch.pipelines.choose import finish_path

        support = certainty_weights(reg.fv, j.weights)  # certainty x robust: no IMF noise weights
        support = support if ex.robust_weights is None else support * ex.robust_weights
        res.x = finish_path(stage, res.x, support, reg.Hv.to(reg.fv.dtype), reg.F, j.psf, reg.ref)
    reg.timings["sr"] = time.perf_counter() - t2
    timings = reg.finish()
    kept = reg.reject(ex.dropped)
    lam = float(ex.lam) if isinstance(ex.lam, numbers.Real) else None
    sigma = ex.noise_sigma if cal_sigma is None else cal_sigma
    warnings = (
        [] if len(reg.used) > 1 else ["only one usable frame: the result is deblurred interpolation, not SR"]
    )
    return EnhanceResult(
        **reg.base(j.mode, j.detection, j.pm),
        image=res.x[0].clamp(0, 1),
        radiance=None,
        frames_used=kept,
        weights=ex.weights,
        robust_weights=ex.robust_weights,
        method=j.method,
        history=res.history,
        sr_info={**res.to_dict(), "options": _plain(sr_options), "lam": lam, "noise_sigma": sigma},
        timings=timings,
        lam=lam,
        noise_sigma=sigma,
        psf_sigma=_psf_sigma_of(j.psf),
        calibration=calibration,
        warnings=warnings,
        path_choice=None if stage is None else stage.to_dict(),
    )


def _map_local(stage, fv, Hv, F, ref, pm, weights, psf, method, sr_options) -> IntensitySR:
    """``path="map_local"``: :func:`srtorch.pipelines.choose.solve_path`, as :func:`intensity_domain_sr`
    returns it."""
    from srtorch.pipelines.choose import solve_path

    opts, lam, sigma = solver_lam(method, sr_options, fv[ref])
    W = data_weights(fv, weights, pm)
    res = solve_path(stage, pm.apply(fv), W, Hv.to(fv.dtype), F, psf, ref, opts)
    return IntensitySR(sr=res, model=pm, weights=W, lam=lam, noise_sigma=sigma)


def _per_input(t: torch.Tensor, used: list[int], n: int) -> torch.Tensor:
    """A per-used-frame tensor spread to one entry per input frame (zeros for the dropped ones)."""
    out = t.new_zeros((n, *t.shape[1:]))
    out[used] = t
    return out


def _path_stage(fv, Hv, F, ref, pm, weights, psf, method, sr_options, robust, robust_options, path,
                path_options, timings, skip_reason=None):  # fmt: skip
    """:func:`srtorch.pipelines.choose.path_stage` on the mapped frames with the pipeline's weights."""
    from srtorch.pipelines.choose import path_stage

    opts, _, _ = solver_lam(method, sr_options, fv[ref])
    # the certainty alone here (not the IMF noise weights): the support fraction of the map_blend
    # candidates counts frames that contribute as fully as the reference, and a dark frame's lower
    # weight is no missing support (with the noise weights the blend let the merge in where every
    # frame saw the scene: one benchmark burst switched to map_blend and lost 0.9 dB, session 8)
    from srtorch.pipelines.choose import DEFAULT_CHOICE_OPTIONS

    W = certainty_weights(fv, weights)
    conf = W.mean(1, keepdim=True) if pm.model != "none" else None
    mapped = pm.apply(fv)
    explained = None
    if path == "auto" and (path_options or {}).get("motion_crop", DEFAULT_CHOICE_OPTIONS["motion_crop"]):
        explained = motion_explained_map(mapped, Hv, ref, W)
    return path_stage(
        mapped, Hv.to(fv.dtype), F, ref, path=path, psf=psf, weights=W, confidence=conf,
        sr_options=opts, robust=robust and fv.shape[0] > 1, robust_options=robust_options,
        options=path_options, timings=timings, skip_reason=skip_reason, explained=explained,
    )  # fmt: skip


def motion_explained_map(
    mapped: torch.Tensor, H_ref_src: torch.Tensor, reference: int, certainty: torch.Tensor | None = None
) -> torch.Tensor:
    """:func:`explained_map` of the robust stage's first outlier map
    (:func:`srtorch.pipelines.robust.reference_difference_weights`) of mapped frames ``(N, C, h, w)``."""
    from srtorch.pipelines.robust import reference_difference_weights

    H = H_ref_src.to(mapped.dtype)
    c = None if certainty is None else certainty[None]
    rw = reference_difference_weights(mapped[None], H[None], reference=reference, certainty=c)[0]
    return explained_map(rw, H, reference)


#: ``exposure_path`` of :func:`enhance_burst`
EXPOSURE_PATH_CHOICES = ("auto", "intensity", "irradiance", "loo")


def _exposure_diverse_path(
    fv, Hv, F, ref, times, pm, psf, method, sr_options, exposure_path, robust, robust_options,
    callback, generator, timings, psf_auto=False,
) -> tuple[dict[str, Any], Any]:  # fmt: skip
    """The exposure-diverse branch of :func:`enhance_burst`: ``(choice report, IrradianceSR or None)``.

    Estimates the response and relative exposures
    (:func:`~srtorch.pipelines.burst_hdr.estimate_response_exposures`),
    chooses the path by leave-one-frame-out prediction (``exposure_path="auto"``), and runs the
    irradiance-domain SR rendered in the reference's range where it was chosen. ``None``: the caller
    runs the intensity path (chosen, or the response could not be estimated: the reason is reported).
    """
    from srtorch.pipelines.burst_hdr import (
        IRRADIANCE_LAM,
        IRRADIANCE_LAM_RULE,
        IRRADIANCE_PSF_FACTOR,
        IRRADIANCE_PSF_SOURCE,
        calibrate_irradiance_psf,
        choose_exposure_path,
        estimate_response_exposures,
        irradiance_psf_loo,
        reference_range_sr,
    )

    tc = time.perf_counter()
    choice: dict[str, Any] = {"requested": exposure_path}
    try:
        crf, t = estimate_response_exposures(fv, Hv, ref, times, generator=generator)
    except (BurstError, ValueError, RuntimeError) as e:  # singular fits are RuntimeErrors in torch.linalg
        choice.update(path="intensity", reason=f"camera response not estimated: {e}")
        timings["exposure_path"] = time.perf_counter() - tc
        return choice, None
    lam = sr_options.get("lam")
    if isinstance(lam, str) and IRRADIANCE_LAM_RULE == "auto":  # the intensity path's noise law
        irr_opts = {**sr_options, "lam": max(resolve_lam(lam, fv[ref])[0], IRRADIANCE_LAM)}
    elif isinstance(lam, str):
        irr_opts = {**sr_options, "lam": IRRADIANCE_LAM}
    else:
        irr_opts = dict(sr_options)
    choice.update(
        exposure_times=t, exposure_source="given" if times is not None else "estimated",
        options=_plain(irr_opts),
        lam=float(irr_opts["lam"]) if isinstance(irr_opts.get("lam"), numbers.Real) else None,
    )  # fmt: skip
    psf_r = psf
    if psf_auto and IRRADIANCE_PSF_SOURCE == "radiance":  # σ calibrated again, in radiance (not the default)
        lam_c = irr_opts["lam"] if isinstance(irr_opts.get("lam"), numbers.Real) else IRRADIANCE_LAM
        cal_r = calibrate_irradiance_psf(fv, Hv, F, t, crf, reference=ref, lam=lam_c)
        psf_r = cal_r.psf
        choice["calibration"] = cal_r.to_dict()
    elif psf_auto and IRRADIANCE_PSF_SOURCE == "loo" and fv.shape[0] >= 3:  # σ for the irradiance model
        lam_c = irr_opts["lam"] if isinstance(irr_opts.get("lam"), numbers.Real) else IRRADIANCE_LAM
        try:
            cal_r = irradiance_psf_loo(fv, Hv, F, t, crf, reference=ref, lam=lam_c)
        except BurstError as e:
            choice["calibration"] = {"skipped": str(e)}
        else:
            psf_r = cal_r.psf_sigma
            choice["calibration"] = cal_r.to_dict()
    if psf_auto and isinstance(psf_r, numbers.Real) and IRRADIANCE_PSF_FACTOR != 1.0:
        psf_r = float(psf_r) * IRRADIANCE_PSF_FACTOR
    choice["psf_sigma"] = psf_r if isinstance(psf_r, (int, float)) or psf_r is None else None
    if exposure_path == "irradiance":
        choice.update(path="irradiance", reason="requested")
    elif fv.shape[0] < 3:
        choice.update(path="intensity", reason="fewer than 3 frames: too few for a response and the SR")
    elif exposure_path == "auto":
        choice.update(path="irradiance", reason="exposures differ and the response was estimated")
    else:  # "loo"
        int_opts, _, _ = solver_lam(method, sr_options, fv[ref])
        try:
            loo = choose_exposure_path(
                fv, Hv, F, pm, t, crf, reference=ref, psf=psf, irradiance_psf=psf_r, method=method,
                intensity_options=int_opts, irradiance_options=irr_opts,
            )  # fmt: skip
        except BurstError as e:
            choice.update(path="intensity", reason=f"paths not compared: {e}")
        else:
            rest = {k: v for k, v in loo.to_dict().items() if k != "path"}
            choice.update(path=loo.path, reason="leave-one-frame-out prediction", loo=rest)
    timings["exposure_path"] = time.perf_counter() - tc
    if choice["path"] != "irradiance":
        return choice, None
    t1 = time.perf_counter()
    out = reference_range_sr(
        fv, Hv, F, t, crf, reference=ref, method=method, psf=psf_r, robust=robust,
        robust_options=robust_options, callback=callback, **irr_opts,
    )  # fmt: skip
    timings["sr_irradiance"] = time.perf_counter() - t1
    return choice, out
