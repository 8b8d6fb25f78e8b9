"""Self-calibration of the PSF width and the prior weight from the burst itself (leave-one-frame-out).

A user never knows the point-spread function of their camera, and the prior weight that suits one
burst over-smooths another. Both are chosen per burst the way a statistician chooses a smoothing
parameter: by how well the reconstruction predicts data it has not seen (cross-validation; Stone 1974,
Wahba 1990). For a candidate setting ``θ = (σ, λ)`` and a held-out frame ``j``,

``x̂_θ^(−j) = argmin_x ½ Σ_{i ≠ j} (y_i − H_i(σ) x)ᵀ W_i (y_i − H_i(σ) x) + λ κ R(x)``

is reconstructed from the other frames (the pipeline's solver, few iterations), pushed through the
forward model of frame ``j`` and compared with the real frame:

``E(θ) = Σ_j Σ_p m_j(p) (y_j(p) − [H_j(σ) x̂_θ^(−j)](p))² / Σ_j Σ_p m_j(p)``

(``m_j``: certainty of ``y_j`` times the pixels the model explains for every ``σ`` tried). A PSF that is
too narrow leaves aliasing the other frames cannot explain; one too wide makes the solver invent
detail that does not carry over to a new sub-pixel phase. Frame ``j`` sees the scene at a sub-pixel
phase the reconstruction did not, so only a correct model of the blur predicts it. The prediction
error ``E`` is computed on a few textured crops spread over the frame, every (crop, held-out frame)
pair one item of one batched solve, so one candidate costs one small solve.

``σ`` is chosen on a grid (:data:`DEFAULT_SIGMAS`, LR pixels) and refined by a parabola through the
best grid point and its neighbours; then, optionally, ``λ`` on a grid of factors of its starting value
(``lam_factors``) at that ``σ``, and ``σ`` once more around its value at the chosen ``λ`` (a coordinate
descent: a heavier prior smooths like a wider PSF, so the two trade off). Or (``lam_grid``) the pair
jointly: the σ grid at every factor of a small ``λ`` grid, the best cell, then a parabola along each
axis through it (the weight the reconstruction will use is the one σ was chosen at, so σ does not
absorb a wrong prior weight). The result records the choice and the prediction-error curves.

The reference frame is never held out (every reconstruction starts from its interpolation, as the
pipeline's does), so a burst needs at least 2 frames.

References:
    M. Stone, "Cross-validatory choice and assessment of statistical predictions", J. R. Stat. Soc.
    B 36(2), 1974. doi:10.1111/j.2517-6161.1974.tb00994.x
    G. Wahba, *Spline Models for Observational Data*, SIAM, 1990, chapter 4. doi:10.1137/1.9781611970128

Convention:
    Frames ``(N, C, h, w)`` on [0, 1] (already in the reference's tonal range); ``H_ref_src``
    ``(N, 3, 3)`` in LR pixels maps frame pixels to reference pixels; ``σ`` is the Gaussian PSF's
    standard deviation in **LR** pixels (``0``: no optical blur beyond the sensor's own sampling);
    crops are ``(y, x)`` top-left corners in reference LR pixels.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from srtorch.core.checks import BurstError, ShapeError, check_finite, check_shape

__all__ = [
    "DEFAULT_CROP",
    "DEFAULT_HELDOUT",
    "DEFAULT_N_CROPS",
    "DEFAULT_SIGMAS",
    "Calibration",
    "calibrate_burst",
    "choose_crops",
    "choose_motion_crop",
    "crop_burst",
]

#: the PSF widths tried (Gaussian σ in LR pixels; 0 = no optical blur)
DEFAULT_SIGMAS: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
#: LR side of a calibration crop
DEFAULT_CROP = 48
#: how many crops (spread over the frame: one per cell of a near-square grid, the most textured)
DEFAULT_N_CROPS = 4
#: how many frames are held out in turn (spread over the burst; never the reference)
DEFAULT_HELDOUT = 3


@dataclass
class Calibration:
    """What :func:`calibrate_burst` chose, and why.

    Attributes:
        psf_sigma: the chosen PSF σ in LR pixels (``0``: no optical blur).
        lam: the chosen prior weight (``lam_factors`` given), else the starting weight.
        sigmas: the σ grid tried.
        sigma_errors: leave-one-frame-out prediction MSE at each σ (at the starting ``lam``).
        lams: the weights tried at the chosen σ (empty without ``lam_factors``).
        lam_errors: prediction MSE at each of ``lams``.
        sigmas_refine, sigma_refine_errors: with ``lam_factors`` and ``refine``: σ tried again at the
            chosen weight (the best σ and half a grid step either side) and their errors.
        lam_grid: with ``lam_grid``: the weights of the joint grid (``lam`` times the factors).
        grid_errors: with ``lam_grid``: prediction MSE ``[i][k]`` at ``lam_grid[i]``, ``sigmas[k]``
            (``sigma_errors`` is then the row of the chosen weight).
        lam_start: the starting weight (``lam`` given, e.g. the pipeline's noise law).
        lam_source: ``"loo"`` (chosen here) or ``"given"`` (the starting weight kept).
        crops: ``(y, x)`` top-left LR corners of the crops in the reference.
        crop: crop side (LR pixels).
        heldout: the frames held out in turn.
        method: the solver, ``options``: its options.
        timings: seconds (``"sigma"``, ``"lam"``, ``"total"``).
        lam_scale: the fraction of the final solve's prior weight the criterion's solves used (set by
            the pipeline's :func:`~srtorch.pipelines.burst_sr.calibrate_psf`; ``None`` here).
    """

    psf_sigma: float
    lam: float | None
    sigmas: list[float]
    sigma_errors: list[float]
    lams: list[float] = field(default_factory=list)
    lam_errors: list[float] = field(default_factory=list)
    sigmas_refine: list[float] = field(default_factory=list)
    sigma_refine_errors: list[float] = field(default_factory=list)
    lam_grid: list[float] = field(default_factory=list)
    grid_errors: list[list[float]] = field(default_factory=list)
    lam_start: float | None = None
    lam_source: str = "given"
    crops: list[tuple[int, int]] = field(default_factory=list)
    crop: int = 0
    heldout: list[int] = field(default_factory=list)
    method: str = "cg"
    options: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    lam_scale: float | None = None

    @property
    def psf(self) -> float | None:
        """The ``psf`` argument of the solvers: ``psf_sigma``, or ``None`` for ``σ = 0``."""
        return self.psf_sigma if self.psf_sigma > 0 else None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (the chosen values and both prediction-error curves)."""
        return {
            "psf_sigma": self.psf_sigma,
            "lam": self.lam,
            "lam_start": self.lam_start,
            "lam_source": self.lam_source,
            "lam_scale": self.lam_scale,
            "criterion": "leave-one-frame-out prediction MSE",
            "sigma_curve": {"sigma": list(self.sigmas), "mse": list(self.sigma_errors)},
            "lam_curve": {"lam": list(self.lams), "mse": list(self.lam_errors)},
            "sigma_refine_curve": {"sigma": list(self.sigmas_refine), "mse": list(self.sigma_refine_errors)},
            "grid": {
                "lam": list(self.lam_grid),
                "sigma": list(self.sigmas),
                "mse": [list(r) for r in self.grid_errors],
            },
            "crops_yx": [list(c) for c in self.crops],
            "crop": self.crop,
            "heldout": list(self.heldout),
            "method": self.method,
            "options": {k: v for k, v in self.options.items() if isinstance(v, (int, float, str, bool))},
            "timings_s": {k: round(v, 4) for k, v in self.timings.items()},
        }


# ----------------------------------------------------------------------------- crops


def _gradient_energy(reference: torch.Tensor) -> torch.Tensor:
    """``(h, w)`` squared forward differences of the channel mean of ``reference`` ``(C, h, w)``."""
    g = reference.mean(0)
    e = torch.zeros_like(g)
    e[:, :-1] += (g[:, 1:] - g[:, :-1]).square()
    e[:-1, :] += (g[1:, :] - g[:-1, :]).square()
    return e


def _window_corners(h: int, w: int, crop: int, margin: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Candidate window corners ``(ty, tx)``: a stride of ``crop // 4``, ``margin`` inside where it fits."""
    stride = max(1, crop // 4)
    my = min(margin, (h - crop) // 2)
    mx = min(margin, (w - crop) // 2)
    return torch.arange(my, h - crop - my + 1, stride), torch.arange(mx, w - crop - mx + 1, stride)


def _window_sums(a: torch.Tensor, ty: torch.Tensor, tx: torch.Tensor, crop: int) -> torch.Tensor:
    """``(len(ty), len(tx))`` sums of ``a`` ``(h, w)`` over the ``crop × crop`` windows (float64)."""
    cs = torch.cumsum(torch.cumsum(torch.nn.functional.pad(a, (1, 0, 1, 0)).double(), 0), 1)
    return (cs[ty[:, None] + crop, tx[None] + crop] - cs[ty[:, None], tx[None] + crop]
            - cs[ty[:, None] + crop, tx[None]] + cs[ty[:, None], tx[None]])  # fmt: skip


def choose_crops(
    reference: torch.Tensor, crop: int, n_crops: int, *, margin: int = 8, weight: torch.Tensor | None = None
) -> list[tuple[int, int]]:
    """Top-left corners ``(y, x)`` of ``n_crops`` textured ``crop × crop`` windows spread over a frame.

    The frame is cut into a near-square grid of ``n_crops`` cells; in each cell, the window (corners on
    a stride of ``crop // 4``, at least ``margin`` pixels inside the frame where it fits) whose centre
    lies in the cell and whose mean squared gradient of the channel mean is largest. Deterministic.
    A frame smaller than ``crop`` gives one window at (0, 0) (the caller clips ``crop``).

    Args:
        reference: ``(C, h, w)`` frame.
        crop: window side (LR pixels).
        n_crops: how many windows (at most; cells without a window are skipped).
        margin: pixels kept free at the frame border where the frame is large enough.
        weight: optional ``(h, w)`` per-pixel factor of the gradient energy in [0, 1] (e.g. how well the
            homographies explain the burst there: :func:`srtorch.pipelines.burst_sr.explained_map`), so
            that the windows go where the texture is *and* the weight is high.

    Example:
        >>> z = torch.zeros(1, 64, 96)
        >>> z[:, 40:, 60:] = torch.rand(1, 24, 36, generator=torch.Generator().manual_seed(0))
        >>> choose_crops(z, 16, 1, margin=4)
        [(44, 60)]
        >>> len(choose_crops(z, 16, 4))
        4
    """
    check_shape(reference, "C h w", name="reference")
    h, w = reference.shape[-2:]
    if crop >= h or crop >= w:
        return [(0, 0)]
    e = _gradient_energy(reference)
    if weight is not None:
        check_shape(weight, "h w", name="weight", h=h, w=w)
        e = e * weight.to(e)
    ty, tx = _window_corners(h, w, crop, margin)
    ys, xs = ty.tolist(), tx.tolist()
    energy = _window_sums(e, ty, tx, crop)
    rows = max(1, int(math.floor(math.sqrt(n_crops))))
    cols = math.ceil(n_crops / rows)
    if h > w and rows < cols:
        rows, cols = cols, rows
    cy = ((ty + crop / 2) * rows / h).floor().clamp(max=rows - 1).long()
    cx = ((tx + crop / 2) * cols / w).floor().clamp(max=cols - 1).long()
    out: list[tuple[int, int]] = []
    for r in range(rows):
        for c in range(cols):
            if len(out) == n_crops:
                break
            cell = (cy[:, None] == r) & (cx[None] == c)
            if not bool(cell.any()):
                continue
            k = int(torch.where(cell, energy, torch.full_like(energy, -1.0)).argmax())
            out.append((ys[k // len(xs)], xs[k % len(xs)]))
    return out


def choose_motion_crop(
    reference: torch.Tensor, crop: int, explained: torch.Tensor, *, margin: int = 8, min_share: float = 0.1
) -> tuple[int, int] | None:
    """The textured ``crop × crop`` window the homographies explain worst, or ``None`` where none is.

    Windows as :func:`choose_crops` places them (stride ``crop // 4``, ``margin`` inside the frame); each
    scored by the gradient energy of the reference's channel mean times ``1 − explained`` (the texture
    the homographies do not explain: an independently moving object, parallax); the best one is kept if
    at least ``min_share`` of its pixels have ``explained < 0.5``.

    Args:
        reference: ``(C, h, w)`` frame.
        crop: window side (LR pixels).
        explained: ``(h, w)`` in [0, 1] (:func:`srtorch.pipelines.burst_sr.explained_map`).
        margin, min_share: see above.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> ref = torch.rand(1, 64, 64, generator=g)
        >>> m = torch.ones(64, 64); m[40:56, 8:24] = 0
        >>> choose_motion_crop(ref, 16, m, margin=4), choose_motion_crop(ref, 16, torch.ones(64, 64))
        ((40, 8), None)
    """
    check_shape(reference, "C h w", name="reference")
    h, w = reference.shape[-2:]
    check_shape(explained, "h w", name="explained", h=h, w=w)
    if crop >= h or crop >= w:
        return None
    e = _gradient_energy(reference)
    m = explained.to(e).clamp(0, 1)
    ty, tx = _window_corners(h, w, crop, margin)
    energy = _window_sums(e * (1 - m), ty, tx, crop)
    share = _window_sums((m < 0.5).to(e), ty, tx, crop) / (crop * crop)
    energy = torch.where(share >= min_share, energy, torch.full_like(energy, -1.0))
    k = int(energy.argmax())
    if not float(energy.flatten()[k]) > 0:
        return None
    return int(ty[k // len(tx)]), int(tx[k % len(tx)])


def crop_burst(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    corners: Sequence[tuple[int, int]],
    crop: int,
    reference: int = 0,
    weights: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """Cut the same scene window out of every frame: ``(frames (K, N, C, c, c), H (K, N, 3, 3), weights)``.

    The reference is cut at each corner; every other frame around the window's centre mapped into it
    (rounded to whole LR pixels, kept inside the frame), and its homography re-expressed between the
    crops, ``T(−corner_ref) · H_ref_src · T(corner_src)`` (integer LR shifts: the same on any pixel
    grid). Pixels of a frame crop that see outside the reference crop are the solver's coverage
    mask's to drop.

    Example:
        >>> f = torch.rand(2, 1, 20, 20, generator=torch.Generator().manual_seed(0))
        >>> H = torch.eye(3, dtype=torch.float64).repeat(2, 1, 1); H[1, 0, 2] = 3.0  # frame 1 = ref shifted
        >>> y, Hc, _ = crop_burst(f, H, [(4, 6)], 8)
        >>> y.shape, Hc[0, 1, 0, 2].item()   # frame 1 cut 3 px to the left: the crops agree up to 0
        (torch.Size([1, 2, 1, 8, 8]), 0.0)
    """
    N, C, h, w = frames.shape
    dev = frames.device
    H64 = H_ref_src.detach().to(device="cpu", dtype=torch.float64)
    Hinv = torch.linalg.inv(H64)
    ys, xs, Hs = [], [], []
    for y0, x0 in corners:
        c = torch.tensor([x0 + (crop - 1) / 2, y0 + (crop - 1) / 2, 1.0], dtype=torch.float64)
        q = Hinv @ c
        ctr = q[:, :2] / q[:, 2:3]
        cx = (ctr[:, 0] - (crop - 1) / 2).round().clamp(0, w - crop).long()
        cy = (ctr[:, 1] - (crop - 1) / 2).round().clamp(0, h - crop).long()
        cx[reference], cy[reference] = x0, y0
        T_ref = torch.eye(3, dtype=torch.float64)
        T_ref[0, 2], T_ref[1, 2] = -x0, -y0
        T_src = torch.eye(3, dtype=torch.float64).repeat(N, 1, 1)
        T_src[:, 0, 2], T_src[:, 1, 2] = cx.double(), cy.double()
        Hs.append(T_ref @ H64 @ T_src)
        ys.append(cy)
        xs.append(cx)
    ar = torch.arange(crop)
    iy = (torch.stack(ys)[:, :, None] + ar).to(dev)  # (K, N, c)
    ix = (torch.stack(xs)[:, :, None] + ar).to(dev)
    n_idx = torch.arange(N, device=dev)[None, :, None, None]

    def cut(t: torch.Tensor) -> torch.Tensor:
        # t (N, C', h, w) -> (K, N, C', c, c)
        return t[n_idx, :, iy[:, :, :, None], ix[:, :, None, :]].permute(0, 1, 4, 2, 3)

    Hc = torch.stack(Hs).to(device=dev)
    return cut(frames), Hc, None if weights is None else cut(weights)


# ----------------------------------------------------------------------------- criterion


def _parabola_min(xs: Sequence[float], es: Sequence[float], k: int) -> float:
    """The vertex of the parabola through grid points ``k − 1, k, k + 1`` (clipped to them), or ``xs[k]``."""
    if k == 0 or k == len(xs) - 1:
        return float(xs[k])
    x0, x1, x2 = xs[k - 1], xs[k], xs[k + 1]
    e0, e1, e2 = es[k - 1], es[k], es[k + 1]
    den = (x0 - x1) * (x0 - x2) * (x1 - x2)
    a = (x2 * (e1 - e0) + x1 * (e0 - e2) + x0 * (e2 - e1)) / den
    b = (x2 * x2 * (e0 - e1) + x1 * x1 * (e2 - e0) + x0 * x0 * (e1 - e2)) / den
    if not (a > 0 and math.isfinite(a) and math.isfinite(b)):
        return float(x1)
    return float(min(max(-b / (2 * a), x0), x2))


class _Folds:
    """The batched leave-one-frame-out problem: every (crop, held-out frame) pair is one batch item."""

    def __init__(self, y, H, W, heldout, scale, reference, sigma_max):
        from srtorch.solvers.frontdoor import _psf_kernel, _psf_margin, coverage_mask

        K, N, C, c, _ = y.shape
        J = len(heldout)
        self.B = K * J
        self.y = y[:, None].expand(K, J, N, C, c, c).reshape(self.B, N, C, c, c)
        self.H = H[:, None].expand(K, J, N, 3, 3).reshape(self.B, N, 3, 3).to(y.dtype)
        keep = torch.ones(J, N, dtype=y.dtype, device=y.device)
        keep[torch.arange(J), torch.as_tensor(heldout)] = 0
        base = torch.ones_like(y[:, :, :1]) if W is None else W.to(y.dtype)
        Cw = base.shape[2]
        base = base[:, None].expand(K, J, N, Cw, c, c).reshape(self.B, N, Cw, c, c)
        self.W = base * keep.repeat(K, 1).view(self.B, N, 1, 1, 1)
        self.j = torch.as_tensor(heldout, device=y.device).repeat(K)  # held-out frame of each item
        # score the same pixels for every σ: those the widest PSF's model explains
        kmax = _psf_kernel(sigma_max if sigma_max > 0 else None, scale, y.dtype, y.device)
        cov = coverage_mask(self.H, (c, c), (scale * c, scale * c), scale, _psf_margin(kmax)).to(y.dtype)
        b = torch.arange(self.B, device=y.device)
        self.mask = cov[b, self.j] * base[b, self.j]  # (B, Cw, c, c)
        self.y_out = self.y[b, self.j]  # (B, C, c, c)
        self.denom = float(self.mask.sum()) * (C if Cw == 1 else 1)
        if not self.denom > 0:
            raise BurstError(
                "calibration: no held-out pixel is explained by the other frames (frames do not overlap "
                "the reference crops); give psf= explicitly"
            )
        self.scale = scale
        self.reference = reference

    def error(self, sigma: float, method: str, options: dict[str, Any]) -> float:
        from srtorch.solvers.frontdoor import make_operator, super_resolve

        psf = sigma if sigma > 0 else None
        res = super_resolve(
            self.y, self.H, self.scale, psf=psf, method=method, weights=self.W,
            reference=self.reference, tile=0, **options,
        )  # fmt: skip
        Ax = res.info.get("Ax")
        if Ax is None:  # a solver that does not return its prediction
            c = self.y.shape[-1]
            op = make_operator(self.H, self.scale, psf, (self.scale * c,) * 2, dtype=self.y.dtype,
                               device=self.y.device)  # fmt: skip
            Ax = op.A(res.x)
        b = torch.arange(self.B, device=self.y.device)
        r = Ax[b, self.j] - self.y_out
        return float((self.mask * r.square()).sum().double()) / self.denom


def check_heldout_burst(
    frames: torch.Tensor, reference: Any, H_ref_src: Any, *, min_frames: int, what: str
) -> tuple[int, torch.Tensor]:
    """Validate a burst for a leave-one-frame-out criterion (``what`` names it in the messages):
    floating, finite ``(N, C, h, w)`` frames, at least ``min_frames`` of them, a valid reference and
    finite ``(N, 3, 3)`` homographies. Returns ``(reference, H_ref_src)`` as an int and a tensor."""
    check_shape(frames, "N C h w", name="frames")
    if not frames.is_floating_point():
        raise TypeError(f"frames must be floating on [0, 1], got {frames.dtype}")
    check_finite(frames, "frames")
    N = frames.shape[0]
    if N < min_frames:
        raise BurstError(f"{what} holds frames out: a burst needs at least {min_frames} frames, got {N}")
    if not 0 <= int(reference) < N:
        raise BurstError(f"reference {reference} is not a frame index (0..{N - 1})")
    H = torch.as_tensor(H_ref_src)
    check_shape(H, "N 3 3", name="H_ref_src", N=N)
    check_finite(H, "H_ref_src")
    return int(reference), H


def calibrate_burst(
    frames: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    *,
    reference: int = 0,
    weights: torch.Tensor | None = None,
    sigmas: Sequence[float] = DEFAULT_SIGMAS,
    lam_factors: Sequence[float] | None = None,
    lam_grid: Sequence[float] | None = None,
    lam_keep: bool = False,
    sigma_factor: float = 1.0,
    refine: bool = True,
    crop: int = DEFAULT_CROP,
    n_crops: int = DEFAULT_N_CROPS,
    n_heldout: int = DEFAULT_HELDOUT,
    crop_weight: torch.Tensor | None = None,
    method: str = "cg",
    **sr_options: Any,
) -> Calibration:
    """Choose the PSF width (and optionally the prior weight) of a burst by leave-one-frame-out prediction.

    See the module docstring for the criterion. Every candidate is one batched solve over all (crop,
    held-out frame) pairs with the given solver and options (e.g. the pipeline's
    :data:`~srtorch.pipelines.burst_sr.DEFAULT_SOLVER_OPTIONS` with a numeric ``lam``).

    Args:
        frames: ``(N, C, h, w)`` registered frames, in the reference's tonal range, ``N >= 2``.
        H_ref_src: ``(N, 3, 3)`` finite LR homographies (frame -> reference).
        scale: integer factor ``F``.
        reference: the reference frame (never held out).
        weights: optional ``(N, C|1, h, w)`` certainty of the frames (e.g. the hat weights).
        sigmas: the PSF σ grid (LR pixels, ``>= 0``, at least one value).
        lam_factors: after σ, also choose ``lam`` among ``factor × lam`` (e.g. ``(0.25, 0.5, 1, 2, 4)``);
            ``None`` keeps ``lam``.
        lam_grid: choose ``σ`` and ``lam`` jointly: the σ grid at every ``factor × lam`` (e.g.
            ``(0.25, 1)``), the best pair, then a parabola along each axis through it (``lam`` in log
            scale, clipped to its grid neighbours). Excludes ``lam_factors``. ``len(lam_grid) ×
            len(sigmas)`` solves.
        lam_keep: with ``lam_grid``: choose ``σ`` on the joint grid but report the starting ``lam``
            (``lam_source="given"``): the final solve keeps its own weight rule, σ is not biased by
            a mis-set calibration weight.
        sigma_factor: the chosen σ is multiplied by this (``> 0``; 1: the criterion's minimum). Below 1
            leans to the narrower PSF: a σ over-estimated by 0.1 LR px costs 0.3-0.8 dB, one
            under-estimated as much 0-0.2 (``benchmarks/results/independent.md``).
        refine: refine σ (and ``lam``, in log scale) by a parabola through the best grid point and
            its neighbours.
        crop, n_crops: side and number of the crops (:func:`choose_crops`); ``crop`` is clipped to the frame.
        n_heldout: frames held out in turn (spread over the burst, at most ``N − 1``).
        crop_weight: optional ``(h, w)`` weight of the crop placement on the reference grid
            (:func:`choose_crops` ``weight``), e.g. low where the homographies do not explain the burst.
        method: solver (:data:`srtorch.solvers.SOLVERS`); ``"cg"`` returns its prediction for free.
        **sr_options: solver options (``lam`` must be a number here, ``max_iter``, ``prior``...).

    Returns:
        :class:`Calibration`.

    Raises:
        BurstError: fewer than 2 frames, bad reference. ShapeError: bad shapes. ValueError: NaNs,
        bad grids, ``lam`` not a number with ``lam_factors``.

    Example:
        >>> from srtorch.pipelines.synthetic import textured_scene
        >>> from srtorch.synth import synthesize_burst
        >>> g = torch.Generator().manual_seed(0)
        >>> sb = synthesize_burst(textured_scene(g, 1, 128), 6, 2, psf=0.7, noise_sigma=0.002, generator=g)
        >>> cal = calibrate_burst(sb.frames[0], sb.H_ref_src[0], 2, crop=32, n_crops=2,
        ...                       max_iter=3, prior="gmrf", lam=5e-4, precondition="fourier", tau=0.01)
        >>> abs(cal.psf_sigma - 0.7) < 0.15, len(cal.sigma_errors)
        (True, 7)
    """
    from srtorch.operators import check_factor
    from srtorch.solvers import SOLVERS

    t0 = time.perf_counter()
    reference, H = check_heldout_burst(frames, reference, H_ref_src, min_frames=2, what="calibration")
    N, C, h, w = frames.shape
    if weights is not None:
        check_shape(weights, "N c h w", name="weights", N=N, h=h, w=w)
        if weights.shape[1] not in (1, C):
            raise ShapeError(f"weights must have 1 or {C} channels, got {weights.shape[1]}")
    F = check_factor(scale)
    sig = [float(s) for s in sigmas]
    if not sig or not all(math.isfinite(s) and s >= 0 for s in sig):
        raise ValueError(
            f"sigmas must be a non-empty list of finite PSF widths >= 0 (LR pixels), got {sigmas}"
        )
    sig = sorted(set(sig))
    SOLVERS[method]
    lam0 = sr_options.get("lam")
    if isinstance(lam0, str):
        raise ValueError(f"lam={lam0!r}: calibrate_burst needs a number (resolve 'auto' first)")
    if lam_factors is not None and lam_grid is not None:
        raise ValueError("give lam_factors (coordinate descent) or lam_grid (joint grid), not both")
    for name, v in (("lam_factors", lam_factors), ("lam_grid", lam_grid)):
        if v is None:
            continue
        fac = [float(f) for f in v]
        if not fac or not all(math.isfinite(f) and f > 0 for f in fac):
            raise ValueError(f"{name} must be positive numbers, got {v}")
        if not (isinstance(lam0, (int, float)) and lam0 > 0):
            raise ValueError(f"{name} needs a positive numeric lam to scale, got lam={lam0!r}")
    if not (isinstance(sigma_factor, (int, float)) and math.isfinite(sigma_factor) and sigma_factor > 0):
        raise ValueError(f"sigma_factor must be a positive number, got {sigma_factor!r}")
    for name, v, lo in (("crop", crop, 4), ("n_crops", n_crops, 1), ("n_heldout", n_heldout, 1)):
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
    c = min(crop, h, w)
    corners = choose_crops(frames[reference], c, n_crops, weight=crop_weight)
    others = [i for i in range(N) if i != reference]
    k = min(n_heldout, len(others))
    pick = torch.linspace(0, len(others) - 1, k).round().long().tolist()
    heldout = [others[i] for i in dict.fromkeys(pick)]
    y, Hc, Wc = crop_burst(frames, H, corners, c, reference, weights)
    folds = _Folds(y, Hc, Wc, heldout, F, reference, max(sig))

    lam_best, source = lam0, "given"
    grid: list[float] = []
    grid_errs: list[list[float]] = []
    if lam_grid is not None:
        grid = [float(lam0) * f for f in sorted({float(f) for f in lam_grid})]
        grid_errs = [[folds.error(s, method, {**sr_options, "lam": v}) for s in sig] for v in grid]
        il, kbest = min(
            ((i, k) for i in range(len(grid)) for k in range(len(sig))),
            key=lambda ik: (grid_errs[ik[0]][ik[1]], ik),
        )
        errs = grid_errs[il]
        lam_best, source = grid[il], "loo"
        if refine and 0 < il < len(grid) - 1:
            col = [grid_errs[i][kbest] for i in range(len(grid))]
            lam_best = math.exp(_parabola_min([math.log(v) for v in grid], col, il))
        if lam_keep:
            lam_best, source = lam0, "given"
    else:
        errs = [folds.error(s, method, sr_options) for s in sig]
        kbest = min(range(len(sig)), key=lambda i: (errs[i], i))
    s_best = _parabola_min(sig, errs, kbest) if refine else sig[kbest]
    t1 = time.perf_counter()
    lams: list[float] = []
    lam_errs: list[float] = []
    s_refine: list[float] = []
    s_refine_errs: list[float] = []
    if lam_factors is not None:
        lams = [float(lam0) * f for f in sorted(set(fac))]
        lam_errs = [folds.error(s_best, method, {**sr_options, "lam": v}) for v in lams]
        kl = min(range(len(lams)), key=lambda i: (lam_errs[i], i))
        lam_best = lams[kl]
        if refine:
            lam_best = math.exp(_parabola_min([math.log(v) for v in lams], lam_errs, kl))
            lam_best = min(max(lam_best, lams[max(kl - 1, 0)]), lams[min(kl + 1, len(lams) - 1)])
            if kl in (0, len(lams) - 1):
                lam_best = lams[kl]
        source = "loo"
        if refine and len(sig) > 1:
            # σ again at the chosen weight (a smoother prior favours a narrower PSF): the best σ and a
            # half grid step either side, then the parabola
            d = 0.5 * min(b - a for a, b in zip(sig[:-1], sig[1:]))
            s_refine = [v for v in (s_best - d, s_best, s_best + d) if v >= 0]
            opts_l = {**sr_options, "lam": lam_best}
            s_refine_errs = [folds.error(v, method, opts_l) for v in s_refine]
            kr = min(range(len(s_refine)), key=lambda i: (s_refine_errs[i], i))
            s_best = _parabola_min(s_refine, s_refine_errs, kr) if len(s_refine) == 3 else s_refine[kr]
    t2 = time.perf_counter()
    return Calibration(
        psf_sigma=round(s_best * float(sigma_factor), 4),
        lam=None if lam_best is None else float(lam_best),
        sigmas=sig,
        sigma_errors=errs,
        lams=lams,
        lam_errors=lam_errs,
        sigmas_refine=s_refine,
        sigma_refine_errors=s_refine_errs,
        lam_grid=grid,
        grid_errors=grid_errs,
        lam_start=None if lam0 is None else float(lam0),
        lam_source=source,
        crops=[(int(a), int(b)) for a, b in corners],
        crop=c,
        heldout=heldout,
        method=method,
        options=dict(sr_options),
        timings={"sigma": t1 - t0, "lam": t2 - t1, "total": t2 - t0},
    )
