"""Choosing the reconstruction path of a burst by leave-one-frame-out prediction (issue 15 item 3).

No one path wins every burst. The MAP solver (robust, preconditioned CG with the calibrated PSF,
the pipeline's default) deconvolves and super-resolves a burst that follows one homography per
frame; the kernel-regression merge of Wronski et al. 2019 (``method="handheld"``) does not
deconvolve but tolerates motion the homographies do not explain (its robustness model rejects
it, local alignment can follow it); MAP *started from* the merge keeps the merge where the data
of the other frames are rejected and sharpens it where they agree (few CG iterations, a robust
re-weighting whose first residuals come from the merge). Which one predicts unseen data best is
the same question :mod:`srtorch.pipelines.calibrate` asks of the PSF width, and it is answered the
same way (Stone 1974): for every candidate path ``P`` and held-out frame ``j``,

``x̂_P^(−j)`` = path ``P`` run on the other frames (on a few textured crops ``k``),
``e_kj(P, σ_p) = Σ_p m_j(p) (y_j(p) − [D C(σ_p) W_j x̂_P^(−j)](p))² / Σ_p m_j(p)`` on crop ``k``,
``E(P) = min_{σ_p} Σ_{k,j} e_kj(P, σ_p) n_kj / Σ_{k,j} n_kj`` (``score="pooled"``, the default; ``n_kj`` the
item's masked pixels), or with ``score="frame_db"`` ``E(P) = exp(mean_{k,j} log min_{σ_p} e_kj(P, σ_p))``:
every (crop, held-out frame) item at its own best ``σ_p``, the mean of the items' PSNR

with ``W_j`` the motion of frame ``j`` (its homography; the local flow of
:func:`srtorch.registration.align_local` when a flow-aware candidate is tried and that flow predicts
the held-out frames of ``"map"`` better than the homographies do, else the flow-aware candidates are
dropped: the same motion for every candidate, so that no path is credited for the yardstick's motion
model), ``σ_p`` taken from
``(0, σ/2, σ)`` for every candidate alike (a merge is not deconvolved: it predicts best through a
narrower PSF than the MAP estimate does; the real-bursts benchmark grants every method its best
σ in the same way; ``"frame_db"``: per item, a held-out frame's apparent blur differing with its
sub-pixel phase under the bilinear warp of the prediction) and ``m_j`` the held-out frame's certainty
times the pixels every model explains. The path with the lowest ``E`` wins; another path replaces the
default MAP only when its error is lower by more than ``margin`` (relative), so ties keep the default.

Candidates (:data:`PATHS`): ``"map"`` (the default solver), ``"handheld"`` (the merge with the
homographies), ``"map_from_handheld"`` (the default solver started from that merge),
``"map_blend"`` (the default solver's estimate where the other frames support it, the merge where
only the reference does: :func:`support_fraction`), ``"handheld_local"`` (the merge with local
alignment on top of the homographies), ``"map_from_handheld_local"``, ``"map_blend_local"`` and
``"map_local"`` (the default solver through the local flow, ``burst_operator(flow_ref_src=)``, its
data weighted by the alignment's tile confidence and re-weighted on its residuals through the flow:
:func:`solve_map_flow`, :data:`MAP_LOCAL_OPTIONS`); ``"map_edge"`` (the default solver with the
edge-preserving prior, :data:`MAP_EDGE_OPTIONS`: the GMRF's differences under a Charbonnier penalty,
:func:`srtorch.solvers.cg.sr_cg` ``edge=`` / ``reweight=``; solved on the crops as ``"map"`` is, with those
options, and so is the final solve when it is chosen; the PSF calibration stays quadratic);
``"map_edge_local"`` (that prior through ``map_local``'s fall-back flow and weights; ``"map_edge"`` where no
tile keeps a local offset).

Crops: the calibration's texture-placed windows (:func:`srtorch.pipelines.calibrate.choose_crops`) and, with
``motion_crop`` (the default) and an ``explained`` map, one more where the homographies explain the burst
worst (:func:`srtorch.pipelines.calibrate.choose_motion_crop`): a moving object the texture-placed crops miss
would leave the flow-aware candidates dropped and the object to the rigid paths.

Why a blend: where the robust weights reject every frame but the reference (a moving object), the
MAP estimate is a single-frame deconvolution under a prior weighted for ``N`` frames, below bicubic
there; the merge (with local flow: from the aligned samples of every frame) is not. Started from the
merge, the MAP solver (CG, preconditioned, 2-3 iterations to its minimiser) ends where it ends from
bicubic: ``map_from_handheld`` differs from ``map`` only through the robust weights' first round.

References:
    M. Stone, "Cross-validatory choice and assessment of statistical predictions", J. R. Stat. Soc.
    B 36(2), 1974. doi:10.1111/j.2517-6161.1974.tb00994.x
    B. Wronski et al., "Handheld multi-frame super-resolution", ACM TOG 38(4), 2019.
    doi:10.1145/3306346.3323024

Convention:
    Frames ``(N, C, h, w)`` on [0, 1], already in the reference's tonal range; ``H_ref_src``
    ``(N, 3, 3)`` in LR pixels (frame -> reference); ``psf`` a Gaussian σ in LR pixels; crops are
    ``(y, x)`` top-left corners in reference LR pixels. Device and dtype follow ``frames``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from srtorch.core.checks import BurstError, ShapeError, check_choice, check_shape

__all__ = [
    "DEFAULT_CANDIDATES",
    "DEFAULT_CHOICE_OPTIONS",
    "MAP_EDGE_OPTIONS",
    "MAP_LOCAL_OPTIONS",
    "PATHS",
    "PATH_CHOICES",
    "PathChoice",
    "PathStage",
    "SCORES",
    "choose_path",
    "path_stage",
    "support_fraction",
]

#: every path :func:`choose_path` can compare
PATHS: tuple[str, ...] = (
    "map", "handheld", "map_from_handheld", "map_blend",
    "handheld_local", "map_from_handheld_local", "map_blend_local", "map_local", "map_edge", "map_edge_local",
)  # fmt: skip
#: the candidates tried by default. Chosen on the tuning set (Kodak-24 photos 1-4, moving-object bursts
#: of ``benchmarks/handheld.py``'s generator, x2, and MDSP alpaca / text; ``benchmarks/choose_paths.py``,
#: ``benchmarks/results/choose.md``): with the flow candidates the choice gave 30.95 dB whole image /
#: 28.71 dB inside the object (always ``map``: 30.89 / 27.88) against 30.94 / 28.24 with the homography
#: ones. ``map_from_handheld`` is left out: CG converges to the same minimiser from the merge
#: (30.884 vs 30.886 dB, held-out errors within 0.01 dB), so it costs a solve and changes nothing.
#: ``map_local`` (session 7, measured with 2 robust rounds and the flow everywhere) was left out then,
#: although it won the synthetic bursts: on the Kodak tuning bursts the choice with it picks it on 3 of
#: 4 (31.48 / 29.78 dB whole / object, against 31.26 / 28.42 without it), on CBSD68 moving-object
#: bursts 27.90 / 25.52 vs 27.34 / 24.47, on the parallax bursts it is picked on 7 of 8; but on the
#: real tuning burst MDSP alpaca the crops rank it first on 2 of 3 held-out runs where the benchmark puts
#: it 2.9 and 0.9 dB below the choice without it (the crops' mis-ranking of alpaca, ``choose.md``).
#: ``map_edge`` (session 7, helper edgechoice) is left out: the crops rank it first on 16 of 18 held-out runs
#: of ``real_bursts --quick`` (×2) and it gains on alpaca (21.94 → 22.75 dB), eia_lr (25.01 → 26.17) and
#: HDR+ (+0.10), but text loses 0.74 dB (29.14 → 28.40; picked on 2 of 3 runs, where the crops put it
#: +0.04 / +0.24 dB ahead of map and the benchmark 1.7 / 0.6 dB behind) and Book / disk 0.05 / 0.04
#: (``benchmarks/results/real_bursts.md``, session 7, ``edgechoice_real_quick.json``). Session 8 (helper
#: crit): most of text's loss is the benchmark's 0.25 σ grid (on a 0.05 grid forced map_edge is −0.11 dB,
#: not −0.86), and with ``score="frame_db"`` the choice keeps map on text (alpaca 22.86 > bicubic 22.80,
#: eia_lr 26.17), but the exposure-diverse synthetic set loses 0.13 dB (302008 −1.57): still out
#: (``choose.md``, session 8).
#: ``map_local`` is in since session 8 (helper flowfb), with the fall-back flow and ``rigid_as_map`` of
#: :data:`MAP_LOCAL_OPTIONS` (``benchmarks/results/handheld.md``, session 8): the choice with it equals the
#: choice without it on every real burst of ``real_bursts --quick`` x2 (Book 24.59, alpaca 21.94, disk 26.10,
#: eia_lr 25.01, text 29.14, HDR+ 36.58 dB; ``real_bursts_s8_flowfb_choice_final.json``) and gains on the
#: synthetic sets: CBSD68 moving-object bursts 27.34 / 24.47 → 27.83 / 25.22 dB (whole / object; picked on
#: 4 of 8), parallax 26.75 / 27.28 / 28.18 → 27.58 / 27.82 / 29.50 (whole / far / near; picked on 7 of 8).
#: ``map_edge`` is in since session 8 (lead), with ``score="frame_db"`` (:data:`DEFAULT_CHOICE_OPTIONS`),
#: after the IMF noise weights: against the same choice without both, ``real_bursts --quick`` x2 Book
#: −0.05, alpaca 21.84 → **22.86** (bicubic 22.80: every real burst now beats bicubic and shift-and-add),
#: disk −0.07, eia_lr +0.98, text ±0, HDR+ +0.09; x3 alpaca +0.62 (now above bicubic), Book −0.09,
#: disk −0.31, text −0.21, eia_lr ±0; ``--synthetic`` equal exposure +2.44 → +2.73 dB over bicubic,
#: exposure-diverse +1.66 → +1.63 (302008, the noisiest, −1.25; 8 of 12 gain or tie); CBSD68 moving
#: +0.08 / +0.01 (whole / object), parallax ±0 (``benchmarks/results/choose.md``, session 8, lead).
#: ``map_edge_local`` is in since session 9 (helper object), with the choice's motion crop
#: (:data:`DEFAULT_CHOICE_OPTIONS` ``motion_crop``) and the calibration's ``motion_crops``: CBSD68
#: moving-object bursts (x2, 8 photos) whole / object over bicubic +1.35 / +0.44 -> +2.39 / +1.43 dB, no
#: burst below bicubic inside the object (was 101085 −1.56); ``real_bursts --quick`` x2 identical on every
#: burst (the same crops, σ and paths on all 18 runs; ``benchmarks/results/handheld.md``, session 9).
DEFAULT_CANDIDATES: tuple[str, ...] = (
    "map", "handheld", "map_blend", "handheld_local", "map_blend_local", "map_local", "map_edge",
    "map_edge_local",
)  # fmt: skip
#: options of the ``map_local`` path (:func:`solve_map_flow` through the local flow): ``robust_rounds``
#: re-weighting rounds on the flow's residuals, ``robust_options`` their ramp
#: (:func:`~srtorch.pipelines.robust.residual_weights`), ``snap`` the motion-boundary refinement of
#: :func:`~srtorch.registration.align_local` used for this path (``None``: the smooth field).
#: On the tuning set (session 7, ``benchmarks/results/choose.md``) 2 rounds gave +0.02 / +0.17 dB
#: (whole / object) on the Kodak moving bursts but −1.72 dB on MDSP alpaca (text equal), so none by
#: default; ``snap=0.25`` lost 0.09 / 0.69 dB on Kodak.
#: ``fallback`` / ``fallback_shift``: :func:`~srtorch.registration.align_local`'s fall-back to the
#: homography in the tiles whose local offset does not lower the tile's SSE by more than that relative
#: drop (or is shorter than ``fallback_shift`` LR px; ``None``: off). Session 8 (helper flowfb,
#: ``benchmarks/results/handheld.md``): chosen on the real tuning bursts MDSP alpaca / eia_lr
#: (``real_bursts`` x2, ``map_local`` − ``map``: no fallback +0.97 / −2.08 dB, 0.3 +0.86 / −0.39,
#: **0.5 +0.84 / +1.25**, 0.7 +0.79 / +1.26) and Kodak-24 moving bursts 1-4 (whole / object: no
#: fallback 31.49 / 30.60, 0.5 31.53 / 30.54); ``fallback_shift`` 0 / 0.15 / 0.3 changed nothing there.
#: ``rigid_as_map``: where that fall-back leaves no tile of any frame on its local offset, the path runs
#: as ``map`` (the same motion, with the robust stage ``map_local`` does not run): on HDR+ (400x300, x2)
#: every tile falls back and ``map_local`` alone was still 0.23 dB below ``map`` (36.35 vs 36.58); on
#: the rigid synthetic set (``real_bursts --synthetic --quick``) it was −0.04 / 0.00 dB (equal / diverse
#: exposure) with the fallback alone and +0.00 / +0.03 with the rule.
MAP_LOCAL_OPTIONS: dict[str, Any] = {
    "robust_rounds": 0, "robust_options": {}, "snap": None,
    "fallback": 0.5, "fallback_shift": 0.15, "rigid_as_map": True,
}  # fmt: skip
#: solver options of the ``map_edge`` path (added to the default solver's, :func:`srtorch.solvers.cg.sr_cg`):
#: the edge-preserving prior as the session-7 prior study chose it on its dev split (``edge=2``, one IRLS
#: re-weighting; ``benchmarks/results/independent.md``). The candidate is dropped where the solve has no
#: difference prior (``prior="ridge"``) to make edge-preserving.
MAP_EDGE_OPTIONS: dict[str, Any] = {"edge": 2.0, "reweight": 1}
#: options of the choice (crops as the calibration's, but larger: the merge and the local
#: alignment need context; ``margin``: relative MSE advantage a path needs to replace ``"map"``.
#: 0: on the tuning set 0 and 0.02 made the same picks on the Kodak bursts, and on MDSP alpaca
#: ``map_blend`` is ahead of ``map`` by only 0.05 dB on the crops but by 0.85 dB in the real-bursts
#: benchmark; where every frame agrees ``map_blend`` is ``map``, so the default loses nothing)
#: ``score``: ``"pooled"`` (sessions 6-7): one ``σ_p`` per candidate, the MSE of every masked pixel of
#: every (crop, held-out frame) item together. ``"frame_db"`` (session 8, helper crit, opt-in): every item
#: at its own best ``σ_p``, the items' PSNR averaged (as the real-bursts benchmark averages its frames');
#: it ranks ``map_edge`` right on the tuning bursts (MDSP text −0.24 / −0.01 / −0.01 dB vs map where
#: pooled said +0.04 / +0.24 ahead; alpaca +0.33 / +0.27 / +0.19) but as the default it lost eia_lr
#: 0.21 dB (25.01 → 24.80) and disk 0.08, and with ``map_edge`` the exposure-diverse synthetic set
#: 0.13 dB (``benchmarks/results/choose.md``, session 8). It is the default since session 8 (lead), with
#: ``map_edge`` among :data:`DEFAULT_CANDIDATES`, once the IMF noise weights (helper expo) had removed most
#: of the exposure-diverse σ over-estimate (see :data:`DEFAULT_CANDIDATES`)
#: ``motion_crop`` (session 9, helper object): one more crop, the textured window the homographies explain
#: worst (:func:`srtorch.pipelines.calibrate.choose_motion_crop`), where at least 10 % of its pixels
#: disagree: the texture-placed crops can miss a moving object (CBSD68 101085, Kodak kodim04), and then the
#: flow-aware candidates are dropped and the object is lost (−1.56 dB on 101085); none is added on any real
#: burst of ``real_bursts --quick``
DEFAULT_CHOICE_OPTIONS: dict[str, Any] = {"crop": 64, "n_crops": 4, "n_heldout": 3, "margin": 0.0,
                                          "score": "frame_db", "motion_crop": True}  # fmt: skip
#: ``score`` of :func:`choose_path`
SCORES: tuple[str, ...] = ("frame_db", "pooled")


@dataclass
class PathChoice:
    """What :func:`choose_path` chose, and why.

    Attributes:
        path: the chosen candidate (one of :data:`PATHS`).
        candidates: the candidates compared, in order (the ``*_local`` ones dropped where the local flow
            predicted the held-out frames worse than the homographies).
        errors: leave-one-frame-out prediction MSE of each candidate (at its best ``σ_p``; with
            ``score="frame_db"`` the geometric mean over the items).
        psnr: the same as PSNR (dB, peak 1).
        predict_sigma: the prediction PSF σ (LR px) that suited each candidate best (``"frame_db"``:
            the mean over the items of each item's best).
        score: how the items were aggregated (:data:`SCORES`).
        motion: the motion of the prediction, ``"homography"`` or ``"flow"``.
        margin: relative MSE advantage required to replace ``"map"``.
        reason: one line saying why.
        crops, crop, heldout: where and on which frames it was measured.
        timings: seconds per candidate and ``"total"``.
    """

    path: str
    candidates: list[str]
    errors: dict[str, float]
    psnr: dict[str, float]
    predict_sigma: dict[str, float]
    motion: str
    margin: float
    reason: str
    crops: list[tuple[int, int]] = field(default_factory=list)
    crop: int = 0
    heldout: list[int] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    score: str = DEFAULT_CHOICE_OPTIONS["score"]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        crit = "leave-one-frame-out prediction MSE"
        if self.score != "pooled":
            crit += f" (score={self.score!r}: the items' mean PSNR, each at its best σ_p)"
        return {
            "path": self.path,
            "criterion": crit,
            "reason": self.reason,
            "candidates": list(self.candidates),
            "mse": {k: float(v) for k, v in self.errors.items()},
            "psnr_db": {k: round(float(v), 3) for k, v in self.psnr.items()},
            "predict_sigma": dict(self.predict_sigma),
            "motion": self.motion,
            "margin": self.margin,
            "crops_yx": [list(c) for c in self.crops],
            "crop": self.crop,
            "heldout": list(self.heldout),
            "timings_s": {k: round(v, 4) for k, v in self.timings.items()},
        }


def _psnr(mse: float) -> float:
    return 10 * math.log10(1.0 / max(mse, 1e-12))


def choose_path(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    *,
    reference: int = 0,
    weights: torch.Tensor | None = None,
    confidence: torch.Tensor | None = None,
    psf: float | None = 1.0,
    candidates: Sequence[str] = DEFAULT_CANDIDATES,
    sr_options: dict[str, Any] | None = None,
    robust: bool = True,
    robust_options: dict[str, Any] | None = None,
    handheld_options: dict[str, Any] | None = None,
    crop: int = DEFAULT_CHOICE_OPTIONS["crop"],
    n_crops: int = DEFAULT_CHOICE_OPTIONS["n_crops"],
    n_heldout: int = DEFAULT_CHOICE_OPTIONS["n_heldout"],
    margin: float = DEFAULT_CHOICE_OPTIONS["margin"],
    score: str = DEFAULT_CHOICE_OPTIONS["score"],
    explained: torch.Tensor | None = None,
    motion_crop: bool = DEFAULT_CHOICE_OPTIONS["motion_crop"],
) -> PathChoice:
    """Choose among reconstruction paths of a burst by leave-one-frame-out prediction.

    See the module docstring for the criterion. The MAP candidates run
    :func:`srtorch.solvers.super_resolve` with ``method="cg"`` and ``sr_options`` (robustly through
    :func:`srtorch.pipelines.robust.robust_super_resolve` with ``robust``), batched over every
    (crop, held-out frame) pair; the merge candidates run
    :func:`srtorch.solvers.wronski2019.merge_Wronski2019` per pair with the noise model of the whole
    reference frame.

    Args:
        frames: ``(N, C, h, w)`` registered frames in the reference's tonal range, ``N >= 3``.
        H_ref_src: ``(N, 3, 3)`` finite LR homographies (frame -> reference).
        scale: integer factor ``F``.
        reference: the reference frame (never held out).
        weights: ``(N, C|1, h, w)`` certainty of the MAP data term (e.g. the hat weights), or ``None``.
        confidence: ``(N, 1, h, w)`` certainty of the merge's samples, or ``None``.
        psf: the camera's Gaussian PSF σ in LR pixels (e.g. calibrated), ``None`` or ``0``: none.
        candidates: paths to compare (:data:`PATHS`; ``"map"`` must be one of them; ``"map_edge"`` is
            dropped when ``sr_options`` has no difference prior).
        sr_options: options of the MAP solve (``cg``; ``lam`` a number), e.g. the pipeline's.
        robust: robust MAP and merge (as the pipeline runs them).
        robust_options: options of the robust stage.
        handheld_options: options of the merge (``kernel``, ``robustness``, ``fill_weight``).
        crop, n_crops, n_heldout: crops (:func:`srtorch.pipelines.calibrate.choose_crops`) and
            held-out frames (spread over the burst).
        margin: a path other than ``"map"`` wins only with an MSE below ``(1 − margin) ×`` map's.
        score: how the (crop, held-out frame) items make one error (:data:`SCORES`): ``"pooled"``
            (default) one ``σ_p`` per candidate, the MSE of every masked pixel of every item together;
            ``"frame_db"`` each item at its own best ``σ_p``, the mean of the items' PSNR (``errors``: the
            geometric mean of their MSE).
        explained: ``(h, w)`` how well the homographies explain the burst on the reference grid
            (:func:`srtorch.pipelines.burst_sr.explained_map`), or ``None``.
        motion_crop: with ``explained``: one more crop, the textured window the homographies explain
            worst (:func:`srtorch.pipelines.calibrate.choose_motion_crop`; none where every window is
            explained), so that a moving object the texture-placed crops miss is seen by the criterion.

    Returns:
        :class:`PathChoice`.

    Raises:
        BurstError: fewer than 3 frames, bad reference. ShapeError: bad shapes. ValueError: NaNs,
        unknown candidates, ``"map"`` not among them, bad options.

    Example:
        >>> from srtorch.pipelines.synthetic import textured_scene
        >>> from srtorch.synth import synthesize_burst
        >>> g = torch.Generator().manual_seed(0)
        >>> sb = synthesize_burst(textured_scene(g, 1, 96), 5, 2, psf=0.5, noise_sigma=0.005, generator=g)
        >>> ch = choose_path(sb.frames[0], sb.H_ref_src[0], 2, psf=0.5, crop=32, n_crops=2,
        ...                  sr_options={"prior": "gmrf", "lam": 1e-3, "max_iter": 3})
        >>> ch.path in ch.candidates, sorted(ch.errors) == sorted(ch.candidates)
        (True, True)
    """
    from srtorch.operators import burst_operator, check_factor
    from srtorch.pipelines.calibrate import check_heldout_burst, choose_crops, choose_motion_crop, crop_burst
    from srtorch.solvers.frontdoor import _psf_kernel, _psf_margin, coverage_mask

    t0 = time.perf_counter()
    ref, H = check_heldout_burst(frames, reference, H_ref_src, min_frames=3, what="choosing a path")
    N, C, h, w = frames.shape
    for name, t in (("weights", weights), ("confidence", confidence)):
        if t is not None:
            check_shape(t, "N c h w", name=name, N=N, h=h, w=w)
            if t.shape[1] not in (1, C) or (name == "confidence" and t.shape[1] != 1):
                raise ShapeError(f"{name} must have {'1' if name == 'confidence' else f'1 or {C}'} "
                                 f"channel(s), got {t.shape[1]}")  # fmt: skip
    cands = list(dict.fromkeys(candidates))
    bad = [c for c in cands if c not in PATHS]
    if bad:
        raise ValueError(f"unknown path(s) {bad}; valid: {', '.join(PATHS)}")
    if "map" not in cands:
        raise ValueError(f"candidates must include 'map' (the default path), got {cands}")
    if not (isinstance(margin, (int, float)) and 0 <= margin < 1):
        raise ValueError(f"margin must be a number in [0, 1), got {margin!r}")
    score_by = check_choice(score, SCORES, "score")
    for name, v, lo in (("crop", crop, 8), ("n_crops", n_crops, 1), ("n_heldout", n_heldout, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    F = check_factor(scale)
    sigma = float(psf) if psf else 0.0
    if not (math.isfinite(sigma) and sigma >= 0):
        raise ValueError(f"psf must be a Gaussian sigma >= 0 in LR pixels or None, got {psf!r}")
    opts = {"prior": "gmrf", "lam": 1e-3, "precondition": "fourier", "max_iter": 3, **(sr_options or {})}
    if isinstance(opts.get("lam"), str):
        raise ValueError(f"lam={opts['lam']!r}: choose_path needs a number (resolve 'auto' first)")
    for k_ in ("track", "tile", "tile_callback", "x0"):  # the crops' solves: no tiling, no progress
        opts.pop(k_, None)
    dt, dev = frames.dtype, frames.device
    if opts.get("prior") not in ("gmrf", "laplacian"):  # nothing to make edge-preserving
        cands = [p for p in cands if p not in ("map_edge", "map_edge_local")]
    opts_edge = {**opts, **MAP_EDGE_OPTIONS}

    # crops and held-out frames, as the calibration's
    c = min(crop, h, w)
    corners = choose_crops(frames[ref], c, n_crops)
    if motion_crop and explained is not None:
        extra = choose_motion_crop(frames[ref], c, explained)
        if extra is not None and extra not in corners:
            corners.append(extra)
    others = [i for i in range(N) if i != ref]
    k = min(n_heldout, len(others))
    pick = torch.linspace(0, len(others) - 1, k).round().long().tolist()
    heldout = [others[i] for i in dict.fromkeys(pick)]
    y, Hc, Wc = crop_burst(frames, H, corners, c, ref, weights)
    conf_c = None if confidence is None else crop_burst(frames, H, corners, c, ref, confidence)[2]
    K, J = y.shape[0], len(heldout)
    B = K * J
    yb = y[:, None].expand(K, J, N, C, c, c).reshape(B, N, C, c, c)
    Hb = Hc[:, None].expand(K, J, N, 3, 3).reshape(B, N, 3, 3).to(dt)
    jj = torch.as_tensor(heldout, device=dev).repeat(K)  # held-out frame of item b (crop-major)
    kk = torch.arange(K, device=dev).repeat_interleave(J)  # crop of item b
    bb = torch.arange(B, device=dev)
    keep = torch.ones(B, N, dtype=dt, device=dev)
    keep[bb, jj] = 0
    base = torch.ones_like(y[:, :, :1]) if Wc is None else Wc.to(dt)
    base_b = base[kk]  # (B, N, Cw, c, c)
    Wb = base_b * keep.view(B, N, 1, 1, 1)

    # motion of the prediction: the local flow when a flow-aware candidate is tried
    local = any(p.endswith("_local") for p in cands)
    flow_src_ref = flow_ref_src = conf_al = None
    if local:
        from srtorch.registration.local import align_local

        ta = time.perf_counter()
        al = align_local(y, ref, H_ref_src=Hc.to(dt))
        flow_src_ref = al.flow_src_ref  # (K, N, 2, c, c)
        flow_ref_src = al.flow_ref_src()
        conf_al = al.confidence_map()  # (K, N, 1, c, c)
        t_align = time.perf_counter() - ta
    timings: dict[str, float] = {} if not local else {"align_local": t_align}

    # the merge's noise model from the whole reference frame (a crop's estimate is noisy)
    from srtorch.solvers.pocs import noise_sigma_Immerkaer1996

    nsig = noise_sigma_Immerkaer1996(frames[ref].detach())
    noise_profile = (torch.zeros_like(nsig), nsig * nsig)

    def merge(flow_items: torch.Tensor | None) -> torch.Tensor:
        from srtorch.solvers.wronski2019 import merge_Wronski2019

        outs = []
        for b in range(B):
            idx = [i for i in range(N) if i != int(jj[b])]
            r = idx.index(ref)
            motion = (
                {"flow": flow_items[int(kk[b])][idx]} if flow_items is not None else {"H_ref_src": Hb[b, idx]}
            )
            out = merge_Wronski2019(
                yb[b, idx], F, reference=r, robust=robust, noise_profile=noise_profile,
                confidence=None if conf_c is None else conf_c[int(kk[b])][idx].to(dt),
                **motion, **(handheld_options or {}),
            )  # fmt: skip
            outs.append(out.image)
        return torch.stack(outs)

    W_map: dict[str, torch.Tensor] = {}

    def solve_map(x0: torch.Tensor | None, key: str) -> torch.Tensor:
        from srtorch.solvers import super_resolve

        o = opts_edge if key == "map_edge" else opts
        if robust:
            from srtorch.pipelines.robust import robust_super_resolve

            res, rw, _ = robust_super_resolve(
                yb, Hb, F, weights=Wb, reference=ref, method="cg", psf=sigma or None, x0=x0, tile=0,
                **(robust_options or {}), **o,
            )  # fmt: skip
            W_map[key] = Wb * rw
        else:
            res = super_resolve(yb, Hb, F, psf=sigma or None, method="cg", weights=Wb, reference=ref,
                                x0=x0, tile=0, **o)  # fmt: skip
            W_map[key] = Wb
        return res.x

    def blend(merged: torch.Tensor) -> torch.Tensor:
        if "map" not in X:
            X["map"] = solve_map(None, "map")
        f = support_fraction(W_map["map"], Hb, F, sigma, ref, (F * c, F * c))
        return f * X["map"] + (1 - f) * merged

    X: dict[str, torch.Tensor] = {}
    al_ml = None  # map_local's own (fall-back) alignment of the crops, shared with map_edge_local
    for p in cands:
        tp = time.perf_counter()
        if p in ("map", "map_edge"):
            X[p] = X[p] if p in X else solve_map(None, p)
        elif p == "map_local":
            fl_ml, conf_ml = flow_ref_src, conf_al
            if MAP_LOCAL_OPTIONS.get("fallback") is not None:  # map_local's own flow (the yardstick's stays)
                al_ml = align_local(y, ref, H_ref_src=Hc.to(dt), **_map_local_align_options())
                fl_ml, conf_ml = al_ml.flow_ref_src(), al_ml.confidence_map()
            if al_ml is not None and _no_local_motion(al_ml):  # the pipeline would run map: so does this
                X[p] = X["map"] if "map" in X else solve_map(None, "map")
            else:
                X[p] = solve_map_flow(yb, fl_ml[kk].to(dt), Wb * conf_ml[kk].to(dt), F, sigma, ref, opts,
                                      H_ref_src=Hb, **_map_local_solve_options()).x  # fmt: skip
        elif p == "map_edge_local":  # map_local's flow and weights, map_edge's prior
            if al_ml is None and MAP_LOCAL_OPTIONS.get("fallback") is not None:
                al_ml = align_local(y, ref, H_ref_src=Hc.to(dt), **_map_local_align_options())
            if al_ml is None:
                fl_e, conf_e = flow_ref_src, conf_al
            else:
                fl_e, conf_e = al_ml.flow_ref_src(), al_ml.confidence_map()
            if al_ml is not None and _no_local_motion(al_ml):  # the pipeline would run map_edge
                X[p] = X["map_edge"] if "map_edge" in X else solve_map(None, "map_edge")
            else:
                X[p] = solve_map_flow(yb, fl_e[kk].to(dt), Wb * conf_e[kk].to(dt), F, sigma, ref, opts_edge,
                                      H_ref_src=Hb, **_map_local_solve_options()).x  # fmt: skip
        elif p in ("handheld", "handheld_local"):
            X[p] = X[p] if p in X else merge(flow_src_ref if p == "handheld_local" else None)
        else:
            src = "handheld_local" if p.endswith("_local") else "handheld"
            if src not in X:
                X[src] = merge(flow_src_ref if src == "handheld_local" else None)
            X[p] = solve_map(X[src], p) if p.startswith("map_from_") else blend(X[src])
        timings[p] = time.perf_counter() - tp

    # predict the held-out frame of every item, for every candidate and prediction σ
    hr = (F * c, F * c)
    sig_p = sorted({0.0, round(sigma / 2, 4), round(sigma, 4)})
    Hj = Hb[bb, jj][:, None]  # (B, 1, 3, 3)
    kmax = _psf_kernel(max(sig_p) or None, F, dt, dev)
    cov = coverage_mask(Hj, (c, c), hr, F, _psf_margin(kmax)).to(dt)[:, 0]  # (B, 1, c, c)
    mask = cov * base_b[bb, jj]
    y_out = yb[bb, jj]  # (B, C, c, c)
    if not float(mask.sum()) > 0:
        raise BurstError("choose_path: no held-out pixel is explained by the other frames (frames do not "
                         "overlap the reference crops)")  # fmt: skip
    fl_j = None if flow_ref_src is None else flow_ref_src[kk, jj][:, None].to(dt)  # (B, 1, 2, c, c)

    denom = float(mask.sum()) * (C if mask.shape[1] == 1 else 1)
    # frame_db: the masked pixel count of every item (items without one, outside the other frames, left out)
    count = mask.flatten(1).sum(1).double() * (C if mask.shape[1] == 1 else 1)
    live = count > 0
    sig_t = torch.as_tensor(sig_p, dtype=torch.float64)

    def score(flow_j: torch.Tensor | None, paths: list[str]) -> tuple[dict[str, float], dict[str, float]]:
        errs: dict[str, float] = {}
        sig_best: dict[str, float] = {}
        sse: dict[str, list[torch.Tensor]] = {p: [] for p in paths}  # frame_db: per σ_p, (B,) masked SSE
        for s in sig_p:
            kern = _psf_kernel(s or None, F, dt, dev)
            if flow_j is None:
                op = burst_operator(Hj, F, kern, hr)
            else:
                op = burst_operator(None, F, kern, hr, flow_ref_src=flow_j)
            for p in paths:
                r = op.A(X[p].to(dt))[:, 0] - y_out
                if score_by == "frame_db":
                    sse[p].append((mask * r.square()).flatten(1).sum(1).double())
                    continue
                e = float((mask * r.square()).sum().double()) / denom  # pooled
                if p not in errs or e < errs[p]:
                    errs[p], sig_best[p] = e, s
        if score_by == "frame_db":  # every item at its own best σ_p, the mean of the items' PSNR
            for p in paths:
                e_min, k_ = (torch.stack(sse[p])[:, live] / count[live]).min(0)  # (items,)
                errs[p] = float(e_min.clamp(min=1e-12).log().mean().exp())  # 10^(−mean PSNR / 10)
                sig_best[p] = round(float(sig_t[k_].mean()), 4)
        return errs, sig_best

    errors, best_sig = score(None, cands)
    motion = "homography"
    if fl_j is not None:
        # the flow is the yardstick only where it predicts the held-out frames better than the
        # homographies do (a periodic chart can make the tiles match the wrong period)
        e_flow, s_flow = score(fl_j, cands)
        if e_flow["map"] < errors["map"]:
            errors, best_sig, motion = e_flow, s_flow, "flow"
        else:
            cands = [p for p in cands if not p.endswith("_local")]
            errors = {p: errors[p] for p in cands}
            best_sig = {p: best_sig[p] for p in cands}
    e_map = errors["map"]
    best = min(cands, key=lambda p: (errors[p], cands.index(p)))
    path = best if best == "map" or errors[best] < (1 - margin) * e_map else "map"
    ps = {p: _psnr(e) for p, e in errors.items()}
    if path == "map":
        why = "map predicts held-out frames best" if best == "map" else (
            f"{best} is ahead by {ps[best] - ps['map']:+.2f} dB, within the margin {margin}: the default kept"
        )
    else:
        why = f"{path} predicts held-out frames {ps[path] - ps['map']:+.2f} dB better than map"
    timings["total"] = time.perf_counter() - t0
    return PathChoice(
        path=path, candidates=cands, errors=errors, psnr=ps, predict_sigma=best_sig,
        motion=motion, margin=float(margin), reason=why,
        crops=[(int(a), int(b)) for a, b in corners], crop=c, heldout=heldout, timings=timings,
        score=score_by,
    )  # fmt: skip


def solve_map_flow(
    frames: torch.Tensor,
    flow_ref_src: torch.Tensor,
    weights: torch.Tensor | None,
    scale: int,
    psf: float | None,
    reference: int,
    sr_options: dict[str, Any],
    *,
    H_ref_src: torch.Tensor | None = None,
    robust_rounds: int = 0,
    robust_options: dict[str, Any] | None = None,
) -> torch.Tensor:
    """The default solver (``cg``) through a per-pixel motion: ``y_i = D C W(flow_i) x``.

    With ``robust_rounds`` the solve is re-weighted that many times (IRLS): the residuals of every frame
    through the flow, ``y_i − D C W(flow_i) x``, give :func:`srtorch.pipelines.robust.residual_weights`
    (``robust_options``: its ``k_low``, ``k_high``, ``sigma_min``, ``dilate``), which multiply
    ``weights``, and CG restarts from the previous estimate. Where the flow is wrong (occlusions, a
    motion boundary the smooth field blurs) the residuals are large and those samples drop out.

    Args:
        frames: ``(B, N, C, h, w)``.
        flow_ref_src: ``(B, N, 2, h, w)`` motion on each frame's grid in LR pixels
            (:meth:`srtorch.registration.LocalAlignment.flow_ref_src`).
        weights: ``(B, N, C|1, h, w)`` data weights (e.g. certainty × alignment confidence), or ``None``.
        scale, psf, reference: factor, Gaussian PSF σ (LR px) or ``None``, the initial estimate's frame.
        sr_options: options of :func:`srtorch.solvers.cg.sr_cg` (``lam`` a number, ``prior``...).
        H_ref_src: the homographies the flow refines, for the coverage mask (pixels that see outside the
            reference get weight 0), or ``None``.
        robust_rounds: re-weighting rounds after the first solve (0: none).
        robust_options: options of :func:`~srtorch.pipelines.robust.residual_weights`.

    Returns:
        The solver's :class:`~srtorch.solvers._loop.SRResult` (``x`` ``(B, C, F h, F w)``).
    """
    from srtorch.operators import burst_operator, upsample_to_hr
    from srtorch.solvers import SOLVERS
    from srtorch.solvers.frontdoor import _psf_kernel, _psf_margin, coverage_mask

    if isinstance(robust_rounds, bool) or not isinstance(robust_rounds, int) or robust_rounds < 0:
        raise ValueError(f"robust_rounds must be an integer >= 0, got {robust_rounds!r}")
    ro = dict(robust_options or {})
    bad = sorted(set(ro) - {"k_low", "k_high", "sigma_min", "dilate"})
    if bad:
        raise TypeError(f"unknown robust option(s) {bad}; valid: k_low, k_high, sigma_min, dilate")
    B, N, C, h, w = frames.shape
    hr = (scale * h, scale * w)
    k = _psf_kernel(psf or None, scale, frames.dtype, frames.device)
    op = burst_operator(None, scale, k, hr, flow_ref_src=flow_ref_src.to(frames.dtype))
    W = torch.ones_like(frames[:, :, :1]) if weights is None else weights.to(frames.dtype)
    if H_ref_src is not None:
        W = W * coverage_mask(H_ref_src, (h, w), hr, scale, _psf_margin(k)).to(W)
    x0 = upsample_to_hr(frames[:, reference], scale)
    opts = {k_: v for k_, v in sr_options.items()
            if k_ not in ("track", "tile", "tile_callback", "interpolation", "x0")}  # fmt: skip
    res = SOLVERS["cg"](op, frames, x0, weights=W, **opts)
    if robust_rounds:
        from srtorch.pipelines.robust import residual_weights

        valid = (W > 0).to(frames.dtype)
        for _ in range(robust_rounds):
            with torch.no_grad():
                Ax = res.info.get("Ax")
                pred = Ax if isinstance(Ax, torch.Tensor) and Ax.shape == frames.shape else op.A(res.x)
                rw = residual_weights((frames - pred) * valid, valid=valid, reference=reference, **ro)
            res = SOLVERS["cg"](op, frames, res.x.detach(), weights=W * rw, **opts)
    return res


def support_fraction(
    weights: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    psf: float | None,
    reference: int,
    hr_size: tuple[int, int],
) -> torch.Tensor:
    """How much of the data behind each HR pixel comes from frames other than the reference, in [0, 1].

    ``f = Σ_{i≠ref} Aᵢᵀ wᵢ / ((n − 1) A_refᵀ w_ref)`` (``Aᵢ`` the frame's forward model, ``wᵢ`` its final
    data weights averaged over channels, ``n`` the frames with any weight), clipped to [0, 1]: 1 where
    every other frame contributes as fully as the reference, 0 where the robust weights left the
    reference alone (a moving object).

    Args:
        weights: ``(B, N, C|1, h, w)`` final data weights (certainty × robust weights).
        H_ref_src: ``(B, N, 3, 3)`` / ``(N, 3, 3)`` LR homographies.
        scale, psf, reference, hr_size: the model (``psf`` a Gaussian σ in LR pixels or ``None``).

    Returns:
        ``(B, 1, H, W)``.

    Example:
        >>> w = torch.ones(1, 3, 1, 8, 8); w[0, 1:, :, :, :4] = 0  # the left half: reference only
        >>> f = support_fraction(w, torch.eye(3).repeat(3, 1, 1), 2, None, 0, (16, 16))
        >>> round(float(f[0, 0, 8, 2]), 3), round(float(f[0, 0, 8, 12]), 3)
        (0.0, 1.0)
    """
    from srtorch.operators import burst_operator
    from srtorch.solvers.frontdoor import _psf_kernel

    w = weights.mean(2, keepdim=True)
    B, N = w.shape[:2]
    Hs = H_ref_src if H_ref_src.dim() == 4 else H_ref_src[None].expand(B, N, 3, 3)
    kernel = _psf_kernel(psf or None, scale, w.dtype, w.device)
    # one frame at a time: the whole burst's adjoint holds N HR-sized frames and sampling grids at once
    # (about 11 GiB for 8 x 12 MP frames at x2, which ran the 12 MP pipeline out of 24 GiB)
    u_all = u_ref = None
    for i in range(N):
        u_i = burst_operator(Hs[:, i : i + 1].to(w.dtype), scale, kernel, hr_size).A_adjoint(w[:, i : i + 1])
        u_all = u_i if u_all is None else u_all.add_(u_i)
        if i == reference:
            u_ref = u_i.clone()
    n_other = ((w.flatten(2).amax(2) > 0).sum(1) - 1).clamp(min=1).to(w.dtype).view(B, 1, 1, 1)
    f = (u_all - u_ref) / (n_other * u_ref).clamp(min=1e-6)
    return f.clamp(0, 1)


#: the paths whose final solve runs through the local flow (:func:`solve_path`)
FLOW_SOLVE_PATHS: tuple[str, ...] = ("map_local", "map_edge_local")
#: ``path`` of :func:`srtorch.pipelines.burst_sr.enhance_burst`: ``"auto"`` chooses by
#: :func:`choose_path`, the others force one path
PATH_CHOICES: tuple[str, ...] = ("auto", *PATHS)


@dataclass
class PathStage:
    """What :func:`path_stage` hands back to the pipeline."""

    path: str
    choice: PathChoice | None = None
    x0: torch.Tensor | None = None  # (1, C, F h, F w): the MAP start of ``map_from_handheld*``
    merged: torch.Tensor | None = None  # (1, C, F h, F w): the merge ``map_blend*`` blends in
    alignment: Any = None  # the LocalAlignment of the ``*_local`` paths
    flow: torch.Tensor | None = None  # (N, 2, h, w) local flow of the ``*_local`` paths
    skipped: str | None = None
    sr_options: dict[str, Any] = field(default_factory=dict)  # solver options the path adds (``map_edge``)
    note: str | None = None  # e.g. map_local run as map (its flow fell back to the homographies everywhere)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"path": self.path}
        if self.choice is not None:
            d.update(self.choice.to_dict())
        if self.sr_options:
            d["solver_options"] = dict(self.sr_options)
        if self.skipped is not None:
            d["skipped"] = self.skipped
        if self.note is not None:
            d["note"] = self.note
        return d


def path_stage(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    reference: int,
    *,
    path: str,
    psf: Any,
    weights: torch.Tensor | None,
    confidence: torch.Tensor | None,
    sr_options: dict[str, Any],
    robust: bool,
    robust_options: dict[str, Any] | None,
    options: dict[str, Any] | None,
    timings: dict[str, float],
    skip_reason: str | None = None,
    explained: torch.Tensor | None = None,
) -> PathStage:
    """The path stage of :func:`~srtorch.pipelines.burst_sr.enhance_burst` (mapped, used frames).

    ``path="auto"`` runs :func:`choose_path` (``options``: its keyword arguments, e.g.
    ``candidates``, ``margin``, ``crop``); a forced path skips the choice. Then the merge the
    chosen path starts from (``map_from_handheld*``: ``x0``) and the local flow (``*_local``) are
    computed on the whole frames; ``map_edge`` hands its solver options (:data:`MAP_EDGE_OPTIONS`) to the
    final solve (``PathStage.sr_options``). Bursts with fewer than 3 frames or an explicit PSF kernel keep
    ``"map"``, and so do bursts the PSF calibration skipped (``skip_reason``, e.g. frames smaller than
    its crop: too small to choose on either). Times go into ``timings["path_choice"]`` and
    ``timings["path_prepare"]``.
    """
    check_choice(path, PATH_CHOICES, "path")
    opts = dict(options or {})
    valid = {"candidates", "margin", "crop", "n_crops", "n_heldout", "score", "handheld_options",
             "motion_crop"}  # fmt: skip
    bad = sorted(set(opts) - valid)
    if bad:
        raise TypeError(f"unknown path option(s) {bad}; valid: candidates, margin, crop, n_crops, n_heldout, "
                        "score, handheld_options, motion_crop")  # fmt: skip
    sigma = 0.0 if psf is None else (float(psf) if isinstance(psf, (int, float)) else None)
    if path == "map":
        return PathStage("map")
    n = frames.shape[0]
    if path == "auto":
        why = None
        if skip_reason is not None:
            why = f"not calibrated ({skip_reason})"
        elif n < 3:
            why = f"{n} usable frame(s): a choice needs 3 (one held out)"
        elif sigma is None:
            why = "an explicit PSF kernel: the paths are compared with a Gaussian PSF only"
        if why is not None:
            return PathStage("map", skipped=why)
        note = _untiled_candidates_dropped(opts, frames.shape[-2:], scale, sr_options)
        tc = time.perf_counter()
        ch = choose_path(
            frames, H_ref_src, scale, reference=reference, weights=weights, confidence=confidence,
            psf=sigma, sr_options=sr_options, robust=robust, robust_options=robust_options,
            explained=explained, **opts,
        )  # fmt: skip
        timings["path_choice"] = time.perf_counter() - tc
        chosen = ch.path
    else:
        ch, chosen, note = None, path, None
    st = PathStage(chosen, choice=ch, note=note)
    if chosen == "map":
        return st
    if chosen in ("map_edge", "map_edge_local"):
        st.sr_options = dict(MAP_EDGE_OPTIONS)
        if chosen == "map_edge":
            return st
    tp = time.perf_counter()
    if chosen.endswith("_local"):
        from srtorch.registration.local import align_local

        flow_solve = chosen in FLOW_SOLVE_PATHS
        ml = _map_local_align_options() if flow_solve else {}
        st.alignment = align_local(frames, reference, H_ref_src=H_ref_src.to(frames.dtype), **ml)
        st.flow = st.alignment.flow_src_ref
        if flow_solve and _no_local_motion(st.alignment):  # the homographies' model: the rigid path
            timings["path_prepare"] = time.perf_counter() - tp
            rigid = chosen.removesuffix("_local")
            why = f"every tile fell back to the homography: the {rigid} path (same motion, robust stage) ran"
            return PathStage(rigid, choice=ch, note=f"{chosen}: {why}", sr_options=dict(st.sr_options))
    if chosen.startswith("map_") and chosen not in FLOW_SOLVE_PATHS:
        from srtorch.solvers.wronski2019 import merge_Wronski2019

        motion = {"flow": st.flow} if st.flow is not None else {"H_ref_src": H_ref_src.to(frames.dtype)}
        out = merge_Wronski2019(frames, scale, reference=reference, robust=robust, confidence=confidence,
                                **motion, **opts.get("handheld_options", {}))  # fmt: skip
        if chosen.startswith("map_from_"):
            st.x0 = out.image[None]
        else:
            st.merged = out.image[None]
    timings["path_prepare"] = time.perf_counter() - tp
    return st


def solve_path(
    stage: PathStage, frames: torch.Tensor, weights: torch.Tensor, H_ref_src: torch.Tensor, scale: int,
    psf: Any, reference: int, sr_options: dict[str, Any],
) -> Any:  # fmt: skip
    """The ``map_local`` solve of the pipeline on the mapped, used frames (its ``SRResult``)."""
    al = stage.alignment
    conf = al.confidence_map().to(frames.dtype)
    return solve_map_flow(
        frames[None], al.flow_ref_src()[None], (weights.to(frames.dtype) * conf)[None], scale,
        None if psf is None else float(psf), reference, sr_options, H_ref_src=H_ref_src[None],
        **_map_local_solve_options(),
    )  # fmt: skip


def _map_local_solve_options() -> dict[str, Any]:
    """The :func:`solve_map_flow` keywords of :data:`MAP_LOCAL_OPTIONS`."""
    return {"robust_rounds": int(MAP_LOCAL_OPTIONS.get("robust_rounds", 0)),
            "robust_options": dict(MAP_LOCAL_OPTIONS.get("robust_options") or {})}  # fmt: skip


def _no_local_motion(al: Any) -> bool:
    """Whether ``map_local`` should run as ``map``: with ``MAP_LOCAL_OPTIONS["rigid_as_map"]``, the fallback
    (``MAP_LOCAL_OPTIONS["fallback"]``) left no tile of any frame on its local offset, so the flow is the
    homographies' and the map path (the same motion model, with its robust stage) is the path to run."""
    kept = al.tile_local
    return bool(MAP_LOCAL_OPTIONS.get("rigid_as_map")) and kept is not None and not bool(kept.any())


