"""Multi-frame POCS demosaicking of a registered Bayer burst (Gevrekci 2009, chapter IV-C).

Reference:
    M. Gevrekci, "Super resolution and dynamic range enhancement of image sequences",
    PhD dissertation, LSU, 2009, chapter IV-C, Algorithm 1 (key ``Gevrekci2009``); after
    B. K. Gunturk et al., "Color plane interpolation using alternating projections", 2002.

The observation set ``C_o`` (4.4) uses the samples of *every* frame: a colour missing at a
reference pixel may have been sampled by another frame. Each frame's samples are mapped
onto the reference grid with ``H_ref_src`` and spread onto the four nearest reference
pixels with bilinear weights (a weighted splat, vectorised over frames and pixels). To avoid
the blur of averaging raw samples that sit up to a pixel away, the splat averages the
*residuals* ``z_n(p) - x_c(H_ref_src p)`` of the current estimate ``x`` (bilinear
interpolation at the sample position), so the observation image is
``y_bar = x + sum(w r) / sum(w)`` where ``sum(w) >= w_min``; it is recomputed every
iteration (a normalised back-projection) and averages the noise of all frames. The
projection keeps ``|x - y_bar| <= T_o`` on all three channels.

What limits it with noisy frames: the frames are resampled (sub-pixel) versions of the scene,
so re-averaging the residuals against the current estimate is a normalised back-projection
whose fixed point is the least-squares deconvolution of that resampling, and every repetition
amplifies the high-frequency noise (from the true image, one step gives 48.5 dB green at
sigma = 0.01, six steps 42.7 dB). Red and blue are regularised by the detail and consistency
sets, green is not: the optional ``t_g`` shrinks green's high-frequency subbands to the noise
level before each re-averaging (a wavelet-shrinkage step, not one of the dissertation's sets).

The colour-consistency set (4.5-4.7) is extended across frames through the motion (Fig. 32):
the bilateral average of the colour differences also takes the motion-compensated pixel of
every other frame (its single-frame estimate warped onto the reference), weighted by the
intensity (green) similarity.

Convention:
    Burst ``(B, N, 1, H, W)`` of Bayer mosaics with the same pattern; ``H_ref_src``
    ``(B, N, 3, 3)`` maps pixel coordinates ``(x, y)`` of frame ``n`` to those of the reference
    (``H_ref_src[:, ref]`` is the identity); pixel centres at integer coordinates.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from srtorch.core.cfa import cfa_channel_index, check_cfa
from srtorch.core.checks import BurstError, check_choice, check_finite, check_shape
from srtorch.demosaic._common import DEFAULT_METHOD, check_mosaic, masks_for, sym_valid
from srtorch.demosaic.gevrekci2009 import _MAX_EXP, demosaic_Gevrekci2009
from srtorch.demosaic.gunturk2002 import (
    _G0_HALF,
    _H0_HALF,
    _detail_residual,
    detail_projection,
    observation_projection,
)

__all__ = [
    "AUTO_MIN_SIGMA",
    "DISSERTATION_SETTINGS",
    "MULTIFRAME_SETTINGS",
    "demosaic_multiframe",
    "estimate_burst_noise_sigma",
    "multiframe_settings",
    "noise_adapted_settings",
    "splat_residuals",
]

#: the dissertation's parameters of the multi-frame POCS (chapter IV-C): ``settings="dissertation"``.
DISSERTATION_SETTINGS = {"n_iter": 3, "t_d": 5 / 255, "consistency": True, "t_g": 0.0, "t_o_rb": None}
#: names of :func:`demosaic_multiframe`'s ``settings``.
MULTIFRAME_SETTINGS = ("auto", "noise_adapted", "dissertation")
#: ``settings="auto"``: below this (estimated or given) noise sigma the dissertation's parameters,
#: at or above it :func:`noise_adapted_settings`. Chosen on 8-frame bursts of kodim01-12 (true sigma
#: 0 / 0.001 / 0.002, estimated 0.0024 / 0.0027 / 0.0035: noise-adapted -0.05 / +0.06 / +0.34 dB
#: against the dissertation's parameters), confirmed on kodim13-24 and CBSD68
#: (benchmarks/results/demosaic.md, session 7).
AUTO_MIN_SIGMA = 0.0025


def _ref_coords(H_ref_src: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """``(B, N, H, W, 2)`` reference-frame coordinates ``(x, y)`` of every source pixel."""
    dev, dt = H_ref_src.device, H_ref_src.dtype
    ys, xs = torch.meshgrid(
        torch.arange(h, device=dev, dtype=dt), torch.arange(w, device=dev, dtype=dt), indexing="ij"
    )
    p = torch.stack([xs, ys, torch.ones_like(xs)], dim=-1)  # (H, W, 3)
    q = torch.einsum("bnij,hwj->bnhwi", H_ref_src, p)
    return q[..., :2] / q[..., 2:3]


def _sample(x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``x`` (B, C, H, W) at ``q`` (B, N, H, W, 2) -> (B, N, C, H, W); 0 outside."""
    b, n, h, w, _ = q.shape
    hh, ww = x.shape[-2:]
    grid = torch.stack([2 * q[..., 0] / (ww - 1) - 1, 2 * q[..., 1] / (hh - 1) - 1], dim=-1)
    xs = x[:, None].expand(b, n, *x.shape[1:]).reshape(b * n, *x.shape[1:])
    out = F.grid_sample(
        xs, grid.reshape(b * n, h, w, 2), mode="bilinear", padding_mode="zeros", align_corners=True
    )
    return out.reshape(b, n, x.shape[1], h, w)


