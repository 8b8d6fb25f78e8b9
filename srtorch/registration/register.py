"""Geometric registration of frames and bursts (Gevrekci 2009, ch. I-D eq. 1.25-1.29, ch. III-D).

Pipeline per frame pair: features (CIFT-Harris by default) -> putative matches by NCC inside
a search window -> sub-pixel refinement -> RANSAC homography (batched 4-point DLT) -> refit on
the inliers, all on a pyramid level of at most ``feature_max_size`` px (400: 1 MP frames are
matched at 250 x 250); in parallel a global translation by phase correlation on that level
-> motion-model selection (translation / affine / homography, by held-out dense residual,
:mod:`srtorch.registration.select`) from those starts -> intensity-based refinement of the
chosen model, coarse to fine (Gauss-Newton with a per-channel polynomial intensity mapping
on the colour frames; clipped pixels ignored between different exposures). A frame whose
feature stage fails can still register densely from the phase-correlation start; a frame
whose final estimate does not predict the reference (``R^2 < min_score``) is reported as
failed. For an exposure-diverse burst the reference is taken from the middle of the tonal
range, frames are registered to their neighbour in exposure order and the homographies
chained, and each chained estimate is then selected and refined directly against the
reference (whose pyramid and gradients are computed once per burst). A frame that fails an
acceptance rule is reported and left out, never merged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F

from srtorch.core.checks import BurstError, check_choice, check_finite, check_shape, check_tensor
from srtorch.core.threads import one_thread_per_operation, resolve_workers
from srtorch.features.detect import detect_keypoints, to_gray
from srtorch.registration.ncc import NCCMatches, apply_homography, ncc_match
from srtorch.registration.ransac import ransac_homography
from srtorch.registration.refine import _erode, level_scale
from srtorch.registration.select import MODEL_CHOICES, phase_correlation, select_motion_model

__all__ = [
    "BurstRegistration",
    "PairRegistration",
    "check_homography",
    "auto_clip",
    "coarse_translation",
    "register_burst",
    "register_pair",
]

MATCHERS = ("ncc", "sift")


@dataclass
class PairRegistration:
    """Result of :func:`register_pair`.

    Attributes:
        H_ref_src: ``(3, 3)`` float64 homography (NaN when it failed).
        ok: the estimate passed the acceptance rules.
        status: ``"ok"`` or ``"failed: <reason>"``.
        n_matches: putative matches.
        n_inliers: RANSAC inliers.
        refined: the intensity-based refinement was applied and kept.
        model: the motion model of ``H_ref_src`` (``"translation"``, ``"affine"``, ``"homography"``).
        score: ``R^2`` of the dense prediction of the reference (NaN without refinement).
        holdout: per candidate model, held-out dense loss above the best (``model="auto"``).
        features: ``"ok"`` or why the feature stage failed (the dense stage can still register
            the frame from the phase-correlation start).
    """

    H_ref_src: torch.Tensor
    ok: bool
    status: str
    n_matches: int
    n_inliers: int
    refined: bool = False
    model: str = "homography"
    score: float = float("nan")
    holdout: dict = field(default_factory=dict)
    features: str = "ok"


@dataclass
class BurstRegistration:
    """Result of :func:`register_burst`.

    Attributes:
        H_ref_src: ``(N, 3, 3)`` (or ``(B, N, 3, 3)``) float64 homographies mapping each frame's pixel
            coordinates to the reference frame's; identity for the reference, NaN for failed frames.
        valid: ``(N,)`` (or ``(B, N)``) bool, frames that registered (the reference included).
        status: per frame ``"reference"``, ``"ok"`` or ``"failed: <reason>"`` (nested list for B > 1).
        n_inliers: ``(N,)`` (or ``(B, N)``) RANSAC inlier counts (-1 for the reference).
        reference: reference index (list for B > 1).
        anchor: per frame, the frame it was matched to before chaining (-1 for the reference).
        model: per frame, its motion model (``"reference"`` for the reference, ``""`` if failed).
        score: ``(N,)`` (or ``(B, N)``) ``R^2`` of each frame's dense prediction of the reference
            (1 for the reference, NaN where not measured).
    """

    H_ref_src: torch.Tensor
    valid: torch.Tensor
    status: list
    n_inliers: torch.Tensor
    reference: int | list[int]
    anchor: list = field(default_factory=list)
    model: list = field(default_factory=list)
    score: torch.Tensor | None = None


def check_homography(
    H: torch.Tensor,
    size_hw: tuple[int, int],
    *,
    scale_range: tuple[float, float] = (0.5, 2.0),
    max_shift: float = 0.25,
    max_perspective: float = 0.2,
) -> str | None:
    """Sanity rules for an estimated ``H_ref_src``; returns ``None`` if sane, else the reason.

    Rules: finite; the local scale ``sqrt|det|`` of the affine part (normalised by ``h33``)
    within ``scale_range``; the image centre moves by at most ``max_shift * max(h, w)``;
    the perspective change of the image area at most ``max_perspective`` (relative change of
    the ``w`` coordinate over the image).

    Example:
        >>> check_homography(torch.eye(3), (100, 100)) is None
        True
        >>> check_homography(torch.diag(torch.tensor([5.0, 5.0, 1.0])), (100, 100))
        'scale 5.00 outside [0.5, 2.0]'
    """
    if not bool(torch.isfinite(H).all()):
        return "no homography"
    H = H.to(torch.float64) / H[2, 2].to(torch.float64)
    h, w = size_hw
    scale = math.sqrt(abs(float(torch.linalg.det(H[:2, :2]))))
    if not scale_range[0] <= scale <= scale_range[1]:
        return f"scale {scale:.2f} outside [{scale_range[0]}, {scale_range[1]}]"
    c = torch.tensor([[(w - 1) / 2, (h - 1) / 2]], dtype=torch.float64, device=H.device)
    shift = float((apply_homography(H, c) - c).norm())
    if shift > max_shift * max(h, w):
        return f"shift {shift:.1f} px above {max_shift} x image size"
    persp = float(H[2, 0].abs() * w + H[2, 1].abs() * h)
    if persp > max_perspective:
        return f"perspective {persp:.2f} above {max_perspective}"
    return None


def _sift_matches(ref: torch.Tensor, src: torch.Tensor, ratio: float = 0.8) -> NCCMatches:
    """Putative matches from OpenCV SIFT descriptors (Lowe's ratio test), for large viewpoint changes."""
    import cv2
    import numpy as np

    def u8(x):
        return (x[0, 0].detach().clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()

    sift = cv2.SIFT_create()
    kr, dr = sift.detectAndCompute(u8(ref), None)
    ks, ds = sift.detectAndCompute(u8(src), None)
    dev, dt = ref.device, ref.dtype
    if dr is None or ds is None or len(kr) < 2 or len(ks) < 2:
        z = torch.zeros(0, 2, device=dev, dtype=dt)
        return NCCMatches(z, z, torch.zeros(0, device=dev, dtype=dt))
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(ds, dr, k=2)
    good = [m[0] for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
    ps = np.array([ks[m.queryIdx].pt for m in good], dtype=np.float64).reshape(-1, 2)
    pr = np.array([kr[m.trainIdx].pt for m in good], dtype=np.float64).reshape(-1, 2)
    sc = np.array([1.0 - m.distance / 512.0 for m in good]).reshape(-1)
    t = lambda a: torch.as_tensor(a, device=dev, dtype=dt)  # noqa: E731
    return NCCMatches(t(ps), t(pr), t(sc))


def register_pair(
    ref: torch.Tensor,
    src: torch.Tensor,
    *,
    H_init: torch.Tensor | None = None,
    matcher: str = "ncc",
    detector: str = "cift_area",
    top_n: int = 1000,
    window: int = 7,
    search: float = 32.0,
    ncc_threshold: float = 0.8,
    ransac_threshold: float = 1.5,
    ransac_iterations: int = 2000,
    min_inliers: int = 12,
    min_inlier_ratio: float = 0.1,
    refine: bool = True,
    refine_levels: int | None = None,
    refine_iterations: int = 30,
    refine_degree: int = 5,
    clip: tuple[float, float] | None = None,
    acceptance: dict | None = None,
    keypoints_ref: torch.Tensor | None = None,
    keypoints_src: torch.Tensor | None = None,
    feature_max_size: int | None = 400,
    refine_max_points: int = 60_000,
    reference_cache: dict | None = None,
    generator: torch.Generator | None = None,
    check_inputs: bool = True,
    model: str = "auto",
    min_score: float = 0.5,
) -> PairRegistration:
    """Estimate ``H_ref_src`` between two frames (features, NCC, RANSAC, refit, intensity refinement).

    Convention:
        ``ref``, ``src``: ``(C, H, W)`` or ``(1, C, H, W)`` with C = 1 or 3, values on [0, 1]
        (colour is converted to luma). ``H_ref_src`` maps src pixels to ref pixels.

    Args:
        ref: reference frame.
        src: frame to register.
        H_init: optional prediction of ``H_ref_src`` (centres the NCC search windows).
        matcher: ``"ncc"`` (feature points + NCC windows, the dissertation's) or ``"sift"``
            (OpenCV SIFT descriptors for putative matches, for rotation / scale / viewpoint changes).
        detector: feature detector for ``"ncc"`` (see ``srtorch.features.DETECTORS``).
        top_n: strongest feature points per frame.
        window: NCC window half-size.
        search: NCC search half-window in pixels.
        ncc_threshold: minimum NCC of a putative match.
        ransac_threshold: inlier distance in pixels.
        ransac_iterations: maximum RANSAC hypotheses.
        min_inliers: acceptance: minimum number of inliers.
        min_inlier_ratio: acceptance: minimum inliers / putative matches.
        refine: run the intensity-based refinement.
        refine_levels: pyramid levels of the refinement (``None`` = automatic, coarsest short
            side >= 160 px).
        refine_iterations: Gauss-Newton iterations per level.
        refine_degree: degree of the intensity mapping polynomial.
        clip: intensities treated as clipped (ignored by the refinement); ``None`` = automatic
            (:func:`auto_clip`: ``(0.02, 0.98)``, or none between frames of equal exposure where
            that mask would remove most of the texture).
        acceptance: keyword arguments of :func:`check_homography`.
        keypoints_ref: precomputed ``(K, 2)`` points of ``ref`` at the feature level (saves a
            detection in bursts; see ``feature_max_size``).
        keypoints_src: the same for ``src``.
        feature_max_size: for ``"ncc"``, detection, NCC matching and RANSAC run on the frames
            box-downsampled by ``2^k`` (the smallest ``k`` with the longer side ``<= feature_max_size``;
            ``None`` = full resolution); ``search`` is scaled accordingly and the intensity
            refinement restores full-resolution accuracy.
        refine_max_points: source pixels (the most textured) used per refinement level.
        reference_cache: dict reused across calls with the same ``ref`` (see
            :func:`~srtorch.registration.refine.refine_homography`).
        generator: seeds RANSAC.
        check_inputs: kept for compatibility, ignored: the frames are always checked for
            NaN / inf (one pass, about 2 ms per RGB megapixel; it used to be skippable for
            callers that had checked them, such as :func:`register_burst`).
        model: motion model of the dense stage: ``"auto"`` (chosen per frame by held-out dense
            residual, see :func:`~srtorch.registration.select.select_motion_model`),
            ``"translation"``, ``"affine"`` or ``"homography"``. It starts from the feature
            homography and from a phase-correlation translation (so a frame whose feature
            matches fail or alias, e.g. on a periodic chart, can still register).
        min_score: a refined frame whose dense prediction of the reference has ``R^2`` below
            this is reported as failed.

    Returns:
        :class:`PairRegistration`.

    Example:
        >>> from kornia.filters import gaussian_blur2d
        >>> g = torch.Generator().manual_seed(0)
        >>> ref = gaussian_blur2d(torch.rand(1, 1, 96, 96, generator=g), (5, 5), (1.0, 1.0))
        >>> src = torch.roll(ref, shifts=(1, 2), dims=(2, 3))
        >>> out = register_pair(ref, src, generator=g)
        >>> out.ok, [round(v, 2) for v in out.H_ref_src[:2, 2].tolist()]
        (True, [-2.0, -1.0])
    """
    done, dense = _pair_parts(**locals())
    return done if done is not None else _dense_stage(**dense)


def _pair_parts(
    ref,
    src,
    *,
    H_init,
    matcher,
    detector,
    top_n,
    window,
    search,
    ncc_threshold,
    ransac_threshold,
    ransac_iterations,
    min_inliers,
    min_inlier_ratio,
    refine,
    refine_levels,
    refine_iterations,
    refine_degree,
    clip,
    acceptance,
    keypoints_ref,
    keypoints_src,
    feature_max_size,
    refine_max_points,
    reference_cache,
    generator,
    check_inputs,
    model,
    min_score,
) -> tuple[PairRegistration | None, dict | None]:
    """:func:`register_pair` up to the dense stage: ``(result, None)`` when it is done (no refinement),
    else ``(None, keyword arguments of`` :func:`_dense_stage` ``)``; the generator is used here only."""
    check_choice(matcher, MATCHERS, "matcher")
    check_choice(model, MODEL_CHOICES, "model")
    del check_inputs  # accepted for compatibility; the inputs are always checked
    rc, sc = (_as_frame_1(x, n) for x, n in ((ref, "ref"), (src, "src")))
    if rc.shape[1] != sc.shape[1]:
        rc, sc = to_gray(rc), to_gray(sc)
    rg, sg = to_gray(rc), to_gray(sc)
    nan = torch.full((3, 3), float("nan"), dtype=torch.float64, device=sg.device)
    H, n_m, n_in, why = _feature_stage(
        rg,
        sg,
        H_init=H_init,
        matcher=matcher,
        detector=detector,
        top_n=top_n,
        window=window,
        search=search,
        ncc_threshold=ncc_threshold,
        ransac_threshold=ransac_threshold,
        ransac_iterations=ransac_iterations,
        min_inliers=min_inliers,
        min_inlier_ratio=min_inlier_ratio,
        acceptance=acceptance,
        keypoints_ref=keypoints_ref,
        keypoints_src=keypoints_src,
        feature_max_size=feature_max_size,
        generator=generator,
    )
    if not refine:
        if why is not None:
            return PairRegistration(nan, False, f"failed: {why}", n_m, n_in, features=why), None
        return PairRegistration(H, True, "ok", n_m, n_in), None
    return None, dict(
        rc=rc,
        sc=sc,
        rg=rg,
        sg=sg,
        H=H,
        H_init=H_init,
        n_m=n_m,
        n_in=n_in,
        why=why,
        clip=clip,
        model=model,
        refine_levels=refine_levels,
        refine_iterations=refine_iterations,
        refine_degree=refine_degree,
        refine_max_points=refine_max_points,
        min_score=min_score,
        reference_cache=reference_cache,
        acceptance=acceptance,
        feature_max_size=feature_max_size,
    )


def _dense_stage(
    rc,
    sc,
    rg,
    sg,
    H,
    H_init,
    n_m,
    n_in,
    why,
    *,
    clip,
    model,
    refine_levels,
    refine_iterations,
    refine_degree,
    refine_max_points,
    min_score,
    reference_cache,
    acceptance,
    feature_max_size,
) -> PairRegistration:
    """:func:`register_pair` after the feature stage: model selection, dense refinement, sanity rules."""
    if clip is None:
        clip = auto_clip(rc, sc)
    starts = [] if H is None else [H]
    if H_init is not None and bool(torch.isfinite(H_init).all()):
        starts.append(H_init.to(sg.device, torch.float64))
    starts.append(coarse_translation(rg, sg, feature_max_size))
    sel = select_motion_model(
        rc,
        sc,
        starts,
        model=model,
        levels=refine_levels,
        iterations=refine_iterations,
        degree=refine_degree,
        clip=clip,
        max_points=refine_max_points,
        min_score=min_score,
        reference_cache=reference_cache,
    )
    feat = why or "ok"
    if not sel.ok:
        extra = "" if why is None else f"; features: {why}"
        return PairRegistration(
            nan_homography(sg.device), False, sel.status + extra, n_m, n_in, False, sel.model, sel.score,
            sel.holdout, feat,
        )  # fmt: skip
    bad = check_homography(sel.H_ref_src, tuple(sg.shape[-2:]), **(acceptance or {}))
    if bad is not None:
        return PairRegistration(
            nan_homography(sg.device), False, f"failed: {bad}", n_m, n_in, False, sel.model, sel.score,
            sel.holdout, feat,
        )  # fmt: skip
    return PairRegistration(
        sel.H_ref_src, True, "ok", n_m, n_in, True, sel.model, sel.score, sel.holdout, feat
    )


def nan_homography(device=None) -> torch.Tensor:
    """``(3, 3)`` float64 NaN: the homography of a frame that did not register."""
    return torch.full((3, 3), float("nan"), dtype=torch.float64, device=device)


CLIP = (0.02, 0.98)
NO_CLIP = (-1.0, 2.0)


def auto_clip(
    ref: torch.Tensor, src: torch.Tensor, ratio: float = 1.2, max_texture_loss: float = 0.5
) -> tuple[float, float]:
    """Clip range of the refinement: :data:`CLIP`, or none where masking would remove the geometry.

    Between exposures the intensity mapping is flat at clipping, so clipped pixels (and their
    2-px neighbourhood) must go: :data:`CLIP`. Between frames of one exposure (mean brightness
    within ``ratio``) a clipped pixel is clipped in both and the edges of clipped regions are
    real edges. There the mask is kept (it avoids the interpolation bias at the clipping
    boundary: Kodak bursts, 2-28 % of the textured pixels masked) unless it would remove more
    than ``max_texture_loss`` of the textured pixels (the top gradient quartile): then it
    leaves too little geometry, and dropping pixels whose *warped* reference is clipped makes
    the sample set depend on the estimate (MDSP videos: 67-93 % masked; on ``eia_lr``, a
    saturated chart, that biased the shifts by 0.3-0.7 px).

    Example:
        >>> x = 0.2 + 0.6 * torch.rand(1, 1, 16, 16)
        >>> auto_clip(x, x), auto_clip(x, 0.25 * x), auto_clip((4 * x).clamp(0, 1), (4 * x).clamp(0, 1))
        ((0.02, 0.98), (0.02, 0.98), (-1.0, 2.0))
    """
    rg, sg = to_gray(ref), to_gray(src)
    a = float(rg.mean().clamp_min(1e-3))
    b = float(sg.mean().clamp_min(1e-3))
    if max(a / b, b / a) > ratio:
        return CLIP
    g = sg[0, 0]
    gm = torch.zeros_like(g)
    gm[1:-1, 1:-1] = (g[1:-1, 2:] - g[1:-1, :-2]).abs() + (g[2:, 1:-1] - g[:-2, 1:-1]).abs()
    tex = gm >= torch.quantile(gm.flatten().float()[:: max(1, gm.numel() // 100_000)], 0.75).to(gm.dtype)
    ok = torch.ones_like(tex)
    for x in (ref, src):
        ok &= ((x[0] > CLIP[0]) & (x[0] < CLIP[1])).all(dim=0)
    ok = _erode(ok[None, None], 5)[0, 0]
    lost = 1.0 - float(ok[tex].to(torch.float32).mean()) if bool(tex.any()) else 0.0
    return NO_CLIP if lost > max_texture_loss else CLIP


def coarse_translation(
    ref_gray: torch.Tensor, src_gray: torch.Tensor, max_size: int | None = 400
) -> torch.Tensor:
    """Global translation ``H_ref_src`` by phase correlation on the feature pyramid level (level-0 px).

    Example:
        >>> from kornia.filters import gaussian_blur2d
        >>> g = torch.Generator().manual_seed(0)
        >>> ref = gaussian_blur2d(torch.rand(1, 1, 64, 64, generator=g), (7, 7), (1.5, 1.5))
        >>> [round(v) for v in coarse_translation(ref, torch.roll(ref, (2, -3), (2, 3)))[:2, 2].tolist()]
        [3, -2]
    """
    k = feature_level(tuple(src_gray.shape[-2:]), max_size)
    S, Sinv = level_scale(k, src_gray.device)
    T, _ = phase_correlation(downsample(ref_gray, k), downsample(src_gray, k))
    return S @ T @ Sinv


def _feature_stage(
    rg,
    sg,
    *,
    H_init,
    matcher,
    detector,
    top_n,
    window,
    search,
    ncc_threshold,
    ransac_threshold,
    ransac_iterations,
    min_inliers,
    min_inlier_ratio,
    acceptance,
    keypoints_ref,
    keypoints_src,
    feature_max_size,
    generator,
) -> tuple[torch.Tensor | None, int, int, str | None]:
    """Features, putative matches, RANSAC, sanity rules: ``(H or None, matches, inliers, why failed)``."""
    if matcher == "ncc":
        k = feature_level(tuple(sg.shape[-2:]), feature_max_size)
        S, Sinv = level_scale(k, sg.device)
        rk, sk = downsample(rg, k), downsample(sg, k)
        if keypoints_ref is None:
            keypoints_ref = detect_keypoints(rk, detector, threshold_rel=1e-3, top_n=top_n)[0].points
        kp_s = keypoints_src
        if kp_s is None:
            kp_s = detect_keypoints(sk, detector, threshold_rel=1e-3, top_n=top_n)[0].points
        m = ncc_match(
            rk,
            sk,
            keypoints_ref,
            kp_s,
            H_ref_src=None if H_init is None else Sinv @ H_init.to(torch.float64) @ S,
            radius=window,
            search=max(search / 2**k, 4.0),
            threshold=ncc_threshold,
        )
    else:
        k, S, Sinv = 0, None, None
        m = _sift_matches(rg, sg)
    n_m = len(m)
    if n_m < max(4, min_inliers):
        return None, n_m, 0, f"too few matches ({n_m})"
    H, inl = ransac_homography(
        m.src, m.ref, threshold=ransac_threshold, max_iterations=ransac_iterations, generator=generator
    )
    n_in = int(inl.sum())
    if n_in < min_inliers or n_in < min_inlier_ratio * n_m:
        return None, n_m, n_in, f"too few inliers ({n_in} of {n_m} matches)"
    if k > 0:
        H = S @ H @ Sinv
        H = H / H[2, 2]
    why = check_homography(H, tuple(sg.shape[-2:]), **(acceptance or {}))
    if why is not None:
        return None, n_m, n_in, why
    return H, n_m, n_in, None


def feature_level(size_hw: tuple[int, int], max_size: int | None) -> int:
    """Pyramid level ``k`` of the feature stage: smallest with ``max(h, w) / 2^k <= max_size``.

    Example:
        >>> feature_level((192, 192), 400), feature_level((1000, 1000), 400), feature_level((768, 512), None)
        (0, 2, 0)
    """
    if max_size is None:
        return 0
    k, s = 0, max(size_hw)
    while s > max_size and min(size_hw) >> (k + 1) >= 64:
        k, s = k + 1, s / 2
    return k


def downsample(x: torch.Tensor, k: int) -> torch.Tensor:
    """Box-filter ``x (B, C, H, W)`` down by ``2^k``.

    Convention:
        coarse pixel ``i`` sits at fine ``2^k i + (2^k - 1) / 2``.
    """
    return x if k == 0 else F.avg_pool2d(x, 2**k)


def _as_frame_1(x: torch.Tensor, name: str) -> torch.Tensor:
    check_tensor(x, name)
    if x.dim() == 3:
        x = x[None]
    if x.dim() != 4 or x.shape[0] != 1:
        check_shape(x, "1 C H W", name=name)
    if x.shape[1] not in (1, 3):
        to_gray(x)  # raises the shape error
    check_finite(x, name)
    return x


def _tonal_order(gray: torch.Tensor) -> torch.Tensor:
    """Frame indices sorted by mean brightness (ties by index).

    The mean, not the median: every pixel brightens with the exposure, so the mean rises
    strictly, while the median of a dark frame sits on the black level and orders its
    neighbours by noise (Memorial's darkest frames: medians 16, 17, 16, 16, 17 / 255).
    """
    return torch.argsort(gray.flatten(1).mean(dim=1), stable=True)


def register_burst(
    frames: torch.Tensor,
    reference: int | None = None,
    *,
    chain: bool | None = None,
    refine_to_reference: bool = True,
    generator: torch.Generator | None = None,
    workers: int | None = None,
    **pair_options,
) -> BurstRegistration:
    """Register every frame of a burst to one reference frame.

    Reference: ``reference`` if given, else the frame in the middle of the tonal range (the
    median of the frames ranked by mean brightness). Frames are visited outward from the
    reference in that ranking; each is matched to its nearest already-registered neighbour
    towards the reference (``chain=True``) or to the reference directly, the homographies are
    chained (``H_ref_src = H_ref_anchor @ H_anchor_src``), and the chained estimate is refined
    by the intensity-based step directly against the reference (``refine_to_reference``).
    ``chain=None`` chains when the frames' mean brightness differs by more than a factor 1.5
    across the burst. A frame that fails (too few matches/inliers, insane scale or shift) gets
    ``valid = False``, a NaN homography and a ``"failed: ..."`` status; later frames then use
    the nearest *valid* neighbour.

    Convention:
        ``frames`` is ``(N, C, H, W)`` or ``(B, N, C, H, W)``, C = 1 or 3, on [0, 1].
        ``H_ref_src[i]`` maps frame i's pixel coordinates to the reference's; frame generation
        ``src(p) = ref(H_ref_src p)``.

    Args:
        frames: the burst.
        reference: index of the reference frame, or ``None`` to choose it.
        chain: register neighbours to neighbours and chain (``None`` = decide from the exposures).
        refine_to_reference: refine each chained estimate directly against the reference.
        generator: seeds RANSAC.
        workers: frame pairs registered at once when every frame is matched to the reference
            directly (no chaining): each pair's dense stage in its own thread, with torch at one
            thread per operation meanwhile (the result is then that of ``workers=1`` under
            ``torch.set_num_threads(1)``, bit for bit). ``None``: ``torch.get_num_threads()`` on
            the CPU, 1 on other devices; 1: one pair after the other, all threads per operation
            (the dense stage's small operations gain little from a second thread: 1.2x at 2
            threads, session 7; timings in ``benchmarks/results/handheld.md``, session 8).
        **pair_options: passed to :func:`register_pair` (``matcher``, ``search``, ...).

    Returns:
        :class:`BurstRegistration`.

    Raises:
        ShapeError: wrong shape. BurstError: fewer than 2 frames or a bad reference index.

    Example:
        >>> from kornia.filters import gaussian_blur2d
        >>> g = torch.Generator().manual_seed(0)
        >>> ref = gaussian_blur2d(torch.rand(1, 1, 80, 80, generator=g), (5, 5), (1.0, 1.0))
        >>> burst = torch.cat([torch.roll(ref, (0, s), (2, 3)) for s in (0, 1, 2)])
        >>> out = register_burst(burst, reference=0, generator=g)
        >>> out.status, [round(float(v), 2) for v in out.H_ref_src[:, 0, 2]]
        (['reference', 'ok', 'ok'], [0.0, -1.0, -2.0])
    """
    check_tensor(frames, "frames")
    if frames.dim() == 5:
        check_shape(frames, "B N C H W", name="frames")
        outs = [
            register_burst(
                f,
                reference,
                chain=chain,
                refine_to_reference=refine_to_reference,
                generator=generator,
                workers=workers,
                **pair_options,
            )
            for f in frames
        ]
        return BurstRegistration(
            torch.stack([o.H_ref_src for o in outs]),
            torch.stack([o.valid for o in outs]),
            [o.status for o in outs],
            torch.stack([o.n_inliers for o in outs]),
            [o.reference for o in outs],
            [o.anchor for o in outs],
            [o.model for o in outs],
            torch.stack([o.score for o in outs]),
        )
    s = check_shape(frames, "N C H W", name="frames")
    n = s["N"]
    if s["C"] not in (1, 3):
        raise BurstError(f"frames must have 1 or 3 channels, got {s['C']}")
    if n < 2:
        raise BurstError(f"a burst needs at least 2 frames to register, got {n}")
    check_finite(frames, "frames")
    gray = to_gray(frames)
    order = _tonal_order(gray).tolist()
    if reference is None:
        reference = order[(n - 1) // 2]
    if not -n <= reference < n:
        raise BurstError(f"reference index {reference} out of range for {n} frames")
    reference = reference % n
    if chain is None:
        mean = gray.flatten(1).mean(dim=1).clamp_min(1e-3)
        chain = bool(mean.max() / mean.min() > 1.5)
    dev = frames.device
    H_all = torch.full((n, 3, 3), float("nan"), dtype=torch.float64, device=dev)
    H_all[reference] = torch.eye(3, dtype=torch.float64, device=dev)
    valid = torch.zeros(n, dtype=torch.bool, device=dev)
    valid[reference] = True
    status = ["" for _ in range(n)]
    status[reference] = "reference"
    n_inl = torch.full((n,), -1, dtype=torch.long, device=dev)
    anchor = [-1] * n
    models = [""] * n
    models[reference] = "reference"
    score = torch.full((n,), float("nan"), dtype=torch.float64, device=dev)
    score[reference] = 1.0
    fmax = pair_options.get("feature_max_size", 400)
    detector = pair_options.get("detector", "cift_area")
    top_n = pair_options.get("top_n", 1000)
    kps: list[torch.Tensor | None] = [None] * n
    if pair_options.get("matcher", "ncc") == "ncc":  # all frames' points at once, at the feature level
        k = feature_level(tuple(gray.shape[-2:]), pair_options.get("feature_max_size", 400))
        small = downsample(gray, k)
        step = max(1, (1 << 21) // (small.shape[-1] * small.shape[-2]))
        for j in range(0, n, step):
            for t, kp in enumerate(
                detect_keypoints(small[j : j + step], detector, threshold_rel=1e-3, top_n=top_n)
            ):
                kps[j + t] = kp.points

    pos = order.index(reference)
    sequence = []
    for step in range(1, n):
        for p in (pos - step, pos + step):
            if 0 <= p < n:
                sequence.append((p, 1 if p > pos else -1))
    opts = dict(pair_options)
    do_refine = opts.pop("refine", True)
    opts.pop("reference_cache", None)
    opts.pop("check_inputs", None)
    ref_cache: dict = {}
    n_workers = _pair_workers(frames, workers, chain, do_refine, len(sequence))
    if n_workers > 1:  # every pair against the reference: their dense stages run concurrently
        done = _register_pairs_concurrently(
            frames, reference, [order[p] for p, _ in sequence], kps, generator, opts, n_workers
        )
    for p, direction in sequence:
        i = order[p]
        a = reference
        if chain:  # nearest valid neighbour towards the reference in tonal order
            q = p - direction
            while q != pos and not bool(valid[order[q]]):
                q -= direction
            a = order[q]
        anchor[i] = a
        chained = refine_to_reference and a != reference
        if n_workers > 1:
            res = done[i]
        else:
            res = register_pair(
                frames[a : a + 1],
                frames[i : i + 1],
                keypoints_ref=kps[a],
                keypoints_src=kps[i],
                generator=generator,
                refine=do_refine and not chained,
                reference_cache=ref_cache if a == reference else None,
                **opts,
            )
        n_inl[i] = res.n_inliers
        if (
            do_refine and chained
        ):  # the chained estimate, refined (and its model chosen) against the reference
            starts = [H_all[a]]
            if res.ok:
                Hc = H_all[a] @ res.H_ref_src
                starts.insert(0, Hc / Hc[2, 2])
            gr, gi = gray[reference : reference + 1], gray[i : i + 1]
            starts.append(coarse_translation(gr, gi, fmax))
            clip_i = pair_options.get("clip") or auto_clip(
                frames[reference : reference + 1], frames[i : i + 1]
            )
            sel = select_motion_model(
                frames[reference : reference + 1],
                frames[i : i + 1],
                starts,
                model=opts.get("model", "auto"),
                levels=opts.get("refine_levels"),
                iterations=opts.get("refine_iterations", 30),
                degree=opts.get("refine_degree", 5),
                max_points=opts.get("refine_max_points", 60_000),
                min_score=opts.get("min_score", 0.5),
                reference_cache=ref_cache,
                clip=clip_i,
            )
            score[i] = sel.score
            if not sel.ok:
                status[i] = sel.status + ("" if res.ok else f"; features: {res.features}")
                continue
            H, models[i] = sel.H_ref_src, sel.model
        else:
            score[i] = res.score
            if not res.ok:
                status[i] = res.status
                continue
            H = H_all[a] @ res.H_ref_src
            H = H / H[2, 2]
            models[i] = res.model
        why = check_homography(H, tuple(gray.shape[-2:]), **(opts.get("acceptance") or {}))
        if why is not None:
            status[i] = f"failed: {why} (chained)"
            models[i] = ""
            continue
        H_all[i] = H
        valid[i] = True
        status[i] = "ok"
    models = [m if bool(valid[j]) else "" for j, m in enumerate(models)]
    return BurstRegistration(H_all, valid, status, n_inl, reference, anchor, models, score)


def _pair_workers(frames: torch.Tensor, workers: int | None, chain: bool, refine: bool, pairs: int) -> int:
    """How many frame pairs :func:`register_burst` registers at once (1: one after the other)."""
    workers = resolve_workers(workers, frames.device)
    if chain or not refine:  # chained pairs depend on their neighbours' results; no dense stage to share
        return 1
    return min(workers, pairs)


def _register_pairs_concurrently(
    frames: torch.Tensor,
    reference: int,
    idx: list[int],
    kps: list,
    generator: torch.Generator | None,
    opts: dict,
    workers: int,
) -> dict[int, PairRegistration]:
    """:func:`register_pair` of every frame in ``idx`` against the reference, ``workers`` at a time.

    The feature stages (NCC, RANSAC: the generator's draws) run in this thread in ``idx`` order, as
    one after the other would; each pair's dense stage (model selection and refinement, about 80 %
    of the work: thousands of small operations that two threads per operation hardly speed up) then
    goes to a pool of ``workers`` threads, with torch at one thread per operation meanwhile (restored
    after). Every operation thus runs single-threaded, so the result is the one of ``workers=1``
    under ``torch.set_num_threads(1)``, bit for bit, whatever the thread count. The reference's
    pyramid is built once per clip range, before any pair that needs it reads it.
    """
    import inspect
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from srtorch.registration.refine import auto_levels, prime_reference_cache

    sig = inspect.signature(register_pair)
    levels = opts.get("refine_levels")
    levels = auto_levels(tuple(frames.shape[-2:])) if levels is None else levels
    caches: dict = {}
    lock = threading.Lock()

    def dense(kw: dict) -> PairRegistration:
        clip = kw["clip"] if kw["clip"] is not None else auto_clip(kw["rc"], kw["sc"])
        with lock:  # the reference's stacks of this clip range, built once, then only read
            cache = caches.get(tuple(clip))
            if cache is None:
                cache = caches[tuple(clip)] = prime_reference_cache(kw["rc"], levels, tuple(clip), {})
        return _dense_stage(**{**kw, "clip": clip, "reference_cache": cache})

    with one_thread_per_operation(), ThreadPoolExecutor(max_workers=workers) as pool:
        jobs: dict = {}
        for i in idx:
            args = sig.bind(frames[reference : reference + 1], frames[i : i + 1],
                            keypoints_ref=kps[reference], keypoints_src=kps[i], generator=generator,
                            **opts)  # fmt: skip
            args.apply_defaults()
            res, kw = _pair_parts(**args.arguments)
            jobs[i] = res if kw is None else pool.submit(dense, kw)
        return {i: j if isinstance(j, PairRegistration) else j.result() for i, j in jobs.items()}
