"""Robust weights: down-weight frames and regions that disagree with the model (beyond the dissertation).

The SR model of chapter III assumes every frame sees the same static scene, up to
a homography and a photometric mapping. Moving objects, parallax and
misregistration violate it and leave *ghosts* (semi-transparent copies) in a
least-squares estimate. Here the disagreeing pixels get a low weight, by
iteratively re-weighted least squares (IRLS) on the residuals ``r_i = y_i − H_i x``
of the photometrically mapped frames:

1. an initial outlier map from the difference between each mapped frame and the
   reference warped into that frame (:func:`reference_difference_weights`), so
   that the first estimate is not already ghosted;
2. then ``iterations`` rounds of: solve, residuals, new weights
   (:func:`residual_weights`): a per-pixel residual magnitude (max over channels,
   3x3 local mean), divided by a robust noise scale pooled over the non-reference
   frames, ``σ = max(1.4826 median, σ_min)``; weight 1 below ``k_low σ_i``, 0 above
   ``k_high σ_i``, linear between; outliers are dilated by one LR pixel (the PSF
   fringe). The reference frame always keeps weight 1: the result shows the scene
   as the reference saw it.

A frame with more than ``max_outlier_fraction`` of its pixels rejected is dropped
as a whole (e.g. a misregistered frame).

Cost: the solves before the last one only feed the re-weighting, so they run
``round_iter`` (2) iterations each, warm-started from the previous estimate; the
last solve runs the full ``max_iter`` from the initial estimate. On the
moving-object benchmark this gives the same result as three full solves (RMSE
within 0.1 %) at about half the cost (``benchmarks/results/pipeline.md``). The
pipeline's default solver (preconditioned CG, :data:`srtorch.pipelines.burst_sr.DEFAULT_SOLVER`)
converges in a few iterations, so there the rounds run 1 iteration and the last
solve continues from the last estimate (``warm_final``): 7 operator pairs in all.

Convention:
    Frames ``(B, N, C, h, w)`` already mapped into the reference's tonal range;
    weights ``(B, N, 1, h, w)`` in [0, 1]; ``H_ref_src`` in LR pixels.
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as Fnn

from srtorch.core.checks import check_shape
from srtorch.pipelines.settings import DISSERTATION_SOLVER

__all__ = ["reference_difference_weights", "residual_weights", "robust_super_resolve", "sr_stage"]


def _magnitude(r: torch.Tensor, valid: torch.Tensor | None) -> torch.Tensor:
    """Local residual magnitude ``(B, N, 1, h, w)``: max over channels, 3x3 mean."""
    B, N, C, h, w = r.shape
    e = r.abs().amax(2, keepdim=True)
    if valid is not None:
        e = e * valid
    return Fnn.avg_pool2d(e.reshape(B * N, 1, h, w), 3, 1, 1, count_include_pad=False).reshape(B, N, 1, h, w)


def _scale(e: torch.Tensor, valid: torch.Tensor | None, sigma_min: float, reference: int) -> torch.Tensor:
    """Robust scale ``(B, 1, 1, 1, 1)``: 1.4826 x the median of ``e`` over the valid pixels of all
    frames but the reference, pooled (so that one wholly misregistered frame stands out)."""
    B, N = e.shape[:2]
    keep = [i for i in range(N) if i != reference] or [reference]
    flat = e[:, keep].reshape(B, -1)
    if valid is not None:
        m = valid.expand_as(e)[:, keep].reshape(B, -1) > 0
        flat = torch.where(m, flat, torch.full_like(flat, float("nan")))
    med = torch.nanmedian(flat, dim=-1).values
    med = torch.nan_to_num(med, nan=sigma_min)
    return (1.4826 * med).clamp_min(sigma_min).reshape(B, 1, 1, 1, 1)


def _ramp(e: torch.Tensor, s: torch.Tensor, k_low: float, k_high: float, dilate: int) -> torch.Tensor:
    B, N, _, h, w = e.shape
    wgt = ((k_high - e / s) / (k_high - k_low)).clamp(0, 1)
    if dilate > 0:  # grow the outliers (min-filter of the weights)
        k = 2 * dilate + 1
        wgt = -Fnn.max_pool2d(-wgt.reshape(B * N, 1, h, w), k, 1, dilate).reshape(B, N, 1, h, w)
    return wgt


def residual_weights(
    residuals: torch.Tensor,
    *,
    valid: torch.Tensor | None = None,
    reference: int = 0,
    k_low: float = 3.0,
    k_high: float = 6.0,
    sigma_min: float = 0.01,
    dilate: int = 1,
) -> torch.Tensor:
    """Robust per-pixel weights ``(B, N, 1, h, w)`` from residuals ``(B, N, C, h, w)``.

    Args:
        residuals: ``y_i − H_i x`` (or any per-frame disagreement) on the [0, 1] scale.
        valid: optional ``(B, N, 1|C, h, w)`` mask (> 0) of pixels that count in the noise scale.
        reference: frame that keeps weight 1.
        k_low, k_high: the ramp, in units of the robust noise scale.
        sigma_min: floor of the noise scale (quantisation, aliasing the model misses).
        dilate: LR pixels by which outliers are grown.

    Example:
        >>> r = torch.zeros(1, 3, 1, 16, 16); r[:, 1, :, 4:8, 4:8] = 0.5
        >>> w = residual_weights(r)
        >>> float(w[0, 1, 0, 6, 6]), float(w[0, 1, 0, 12, 12]), float(w[0, 0].min())
        (0.0, 1.0, 1.0)
    """
    check_shape(residuals, "B N C h w", name="residuals")
    v = None if valid is None else (valid > 0).to(residuals.dtype).amax(2, keepdim=True)
    e = _magnitude(residuals, v)
    s = _scale(e, v, sigma_min, reference)
    wgt = _ramp(e, s, k_low, k_high, dilate)
    wgt[:, reference] = 1.0
    return wgt


def reference_difference_weights(
    mapped: torch.Tensor,
    H_ref_src: torch.Tensor,
    *,
    reference: int = 0,
    k_low: float = 4.0,
    k_high: float = 8.0,
    sigma_min: float = 0.02,
    dilate: int = 1,
    certainty: torch.Tensor | None = None,
    relative: bool = False,
) -> torch.Tensor:
    """Initial outlier weights: each mapped frame against the reference warped into it.

    Both are smoothed by a 3x3 Gaussian first (aliasing differs between the frames);
    the thresholds are more tolerant than :func:`residual_weights`' since the warped
    reference is only an interpolation.

    Args:
        mapped: ``(B, N, C, h, w)`` frames in the reference's tonal range.
        H_ref_src: ``(B, N, 3, 3)`` / ``(N, 3, 3)`` LR homographies.
        reference: the reference frame (weight 1).
        certainty: optional ``(B, N, C|1, h, w)`` certainty of the raw frames: where the
            frame's or the (warped) reference's is below 0.5 (saturated, black) the
            difference is no evidence of disagreement and counts as 0.
        relative: divide the difference by ``|reference| + 0.1`` (radiance maps).

    Returns:
        ``(B, N, 1, h, w)`` weights in [0, 1].

    Example:
        >>> y = 0.3 + 0.02 * torch.rand(1, 3, 1, 16, 16, generator=torch.Generator().manual_seed(0))
        >>> y[:, 2, :, 4:9, 4:9] = 0.9
        >>> w = reference_difference_weights(y, torch.eye(3).repeat(3, 1, 1))
        >>> float(w[0, 1].min()), float(w[0, 2, 0, 6, 6])
        (1.0, 0.0)
    """
    from kornia.filters import gaussian_blur2d

    from srtorch.operators.functional.warp import homography_grid, identity_frames, warp_with_grid

    s = check_shape(mapped, "B N C h w", name="mapped")
    B, N, C, h, w = s["B"], s["N"], s["C"], s["h"], s["w"]
    Hs = H_ref_src if H_ref_src.dim() == 4 else H_ref_src[None].expand(B, N, 3, 3)
    Hs = Hs.to(dtype=mapped.dtype, device=mapped.device)
    sm = gaussian_blur2d(mapped.reshape(B * N, C, h, w), (5, 5), (1.0, 1.0)).reshape(B, N, C, h, w)
    ref = sm[:, reference]
    # the reference, a ones image (the overlap) and the reference's certainty warped into every
    # frame with one grid (the one warp_homography would build for each)
    grid = homography_grid(Hs, (h, w), (h, w), dtype=mapped.dtype)
    ident = identity_frames(Hs, (h, w), (h, w))
    ref_w = warp_with_grid(ref, grid, N, ident)  # (B, N, C, h, w)
    ones = warp_with_grid(torch.ones_like(ref[:, :1]), grid, N, ident)
    valid = (ones > 0.999).to(mapped.dtype)
    r = (sm - ref_w) * valid
    if relative:
        r = r / (ref_w.abs() + 0.1)
    if certainty is not None:
        c = certainty.to(mapped.dtype).expand(B, N, -1, h, w)
        c_ref = warp_with_grid(c[:, reference], grid, N, ident)
        r = r * ((c > 0.5) & (c_ref > 0.5)).to(r.dtype)
    return residual_weights(
        r, valid=valid, reference=reference, k_low=k_low, k_high=k_high, sigma_min=sigma_min, dilate=dilate
    )


def _predictor(frames: torch.Tensor, Hs: torch.Tensor, F: int, k: Any, sr_options: dict[str, Any]):
    """``x -> H x`` for the residuals of :func:`robust_super_resolve`: the solver's own observation model."""
    from srtorch.solvers import make_operator
    from srtorch.solvers.frontdoor import resolve_tile

    N, h, w = frames.shape[1], frames.shape[-2], frames.shape[-1]
    # the residuals must come from the solver's own observation model (same warp kernel)
    interp = sr_options.get("interpolation", "bilinear")
    if resolve_tile(sr_options.get("tile"), (F * h, F * w)):
        # the solves run tile by tile; predicting all N frames at once would hold N
        # HR-size warped frames and sampling grids (~3 GiB per LR megapixel for 8 frames):
        # predict frame by frame instead (same values, memory of one frame)
        def predict(x: torch.Tensor) -> torch.Tensor:
            return torch.cat(
                [
                    make_operator(
                        Hs[:, i : i + 1],
                        F,
                        k,
                        (F * h, F * w),
                        dtype=x.dtype,
                        device=x.device,
                        interpolation=interp,
                    ).A(x)
                    for i in range(N)
                ],
                dim=1,
            )
    else:
        op = make_operator(
            Hs, F, k, (F * h, F * w), dtype=frames.dtype, device=frames.device, interpolation=interp
        )
        # build the sampling grid once: every solve below builds an operator for the same
        # homographies, and those share the grid this operator holds (see srtorch.operators.warp)
        op.warp.grid(frames.dtype, frames.device)
        predict = op.A
    return predict


