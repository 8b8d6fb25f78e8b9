"""Hand-held multi-frame super-resolution by kernel regression (Wronski et al. 2019).

Every sample of every frame (RGB pixels, or raw Bayer samples each in its own colour
channel) is splatted onto the reference's HR grid with a weight

``w = R_k(p) · c_k(p) · exp(−½ dᵀ Ω(p)⁻¹ d)``,   ``Ĉ(p) = Σ_k Σ_j w v_kj / Σ_k Σ_j w``

where ``d`` is the offset, in LR (sample-grid) pixels, between the sample ``j`` of frame
``k`` and the point of frame ``k`` that shows the output pixel ``p`` (reference position
``x_p`` + the motion ``flow_k(x_p)``), ``Ω(p)`` the anisotropic kernel covariance
steered by the reference's structure tensor (paper §5.1.2), ``R_k`` the robustness of
frame ``k`` (§5.2: local colour means of the aligned frame against the reference's,
judged by a noise model) and ``c_k`` an optional alignment confidence. It is computed in
one gather pass per output pixel over its neighbourhood of samples in every frame
(3×3 LR pixels for RGB frames, 4×4 raw samples for a Bayer mosaic: demosaicking,
denoising and super-resolution in one step), tiled over HR rows.

The kernel (paper eqs. 4-6; Lafenetre et al. 2023 §3.3), from the eigenvalues
``λ₁ ≥ λ₂`` of the reference's structure tensor (:func:`srtorch.features.structure_tensor`
of the grey reference; for a mosaic, of its half-resolution grey image, one pixel per
Bayer block):

``A = 1 + √((λ₁ − λ₂)/(λ₁ + λ₂))``,  ``D = clamp(1 − √λ₁ / D_tr + D_th, 0, 1)``,
``k_along = k_detail k_stretch A``,  ``k_across = k_detail / (k_shrink A)``,
``σ_i = (1 − D) k_i + D k_detail k_denoise``,
``Ω = σ_along² e_edge e_edgeᵀ + σ_across² e_grad e_gradᵀ``

i.e. stretched along edges (``e_edge ⟂`` the dominant gradient ``e_grad``), shrunk across
them, and isotropic and wide (denoising) where the gradient is below the noise (``D → 1``).
The units of ``k_detail`` are sample-grid pixels: LR pixels for RGB frames, Bayer blocks
(2 raw pixels) for mosaics.

The robustness (§5.2), per LR pixel of the reference and per channel, from the 3×3
means ``μ_r``, ``μ_k`` and the variance ``σ_r²`` of the reference and of frame ``k``
warped onto it, and the noise variance ``σ_n²(μ_r) = α μ_r + β``:

``d = μ_k − μ_r``,  ``σ'² = max(σ_r², σ_n²)``,  ``E = mean_c d²/σ'² / c_k``,
``R = clamp(s exp(−E) − t, 0, 1)``, then a 5×5 minimum filter,

with ``s = s_motion`` where the motion field varies by more than ``m_th`` LR pixels over
3×3 pixels (a local-motion prior). The reference has ``R = 1``. The noise model is given
(``noise_profile=(α, β)``: a DNG ``NoiseProfile`` on the normalised scale) or estimated
from the reference (Immerkær's σ per channel, ``α = 0``, ``β = σ²``).

``c_k ≥ 1`` calibrates that model on the burst (``calibrate``; not in the paper). Where both
the reference and the aligned frame are flat (3×3 variance ``≤ σ_n²`` in every channel), a
static scene differs between them by noise alone, and if the noise is white with the modelled
variance, ``z = d / σ_n`` has a variance of at most :data:`FLAT_DIFF_VAR` = 2/9 there (each 3×3
mean has ``≤ σ_n²/9``). ``c_k`` = the robust variance of ``z`` on those pixels (``(q / 0.3186)²``,
``q`` the lower quartile of ``|z − median z|``, 0.3186 σ for a Gaussian; mean over channels) over
2/9, floored at 1: the statistic is only ever widened, an offset of the whole frame does not
count (``|z|`` is about the median), and a moving object barely counts until it covers three
quarters of those pixels (motion that brings texture onto a flat pixel leaves them). A
one-pixel noise estimate misses spatially correlated noise (JPEG, a phone's own denoising),
which 3×3 means do not average down: on the HDR+ phone burst ``c_k`` = 1.7-1.9; on white
noise ``c_k`` ≈ 1 (1 on the synthetic benchmark bursts, whose interpolated frames have less
than the bound, but for 2 of 8 parallax bursts: 1.1 and 2.0).

Two pitfalls of the IPOL code (issue 15) are avoided by construction: every frame,
the reference included, places its samples through the same map (the reference's
motion is zero, so its samples sit exactly on its pixel centres), and the robustness map
is sampled at the HR pixel positions for any factor, not upscaled by a fixed 2.

References:
    B. Wronski, I. Garcia-Dorado, M. Ernst, D. Kelly, M. Krainin, C.-K. Liang, M. Levoy,
    P. Milanfar, "Handheld multi-frame super-resolution", ACM Trans. Graph. 38(4), 2019,
    doi:10.1145/3306346.3323024 (``Wronski2019`` in ``BIBLIOGRAPHY.bib``).
    J. Lafenetre, G. Facciolo, T. Eboli, "Implementing handheld burst super-resolution",
    Image Processing On Line 13, 2023, doi:10.5201/ipol.2023.460 (``Lafenetre2023``).

Convention:
    Frames ``(N, C, h, w)`` (RGB or grey, ``C`` = 1 or 3) or mosaics ``(N, 1, h, w)`` with
    a ``cfa`` (``"RGGB"``...). Motion ``flow`` ``(N, 2, h, w)`` on the reference's LR grid,
    in LR pixels, channel 0 = x: reference pixel ``p`` is seen in frame ``k`` at
    ``p + flow[k, :, p]``; or homographies ``H_ref_src`` ``(N, 3, 3)`` (frame -> reference,
    LR pixels; :func:`flow_from_homographies`). Output ``(C_out, H, W)`` with
    ``H = round(F h)``, ``W = round(F w)`` on the standard grid: LR pixel ``i`` at HR
    ``F i + (F − 1)/2`` (``interpolate(align_corners=False)``, OpenCV ``resize``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F_

from srtorch.core.checks import BurstError, ShapeError, check_finite, check_shape
from srtorch.core.geometry import homography_flow, pixel_grid_to_normalized, sample_bilinear
from srtorch.core.threads import map_pieces, resolve_workers

__all__ = [
    "BAND_PIXELS_CPU",
    "CALIBRATION_MAX_PIXELS",
    "CALIBRATION_MIN_PIXELS",
    "DEFAULT_KERNEL",
    "DEFAULT_FILL_WEIGHT",
    "DEFAULT_FILL_WEIGHT_RAW",
    "DEFAULT_KERNEL_RAW",
    "DEFAULT_ROBUSTNESS",
    "FLAT_DIFF_VAR",
    "HandheldMerge",
    "HandheldResult",
    "flow_from_homographies",
    "kernel_covariance_Wronski2019",
    "merge_Wronski2019",
    "robustness_Wronski2019",
]

#: kernel parameters for RGB / grey frames (units: LR pixels; gradients on the [0, 1] scale)
DEFAULT_KERNEL: dict[str, float] = {
    "k_detail": 0.15,
    "k_denoise": 2.0,
    "d_th": 0.005,
    "d_tr": 0.04,
    "k_stretch": 1.0,
    "k_shrink": 1.0,
}
#: kernel parameters for Bayer mosaics (units: Bayer blocks = 2 raw pixels)
DEFAULT_KERNEL_RAW: dict[str, float] = {**DEFAULT_KERNEL, "k_detail": 0.1}
#: weight of the bicubic-upsampled reference added to every output pixel's sum (a fill where
#: the kernels of the accepted samples hardly reach, e.g. where only the reference is accepted);
#: by default (``fill_rejected=True``, session 8) scaled by the share of the other frames' weight
#: the robustness removed: a constant 0.2 cost 0.3-1.2 dB on real static MDSP bursts
#: (``benchmarks/results/handheld.md``, session 8)
DEFAULT_FILL_WEIGHT = 0.2
#: the same for mosaics: none (the half-resolution fill is blurrier than the sparse colour
#: lattices' own samples; any weight lowered the kodak24 raw figures: 0.01 -> -0.1 dB)
DEFAULT_FILL_WEIGHT_RAW = 0.0
#: output pixels per band of the merge on the CPU: 8 x 1 MP x2 at 1 thread, 2.2-2.4 CPU s against
#: 2.8-3.1 s with 2^21-pixel bands (2^17 about the same, 2^14 2.6-2.8 s; benchmarks/results/handheld.md,
#: session 8): each band's few dozen per-pixel temporaries (1 MiB each) stay in the cache
BAND_PIXELS_CPU = 1 << 18
#: robustness parameters
#: (the paper's t, s1, s2, M_th) and ``calibrate`` (1: the noise floor calibrated on the burst's flat
#: pixels, :data:`FLAT_DIFF_VAR`; 0: the model as given)
DEFAULT_ROBUSTNESS: dict[str, float] = {"t": 0.3, "s": 2.0, "s_motion": 1.0, "m_th": 0.8, "calibrate": 1.0}
#: variance of ``d / σ_n`` on flat pixels when two aligned frames differ by white noise of the modelled
#: variance ``σ_n²`` (at most: ``d`` is the difference of two 3x3 means, each of variance ``≤ σ_n²/9``)
FLAT_DIFF_VAR = 2 / 9
#: fewest flat reference pixels the calibration uses (fewer: no calibration)
CALIBRATION_MIN_PIXELS = 64
#: above about twice this many flat pixels the calibration uses a regular subsample of them (its quantiles
#: sort them: a 1 MP frame's would cost ~0.1 s per frame)
CALIBRATION_MAX_PIXELS = 1 << 16


# ----------------------------------------------------------------------------- helpers


def flow_from_homographies(H_ref_src: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Motion field ``(N, 2, h, w)`` of homographies: reference pixel ``p`` -> ``H_src_ref p − p``.

    ``H_ref_src`` maps frame pixels to reference pixels, so the reference pixel ``p`` is
    seen in frame ``k`` at ``H_ref_src[k]⁻¹ p`` (computed in float64).

    Convention:
        LR pixels, pixel centres at integers, channel 0 = x (column), 1 = y (row).

    Args:
        H_ref_src: ``(N, 3, 3)``.
        size: ``(h, w)`` of the reference.

    Returns:
        ``(N, 2, h, w)`` in the dtype of ``H_ref_src`` if floating (float32 otherwise).

    Example:
        >>> H = torch.eye(3).repeat(2, 1, 1); H[1, 0, 2] = 0.5  # frame 1 = reference shifted right
        >>> f = flow_from_homographies(H, (2, 3))
        >>> f.shape, f[1, 0].unique().tolist(), f[1, 1].unique().tolist()
        (torch.Size([2, 2, 2, 3]), [-0.5], [0.0])
    """
    check_shape(H_ref_src, "N 3 3", name="H_ref_src")
    h, w = size
    dt = H_ref_src.dtype if H_ref_src.is_floating_point() else torch.float32
    Hs = torch.linalg.inv(H_ref_src.double())  # (N, 3, 3) H_src_ref
    out = torch.empty(Hs.shape[0], 2, h, w, dtype=dt, device=H_ref_src.device)
    for k in range(Hs.shape[0]):  # one frame at a time: float64 temporaries of one frame only
        out[k] = homography_flow(Hs[k], (h, w))
    return out