def _map_local_align_options() -> dict[str, Any]:
    """The :func:`~srtorch.registration.align_local` keywords of :data:`MAP_LOCAL_OPTIONS`."""
    return {"snap": MAP_LOCAL_OPTIONS.get("snap"), "fallback": MAP_LOCAL_OPTIONS.get("fallback"),
            "fallback_shift": float(MAP_LOCAL_OPTIONS.get("fallback_shift", 0.15))}  # fmt: skip


def _untiled_candidates_dropped(
    opts: dict[str, Any], lr_size: Any, scale: int, sr_options: Any
) -> str | None:
    """Drop :data:`FLOW_SOLVE_PATHS` from ``opts["candidates"]`` when the final solve would tile.

    Their solve through the local flow does not tile; on frames that :func:`~srtorch.solvers.super_resolve`
    tiles (:func:`~srtorch.solvers.frontdoor.resolve_tile`) it would hold the whole burst at the HR size
    (8 x 12 MP at x2 ran out of 24 GiB). Returns the note for the report, or ``None``.
    """
    from srtorch.solvers.frontdoor import resolve_tile

    hr = (int(scale) * int(lr_size[0]), int(scale) * int(lr_size[1]))
    if resolve_tile((sr_options or {}).get("tile"), hr) == 0:
        return None
    cands = list(opts.get("candidates", DEFAULT_CANDIDATES))
    dropped = [c for c in cands if c in FLOW_SOLVE_PATHS]
    if not dropped:
        return None
    opts["candidates"] = [c for c in cands if c not in FLOW_SOLVE_PATHS]
    size = f"{hr[1]}x{hr[0]}"
    return f"{', '.join(dropped)} left out: the solve through the local flow does not tile ({size} output)"


def finish_path(
    stage: PathStage, x: torch.Tensor, weights: torch.Tensor, H_ref_src: torch.Tensor, scale: int, psf: Any,
    reference: int,
) -> torch.Tensor:  # fmt: skip
    """The MAP estimate ``x`` ``(1, C, H, W)`` after the solve, blended with the merge (``map_blend*``).

    ``weights`` ``(N, C|1, h, w)``: the solve's final data weights (certainty × robust weights).
    """
    if stage.merged is None:
        return x
    sigma = 0.0 if psf is None else float(psf)
    f = support_fraction(weights[None], H_ref_src, scale, sigma, reference, tuple(x.shape[-2:]))
    return f * x + (1 - f) * stage.merged.to(x)
