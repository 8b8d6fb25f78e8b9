"""The stages of the burst pipelines, each usable on its own (Gevrekci 2009, Table 3).

Geometric registration (:func:`register_frames`), exposure detection
(:func:`detect_exposure_differences`), the photometric model of every frame
(:func:`estimate_photometric`, :class:`PhotometricModel`), the certainty weights
(:func:`certainty_weights`; times the mapped frames' relative inverse noise variance,
:func:`data_weights`), the noise estimate and the ``lam="auto"`` law
(:func:`estimate_noise_sigma`, :func:`auto_lam`, :func:`resolve_lam`, :func:`solver_lam`), and the
intensity-domain SR stage (:func:`intensity_domain_sr`), with the defaults the front doors pass them
(:data:`DEFAULT_SOLVER_OPTIONS`, :data:`DEFAULT_ROBUST_OPTIONS`, :data:`AUTO_LAM`,
:data:`DEFAULT_CALIBRATION_OPTIONS`).

Both front doors build on them: :func:`srtorch.pipelines.burst_sr.enhance_burst` (which re-exports
every public name here, so ``from srtorch.pipelines.burst_sr import register_frames`` keeps working)
and the irradiance-domain pipeline :mod:`srtorch.pipelines.burst_hdr`; this module imports neither.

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
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any, NamedTuple

import torch

from srtorch.core.checks import BurstError, ShapeError, check_choice, check_shape
from srtorch.pipelines.settings import DISSERTATION_SOLVER

__all__ = [
    "AUTO_LAM",
    "CALIBRATION_KEYS",
    "DEFAULT_CALIBRATION_OPTIONS",
    "DEFAULT_ROBUST_OPTIONS",
    "DEFAULT_SOLVER_OPTIONS",
    "MAPPED_NOISE_WEIGHTS",
    "MIN_CALIBRATION_FRAMES",
    "PHOTOMETRIC_MODES",
    "WEIGHT_KINDS",
    "FrameRegistration",
    "IntensitySR",
    "PhotometricModel",
    "ReferenceUnusable",
    "auto_lam",
    "calibration_skip_reason",
    "certainty_weights",
    "data_weights",
    "detect_exposure_differences",
    "estimate_noise_sigma",
    "estimate_photometric",
    "intensity_domain_sr",
    "overlap_with_reference",
    "register_frames",
    "resolve_lam",
    "solver_lam",
]


class ReferenceUnusable(BurstError):
    """The reference frame is not usable (it did not register): the job made no result (CLI exit code 1)."""


PHOTOMETRIC_MODES = ("auto", "none", "affine", "imf")
WEIGHT_KINDS = ("hat", "unit", "debevec")

#: the solver :func:`enhance_burst` uses when ``method`` is not given (intensity domain):
#: CG on the GMRF-regularised normal equations, preconditioned by the truncated Fourier
#: approximation of the normal matrix (:mod:`srtorch.solvers.precondition`). It converges in
#: 2-3 iterations, so a robust run needs 7 operator pairs where 10-iteration ``sd`` needs
#: 15; quality: +0.1 dB on the ``srtorch bench`` burst, lower RMSE on the moving-object
#: benchmark, +0.3 to +0.6 dB on held-out Oxford graf crops at noise 0.005-0.02
#: (``benchmarks/results/pipeline.md``, session 3). The prior weight is ``lam="auto"``
#: (:data:`AUTO_LAM`, :func:`resolve_lam`: proportional to the estimated noise variance;
#: the fixed ``0.01`` before 2026-12-13, session 4, over-smoothed low-noise bursts).
#: ``DEFAULT_SOLVER`` itself is defined in :mod:`srtorch.pipelines.settings` (with ``HDR_SOLVER``,
#: ``FALLBACK_PSF_SIGMA`` and ``HANDHELD``), the one place every front door reads it from.
DEFAULT_SOLVER_OPTIONS: dict[str, Any] = {
    "prior": "gmrf",
    "lam": "auto",
    "precondition": "fourier",
    "tau": 0.01,
    "max_iter": 3,
    "track": False,
}
#: robust-stage options with the default solver: one iteration per re-weighting solve, and
#: the last solve continues from the last estimate (the regularised minimiser does not
#: depend on the start, unlike early-stopped ``sd``)
DEFAULT_ROBUST_OPTIONS: dict[str, Any] = {"round_iter": 1, "warm_final": True}
#: the law of ``lam="auto"``: ``lam = clip(lam0 (σ̂/sigma0)², lo, hi)`` with ``σ̂`` the noise of
#: the reference frame (:func:`estimate_noise_sigma`). The data term ``½ Σ_i ‖y_i − H_i x‖²`` is
#: not divided by ``σ²`` and the prior is scaled by ``κ`` (frames / ``F²``, see
#: :mod:`srtorch.solvers._loop`), so the MAP weight of a fixed Gaussian-MRF prior is ``∝ σ²``.
#: ``lam0 = 0.01`` (the session-3 default) at ``sigma0 = 0.016``; ``lo``/``hi`` bound it where
#: ``σ̂`` is mostly quantisation (noiseless 8-bit: 0.002-0.003) or texture (sharp real frames);
#: ``hi`` = the session-3 fixed weight, so no burst is smoothed more than before.
#: Chosen on held-out images only (Oxford graf and HDR+ crops, noise 0.0025-0.02, 8-bit and
#: float; ``benchmarks/results/pipeline.md``, session 4).
AUTO_LAM: dict[str, float] = {"lam0": 0.01, "sigma0": 0.016, "lo": 0.001, "hi": 0.01}
#: ``psf="auto"`` (the default of :func:`enhance_burst`): the PSF σ is chosen per burst by
#: leave-one-frame-out prediction (:func:`srtorch.pipelines.calibrate.calibrate_burst`) with the
#: default solver; these are its options: ``lam_scale``: the calibration's solves use this fraction of
#: the noise law's prior weight (the prior trades off against the PSF width: at the full weight σ comes
#: out 0.10 LR px low on average; chosen on cbsd68 bursts of the independent generator among 0.1 / 0.25 /
#: 0.5: mean |σ error| 0.058 / 0.063 / 0.104 LR px, ``benchmarks/results/calibration.md``);
#: ``lam_factors=None``: the final weight stays the noise law's (choosing it by the same criterion
#: gained 0.08 dB there for ~70 % more calibration time); ``sigma_factor=0.9``: the chosen σ is
#: scaled by 0.9, because a σ too wide costs more than one too narrow (0.3-0.8 dB against 0-0.2 per
#: 0.1 LR px; chosen on cbsd68 photos 0-7, confirmed on photos 8-13 +2.63 -> +2.92 dB and on Kodak
#: +2.37 -> +2.50, session 6, ``benchmarks/results/independent.md``);
#: ``motion_crops=True`` (session 9, helper object): the crops' texture energy is weighted by how well the
#: homographies explain the burst there (:func:`srtorch.pipelines.burst_sr.motion_explained_map`: every
#: frame agrees with the reference warped into it), so that a textured, independently moving object does
#: not draw the crops and widen σ (a blurrier prediction lowers the error of what no σ predicts): on the
#: CBSD68 moving-object bursts σ 1.08 -> 0.59 and 0.76 -> 0.48 (their static twins 0.49, 0.45; true 0.5),
#: and the crops and σ unchanged on every real burst of ``real_bursts --quick`` and on the static twins
#: (``benchmarks/results/handheld.md``, session 9)
DEFAULT_CALIBRATION_OPTIONS: dict[str, Any] = {"lam_factors": None, "lam_scale": 0.1, "sigma_factor": 0.9,
                                               "motion_crops": True}  # fmt: skip
#: the options ``calibration_options`` may set
CALIBRATION_KEYS = ("sigmas", "lam_factors", "lam_grid", "lam_keep", "lam_scale", "lam_cap", "lam_noise_ref",
                    "sigma_factor", "refine", "crop", "n_crops", "n_heldout", "motion_crops")  # fmt: skip
#: ``FALLBACK_PSF_SIGMA`` (:mod:`srtorch.pipelines.settings`): the PSF σ (LR pixels) ``psf="auto"``
#: falls back to where the burst is too small to calibrate on (:func:`calibration_skip_reason`)
#: ``psf="auto"`` calibrates bursts of at least this many usable frames (one held out, two or more
#: left to reconstruct from)
MIN_CALIBRATION_FRAMES = 3
#: exposure-diverse bursts: the data weights of a frame mapped into the reference's tonal range are its
#: certainty times ``min(1 / max(g'(z), floor)², max_weight)``
#: (:func:`srtorch.photometric.weighting.mapping_noise_weights`, these are its options;
#: :meth:`PhotometricModel.noise_weights`): a dark frame mapped up by an IMF slope ``g'`` carries ``g'²``
#: times the reference's noise variance, the variance the prior weight (``lam="auto"``) and the PSF
#: calibration's held-out error are in units of. ``max_weight=1``: a frame is down-weighted where it is
#: noisier than the reference, never trusted above it (a brighter frame's lower noise does not cover its
#: clipping or the blur-before-response mismatch: up to 4x, ``floor`` 0.5 alone, σ came out 0 on one
#: burst, −0.7 dB). ``None``: certainty only (before session 8). Equal-exposure bursts
#: (``model="none"``) are untouched. Exposure-diverse independent-generator bursts, intensity path, gain
#: over bicubic, off -> on: cbsd68 photos 0-5 +1.23 -> +1.49, photos 6-11 +1.74 -> +1.87, Kodak 1-6
#: +1.65 -> +1.87, the ``real_bursts --synthetic`` set +1.41 -> +1.66 dB (``benchmarks/results/
#: independent.md``, session 8). The path choice and its ``map_blend`` support keep the certainty alone.
MAPPED_NOISE_WEIGHTS: dict[str, Any] | None = {"floor": 0.5, "smooth": 9, "max_weight": 1.0}


def calibration_skip_reason(frames: torch.Tensor, options: dict[str, Any] | None = None) -> str | None:
    """Why ``psf="auto"`` does not calibrate these (usable) frames, or ``None`` when it does.

    Fewer than :data:`MIN_CALIBRATION_FRAMES` frames, or frames smaller than one calibration crop
    (``crop`` of ``options``, default :data:`srtorch.pipelines.calibrate.DEFAULT_CROP`): too few
    held-out pixels for a reliable choice; the pipeline then uses :data:`FALLBACK_PSF_SIGMA`.

    Example:
        >>> calibration_skip_reason(torch.zeros(2, 1, 64, 64))
        'fewer than 3 usable frames'
        >>> calibration_skip_reason(torch.zeros(4, 1, 64, 64)) is None
        True
    """
    from srtorch.pipelines.calibrate import DEFAULT_CROP

    crop = (options or {}).get("crop", DEFAULT_CROP)
    if frames.shape[0] < MIN_CALIBRATION_FRAMES:
        return f"fewer than {MIN_CALIBRATION_FRAMES} usable frames"
    if min(frames.shape[-2:]) < crop:
        return f"frames smaller than the {crop}-pixel calibration crop"
    return None


@dataclass
class PhotometricModel:
    """Per-frame mapping into the reference's tonal range.

    Attributes:
        model: ``"none"``, ``"affine"`` or ``"imf"``.
        luts: ``(N, C, L)`` IMF tables (``"imf"``), else ``None``.
        alpha, beta: ``(N, C)`` gains and offsets (``"affine"``), else ``None``.
        reference: the reference frame (identity mapping).
    """

    model: str
    luts: torch.Tensor | None = None
    alpha: torch.Tensor | None = None
    beta: torch.Tensor | None = None
    reference: int = 0

    def apply(self, frames: torch.Tensor) -> torch.Tensor:
        """Map ``(N, C, h, w)`` frames into the reference's tonal range."""
        if self.model == "none":
            return frames
        if self.model == "affine":
            from srtorch.photometric.affine import affine_photometric_apply

            return affine_photometric_apply(frames, self.alpha.to(frames.dtype), self.beta.to(frames.dtype))
        from srtorch.photometric.imf import apply_imf

        return apply_imf(frames, self.luts.to(frames.dtype))

    def noise_weights(
        self, frames: torch.Tensor, options: dict[str, Any] | None = None
    ) -> torch.Tensor | None:
        """Relative inverse noise variance ``1 / g_i'(z)²`` of the mapped frames ``(N, C, h, w)``, or None.

        ``None`` for ``model="none"`` (every frame in the reference's range already) and where
        ``options`` (default :data:`MAPPED_NOISE_WEIGHTS`) is ``None``; the IMF's local slope
        (:func:`srtorch.photometric.weighting.mapping_noise_weights` with ``options``) or the affine
        gain ``1 / max(alpha, floor)²`` (capped alike) otherwise. The reference's weight is 1.

        Example:
            >>> a = torch.tensor([[1.0], [2.0], [0.1]])                  # gains of frames 0 (reference), 1, 2
            >>> pm = PhotometricModel("affine", alpha=a, beta=torch.zeros(3, 1))
            >>> pm.noise_weights(torch.full((3, 1, 1, 1), 0.3)).flatten().tolist()   # capped at 1
            [1.0, 0.25, 1.0]
        """
        opts = MAPPED_NOISE_WEIGHTS if options is None else options
        if self.model == "none" or opts is None:
            return None
        from srtorch.photometric.weighting import mapping_noise_weights

        if self.model == "affine":
            a = self.alpha.to(frames.dtype).abs().clamp_min(opts.get("floor", 0.5))
            w = a.square().reciprocal()[..., None, None].expand_as(frames)
            w = w.clamp(max=opts.get("max_weight", math.inf)).clone()
        else:
            w = mapping_noise_weights(frames, self.luts, **opts)
        w[self.reference] = 1.0
        return w

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (IMFs sampled at 17 levels)."""
        d: dict[str, Any] = {"model": self.model, "reference": self.reference}
        if self.luts is not None:
            L = self.luts.shape[-1]
            idx = torch.linspace(0, L - 1, 17).round().long()
            d["imf_levels"] = (idx.double() / (L - 1)).tolist()
            d["imf"] = self.luts[..., idx].double().cpu().tolist()
        if self.alpha is not None:
            d["alpha"] = self.alpha.double().cpu().tolist()
            d["beta"] = self.beta.double().cpu().tolist()
        return d


# ----------------------------------------------------------------------------- stages


class FrameRegistration(NamedTuple):
    """What :func:`register_frames` returns (a named tuple: ``H, valid, status = register_frames(...)``)."""

    H_ref_src: torch.Tensor
    valid: torch.Tensor
    status: list[str]


def register_frames(
    frames: torch.Tensor,
    reference: int = 0,
    homographies: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    **options: Any,
) -> FrameRegistration:
    """Geometric registration stage: ``(H_ref_src (N, 3, 3) float64, valid (N,), status)``.

    With ``homographies`` given they are checked and used (status ``"given"``);
    otherwise :func:`srtorch.registration.register_burst` (exposure-aware: it chains
    through the tonal order) registers every frame to ``reference``. Non-finite
    homographies count as failed.

    Example:
        >>> H, valid, status = register_frames(torch.rand(2, 1, 8, 8), 0, torch.eye(3).repeat(2, 1, 1))
        >>> valid.tolist(), status
        ([True, True], ['reference', 'given'])
    """
    n = frames.shape[0]
    if homographies is not None:
        H = torch.as_tensor(homographies).to(torch.float64)
        if H.dim() == 2:
            H = H[None]
        if tuple(H.shape) != (n, 3, 3):
            raise ShapeError(f"homographies must have shape ({n}, 3, 3), got {tuple(H.shape)}")
        valid = torch.isfinite(H).flatten(1).all(1)
        status = [
            "reference" if i == reference else ("given" if valid[i] else "failed: non-finite")
            for i in range(n)
        ]
        return FrameRegistration(H.to(frames.device), valid.to(frames.device), status)
    from srtorch.registration import register_burst

    reg = register_burst(frames, reference=reference, generator=generator, **options)
    H = reg.H_ref_src.to(torch.float64)
    valid = reg.valid.bool() & torch.isfinite(H).flatten(1).all(1)
    status = [str(s) for s in reg.status]
    return FrameRegistration(H, valid, status)


def overlap_with_reference(
    frames: torch.Tensor, H_ref_src: torch.Tensor, reference: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """The reference warped into every frame, and the overlap mask.

    Returns:
        ``(ref_in_frame (N, C, h, w), overlap (N, 1, h, w) bool)``: pixel ``p`` of frame
        ``i`` sees the reference at ``H_ref_src[i] p`` (bilinear).

    Example:
        >>> f = torch.rand(2, 1, 6, 6)
        >>> H = torch.eye(3).repeat(2, 1, 1); H[1, 0, 2] = 1.0
        >>> r, m = overlap_with_reference(f, H)
        >>> torch.allclose(r[1, :, :, :5], f[0, :, :, 1:], atol=1e-6), m[1, 0, 0].tolist()
        (True, [True, True, True, True, True, False])
    """
    from srtorch.operators.functional import warp_homography

    Hs = H_ref_src.to(dtype=frames.dtype, device=frames.device)
    ref = frames[reference : reference + 1]
    rw = warp_homography(ref, Hs)[0]
    ones = warp_homography(torch.ones_like(ref[:, :1]), Hs)[0]
    return rw, ones > 0.999


def detect_exposure_differences(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor | None = None,
    reference: int = 0,
    exposure_s: Sequence[float | None] | None = None,
    *,
    ratio_threshold: float = 1.08,
) -> dict[str, Any]:
    """Do the frames differ in exposure? (the ``photometric="auto"`` test).

    EXIF exposure times, when known for every frame, decide: photometric when
    ``max/min > ratio_threshold``. Otherwise intensity statistics on the registered
    overlap: per frame the ratio of the reference's mean to the frame's mean over
    the pixels well exposed in both (0.02..0.98), and photometric when some ratio
    (or its inverse) exceeds ``ratio_threshold``.

    Returns:
        ``{"photometric": bool, "source": "exif" | "intensity", "ratios": [...]}``
        (ratios: reference / frame).

    Example:
        >>> f = torch.rand(3, 1, 16, 16, generator=torch.Generator().manual_seed(0)) * 0.4 + 0.2
        >>> detect_exposure_differences(f)["photometric"]
        False
        >>> detect_exposure_differences(torch.stack([f[0], f[0] * 2]))["photometric"]
        True
    """
    n = frames.shape[0]
    if exposure_s is not None and len(exposure_s) == n and all(t is not None and t > 0 for t in exposure_s):
        ratios = [float(exposure_s[reference]) / float(t) for t in exposure_s]
        r = max(exposure_s) / min(exposure_s)
        return {"photometric": bool(r > ratio_threshold), "source": "exif", "ratios": ratios}
    if H_ref_src is None:
        H_ref_src = torch.eye(3, dtype=torch.float64).repeat(n, 1, 1)
    ok = torch.isfinite(H_ref_src).flatten(1).all(1)
    Hs = torch.where(
        ok.view(-1, 1, 1), H_ref_src, torch.eye(3, dtype=H_ref_src.dtype, device=H_ref_src.device)
    )
    rw, m = overlap_with_reference(frames, Hs, reference)
    good = m & (rw > 0.02) & (rw < 0.98) & (frames > 0.02) & (frames < 0.98)
    g = good.to(frames.dtype)
    cnt = g.flatten(1).sum(1).clamp_min(1)
    mr = (rw * g).flatten(1).sum(1) / cnt
    mf = (frames * g).flatten(1).sum(1) / cnt
    ratios = (mr / mf.clamp_min(1e-6)).where(ok & (cnt > 16), torch.ones_like(mr))
    rmax = float(torch.maximum(ratios, 1 / ratios.clamp_min(1e-6)).max())
    return {
        "photometric": bool(rmax > ratio_threshold),
        "source": "intensity",
        "ratios": [float(v) for v in ratios],
    }


def estimate_photometric(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    reference: int = 0,
    model: str = "imf",
    *,
    valid: torch.Tensor | None = None,
    levels: int = 256,
    min_count: float = 3.0,
    imf_method: str = "histogram",
) -> PhotometricModel:
    """Estimate each frame's mapping into the reference's tonal range, on the registered overlap.

    ``"imf"``: the comparagram of frame ``i`` against the reference warped into it,
    made monotone (:func:`srtorch.photometric.imf.imf_from_comparagram`);
    ``"affine"``: least-squares gain and offset on the pixels well exposed in both
    (:func:`srtorch.photometric.affine.affine_photometric_fit`); ``"none"``: identity.

    Args:
        frames: ``(N, C, h, w)`` on [0, 1].
        H_ref_src: ``(N, 3, 3)`` LR homographies (finite for the frames used).
        reference: reference index (its mapping is the identity).
        model: ``"imf"``, ``"affine"`` or ``"none"``.
        valid: optional ``(N, 1|C, h, w)`` boolean mask of usable pixels (e.g. robust).
        levels: IMF table size.
        min_count: pixels a comparagram level needs to count.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> z = torch.rand(1, 1, 32, 32, generator=g)
        >>> pm = estimate_photometric(torch.cat([z, z.sqrt()]), torch.eye(3).repeat(2, 1, 1))
        >>> round(float(pm.apply(torch.full((2, 1, 1, 1), 0.5))[1]), 2)   # (0.5)^2
        0.25
    """
    check_choice(model, ("none", "affine", "imf"), "photometric model")
    C = check_shape(frames, "N C h w", name="frames")["C"]
    if model == "none":
        return PhotometricModel("none", reference=reference)
    rw, m = overlap_with_reference(frames, H_ref_src, reference)
    if valid is not None:
        m = m & valid.bool()
    if model == "affine":
        from srtorch.photometric.affine import affine_photometric_fit, valid_pixels

        mm = m & valid_pixels(frames) & valid_pixels(rw)
        few = mm.flatten(1).sum(1) < 2 * C
        mm = torch.where(few.view(-1, 1, 1, 1), valid_pixels(frames) & m, mm)
        alpha, beta = affine_photometric_fit(frames, rw, mask=mm)
        alpha[reference], beta[reference] = 1.0, 0.0
        return PhotometricModel("affine", alpha=alpha, beta=beta, reference=reference)
    check_choice(imf_method, ("histogram", "comparagram"), "IMF method")
    if imf_method == "histogram":
        from srtorch.photometric.imf import imf_from_histograms

        luts = imf_from_histograms(frames, rw, mask=m, levels=levels)
    else:
        from srtorch.photometric.imf import imf_from_comparagram

        luts = imf_from_comparagram(frames, rw, mask=m, levels=levels, min_count=min_count)
    luts[reference] = torch.linspace(0, 1, levels, dtype=luts.dtype, device=luts.device)
    return PhotometricModel("imf", luts=luts, reference=reference)


def certainty_weights(frames: torch.Tensor, kind: str = "hat") -> torch.Tensor:
    """Certainty ``W_i = diag w(z_i)`` of the *observed* intensities, same shape as ``frames``.

    ``"hat"``: the dissertation's piecewise-linear certainty (Fig. 22);
    ``"debevec"``: the triangle; ``"unit"``: all ones.

    Example:
        >>> certainty_weights(torch.tensor([0.0, 0.5, 1.0]).view(1, 1, 1, 3)).flatten().tolist()
        [0.0, 1.0, 0.0]
    """
    check_choice(kind, WEIGHT_KINDS, "weights")
    if kind == "unit":
        return torch.ones_like(frames)
    from srtorch.photometric.weighting import certainty

    return certainty(frames, "hat" if kind == "hat" else "debevec")


def data_weights(
    frames: torch.Tensor, kind: str = "hat", model: PhotometricModel | None = None
) -> torch.Tensor:
    """The data term's weights of the intensity-domain SR: :func:`certainty_weights` of the observed
    intensities times the mapped frames' relative inverse noise variance
    (:meth:`PhotometricModel.noise_weights`, :data:`MAPPED_NOISE_WEIGHTS`). ``kind="unit"`` and
    ``model`` ``None`` or ``"none"`` (equal exposures): the certainty alone.

    Example:
        >>> lut = torch.stack([torch.linspace(0, 1, 256), (2 * torch.linspace(0, 1, 256)).clamp(max=1)])
        >>> pm = PhotometricModel("imf", luts=lut[:, None], reference=0)
        >>> [round(v, 3) for v in data_weights(torch.full((2, 1, 1, 1), 0.25), "hat", pm).flatten().tolist()]
        [1.0, 0.25]
    """
    W = certainty_weights(frames, kind)
    nw = None if model is None or kind == "unit" else model.noise_weights(frames)
    return W if nw is None else W * nw


def estimate_noise_sigma(frame: torch.Tensor) -> float:
    """Noise standard deviation of one frame ``(C, h, w)``: Immerkær's estimate, RMS over channels.

    :func:`srtorch.solvers.pocs.noise_sigma_Immerkaer1996` per channel (one 3x3 convolution,
    ~0.12 s CPU for 3 x 1 MP on one thread). Texture the 3x3 Laplacian difference does not
    cancel counts as noise: accurate on blurred frames (the synthetic bursts), an
    over-estimate on sharp, detailed ones.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> y = 0.5 + 0.01 * torch.randn(3, 96, 96, generator=g)
        >>> round(estimate_noise_sigma(y), 3)
        0.01
    """
    from srtorch.solvers.pocs import noise_sigma_Immerkaer1996

    check_shape(frame, "C h w", name="frame")
    s = noise_sigma_Immerkaer1996(frame)
    return float(s.double().pow(2).mean().sqrt())


def auto_lam(sigma: float, *, lam0: float | None = None, sigma0: float | None = None,
             lo: float | None = None, hi: float | None = None) -> float:  # fmt: skip
    """The ``lam="auto"`` law: ``clip(lam0 (sigma/sigma0)², lo, hi)`` (defaults: :data:`AUTO_LAM`).

    Example:
        >>> auto_lam(0.016), auto_lam(0.008), auto_lam(0.0), auto_lam(1.0)
        (0.01, 0.0025, 0.001, 0.01)
    """
    a = AUTO_LAM
    lam0 = a["lam0"] if lam0 is None else lam0
    sigma0 = a["sigma0"] if sigma0 is None else sigma0
    lo = a["lo"] if lo is None else lo
    hi = a["hi"] if hi is None else hi
    if not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"noise sigma must be finite and >= 0, got {sigma}")
    return float(min(max(lam0 * (sigma / sigma0) ** 2, lo), hi))


def _check_lam(lam: Any) -> None:
    """Raise for a ``lam`` that is neither ``"auto"`` nor a finite number >= 0 (tensors pass)."""
    if isinstance(lam, str):
        check_choice(lam, ("auto",), "lam")
    elif isinstance(lam, bool) or (lam is not None and not isinstance(lam, (numbers.Real, torch.Tensor))):
        raise TypeError(f"lam must be a number >= 0 or 'auto', got {lam!r}")
    elif isinstance(lam, numbers.Real) and not (math.isfinite(lam) and lam >= 0):
        raise ValueError(f"lam must be a finite number >= 0 or 'auto', got {lam}")


def _default_lam(method: str) -> float | None:
    """The numeric default of solver ``method``'s ``lam`` option, or ``None`` (none, or not a number)."""
    import inspect

    from srtorch.solvers import SOLVERS

    p = inspect.signature(SOLVERS[method]).parameters.get("lam")
    d = None if p is None else p.default
    return float(d) if isinstance(d, numbers.Real) and not isinstance(d, bool) else None