def _sample(img: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Bilinear samples of ``img`` ``(B, C, h, w)`` at pixel positions ``x``, ``y`` ``(B, H, W)`` (border)."""
    return sample_bilinear(img, x, y, padding="border")


def _grid(x: torch.Tensor, y: torch.Tensor, h: int, w: int, dtype) -> torch.Tensor:
    """``grid_sample`` grid ``(1, H, W, 2)`` (``align_corners=True``) of pixel coordinates ``(H, W)``."""
    return pixel_grid_to_normalized(x, y, (h, w), dtype)[None]


def _band_upsample(m: torch.Tensor, r0: int, hb: int, fy: int, fx: int) -> torch.Tensor:
    """Rows ``r0 ... r0 + hb - 1`` of the bilinear ``fy x fx`` upsampling of ``m`` ``(1, C, h, w)`` on the
    standard grid (``interpolate(align_corners=False)``: border replicated), from the input rows they need.

    The rows sampled by output row ``r`` are ``floor((r + ½)/fy − ½)`` and the next: one input row
    of margin on each side of the band holds them, so the band equals the same rows of the whole.
    """
    hm = m.shape[-2]
    s0, s1 = max(r0 // fy - 1, 0), min(-(-(r0 + hb) // fy) + 1, hm)
    up = F_.interpolate(m[:, :, s0:s1], size=((s1 - s0) * fy, m.shape[-1] * fx), mode="bilinear",
                        align_corners=False)  # fmt: skip
    return up[:, :, r0 - s0 * fy : r0 - s0 * fy + hb]


def _hr_coords(n_out: int, n_in: int, dtype, device) -> torch.Tensor:
    """LR coordinates of the HR pixel centres on the standard grid (``align_corners=False``)."""
    return (torch.arange(n_out, dtype=dtype, device=device) + 0.5) * (n_in / n_out) - 0.5


def _box_stats(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """3x3 mean and variance (``count_include_pad=False``)."""
    m = F_.avg_pool2d(x, 3, 1, 1, count_include_pad=False)
    m2 = F_.avg_pool2d(x * x, 3, 1, 1, count_include_pad=False)
    return m, (m2 - m * m).clamp_min(0)


def _half_rgb(mosaics: torch.Tensor, cfa: str) -> torch.Tensor:
    """``(N, 1, h, w)`` Bayer mosaics -> ``(N, 3, h/2, w/2)``: R, mean of the two G, B of each 2x2 block."""
    from srtorch.core.cfa import cfa_channel_index

    idx = cfa_channel_index(cfa)
    out = mosaics.new_zeros(mosaics.shape[0], 3, mosaics.shape[-2] // 2, mosaics.shape[-1] // 2)
    for dy in range(2):
        for dx in range(2):
            c = idx[dy][dx]
            out[:, c] += mosaics[:, 0, dy::2, dx::2] * (0.5 if c == 1 else 1.0)
    return out


# ----------------------------------------------------------------------------- kernels


def kernel_covariance_Wronski2019(
    grey: torch.Tensor,
    *,
    k_detail: float = DEFAULT_KERNEL["k_detail"],
    k_denoise: float = DEFAULT_KERNEL["k_denoise"],
    d_th: float = DEFAULT_KERNEL["d_th"],
    d_tr: float = DEFAULT_KERNEL["d_tr"],
    k_stretch: float = DEFAULT_KERNEL["k_stretch"],
    k_shrink: float = DEFAULT_KERNEL["k_shrink"],
    sigma: float = 1.0,
    window: int = 5,
) -> torch.Tensor:
    """Inverse kernel covariance ``Ω⁻¹`` of every pixel, from the structure tensor (Wronski 2019 §5.1.2).

    See the module docstring for the formulas; ``Ω`` is stretched along edges and shrunk
    across them; ``D`` blends to the isotropic ``k_detail k_denoise`` in flat regions.

    Args:
        grey: ``(B, 1, h, w)`` image on [0, 1] (the reference's luminance).
        k_detail, k_denoise, d_th, d_tr, k_stretch, k_shrink: the paper's parameters
            (``k_*`` in pixels of ``grey``; ``d_*`` on the gradient-magnitude scale, per pixel).
        sigma, window: Gaussian window of the structure tensor.

    Returns:
        ``(B, 3, h, w)``: the entries ``(a, b, c)`` of ``Ω⁻¹ = [[a, b], [b, c]]`` (pixels⁻²).

    Example:
        >>> img = torch.zeros(1, 1, 16, 16); img[..., :, 8:] = 1.0  # a vertical edge
        >>> inv = kernel_covariance_Wronski2019(img)
        >>> a, b, c = inv[0, :, 8, 8].tolist()
        >>> a > 10 * c  # narrow across the edge (x), long along it (y)
        True
    """
    from srtorch.features.structure_tensor import structure_tensor

    check_shape(grey, "B 1 h w", name="grey")
    for name, v in (("k_detail", k_detail), ("k_denoise", k_denoise), ("k_stretch", k_stretch),
                    ("k_shrink", k_shrink), ("d_tr", d_tr)):  # fmt: skip
        if not v > 0:
            raise ValueError(f"{name} must be > 0, got {v}")
    axx, axy, ayy = structure_tensor(grey, sigma=sigma, window=window)
    half_tr = 0.5 * (axx + ayy)
    disc = torch.sqrt((0.5 * (axx - ayy)) ** 2 + axy * axy + 1e-20)
    l1 = half_tr + disc
    l2 = (half_tr - disc).clamp_min(0)
    A = 1 + torch.sqrt(((l1 - l2) / (l1 + l2 + 1e-12)).clamp(0, 1))
    D = (1 - torch.sqrt(l1.clamp_min(0)) / d_tr + d_th).clamp(0, 1)
    iso = k_detail * k_denoise
    s_along = (1 - D) * (k_detail * k_stretch * A) + D * iso
    s_across = (1 - D) * (k_detail / (k_shrink * A)) + D * iso
    theta = 0.5 * torch.atan2(2 * axy, axx - ayy)  # direction of the dominant gradient
    cg, sg = torch.cos(theta), torch.sin(theta)
    ia, ie = 1 / s_across**2, 1 / s_along**2  # inverse variances across / along the edge
    a = ia * cg * cg + ie * sg * sg
    b = (ia - ie) * cg * sg
    c = ia * sg * sg + ie * cg * cg
    return torch.cat([a, b, c], dim=1)


# ----------------------------------------------------------------------------- robustness


def robustness_Wronski2019(
    reference: torch.Tensor,
    warped: torch.Tensor,
    noise_var: tuple[torch.Tensor, torch.Tensor],
    flow: torch.Tensor | None = None,
    *,
    t: float = DEFAULT_ROBUSTNESS["t"],
    s: float = DEFAULT_ROBUSTNESS["s"],
    s_motion: float = DEFAULT_ROBUSTNESS["s_motion"],
    m_th: float = DEFAULT_ROBUSTNESS["m_th"],
    calibrate: float = DEFAULT_ROBUSTNESS["calibrate"],
) -> torch.Tensor:
    """Robustness ``R_k`` ``(N, 1, h, w)`` of aligned frames against the reference (Wronski 2019 §5.2).

    Args:
        reference: ``(C, h, w)``.
        warped: ``(N, C, h, w)``: every frame resampled onto the reference's grid.
        noise_var: ``(α, β)``, each broadcastable to ``(C, 1, 1)``: ``σ_n² = α μ + β``.
        flow: ``(N, 2, h, w)`` motion (for the local-motion prior) or ``None``.
        t, s, s_motion, m_th: the paper's threshold, scales and motion threshold.
        calibrate: calibrate the noise floor on the flat pixels (module docstring; 0: off).

    Returns:
        ``(N, 1, h, w)`` in ``[0, 1]``.

    Example:
        >>> ref = torch.full((3, 8, 8), 0.5)
        >>> frames = torch.stack([ref, ref + 0.2])  # the second frame disagrees everywhere
        >>> noise = (torch.zeros(1), torch.full((1,), 1e-4))
        >>> r = robustness_Wronski2019(ref, frames, noise)
        >>> r[0].min().item(), r[1].max().item()
        (1.0, 0.0)
    """
    alpha, beta = noise_var
    mu_r, var_r = _box_stats(reference[None])
    sn2 = (alpha.to(reference) * mu_r.clamp_min(0) + beta.to(reference)).clamp_min(1e-12)
    flat = (var_r <= sn2).all(1, keepdim=True)
    s2 = torch.maximum(var_r, sn2)
    return torch.cat([_robustness(mu_r, s2, warped[k : k + 1], None if flow is None else flow[k : k + 1],
                                  t=t, s=s, s_motion=s_motion, m_th=m_th, calibrate=calibrate, flat=flat)[0]
                      for k in range(warped.shape[0])])  # fmt: skip


def _robustness(
    mu_r: torch.Tensor, s2: torch.Tensor, warped: torch.Tensor, flow: torch.Tensor | None,
    *, t: float, s: float, s_motion: float, m_th: float, calibrate: float = 0.0,
    flat: torch.Tensor | None = None,
) -> tuple[torch.Tensor, float]:  # fmt: skip
    """:func:`robustness_Wronski2019` of one frame ``warped`` ``(1, C, h, w)`` from the reference's 3x3 means
    ``mu_r`` and ``σ'²`` ``(1, C, h, w)``; ``flat`` ``(1, 1, h, w)``: the reference pixels whose 3x3 variance
    is below the noise floor in every channel (the calibration's). Returns ``R`` and the calibration ``c``."""
    d = _box_mean3(warped).sub_(mu_r)
    E = (d * d / s2).mean(1, keepdim=True)
    c = 1.0
    if calibrate and flat is not None:  # the floor from the frame's own differences where only noise differs
        w = warped.detach()
        mu_k = _box_mean3(w)
        both = flat & (_box_mean3(w * w).sub_(mu_k * mu_k) <= s2).all(1, keepdim=True)  # flat in frame k too
        sel = both.flatten().nonzero().squeeze(1)
        sel = sel[:: max(1, sel.numel() // CALIBRATION_MAX_PIXELS)]  # a regular subsample of large frames
        z = d.detach().flatten(2)[:, :, sel] / s2.flatten(2)[:, :, sel].sqrt()  # (1, C, n): d / σ_n there
        if z.shape[-1] >= CALIBRATION_MIN_PIXELS:
            q = torch.quantile((z - z.median(-1, keepdim=True).values).abs(), 0.25, dim=-1)
            c = max(1.0, float((q / 0.3186).square().mean()) / FLAT_DIFF_VAR)  # lower quartile of |N(0, 1)|
            if c > 1:
                E = E / c
    if flow is not None and s_motion != s:
        spread = _rank_filter(flow, 3, torch.maximum) - _rank_filter(flow, 3, torch.minimum)
        spread = spread.amax(1, keepdim=True)
        scale = torch.where(spread > m_th, torch.full_like(E, s_motion), torch.full_like(E, s))
        R = (scale * torch.exp(-E) - t).clamp(0, 1)
    else:
        R = (s * torch.exp(-E) - t).clamp(0, 1)
    return _rank_filter(R, 5, torch.minimum), c  # 5x5 minimum filter


def _box_mean3(x: torch.Tensor) -> torch.Tensor:
    """3x3 mean of ``(B, C, h, w)`` over the pixels inside the image (``avg_pool2d``'s
    ``count_include_pad=False``), separable by shifted adds."""
    h, w = x.shape[-2:]
    if (torch.is_grad_enabled() and x.requires_grad) or h < 2 or w < 2:
        return F_.avg_pool2d(x, 3, 1, 1, count_include_pad=False)
    out = x
    for dim in (-1, -2):
        src, out = out, out.clone()
        n = out.shape[dim]
        out.narrow(dim, 1, n - 1).add_(src.narrow(dim, 0, n - 1))
        out.narrow(dim, 0, n - 1).add_(src.narrow(dim, 1, n - 1))
    cy = torch.full((h, 1), 3.0, dtype=x.dtype, device=x.device)
    cy[0], cy[-1] = 2.0, 2.0
    cx = torch.full((1, w), 3.0, dtype=x.dtype, device=x.device)
    cx[:, 0], cx[:, -1] = 2.0, 2.0
    return out.div_(cy * cx)


def _rank_filter(x: torch.Tensor, k: int, op) -> torch.Tensor:
    """``k x k`` maximum / minimum filter (``op`` = ``torch.maximum`` / ``torch.minimum``) of
    ``(..., h, w)``, separable, the window cut at the border (as ``max_pool2d``'s ``-inf`` padding)."""
    if torch.is_grad_enabled() and x.requires_grad:  # out= does not record autograd: pooling
        sign = 1.0 if op is torch.maximum else -1.0
        return sign * F_.max_pool2d(sign * x, k, 1, k // 2)
    out = x
    for dim in (-1, -2):
        src, out = out, out.clone()
        n = out.shape[dim]
        for sft in range(1, min(k // 2, n - 1) + 1):
            a, b = out.narrow(dim, sft, n - sft), src.narrow(dim, 0, n - sft)
            op(a, b, out=a)
            a, b = out.narrow(dim, 0, n - sft), src.narrow(dim, sft, n - sft)
            op(a, b, out=a)
    return out


# ----------------------------------------------------------------------------- merge


@dataclass
class HandheldResult:
    """Result of :func:`merge_Wronski2019`.

    Attributes:
        image: ``(C_out, H, W)`` merged HR image (not clipped).
        weight: ``(C_out, H, W)`` total kernel weight of every output pixel (its confidence),
            the fill's excluded.
        robustness: ``(N, 1, h_s, w_s)`` robustness maps on the reference's statistics grid
            (LR pixels; Bayer blocks for mosaics).
        noise: ``(α, β)`` of the noise model used, per channel.
        noise_source: ``"profile"`` or ``"estimated"``.
        calibration: per frame, the factor ``c ≥ 1`` by which the robustness statistic was divided
            (the noise floor calibrated on the flat pixels; 1 for the reference and where uncalibrated).
    """

    image: torch.Tensor
    weight: torch.Tensor
    robustness: torch.Tensor
    noise: tuple[list[float], list[float]]
    noise_source: str
    calibration: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary (no tensors)."""
        return {
            "noise_alpha": self.noise[0],
            "noise_beta": self.noise[1],
            "noise_source": self.noise_source,
            "robustness_mean": [float(v) for v in self.robustness.mean((1, 2, 3))],
            "noise_calibration": [round(float(v), 4) for v in self.calibration],
        }


def _noise_model(ref_stats: torch.Tensor, noise_profile: Any) -> tuple[torch.Tensor, torch.Tensor, str]:
    c = ref_stats.shape[0]
    if noise_profile is not None:
        a, b = noise_profile
        alpha = torch.as_tensor(a, dtype=ref_stats.dtype, device=ref_stats.device).reshape(-1, 1, 1)
        beta = torch.as_tensor(b, dtype=ref_stats.dtype, device=ref_stats.device).reshape(-1, 1, 1)
        if alpha.shape[0] not in (1, c) or beta.shape[0] not in (1, c):
            raise ValueError(
                f"noise_profile needs 1 or {c} values per term, got {alpha.shape[0]}/{beta.shape[0]}"
            )
        if bool((alpha < 0).any()) or bool((beta < 0).any()):
            raise ValueError("noise_profile (alpha, beta) must be >= 0")
        return alpha.expand(c, 1, 1), beta.expand(c, 1, 1), "profile"
    from srtorch.solvers.pocs import noise_sigma_Immerkaer1996

    sig = noise_sigma_Immerkaer1996(ref_stats.detach())
    return torch.zeros_like(sig).view(c, 1, 1), (sig * sig).view(c, 1, 1), "estimated"


def merge_Wronski2019(
    frames: torch.Tensor,
    scale: float,
    *,
    flow: torch.Tensor | None = None,
    H_ref_src: torch.Tensor | None = None,
    reference: int = 0,
    cfa: str | None = None,
    confidence: torch.Tensor | None = None,
    noise_profile: Any = None,
    robust: bool = True,
    kernel: dict[str, float] | None = None,
    robustness: dict[str, float] | None = None,
    fill_weight: float | None = None,
    fill_rejected: bool = True,
    tile_pixels: int | None = None,
    workers: int | None = None,
) -> HandheldResult:
    """Merge a burst into one HR image by steered kernel regression (Wronski et al. 2019).

    See the module docstring for the model. One gather pass per frame over the
    neighbourhood of samples of every output pixel (3×3 LR pixels; 4×4 raw samples for a
    mosaic, each added to its own colour channel), in bands of about ``tile_pixels`` output
    pixels, so memory is ``O(N h w)`` for the inputs plus ``O(H W)`` for the output.
    Differentiable in ``frames`` (the sample positions are not).

    Convention:
        See the module docstring: ``flow`` on the reference's LR grid, LR pixels, channel
        0 = x; output on the standard grid (LR pixel ``i`` at HR ``F i + (F−1)/2``).

    Args:
        frames: ``(N, C, h, w)`` on [0, 1]; with ``cfa``: ``(N, 1, h, w)`` Bayer mosaics
            (``h``, ``w`` even).
        scale: real factor ``F ≥ 1``; the output is ``round(F h) × round(F w)``.
        flow: ``(N, 2, h, w)`` motion (``p + flow[k, :, p]`` = where frame ``k`` sees the
            reference pixel ``p``; zero for the reference), e.g. from local alignment.
        H_ref_src: ``(N, 3, 3)`` homographies instead of ``flow`` (:func:`flow_from_homographies`).
        reference: index of the reference frame.
        cfa: Bayer pattern of mosaics (``"RGGB"``...), or ``None`` for RGB / grey frames.
        confidence: ``(N, 1, h, w)`` per-pixel alignment confidence in [0, 1] (multiplies
            the weights), or ``None``.
        noise_profile: ``(α, β)`` (scalars or per channel) of ``σ² = α μ + β`` on the
            normalised scale, e.g. a DNG ``NoiseProfile``; ``None``: estimated.
        robust: apply the robustness model (``False``: every frame weighs fully).
        kernel: overrides of :data:`DEFAULT_KERNEL` (:data:`DEFAULT_KERNEL_RAW` with ``cfa``).
        robustness: overrides of :data:`DEFAULT_ROBUSTNESS`.
        fill_weight: weight of the bicubic-upsampled reference (standard grid; for a mosaic,
            of its half-resolution RGB) in every output pixel's weighted sum; ``None``:
            :data:`DEFAULT_FILL_WEIGHT` (:data:`DEFAULT_FILL_WEIGHT_RAW` with ``cfa``); ``0``:
            none, the same fill with weight ``1e-6`` covers only pixels no kernel reaches.
        fill_rejected: scale the fill's weight at each output pixel by the share of the other
            frames' weight that the robustness, ``confidence`` or the frame border removed there
            (``1 − mean_k w_k``): the fill stands in for rejected samples (a moving object, where
            the lone reference samples interpolate worse than bicubic) and stays out of a static
            burst's result; ``False``: the constant ``fill_weight`` everywhere (sessions 5-7).
        tile_pixels: output pixels per band (any size gives the same result up to float rounding:
            a band's upsampled maps can differ from the whole image's in the last bit);
            ``None``: :data:`BAND_PIXELS_CPU` on the CPU (bands whose per-pixel temporaries stay
            in cache), ``1 << 21`` on other devices (fewer kernel launches).
        workers: bands merged at once, one thread each and per operation (the 1-thread result,
            bit for bit; without autograd only); ``None`` (default): ``torch.get_num_threads()``
            on the CPU, 1 elsewhere; 1: the bands one after the other, all threads per operation.
            8 x 1 MP x2 at 2 threads: 1.20-1.27 s against 1.45-1.51 s
            (``benchmarks/results/handheld.md``, session 8).

    Returns:
        :class:`HandheldResult` (``image`` ``(C, H, W)``, 3 channels for a mosaic).

    Raises:
        ShapeError: bad shapes (frames, flow, confidence, odd mosaic sizes).
        BurstError: fewer than one frame or a bad reference index.
        ValueError: ``scale < 1``, both or neither of ``flow`` / ``H_ref_src``, NaN input,
            unknown parameters.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> frames = torch.rand(1, 3, 12, 16, generator=g).repeat(4, 1, 1, 1)
        >>> out = merge_Wronski2019(frames, 2, H_ref_src=torch.eye(3).repeat(4, 1, 1))
        >>> out.image.shape, out.noise_source
        (torch.Size([3, 24, 32]), 'estimated')
    """
    from srtorch.core.cfa import cfa_channel_index, check_cfa

    check_shape(frames, "N C h w", name="frames")
    check_finite(frames, "frames")
    if not frames.is_floating_point():
        raise TypeError(f"frames must be floating on [0, 1], got {frames.dtype}")
    n, C, h, w = frames.shape
    if n < 1:
        raise BurstError("the burst has no frames")
    if not 0 <= reference < n:
        raise BurstError(f"reference {reference} is not a frame index (0..{n - 1})")
    if not (isinstance(scale, (int, float)) and math.isfinite(scale) and scale >= 1):
        raise ValueError(f"scale must be a real number >= 1, got {scale!r}")
    if (flow is None) == (H_ref_src is None):
        raise ValueError("give exactly one of flow=(N, 2, h, w) or H_ref_src=(N, 3, 3)")
    if H_ref_src is not None:
        if tuple(H_ref_src.shape) != (n, 3, 3):
            raise ShapeError(f"H_ref_src must be ({n}, 3, 3) for {n} frames, got {tuple(H_ref_src.shape)}")
        check_finite(H_ref_src, "H_ref_src")
        flow = flow_from_homographies(H_ref_src, (h, w))
    if tuple(flow.shape) != (n, 2, h, w):
        raise ShapeError(f"flow must be ({n}, 2, {h}, {w}), got {tuple(flow.shape)}")
    check_finite(flow, "flow")
    flow = flow.to(frames.dtype)
    if confidence is not None:
        if tuple(confidence.shape) != (n, 1, h, w):
            raise ShapeError(f"confidence must be ({n}, 1, {h}, {w}), got {tuple(confidence.shape)}")
        check_finite(confidence, "confidence")
        confidence = confidence.to(frames.dtype)
    raw = cfa is not None
    if raw:
        cfa = check_cfa(cfa)
        if C != 1:
            raise ShapeError(f"mosaics must have 1 channel, got {C}")
        if h % 2 or w % 2 or h < 6 or w < 6:
            raise ShapeError(f"mosaics must have even sizes of at least 6x6, got {h}x{w}")
    elif C not in (1, 3):
        raise ShapeError(f"frames must have 1 or 3 channels, got {C}")
    if h < 3 or w < 3:
        raise ShapeError(f"frames must be at least 3x3, got {h}x{w}")
    kp = dict(DEFAULT_KERNEL_RAW if raw else DEFAULT_KERNEL)
    for k, v in (kernel or {}).items():
        if k not in kp:
            raise ValueError(f"unknown kernel parameter {k!r}; valid: {sorted(kp)}")
        kp[k] = float(v)
    rp = dict(DEFAULT_ROBUSTNESS)
    for k, v in (robustness or {}).items():
        if k not in rp:
            raise ValueError(f"unknown robustness parameter {k!r}; valid: {sorted(rp)}")
        rp[k] = float(v)
    dt, dev = frames.dtype, frames.device

    # statistics grid: LR pixels (RGB) or Bayer blocks (raw), with its coordinate map
    if raw:
        stats = _half_rgb(frames, cfa)  # (N, 3, h/2, w/2)
        hs, ws = h // 2, w // 2
        to_s = 0.5  # stats coordinate = (sample coordinate - 0.5) / 2
        off_s = -0.25
    else:
        stats = frames
        hs, ws = h, w
        to_s, off_s = 1.0, 0.0
    ref_s = stats[reference]
    grey = ref_s.mean(0, keepdim=True)[None]
    inv_cov = kernel_covariance_Wronski2019(grey, **kp)[0]  # (3, hs, ws) in stats pixels⁻²
    if raw:
        inv_cov = inv_cov / 4  # in raw pixels⁻² (one block = 2 raw pixels)
    alpha, beta, nsrc = _noise_model(ref_s, noise_profile)

    # flow on the statistics grid (in stats pixels) -> warped statistics -> robustness
    if robust and n > 1:
        ys = torch.arange(hs, dtype=dt, device=dev) / to_s - off_s / to_s  # sample coords of stats centres
        xs = torch.arange(ws, dtype=dt, device=dev) / to_s - off_s / to_s
        YY, XX = torch.meshgrid(ys, xs, indexing="ij")
        R = torch.ones(n, 1, hs, ws, dtype=dt, device=dev)
        calib = [1.0] * n
        mu_r, var_r = _box_stats(ref_s[None])  # the reference's statistics, once for every frame
        floor = (alpha.to(ref_s) * mu_r.clamp_min(0) + beta.to(ref_s)).clamp_min(1e-12)
        flat = (var_r <= floor).all(1, keepdim=True)  # where only noise differs between aligned frames
        s2 = torch.maximum(var_r, floor)
        del var_r, floor
        for k in range(n):  # one frame at a time (memory: a few frames' worth of temporaries)
            if k == reference:
                continue
            fk = flow[k : k + 1]
            fs = _sample(fk, XX[None], YY[None]) if raw else fk  # at the block centres, raw pixels
            px = (XX + fs[:, 0]) * to_s + off_s
            py = (YY + fs[:, 1]) * to_s + off_s
            warped = _sample(stats[k : k + 1], px, py)
            # the local-motion prior needs a local motion field: a homography's is smooth by construction
            local = None if H_ref_src is not None else fs * to_s
            Rk, calib[k] = _robustness(mu_r, s2, warped, local, flat=flat, **rp)
            R[k] = Rk[0]
    else:
        R = torch.ones(n, 1, hs, ws, dtype=dt, device=dev)
        calib = [1.0] * n
    wmap = R  # per-frame weight map on the stats grid
    if confidence is not None:
        cs = confidence if not raw else F_.avg_pool2d(confidence, 2)
        wmap = wmap * cs.clamp(0, 1)

    # the samples' neighbourhood: 4x4 raw samples (2x2 of each of R and B), or 2x2 LR pixels (the
    # four around the position) when the widest kernel std is <= 1/3 px (a 3x3 window adds samples
    # >= 1 px away, of relative weight <= exp(-1 / (2 (1/3)^2)) = 0.011), else 3x3 (the paper's)
    s_max = max(kp["k_detail"] * kp["k_stretch"] * 2, kp["k_detail"] * kp["k_denoise"])
    if raw:
        offs, use_floor = (-1, 0, 1, 2), True
    elif s_max <= 1 / 3:
        offs, use_floor = (0, 1), True
    else:
        offs, use_floor = (-1, 0, 1), False
    pad = 2
    Ho, Wo = max(round(scale * h), 1), max(round(scale * w), 1)
    hp, wp = h + 2 * pad, w + 2 * pad
    # frames, reflect-padded (keeps the Bayer phase), channels first (C, h_p w_p) for a column gather
    padded = F_.pad(frames, (pad, pad, pad, pad), mode="reflect").flatten(2)
    if raw:
        idx = cfa_channel_index(cfa)
        cmap = torch.tensor(idx, dtype=torch.long, device=dev).repeat(hp // 2, wp // 2).flatten()
    Cout = 3 if raw else C
    Cw = Cout if raw else 1  # channels of the weight sum (one per colour for mosaics)
    xq_all = _hr_coords(Wo, w, dt, dev)
    yq_all = _hr_coords(Ho, h, dt, dev)
    # fill: the bicubic reference on the standard grid, weight fill_weight (>= 1e-6)
    if fill_weight is None:
        fill_weight = DEFAULT_FILL_WEIGHT_RAW if raw else DEFAULT_FILL_WEIGHT
    if not fill_weight >= 0:
        raise ValueError(f"fill_weight must be >= 0, got {fill_weight}")
    eps = max(float(fill_weight), 1e-6)
    fill = F_.interpolate(ref_s[None], size=(Ho, Wo), mode="bicubic", align_corners=False)[0]
    if tile_pixels is None:
        tile_pixels = BAND_PIXELS_CPU if dev.type == "cpu" else 1 << 21
    rows = max(1, min(Ho, int(tile_pixels) // max(Wo, 1)))
    tracked = [t for t in (frames, flow, confidence) if t is not None]
    inplace = not (torch.is_grad_enabled() and any(t.requires_grad for t in tracked))
    if inplace:  # the output overwrites the fill band by band (each band reads its fill first)
        image, weight = fill, torch.empty(Cw, Ho, Wo, dtype=dt, device=dev)
    else:
        out_img, out_w = [], []
    # the per-pixel maps, sampled bilinearly at the output pixels band by band (views, no copies)
    maps_s = (inv_cov[None], wmap[:, 0][None])  # on the statistics grid
    flow_l = flow.flatten(0, 1)[None]  # (1, 2N, h, w) on the sample grid
    lo_x, hi_x = 1 - pad, w + pad - 1 - offs[-1]  # base sample clamp (every offset stays in the padding)
    lo_y, hi_y = 1 - pad, h + pad - 1 - offs[-1]

    def band(r0: int) -> None:
        """Output rows ``r0 ... r0 + rows - 1`` (reading and writing only those rows of ``fill``)."""
        yq = yq_all[r0 : r0 + rows]
        hb = yq.shape[0]
        P = hb * Wo
        Y, X = torch.meshgrid(yq, xq_all, indexing="ij")  # (hb, Wo) sample coordinates
        if Ho % hs == 0 and Wo % ws == 0 and Ho % h == 0 and Wo % w == 0:  # integer factors: upsampling
            ic, wq = (_band_upsample(m, r0, hb, Ho // hs, Wo // ws)[0].flatten(1) for m in maps_s)
            fq = _band_upsample(flow_l, r0, hb, Ho // h, Wo // w)[0].view(n, 2, P)
        else:
            g_s = _grid(X * to_s + off_s, Y * to_s + off_s, hs, ws, dt)
            ic, wq = (F_.grid_sample(m, g_s, mode="bilinear", padding_mode="border", align_corners=True)[0]
                      .flatten(1) for m in maps_s)  # fmt: skip
            g_f = g_s if not raw else _grid(X, Y, h, w, dt)
            fq = F_.grid_sample(flow_l, g_f, mode="bilinear", padding_mode="border", align_corners=True)
            fq = fq[0].view(n, 2, P)
            del g_s, g_f
        a, b2, c = ic[0] * -0.5, ic[1] * -1.0, ic[2] * -0.5  # -Ω⁻¹/2, the cross term doubled
        del ic
        band_fill = fill[:, r0 : r0 + hb].reshape(Cout, P)
        acc = torch.zeros(P, dtype=dt, device=dev) if fill_rejected and n > 1 else None
        if acc is None:  # a constant fill weight, in every output pixel's sum from the start
            num = torch.mul(band_fill, eps)  # (Cout, P)
            den = torch.full((Cw, P), eps, dtype=dt, device=dev)
        else:  # the fill is added after the frames, weighted by what they left out
            num = torch.zeros(Cout, P, dtype=dt, device=dev)
            den = torch.zeros(Cw, P, dtype=dt, device=dev)
        Xf, Yf = X.flatten(), Y.flatten()
        for k in range(n):
            px = Xf + fq[k, 0]
            py = Yf + fq[k, 1]
            # output pixels that frame k does not see get no samples from it
            wk = wq[k] * ((px >= -0.5) & (px <= w - 0.5) & (py >= -0.5) & (py <= h - 0.5))
            if acc is not None and k != reference:
                acc.add_(wk)
            bx = torch.floor(px) if use_floor else torch.round(px)
            by = torch.floor(py) if use_floor else torch.round(py)
            fx, fy = px - bx, py - by  # position relative to the base sample
            # base sample index in the padded frame (int32: the padded frame has < 2^31 samples)
            base = by.clamp_(lo_y, hi_y).to(torch.int32).add_(pad).mul_(wp)
            base = base.add_(bx.clamp_(lo_x, hi_x).to(torch.int32)).add_(pad)
            del px, py, bx, by
            src = padded[k]
            dxs = [fx.neg() if ox == 0 else ox - fx for ox in offs]
            adxs = [a * dx for dx in dxs]
            for oy in offs:
                dy = fy.neg() if oy == 0 else oy - fy
                cdy2 = c * dy * dy
                bdy = b2 * dy
                for ox, dx, adx in zip(offs, dxs, adxs):
                    o = oy * wp + ox
                    sel = base + o if o else base
                    v = src.index_select(1, sel)  # (C, P)
                    wgt = torch.addcmul(cdy2, dx, adx.add(bdy)).exp_()  # exp(-½ dᵀ Ω⁻¹ d)
                    wgt = wgt.mul_(wk) if inplace else wgt * wk  # x R_k c_k
                    if raw:
                        ch = cmap.index_select(0, sel)[None]
                        num.scatter_add_(0, ch, v * wgt)
                        den.scatter_add_(0, ch, wgt[None])
                    else:
                        num.addcmul_(v, wgt)
                        den.add_(wgt)
        if acc is None:
            fill_w: Any = eps
        else:  # weight eps where every other frame is rejected (or unseen), ~0 where all agree
            fill_w = (1 - acc / (n - 1)).clamp(0, 1).mul(eps).clamp_min(1e-6)  # (P,)
            num.addcmul_(band_fill, fill_w)
            den = den.add_(fill_w)
        if inplace:
            image[:, r0 : r0 + hb] = num.div_(den).view(Cout, hb, Wo)
            weight[:, r0 : r0 + hb] = den.sub_(fill_w).view(Cw, hb, Wo)
        else:
            out_img.append((num / den).view(Cout, hb, Wo))
            out_w.append((den - fill_w).view(Cw, hb, Wo))

    starts = list(range(0, Ho, rows))
    workers = min(resolve_workers(workers, dev), len(starts)) if inplace else 1  # autograd: one by one
    for _ in map_pieces(band, starts, workers):  # bands concurrently: no per-operation thread barriers
        pass
    if not inplace:
        image, weight = torch.cat(out_img, 1), torch.cat(out_w, 1)
    return HandheldResult(
        image=image,
        weight=weight.expand(Cout, Ho, Wo),
        robustness=R,
        noise=([float(v) for v in alpha.flatten()], [float(v) for v in beta.flatten()]),
        noise_source=nsrc,
        calibration=calib,
    )


class HandheldMerge(torch.nn.Module):
    """Module shell of :func:`merge_Wronski2019`: holds the scale and parameters.

    Example:
        >>> m = HandheldMerge(2.0)
        >>> frames = torch.full((3, 1, 8, 8), 0.5)
        >>> m(frames, H_ref_src=torch.eye(3).repeat(3, 1, 1)).image.shape
        torch.Size([1, 16, 16])
    """

    def __init__(self, scale: float, *, cfa: str | None = None, **options: Any) -> None:
        super().__init__()
        self.scale = scale
        self.cfa = cfa
        self.options = options

    def forward(self, frames: torch.Tensor, **kwargs: Any) -> HandheldResult:
        """Merge ``frames`` (see :func:`merge_Wronski2019` for the keyword arguments)."""
        return merge_Wronski2019(frames, self.scale, cfa=self.cfa, **{**self.options, **kwargs})