def splat_residuals(
    values: torch.Tensor, channel: torch.Tensor, q: torch.Tensor, size: tuple[int, int], valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear splat of per-sample values onto a 3-channel reference grid.

    Args:
        values: ``(B, N, H, W)`` one value per source sample.
        channel: ``(H, W)`` long tensor, colour channel of each source sample (0, 1, 2).
        q: ``(B, N, H, W, 2)`` reference coordinates ``(x, y)`` of the samples.
        size: ``(h, w)`` of the reference grid.
        valid: ``(B, N, H, W)`` boolean, samples to use.

    Returns:
        ``(num, den)``, both ``(B, 3, h, w)``: ``sum(w * value)`` and ``sum(w)``.
    """
    b, n, h, w = values.shape
    hh, ww = size
    x0 = q[..., 0].floor()
    y0 = q[..., 1].floor()
    fx = q[..., 0] - x0
    fy = q[..., 1] - y0
    x0, y0 = x0.long(), y0.long()
    bidx = torch.arange(b, device=values.device).view(b, 1, 1, 1)
    cidx = channel.to(values.device).view(1, 1, h, w)
    num = values.new_zeros(b * 3 * hh * ww)
    den = values.new_zeros(b * 3 * hh * ww)
    for dy, dx in ((0, 0), (0, 1), (1, 0), (1, 1)):  # the four corners, vectorised over samples
        xi, yi = x0 + dx, y0 + dy
        wgt = (fx if dx else 1 - fx) * (fy if dy else 1 - fy)
        ok = valid & (xi >= 0) & (xi < ww) & (yi >= 0) & (yi < hh)
        wgt = torch.where(ok, wgt, torch.zeros_like(wgt))
        flat = ((bidx * 3 + cidx) * hh + yi.clamp(0, hh - 1)) * ww + xi.clamp(0, ww - 1)
        flat = flat.expand(b, n, h, w).reshape(-1)
        num = num.index_add(0, flat, (wgt * values).reshape(-1))
        den = den.index_add(0, flat, wgt.reshape(-1))
    return num.view(b, 3, hh, ww), den.view(b, 3, hh, ww)


def _consistency_multiframe(x, g_w, d_w, valid_w, *, t_c, sigma_s, sigma_i, window):
    """Colour-consistency projection with the spatial window of the reference plus the
    motion-compensated pixels of the other frames (``g_w``, ``d_w``: (B, N-1, 1|2, H, W))."""
    g = x[:, 1:2]
    d = x[:, 0::2] - g
    p = window // 2
    h, w = d.shape[-2:]
    dp = F.pad(d, (p, p, p, p), mode="reflect")
    gp = F.pad(g, (p, p, p, p), mode="reflect")
    inv_s, inv_i = 1.0 / (2 * sigma_s**2), 1.0 / (2 * sigma_i**2)
    num = torch.zeros_like(d)
    den = torch.zeros_like(g)
    for dy in range(window):
        for dx in range(window):
            ws = math.exp(-((dy - p) ** 2 + (dx - p) ** 2) * inv_s)
            wgt = ws * torch.exp(
                -(((gp[..., dy : dy + h, dx : dx + w] - g) ** 2) * inv_i).clamp_max(_MAX_EXP)
            )
            num = num + wgt * dp[..., dy : dy + h, dx : dx + w]
            den = den + wgt
    if g_w is not None:
        wgt = (
            torch.exp(-(((g_w - g[:, None]) ** 2) * inv_i).clamp_max(_MAX_EXP)) * valid_w
        )  # (B, N-1, 1, H, W)
        num = num + (wgt * d_w).sum(1)
        den = den + wgt.sum(1)
    avg = num / den
    d = torch.minimum(torch.maximum(d, avg - t_c), avg + t_c)
    rb = g + d
    return torch.cat([rb[:, 0:1], g, rb[:, 1:2]], dim=1)


def _shrink_green(x: torch.Tensor, t_g: float) -> torch.Tensor:
    """Soft-threshold the high-frequency subbands of green (``|W_k G| <= t_g`` is shrunk to 0).

    ``G - sum_k U_k clamp(W_k G, t_g)`` in one pass of the filter bank: by perfect
    reconstruction ``G = U_LL W_LL G + sum_k U_k W_k G``, so it is the low band ``U_LL W_LL G``
    plus the soft-thresholded detail ``sum_k U_k softshrink(W_k G, t_g)``.
    """
    g = x[:, 1:2]
    ll = sym_valid(sym_valid(F.pad(g, (3, 3, 3, 3), mode="reflect"), _H0_HALF, -1), _H0_HALF, -2)
    g = sym_valid(sym_valid(ll, _G0_HALF, -2), _G0_HALF, -1).add_(_detail_residual(g, t_g))
    return torch.cat([x[:, 0:1], g, x[:, 2:3]], dim=1)


def noise_adapted_settings(noise_sigma: float) -> dict:
    """Options of :func:`demosaic_multiframe` for a burst with noise of standard deviation ``noise_sigma``.

    Chosen on 8-frame synthetic Bayer bursts of kodim01-12 at ``sigma = 0.01`` and confirmed
    on kodim13-24 (42.49 -> 42.82 dB and 42.02 -> 42.34 dB against the session-5 setting,
    40.98 dB with the dissertation's parameters; see benchmarks/results/demosaic.md): three
    iterations with ``T_d = 0`` (red and blue take all of green's detail), no colour-consistency
    set (across noisy frames it averages noise into the colour differences), green shrunk by
    ``0.1 sigma`` before each re-averaging (``t_g``) and red/blue kept within ``0.2 sigma`` of
    their multi-frame observation (``t_o_rb``), both thresholds scaled with the noise. With
    little noise the dissertation's parameters are better (at ``sigma = 0`` about 3 dB):
    :func:`demosaic_multiframe`'s default ``settings="auto"`` uses these settings from an
    (estimated) sigma of :data:`AUTO_MIN_SIGMA` up, the dissertation's below.

    Args:
        noise_sigma: noise standard deviation on the 0..1 scale (> 0).

    Returns:
        A dict of keyword arguments of :func:`demosaic_multiframe`.

    Example:
        >>> noise_adapted_settings(0.01)["n_iter"], noise_adapted_settings(0.01)["consistency"]
        (3, False)
    """
    s = float(noise_sigma)
    if not s > 0 or not math.isfinite(s):
        raise ValueError(f"noise_sigma must be a positive finite number (0..1 scale), got {noise_sigma}")
    return {"n_iter": 3, "t_d": 0.0, "consistency": False, "t_g": 0.1 * s, "t_o_rb": 0.2 * s}


def estimate_burst_noise_sigma(
    burst: torch.Tensor,
    H_ref_src: torch.Tensor,
    pattern: str = "RGGB",
    *,
    ref: int = 0,
    init: str = DEFAULT_METHOD,
    block: int = 8,
    quantile: float = 0.1,
) -> float:
    """Noise standard deviation of a registered Bayer burst, from the other frames' samples.

    The reference frame is demosaicked (``init``); every other frame's sample ``z_n(p)`` is
    compared with that estimate at its position on the reference (``r = z_n(p) - x_c(H p)``,
    bilinear), and ``sigma = sqrt(pi / 2) E|r|`` is taken in the flattest ``block x block``
    blocks (the ``quantile`` of the blocks' mean ``|r|``), where the texture, the demosaicking and
    the interpolation error are smallest. A spatial estimate on the mosaic alone does not work
    here: at the quarter resolution of a CFA channel the texture of a sharp photo reads as
    noise (Immerkær's estimate on the four CFA planes of noise-free Kodak crops: 0.006-0.02).

    Measured on 8-frame synthetic bursts of kodim01-12 (256 px crops, shifts up to 2 px,
    8-bit): true sigma 0 / 0.002 / 0.005 / 0.01 / 0.02 (the 8-bit rounding adds 0.0011) gives
    0.0023 / 0.0034 / 0.0063 / 0.0115 / 0.0218 (median; spread +-0.0006 at 0.01).

    Args:
        burst: ``(B, N, 1, H, W)`` mosaics, ``N >= 2`` (all batch elements pooled: one value).
        H_ref_src: ``(B, N, 3, 3)`` homographies, frame -> reference.
        pattern: CFA pattern.
        ref: reference frame.
        init: single-frame method for the reference.
        block: block size (pixels).
        quantile: quantile of the blocks' mean ``|r|``.

    Returns:
        sigma on the burst's scale (0..1).

    Frames aligned to the pixel (no sub-pixel motion) read high, about 1.25 sigma: the
    reference's own noise at the same pixel is not interpolated down.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> burst = 0.5 + 0.01 * torch.randn(1, 4, 1, 64, 64, generator=g)
        >>> H = torch.eye(3).expand(1, 4, 3, 3)  # no motion: about 1.25 sigma
        >>> round(estimate_burst_noise_sigma(burst, H), 3)
        0.012
    """
    from srtorch.demosaic.gunturk2002 import initial_estimate

    s = check_shape(burst, "B N 1 H W", name="burst")
    b, n, h, w = s["B"], s["N"], s["H"], s["W"]
    if n < 2:
        raise BurstError(f"estimating the noise from a burst needs at least 2 frames, got {n}")
    ref = ref % n
    x = initial_estimate(burst[:, ref], check_cfa(pattern), init)
    q = _ref_coords(H_ref_src.to(burst.dtype), h, w)
    keep = (q[..., 0] >= 0) & (q[..., 0] <= w - 1) & (q[..., 1] >= 0) & (q[..., 1] <= h - 1)
    keep[:, ref] = False
    pred = (_sample(x, q) * masks_for(burst[:, 0], pattern)[:, None]).sum(2)
    r = (burst[:, :, 0] - pred).abs() * keep
    k = min(block, h, w)
    a = F.avg_pool2d(r.reshape(b * n, 1, h, w), k).flatten()
    c = F.avg_pool2d(keep.reshape(b * n, 1, h, w).to(r.dtype), k).flatten()
    ok = c > 0.9
    if not bool(ok.any()):
        return 0.0
    m = a[ok] / c[ok]
    return float(torch.quantile(m.double(), quantile)) * math.sqrt(math.pi / 2)


def multiframe_settings(
    burst: torch.Tensor | None = None,
    H_ref_src: torch.Tensor | None = None,
    pattern: str = "RGGB",
    *,
    settings: str = "auto",
    noise_sigma: float | None = None,
    ref: int = 0,
    init: str = DEFAULT_METHOD,
) -> dict:
    """The parameters that ``demosaic_multiframe(..., settings=settings)`` uses for this burst.

    ``"dissertation"``: :data:`DISSERTATION_SETTINGS`. ``"noise_adapted"``:
    :func:`noise_adapted_settings` of ``noise_sigma`` (given, e.g. from a raw noise profile, or
    estimated from the burst by :func:`estimate_burst_noise_sigma`). ``"auto"`` (the default):
    the noise-adapted settings where that sigma is at least :data:`AUTO_MIN_SIGMA`, else the
    dissertation's (which win on nearly noise-free bursts).

    Returns:
        ``{"n_iter", "t_d", "consistency", "t_g", "t_o_rb"}`` plus ``"settings"`` (the name
        used) and ``"noise_sigma"`` (``None`` for ``"dissertation"``).
    """
    check_choice(settings, MULTIFRAME_SETTINGS, "multi-frame settings")
    if settings == "dissertation":
        return {**DISSERTATION_SETTINGS, "settings": "dissertation", "noise_sigma": None}
    if noise_sigma is None:
        if burst is None or H_ref_src is None:
            raise ValueError(
                "multiframe_settings: give noise_sigma, or the burst and H_ref_src to estimate it"
            )
        noise_sigma = estimate_burst_noise_sigma(burst, H_ref_src, pattern, ref=ref, init=init)
    sigma = float(noise_sigma)
    if not math.isfinite(sigma) or sigma < 0:
        raise ValueError(f"noise_sigma must be a finite number >= 0 (0..1 scale), got {noise_sigma}")
    if settings == "auto" and sigma < AUTO_MIN_SIGMA:
        return {**DISSERTATION_SETTINGS, "settings": "dissertation", "noise_sigma": sigma}
    return {**noise_adapted_settings(max(sigma, 1e-6)), "settings": "noise_adapted", "noise_sigma": sigma}


def demosaic_multiframe(
    burst: torch.Tensor,
    H_ref_src: torch.Tensor,
    pattern: str = "RGGB",
    *,
    ref: int = 0,
    settings: str = "auto",
    noise_sigma: float | None = None,
    n_iter: int | None = None,
    t_d: float | None = None,
    t_o: float = 0.0,
    t_c: float = 2 / 255,
    sigma_s: float = 1.41,
    sigma_i: float = 1.41 / 255,
    window: int = 5,
    w_min: float = 0.25,
    consistency: bool | None = None,
    init: str = DEFAULT_METHOD,
    t_g: float | None = None,
    t_r: float = 0.0,
    t_o_rb: float | None = None,
) -> torch.Tensor:
    """Multi-frame POCS demosaicking: detail, colour-consistency and multi-frame observation sets.

    Convention:
        ``burst`` ``(B, N, 1, H, W)``, all frames with the CFA ``pattern`` (named by its
        top-left 2x2 block); ``H_ref_src`` ``(B, N, 3, 3)`` maps frame ``n`` pixel coordinates to
        the reference frame ``ref`` (identity there); thresholds on the 0..1 scale (``T / 255``).
        Output on the reference grid, not clipped.

    Args:
        burst: ``(B, N, 1, H, W)`` mosaics, ``H, W >= 5``.
        H_ref_src: ``(B, N, 3, 3)`` homographies (float).
        pattern: CFA pattern of every frame.
        ref: index of the reference frame.
        settings: ``"auto"`` (default), ``"noise_adapted"`` or ``"dissertation"``: where
            ``n_iter``, ``t_d``, ``consistency``, ``t_g`` and ``t_o_rb`` come from when not given
            (:func:`multiframe_settings`): ``"auto"`` estimates the noise sigma of the burst
            (:func:`estimate_burst_noise_sigma`, or takes ``noise_sigma``) and uses
            :func:`noise_adapted_settings` of it from :data:`AUTO_MIN_SIGMA` up, the
            dissertation's parameters (:data:`DISSERTATION_SETTINGS`) below.
        noise_sigma: known noise sigma of the burst (0..1 scale; e.g. from a raw noise
            profile); default: estimated from the burst (not with ``"dissertation"``).
        n_iter: POCS iterations (dissertation: 3).
        t_d: detail threshold (dissertation: 5 / 255).
        t_o: observation threshold (0: the estimate equals the multi-frame observation where
            there is one; raise it to about the noise level to keep more detail).
        t_o_rb: observation threshold of red and blue only (dissertation ``None``: ``t_o``); about
            ``0.2 sigma`` of the noise keeps the regularised red/blue estimate near, not on,
            the noisy average (see :func:`noise_adapted_settings`).
        t_c: colour-consistency threshold (2 / 255).
        sigma_s: bilateral spatial sigma (pixels).
        sigma_i: bilateral intensity sigma (0..1 scale).
        window: bilateral window.
        w_min: minimum total splat weight for a reference pixel to count as observed.
        consistency: use the (multi-frame) colour-consistency set (dissertation: yes).
        init: single-frame initial estimate of each frame (see ``srtorch.demosaic.gunturk2002``;
            default: the single-frame default ``DEFAULT_METHOD``).
        t_g: noise-level shrinkage of green (not in the dissertation: 0 = off there): before each
            iteration the high-frequency subbands of green are soft-thresholded by ``t_g``
            (0..1 scale). The re-averaged observation ``y_bar`` then starts from a green without
            the noise that the previous back-projections amplified. Use about ``0.1 sigma`` of
            the noise (``t_g = 0.001`` with ``n_iter = 2, t_d = 0``: +0.4 dB at sigma = 0.01 on
            the tuning images, see benchmarks/results/demosaic.md).
        t_r: bound on every sample's residual before it is averaged (the data-consistency set
            ``|r| <= T`` of SPEC eqs. 1.9-1.10; 0 = off). Did not help at sigma = 0.01.

    Returns:
        ``(B, 3, H, W)`` image of the reference frame.

    Raises:
        ShapeError: wrong shapes. BurstError: fewer than two frames or ``ref`` out of range.

    Example:
        >>> burst = torch.full((1, 3, 1, 8, 9), 0.5)
        >>> H = torch.eye(3).expand(1, 3, 3, 3).clone()
        >>> H[0, 1, 0, 2] = 0.5  # frame 1 is shifted by half a pixel
        >>> out = demosaic_multiframe(burst, H, "RGGB")
        >>> out.shape, bool(torch.allclose(out, torch.full_like(out, 0.5)))
        (torch.Size([1, 3, 8, 9]), True)
    """
    s = check_shape(burst, "B N 1 H W", name="burst")
    check_shape(H_ref_src, "B N 3 3", name="H_ref_src", B=s["B"], N=s["N"])
    b, n, h, w = s["B"], s["N"], s["H"], s["W"]
    if n < 2:
        raise BurstError(f"multi-frame demosaicking needs at least 2 frames, got {n}; use demosaic() for one")
    if not -n <= ref < n:
        raise BurstError(f"reference frame index {ref} is out of range for {n} frames")
    ref = ref % n
    check_choice(settings, MULTIFRAME_SETTINGS, "multi-frame settings")
    pattern = check_cfa(pattern)
    check_mosaic(burst[:, 0], "burst frame")
    check_finite(burst, "burst")
    check_finite(H_ref_src, "H_ref_src")
    explicit = {"n_iter": n_iter, "t_d": t_d, "consistency": consistency, "t_g": t_g, "t_o_rb": t_o_rb}
    if settings == "dissertation" or all(v is not None for k, v in explicit.items() if k != "t_o_rb"):
        chosen = multiframe_settings(settings="dissertation")  # nothing to estimate
    else:
        chosen = multiframe_settings(burst, H_ref_src, pattern, settings=settings, noise_sigma=noise_sigma,
                                     ref=ref, init=init)  # fmt: skip
    chosen.update({k: v for k, v in explicit.items() if v is not None})
    n_iter, t_d, consistency, t_g, t_o_rb = (
        chosen[k] for k in ("n_iter", "t_d", "consistency", "t_g", "t_o_rb")
    )
    if t_g < 0 or t_r < 0:
        raise ValueError(f"t_g and t_r must be >= 0 (0 = off), got t_g={t_g}, t_r={t_r}")
    if t_o < 0 or (t_o_rb is not None and t_o_rb < 0):
        raise ValueError(f"t_o and t_o_rb must be >= 0, got t_o={t_o}, t_o_rb={t_o_rb}")
    dt = burst.dtype
    Hs = H_ref_src.to(dt)

    # Single-frame estimates (vectorised over B*N) of every frame when the consistency set needs
    # them, else of the reference alone; the reference one starts POCS.
    frames = burst.reshape(b * n, 1, h, w)
    start_frames = burst if consistency else burst[:, ref : ref + 1]
    single = demosaic_Gevrekci2009(
        start_frames.reshape(-1, 1, h, w),
        pattern,
        n_iter=n_iter,
        t_d=t_d,
        t_c=t_c,
        sigma_s=sigma_s,
        sigma_i=sigma_i,
        window=window,
        init=init,
    ).reshape(b, -1, 3, h, w)
    x = single[:, ref if consistency else 0]

    q = _ref_coords(Hs, h, w)  # (B, N, H, W, 2) where each source sample lands on the reference
    valid = (q[..., 0] >= 0) & (q[..., 0] <= w - 1) & (q[..., 1] >= 0) & (q[..., 1] <= h - 1)
    idx = torch.tensor(cfa_channel_index(pattern), device=burst.device)
    chan = idx[
        torch.arange(h, device=burst.device)[:, None] % 2, torch.arange(w, device=burst.device)[None] % 2
    ]
    m_src = masks_for(frames, pattern)  # (1, 3, H, W)
    z = burst[:, :, 0]

    # Other frames' single-frame estimates, warped onto the reference (for the consistency set).
    g_w = d_w = valid_w = None
    others = [i for i in range(n) if i != ref]
    if consistency:
        H_src_ref = torch.linalg.inv(Hs[:, others].to(torch.float64)).to(dt)
        q_back = _ref_coords(H_src_ref, h, w)  # reference pixel -> coordinates in frame n
        warped = torch.stack(
            [_sample(single[:, i], q_back[:, j : j + 1])[:, 0] for j, i in enumerate(others)], 1
        )
        inside = (
            (q_back[..., 0] >= 0)
            & (q_back[..., 0] <= w - 1)
            & (q_back[..., 1] >= 0)
            & (q_back[..., 1] <= h - 1)
        )
        valid_w = inside[:, :, None].to(dt)
        g_w = warped[:, :, 1:2]
        d_w = warped[:, :, 0::2] - g_w

    def observe(x: torch.Tensor) -> torch.Tensor:
        pred = (_sample(x, q) * m_src[:, None]).sum(2)  # (B, N, H, W): x at each sample's position
        r = z - pred
        if t_r > 0:  # data-consistency bound on every sample's residual (SPEC eqs. 1.9-1.10)
            r = F.softshrink(r, t_r)
        num, den = splat_residuals(r, chan, q, (h, w), valid)
        observed = den >= w_min
        y_bar = x + num / den.clamp_min(w_min)
        if t_o_rb is None or t_o_rb == t_o:
            return observation_projection(x, y_bar, observed, t_o)
        g = observation_projection(x[:, 1:2], y_bar[:, 1:2], observed[:, 1:2], t_o)
        rb = observation_projection(x[:, 0::2], y_bar[:, 0::2], observed[:, 0::2], t_o_rb)
        return torch.cat([rb[:, 0:1], g, rb[:, 1:2]], dim=1)

    x = observe(x)
    for _ in range(n_iter):
        if t_g > 0:
            x = _shrink_green(x, t_g)
        g = x[:, 1:2]
        rb = detail_projection(x[:, 0::2], g, t_d)
        x = torch.cat([rb[:, 0:1], g, rb[:, 1:2]], dim=1)
        if consistency:
            x = _consistency_multiframe(
                x, g_w, d_w, valid_w, t_c=t_c, sigma_s=sigma_s, sigma_i=sigma_i, window=window
            )
        x = observe(x)
    return x