def solver_lam(
    method: str, sr_options: dict[str, Any], reference_frame: torch.Tensor
) -> tuple[dict[str, Any], Any, float | None]:
    """``(options, lam used, σ̂)`` of one solve with ``method``.

    A ``lam`` option is resolved by :func:`resolve_lam` (``"auto"`` -> a number) and put back in
    the options; without one the options are unchanged and the ``lam`` used is the solver's own
    numeric default (``None`` where it has none: ``sd``, or ``map_gmrf``, which picks its own).

    Example:
        >>> ref = torch.full((1, 8, 8), 0.5)
        >>> solver_lam("map_tgv", {"max_iter": 3}, ref)
        ({'max_iter': 3}, 0.0003, None)
        >>> solver_lam("cg", {"lam": 0.02}, ref)
        ({'lam': 0.02}, 0.02, None)
    """
    if "lam" not in sr_options:
        return sr_options, _default_lam(method), None
    lam, sigma = resolve_lam(sr_options["lam"], reference_frame)
    return {**sr_options, "lam": lam}, lam, sigma


def resolve_lam(lam: Any, reference_frame: torch.Tensor) -> tuple[Any, float | None]:
    """``(lam used, σ̂)``: ``"auto"`` -> :func:`auto_lam` of :func:`estimate_noise_sigma`.

    A number (or tensor) is returned unchanged with ``σ̂ = None`` (no estimate is made).

    Raises:
        ValueError: an unknown string, a negative or non-finite number.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> ref = 0.5 + 0.028 * torch.randn(1, 64, 64, generator=g)
        >>> lam, s = resolve_lam("auto", ref)
        >>> round(lam, 3), round(s, 2), resolve_lam(0.05, ref)
        (0.01, 0.03, (0.05, None))
    """
    _check_lam(lam)
    if isinstance(lam, str):
        sigma = estimate_noise_sigma(reference_frame)
        return auto_lam(sigma), sigma
    return lam, None