def robust_super_resolve(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    *,
    weights: torch.Tensor | None = None,
    reference: int = 0,
    method: str = DISSERTATION_SOLVER,
    psf: Any = 1.0,
    iterations: int = 2,
    k_low: float = 3.0,
    k_high: float = 6.0,
    sigma_min: float = 0.01,
    max_outlier_fraction: float = 0.5,
    initial: bool = True,
    relative: bool = False,
    x0: torch.Tensor | None = None,
    callback: Any = None,
    round_iter: int | None = 2,
    warm_start: bool = True,
    warm_final: bool = False,
    **sr_options: Any,
):
    """IRLS super-resolution: solve, re-weight the disagreeing pixels, solve again.

    Args:
        frames: ``(B, N, C, h, w)`` frames in the reference's tonal range (or radiance
            normalised to about [0, 1]).
        H_ref_src: LR homographies ``(B, N, 3, 3)`` / ``(N, 3, 3)``.
        scale: factor ``F``.
        weights: base certainty ``(B, N, C|1, h, w)`` (e.g. the hat of the raw frames).
        reference: reference frame (weight 1, initial estimate).
        method, psf, sr_options: passed to :func:`srtorch.solvers.super_resolve`.
        iterations: re-weighting rounds after the first solve.
        k_low, k_high, sigma_min: see :func:`residual_weights`.
        max_outlier_fraction: a frame with more rejected (weight < 0.5) pixels is dropped.
        initial: start from :func:`reference_difference_weights` (else from all ones).
        relative: residuals relative to the prediction, ``r / (|H_i x| + 0.1)`` (for
            radiance, whose errors grow with the value).
        x0: initial estimate of the first and of the last solve.
        callback: per-iteration callback of the solver.
        round_iter: iterations of each solve *before* the last one (those only feed the
            re-weighting); ``None``: the full ``max_iter`` each (the behaviour before
            2026-12, three full solves). The last solve always runs ``max_iter``.
        warm_start: each re-weighting solve starts from the previous estimate (so a
            few iterations suffice) instead of from ``x0``; the last solve always starts
            from ``x0`` (the ``max_iter``-iteration solution with the final weights)
            unless ``warm_final``.
        warm_final: the last solve starts from the previous estimate too. For a solver
            that converges to a regularised minimiser (``cg`` with a prior and the
            Fourier preconditioner, the pipeline's default) this is the same problem
            from a better start; for the early-stopped ``sd`` it changes the result.

    The prediction ``H x`` a solver returns in ``info["Ax"]`` (``sd``, ``cg``) feeds the
    residuals and the next warm start (``Ax0``) instead of a new ``A`` (untiled solves).

    Returns:
        ``(SRResult, robust_weights (B, N, 1, h, w), info)``; ``info`` holds per-round
        ``outlier_fraction`` (per frame) and the frames ``dropped``.

    Example:
        >>> y = torch.full((1, 3, 1, 20, 20), 0.5); y[:, 2, :, 8:11, 8:11] = 1.0
        >>> res, w, info = robust_super_resolve(y, torch.eye(3).repeat(3, 1, 1), 2, max_iter=3)
        >>> res.x.shape, float(w[0, 2, 0, 9, 9]), float(w[0, 1].min()), info["dropped"]
        (torch.Size([1, 1, 40, 40]), 0.0, 1.0, [[]])
    """
    from srtorch.solvers import coverage_mask, super_resolve
    from srtorch.solvers.frontdoor import _psf_kernel, _psf_margin, resolve_tile, takes_prediction

    s = check_shape(frames, "B N C h w", name="frames")
    B, N, h, w = s["B"], s["N"], s["h"], s["w"]
    Hs = H_ref_src if H_ref_src.dim() == 4 else H_ref_src[None].expand(B, N, 3, 3)
    base = torch.ones_like(frames[:, :, :1]) if weights is None else weights.to(frames.dtype)
    rw = (
        reference_difference_weights(frames, Hs, reference=reference, certainty=base, relative=relative)
        if initial
        else torch.ones_like(frames[:, :, :1])
    )
    info: dict[str, Any] = {"outlier_fraction": [], "dropped": [[] for _ in range(B)]}
    F = int(scale)
    k = _psf_kernel(psf, F, frames.dtype, frames.device)
    predict = _predictor(frames, Hs, F, k, sr_options)
    cov = coverage_mask(Hs, (h, w), (F * h, F * w), F, _psf_margin(k)).to(frames.dtype)
    res = None
    final_iter = sr_options.pop("max_iter", None)
    x_prev = None
    Ax_prev = None
    tiled = bool(resolve_tile(sr_options.get("tile"), (F * h, F * w)))
    # solvers that take the prediction back (``Ax0``: ``sd``, ``cg``), untiled
    takes_ax0 = not tiled and takes_prediction(method)
    for rnd in range(iterations + 1):
        last = rnd == iterations
        opts = dict(sr_options)
        n_iter = final_iter if (last or round_iter is None) else round_iter
        if n_iter is not None:
            opts["max_iter"] = n_iter
        warm = x_prev is not None and (warm_final if last else warm_start)
        start = x_prev if warm else x0
        if warm and takes_ax0 and Ax_prev is not None:
            opts["Ax0"] = Ax_prev
        frac = ((rw < 0.5).to(frames.dtype) * cov).flatten(2).sum(-1) / cov.flatten(2).sum(-1).clamp_min(1)
        drop = frac > max_outlier_fraction
        drop[:, reference] = False
        rw = torch.where(drop.view(B, N, 1, 1, 1), torch.zeros_like(rw), rw)
        info["outlier_fraction"].append(frac.tolist())
        res = super_resolve(
            frames,
            Hs,
            F,
            psf=psf,
            method=method,
            weights=base * rw,
            reference=reference,
            x0=start,
            callback=callback,
            **opts,
        )
        x_prev = res.x
        if last:
            break
        with torch.no_grad():
            Ax = res.info.get("Ax") if not tiled else None
            if isinstance(Ax, torch.Tensor) and tuple(Ax.shape) == tuple(frames.shape):
                pred, Ax_prev = Ax.detach(), Ax.detach()
            else:
                pred, Ax_prev = predict(res.x), None
            r = (frames - pred) * cov
            if relative:
                r = r / (pred.abs() + 0.1)
            del pred
        rw_new = residual_weights(
            r, valid=cov * (base > 0), reference=reference, k_low=k_low, k_high=k_high, sigma_min=sigma_min
        )
        rw = torch.where(drop.view(B, N, 1, 1, 1), torch.zeros_like(rw_new), rw_new)
    info["dropped"] = [[i for i in range(N) if bool(drop[b, i])] for b in range(B)]
    return res, rw, info


