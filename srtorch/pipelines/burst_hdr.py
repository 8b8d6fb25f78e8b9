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
from typing import Any

import torch

from srtorch.core.checks import BurstError, check_choice, check_shape

__all__ = [
    "estimate_crf_registered",
    "irradiance_domain_sr",
    "mapping_noise_certainty",
    "merge_interpolated",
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
            :class:`~srtorch.pipelines.burst_sr.PhotometricModel` with ``luts``.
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
    import torch.nn.functional as Fn

    from srtorch.photometric.lut import apply_lut

    luts = getattr(imf, "luts", imf)
    if not isinstance(luts, torch.Tensor) or luts.dim() != 3:
        raise BurstError("imf must be (N, C, L) IMF tables or a PhotometricModel with luts")
    s = check_shape(frames, "N C h w", name="frames")
    if luts.shape[0] != s["N"] or luts.shape[1] not in (1, s["C"]):
        raise BurstError(f"need IMF tables for {s['N']} frames x {s['C']} channels, got {tuple(luts.shape)}")
    if not floor > 0 or int(smooth) < 1 or int(smooth) % 2 == 0:
        raise ValueError(f"need floor > 0 and an odd smooth >= 1, got {floor}, {smooth}")
    luts = luts.to(device=frames.device, dtype=frames.dtype)
    N, C, L = luts.shape
    slope = torch.gradient(luts, dim=-1)[0] * (L - 1)
    k = int(smooth)
    if k > 1:
        box = torch.ones(1, 1, k, dtype=slope.dtype, device=slope.device) / k
        slope = Fn.conv1d(Fn.pad(slope.reshape(N * C, 1, L), (k // 2, k // 2), mode="replicate"), box)
        slope = slope.reshape(N, C, L)
    gp = apply_lut(frames, slope.clamp_min(0)).clamp_min(float(floor))
    return weights.to(frames.dtype) / gp.pow(2)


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


def irradiance_domain_sr(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    exposure_times: Sequence[float] | torch.Tensor,
    *,
    crf: Any = None,
    reference: int = 0,
    method: str = "sd",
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
) -> dict[str, Any]:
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
        dict with ``radiance`` ``(C, F h, F w)``, ``tonemapped`` ``(C, F h, F w)`` on
        [0, 1], ``x0_radiance`` (the merge), ``crf``, ``sr`` (SRResult),
        ``weights``, ``robust_weights``, ``robust_dropped``, ``scale`` (the normalisation),
        ``reference_range`` (the radiance in the reference's tonal range,
        :func:`reference_tonal_range`, on [0, 1]).

    Example:
        >>> from srtorch.photometric.response import CameraResponse
        >>> from srtorch.pipelines.synthetic import synthetic_photometric_burst
        >>> g = torch.Generator().manual_seed(0)
        >>> crf = CameraResponse.gamma(2.2, channels=1)
        >>> t = [0.25, 1.0, 4.0]
        >>> sb = synthetic_photometric_burst(torch.rand(1, 24, 24, generator=g) * 2, 2, t, crf, generator=g)
        >>> out = irradiance_domain_sr(sb.frames, sb.H_ref_src, 2, t, crf=crf, reference=0, max_iter=3)
        >>> out["radiance"].shape, float(out["tonemapped"].max()) <= 1.0
        (torch.Size([1, 24, 24]), True)
    """
    from srtorch.photometric.tonemap import tonemap_gamma, tonemap_reinhard
    from srtorch.pipelines.burst_sr import certainty_weights
    from srtorch.pipelines.robust import sr_stage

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
    out: dict[str, Any] = {
        "crf": crf,
        "x0_radiance": q0,
        "scale": norm,
        "robust_weights": None,
        "robust_dropped": [],
    }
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
    if rw is not None:
        out["robust_weights"], out["robust_dropped"] = rw, rinfo["dropped"][0]
    out["weights"] = W if rw is None else W * rw
    q = (res.x[0] * norm).clamp_min(0)
    out["sr"] = res
    out["radiance"] = q
    tm = tonemap_gamma(q[None], 0.5) if tonemap == "gamma" else tonemap_reinhard(q[None])
    out["tonemapped"] = tm[0].clamp(0, 1)
    out["reference_range"] = reference_tonal_range(q, crf, float(a[reference]), offset=float(b[reference]))
    return out