class _Fields:
    """Read access by key (``out["weights"]``) to a frozen result dataclass's fields.

    The stage functions returned plain dicts (and :func:`intensity_domain_sr` a ``(SRResult, dict)``
    tuple) before 2026-12-18 (session 7); their dataclasses keep that access working.
    """

    def __getitem__(self, key: str) -> Any:
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)

    def get(self, key: str, default: Any = None) -> Any:
        return getattr(self, key) if key in self.keys() else default

    def keys(self) -> list[str]:
        return [f.name for f in fields(self)]  # type: ignore[arg-type]


@dataclass(frozen=True)
class IntensitySR(_Fields):
    """What :func:`intensity_domain_sr` returns: the solve and what went into it.

    Attributes:
        sr: the solver's :class:`~srtorch.solvers._loop.SRResult` (``sr.x`` ``(1, C, F h, F w)``).
        model: the :class:`PhotometricModel` applied.
        mapped: ``(N, C, h, w)`` the frames mapped into the reference's tonal range.
        weights: ``(N, C|1, h, w)`` the final data weights (certainty x robust).
        robust_weights: ``(N, 1, h, w)`` robust weights (``robust=True``), else ``None``.
        robust_info: the robust stage's report (``robust=True``), else ``None``.
        lam: the ``lam`` the solver ran with (``"auto"`` resolved; without the option, the solver's
            numeric default or ``None``).
        noise_sigma: ``σ̂`` of ``lam="auto"``, else ``None``.

    ``sr, extras = intensity_domain_sr(...)`` still unpacks (``extras`` is this object, which also
    reads by key: ``extras["weights"]``).
    """

    sr: Any
    model: PhotometricModel | None
    weights: torch.Tensor
    mapped: torch.Tensor | None = None
    robust_weights: torch.Tensor | None = None
    robust_info: dict[str, Any] | None = None
    lam: float | None = None
    noise_sigma: float | None = None

    def __iter__(self):
        return iter((self.sr, self))

    @property
    def dropped(self) -> list[int]:
        """Indices (among the frames given) of those the robust stage rejected."""
        return [] if self.robust_info is None else list(self.robust_info["dropped"][0])