def sr_stage(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    weights: torch.Tensor,
    *,
    reference: int = 0,
    method: str = DISSERTATION_SOLVER,
    psf: Any = 1.0,
    robust: bool = False,
    robust_options: dict[str, Any] | None = None,
    x0: torch.Tensor | None = None,
    callback: Any = None,
    **sr_options: Any,
) -> tuple[Any, torch.Tensor | None, dict[str, Any] | None]:
    """The SR stage of the pipelines: :func:`robust_super_resolve` or one plain solve.

    Args:
        frames: ``(N, C, h, w)`` frames in the solver's domain (mapped intensities or
            normalised radiance), all used.
        H_ref_src: ``(N, 3, 3)`` LR homographies.
        scale: factor ``F``.
        weights: ``(N, C|1, h, w)`` certainty.
        reference, method, psf, x0, callback, sr_options: as :func:`srtorch.solvers.super_resolve`.
        robust: IRLS robust re-weighting (else one weighted solve).
        robust_options: options of :func:`robust_super_resolve`.

    Returns:
        ``(SRResult, robust weights (N, 1, h, w) or None, robust info or None)``.

    Example:
        >>> f = torch.full((3, 1, 10, 10), 0.5)
        >>> res, rw, info = sr_stage(f, torch.eye(3).repeat(3, 1, 1), 2, torch.ones_like(f), max_iter=2)
        >>> res.x.shape, rw is None
        (torch.Size([1, 1, 20, 20]), True)
    """
    from srtorch.solvers import super_resolve

    if robust:
        res, rw, info = robust_super_resolve(
            frames[None],
            H_ref_src,
            scale,
            weights=weights[None],
            reference=reference,
            method=method,
            psf=psf,
            x0=x0,
            callback=callback,
            **(robust_options or {}),
            **sr_options,
        )
        return res, rw[0], info
    res = super_resolve(
        frames[None],
        H_ref_src,
        scale,
        psf=psf,
        method=method,
        weights=weights[None],
        reference=reference,
        x0=x0,
        callback=callback,
        **sr_options,
    )
    return res, None, None