def intensity_domain_sr(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    *,
    reference: int = 0,
    photometric: str | PhotometricModel = "imf",
    weights: str | torch.Tensor = "hat",
    method: str = DISSERTATION_SOLVER,
    psf: Any = 1.0,
    robust: bool = False,
    robust_options: dict[str, Any] | None = None,
    callback: Any = None,
    **sr_options: Any,
) -> IntensitySR:
    """Table 3 of the dissertation on registered frames: map, weight, solve.

    Args:
        frames: ``(N, C, h, w)`` registered frames (all used) on [0, 1].
        H_ref_src: ``(N, 3, 3)`` finite LR homographies.
        scale: factor ``F``.
        reference: the reference frame (x0 = its interpolation, tonal range).
        photometric: a :class:`PhotometricModel` or a model name to estimate.
        weights: ``"hat"`` / ``"unit"`` / ``"debevec"`` or explicit ``(N, C|1, h, w)`` weights.
        method: any of :data:`srtorch.solvers.SOLVERS` (dissertation: ``"sd"``).
        psf: Gaussian sigma in LR pixels, an HR kernel, or ``None``.
        robust: IRLS robust weights (:func:`srtorch.pipelines.robust.robust_super_resolve`).
        robust_options: options of the robust stage.
        callback: per-iteration solver callback.
        **sr_options: solver options (``max_iter``, ``lam``...); ``lam="auto"``: from the
            noise of the reference frame (:func:`resolve_lam`).

    Returns:
        :class:`IntensitySR` (``sr``, ``model``, ``weights``, ``robust_weights``, ``robust_info``,
        ``mapped``, ``lam``, ``noise_sigma``); ``res, extras = intensity_domain_sr(...)`` unpacks it
        as ``(SRResult, extras)``.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> f = torch.rand(3, 1, 12, 12, generator=g)
        >>> out = intensity_domain_sr(f, torch.eye(3).repeat(3, 1, 1), 2, photometric="none", max_iter=2)
        >>> out.sr.x.shape, out.model.model
        (torch.Size([1, 1, 24, 24]), 'none')
    """
    from srtorch.pipelines.robust import sr_stage

    check_shape(frames, "N C h w", name="frames")
    sr_options, lam, sigma = solver_lam(method, sr_options, frames[reference])
    pm = (
        photometric
        if isinstance(photometric, PhotometricModel)
        else estimate_photometric(frames, H_ref_src, reference, photometric)
    )
    mapped = pm.apply(frames)
    W = data_weights(frames, weights, pm) if isinstance(weights, str) else weights.to(frames.dtype)
    Hs = H_ref_src.to(frames.dtype)
    res, rw, rinfo = sr_stage(
        mapped,
        Hs,
        scale,
        W,
        reference=reference,
        method=method,
        psf=psf,
        robust=robust,
        robust_options=robust_options,
        callback=callback,
        **sr_options,
    )
    return IntensitySR(
        sr=res,
        model=pm,
        weights=W if rw is None else W * rw,
        mapped=mapped,
        robust_weights=rw,
        robust_info=rinfo,
        lam=lam,
        noise_sigma=sigma,
    )
