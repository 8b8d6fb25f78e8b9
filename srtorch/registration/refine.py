"""Intensity-based homography refinement under a photometric change (Lucas-Kanade / ECC family).

Forward-compositional Gauss-Newton (Lucas & Kanade 1981; Baker & Matthews, IJCV 2004,
doi:10.1023/B:VISI.0000011205.11775.fd) on the 8 homography parameters, solved jointly with a
polynomial intensity mapping ``ref(H x) ~ sum_k a_k src(x)^k`` (degree 1 = the gain/offset
invariance of ECC, Evangelidis & Psarakis, PAMI 2008; degree 3 also absorbs the nonlinear
intensity mapping function between exposures of SPEC §1). Pixels clipped in either frame
(outside ``clip``) carry no geometric information and get zero weight; a Huber IRLS weight
limits outliers. Coarse-to-fine over an optional pyramid.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from kornia.filters import gaussian_blur2d, spatial_gradient

from srtorch.core.checks import check_shape

__all__ = ["RefineResult", "refine_homography"]


@dataclass
class RefineResult:
    """Result of :func:`refine_homography`.

    Attributes:
        H_ref_src: ``(3, 3)`` refined homography (float64), or the initial one if refinement was rejected.
        converged: the update fell below ``tol`` before ``iterations`` ran out.
        accepted: the refined estimate was kept (enough valid pixels, moved at most ``max_change``).
        iterations: Gauss-Newton iterations run at the finest level.
        rms: weighted RMS photometric residual at the end (intensity units).
        valid_fraction: fraction of source pixels that took part at the finest level.
    """

    H_ref_src: torch.Tensor
    converged: bool
    accepted: bool
    iterations: int
    rms: float
    valid_fraction: float


def _corners_shift(Ha: torch.Tensor, Hb: torch.Tensor, h: int, w: int) -> float:
    c = torch.tensor(
        [[0, 0, 1], [w - 1, 0, 1], [w - 1, h - 1, 1], [0, h - 1, 1]], dtype=Ha.dtype, device=Ha.device
    )
    pa = c @ Ha.T
    pb = c @ Hb.T
    return float((pa[:, :2] / pa[:, 2:] - pb[:, :2] / pb[:, 2:]).norm(dim=1).max())


def _blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    if sigma <= 0:
        return x
    ks = 2 * int(round(3 * sigma)) + 1
    return gaussian_blur2d(x, (ks, ks), (sigma, sigma))


def _level_gn(
    ref_s: torch.Tensor,
    ref_raw: torch.Tensor,
    src_raw: torch.Tensor,
    H: torch.Tensor,
    wmask: torch.Tensor,
    ref_ok: torch.Tensor,
    iterations: int,
    degree: int,
    tol: float,
    huber: float,
    damping: float,
    presmooth: float,
    noise_weights: bool = True,
) -> tuple[torch.Tensor, bool, int, float, float]:
    """Gauss-Newton at one level, alternating the intensity mapping fit and the geometric step.

    The mapping ``P`` is fitted on the raw frames (``ref_raw(H x) ~ P(src_raw(x))``), then the
    mapped source is smoothed, ``t = K * P(src)``, and matched to the smoothed reference
    ``ref_s(H x)``: smoothing after the (nonlinear) mapping keeps edges unbiased.
    """
    h, w = src_raw.shape[-2:]
    hr, wr = ref_s.shape[-2:]
    dev, dt = src_raw.device, src_raw.dtype
    yy, xx = torch.meshgrid(
        torch.arange(h, device=dev, dtype=torch.float64),
        torch.arange(w, device=dev, dtype=torch.float64),
        indexing="ij",
    )
    cx, cy, sc = (w - 1) / 2, (h - 1) / 2, max(h, w) / 2
    T = torch.tensor(
        [[1 / sc, 0, -cx / sc], [0, 1 / sc, -cy / sc], [0, 0, 1]], dtype=torch.float64, device=dev
    )
    Tinv = torch.linalg.inv(T)
    xn = ((xx - cx) / sc).flatten().to(dt)
    yn = ((yy - cy) / sc).flatten().to(dt)
    pts = torch.stack([xx.flatten(), yy.flatten(), torch.ones_like(xx.flatten())], dim=1)  # (P, 3)
    s = src_raw.flatten()
    phi = torch.stack([s**k for k in range(degree + 1)], dim=1).to(torch.float64)  # (P, D)
    sigma_r = None
    converged, it, rms, vfrac = False, 0, float("nan"), 0.0
    for it in range(1, iterations + 1):
        q = pts @ H.T
        px, py = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
        grid = torch.stack([2 * px / max(wr - 1, 1) - 1, 2 * py / max(hr - 1, 1) - 1], dim=1).to(dt)
        grid4 = grid.view(1, h, w, 2)
        rw = F.grid_sample(ref_s, grid4, mode="bilinear", align_corners=True)
        rw_raw = (
            F.grid_sample(ref_raw, grid4, mode="bilinear", align_corners=True).flatten().to(torch.float64)
        )
        okw = F.grid_sample(ref_ok, grid4, mode="bilinear", align_corners=True) > 0.999
        inside = (px >= 1) & (px <= wr - 2) & (py >= 1) & (py <= hr - 2)
        g = spatial_gradient(rw, mode="sobel", normalized=True)[0, 0]  # (2, h, w)
        gx, gy = g[0].flatten(), g[1].flatten()
        valid = inside & okw.flatten() & wmask.flatten()
        # erode: gradients of the warped image are unreliable next to invalid pixels
        valid = (-F.max_pool2d(-valid.to(dt).view(1, 1, h, w), 5, stride=1, padding=2)).flatten() > 0.5
        vfrac = float(valid.to(torch.float64).mean())
        if int(valid.sum()) < 16 * (8 + degree + 1):
            return H, False, it, float("nan"), vfrac
        # 1. intensity mapping on the raw frames (weighted least squares)
        pv = phi[valid]
        a = torch.linalg.lstsq(pv, rw_raw[valid][:, None]).solution[:, 0]
        target = _blur((phi @ a).to(dt).view(1, 1, h, w), presmooth).flatten()
        # noise of the mapped source grows with the slope of the mapping: weight 1 / (1 + P'(s)^2)
        slope = sum(k * a[k] * s[valid].to(torch.float64) ** (k - 1) for k in range(1, degree + 1))
        w_noise = 1.0 / (1.0 + slope**2) if noise_weights else torch.ones_like(slope)
        # 2. geometric Gauss-Newton step on the smoothed frames
        e = (rw.flatten() - target)[valid].to(torch.float64)
        gxs, gys = gx * sc, gy * sc
        d = gxs * xn + gys * yn
        G = torch.stack([gxs * xn, gxs * yn, gxs, gys * xn, gys * yn, gys, -d * xn, -d * yn], dim=1)
        J = G[valid].to(torch.float64)
        wts = torch.ones_like(e)
        if sigma_r is not None and huber > 0:
            thr = huber * sigma_r
            en = e * w_noise.sqrt()
            wts = torch.where(en.abs() <= thr, torch.ones_like(e), thr / en.abs().clamp_min(1e-12))
        wts = wts * w_noise
        Jw = J * wts[:, None]
        A = Jw.T @ J
        A = A + damping * torch.diag(torch.diagonal(A)) + 1e-12 * torch.eye(8, dtype=A.dtype, device=dev)
        try:
            dp = torch.linalg.solve(A, -(Jw.T @ e))
        except RuntimeError:
            return H, False, it, float("nan"), vfrac
        en = e * w_noise.sqrt()
        mad = (en - en.median()).abs().median()
        sigma_r = float(1.4826 * mad) + 1e-6
        rms = float(((wts * e**2).sum() / wts.sum()).sqrt())
        D = torch.tensor(
            [[1 + dp[0], dp[1], dp[2]], [dp[3], 1 + dp[4], dp[5]], [dp[6], dp[7], 1.0]],
            dtype=torch.float64,
            device=dev,
        )
        H_new = H @ (Tinv @ D @ T)
        H_new = H_new / H_new[2, 2]
        if not bool(torch.isfinite(H_new).all()):
            return H, False, it, float("nan"), vfrac
        step = _corners_shift(H_new, H, h, w)
        H = H_new
        if step < tol:
            converged = True
            break
    return H, converged, it, rms, vfrac


def refine_homography(
    ref: torch.Tensor,
    src: torch.Tensor,
    H_ref_src: torch.Tensor,
    *,
    iterations: int = 30,
    levels: int = 1,
    degree: int = 5,
    clip: tuple[float, float] = (0.02, 0.98),
    presmooth: float = 0.0,
    huber: float = 2.0,
    mask_src: torch.Tensor | None = None,
    mask_ref: torch.Tensor | None = None,
    tol: float = 1e-3,
    max_change: float = 8.0,
    min_valid: float = 0.05,
    damping: float = 1e-6,
) -> RefineResult:
    r"""Refine ``H_ref_src`` so that ``ref(H x)`` matches ``P(src(x))`` for a polynomial ``P``.

    Minimises :math:`\sum_x w(x)\,\rho\big(\mathrm{ref}(H x) - \sum_{k=0}^{d} a_k\,\mathrm{src}(x)^k\big)`
    over the homography (forward-compositional Gauss-Newton, normalised coordinates) and the
    coefficients ``a`` jointly. ``w`` is 0 where ``src`` or the warped ``ref`` is outside
    ``clip`` (saturated / black: no information) or outside the masks; ``rho`` is Huber with
    threshold ``huber`` x the robust residual scale (0 = least squares).

    Convention:
        ``H_ref_src`` maps src pixel coords to ref pixel coords (3x3); images ``(1, 1, H, W)``
        grey on [0, 1]; the result is float64.

    Args:
        ref: reference frame.
        src: source frame (any exposure).
        H_ref_src: initial ``(3, 3)`` estimate (e.g. from features + RANSAC).
        iterations: Gauss-Newton iterations per level.
        levels: pyramid levels (1 = full resolution only).
        degree: degree of the intensity mapping polynomial.
        clip: intensities outside this range (in either frame) are ignored.
        presmooth: Gaussian sigma applied to the reference and the mapped source (0 = off, the default:
            with a nonlinear intensity mapping it costs accuracy).
        huber: Huber threshold in robust standard deviations (0 = off).
        mask_src: optional ``(H, W)`` valid region of ``src``.
        mask_ref: optional ``(H, W)`` valid region of ``ref``.
        tol: stop when the update moves no image corner by more than this (pixels).
        max_change: reject the refinement if it moves a corner farther than this from the start.
        min_valid: reject if fewer than this fraction of src pixels took part.
        damping: Levenberg-Marquardt damping of the normal equations.

    Returns:
        :class:`RefineResult`.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> ref = gaussian_blur2d(torch.rand(1, 1, 64, 64, generator=g), (9, 9), (2.0, 2.0))
        >>> H_true = torch.tensor([[1.0, 0, 0.3], [0, 1, -0.2], [0, 0, 1]])
        >>> from kornia.geometry.transform import warp_perspective
        >>> src = warp_perspective(ref, torch.linalg.inv(H_true)[None], (64, 64), align_corners=True)
        >>> res = refine_homography(ref, 0.5 * src + 0.2, torch.eye(3), clip=(-1.0, 2.0))
        >>> [round(v, 2) for v in res.H_ref_src[:2, 2].tolist()]
        [0.3, -0.2]
    """
    check_shape(ref, "1 1 H W", name="ref")
    check_shape(src, "1 1 H W", name="src")
    H0 = H_ref_src.to(device=src.device, dtype=torch.float64)
    if not bool(torch.isfinite(H0).all()):
        raise ValueError("H_ref_src must be finite")
    dt = src.dtype
    ref_ok = ((ref > clip[0]) & (ref < clip[1])).to(dt)
    src_ok = (src > clip[0]) & (src < clip[1])
    if mask_ref is not None:
        ref_ok = ref_ok * mask_ref.reshape(ref_ok.shape).to(dt)
    if mask_src is not None:
        src_ok = src_ok & mask_src.reshape(src_ok.shape).bool()
    # pixels whose smoothed value or gradient sees the padding or a clipped pixel carry false
    # content: erode the valid masks by the smoothing radius and drop a margin at the borders
    rad = int(round(3 * presmooth)) if presmooth > 0 else 0
    margin = rad + 2
    src_ok = src_ok.to(dt)
    if rad > 0:
        ref_ok = -F.max_pool2d(-ref_ok, 2 * rad + 1, stride=1, padding=rad)
        src_ok = -F.max_pool2d(-src_ok, 2 * rad + 1, stride=1, padding=rad)
    for ok in (ref_ok, src_ok):
        ok[..., :margin, :] = 0
        ok[..., -margin:, :] = 0
        ok[..., :, :margin] = 0
        ok[..., :, -margin:] = 0
    ref_s = _blur(ref, presmooth)
    # pyramid: coarse pixel i sits at fine 2 i + 0.5
    pyr = [(ref_s, ref, src, ref_ok, src_ok)]
    for _ in range(levels - 1):
        rs, r, s, ro, so = pyr[-1]
        if min(s.shape[-2:]) < 32 or min(r.shape[-2:]) < 32:
            break
        pyr.append(tuple(F.avg_pool2d(t, 2) for t in (rs, r, s, ro, so)))
    S = torch.tensor([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1]], dtype=torch.float64, device=src.device)
    Sinv = torch.linalg.inv(S)
    nl = len(pyr)
    H = H0
    for _ in range(nl - 1):
        H = Sinv @ H @ S
    converged, it, rms, vfrac = False, 0, float("nan"), 0.0
    for lev in range(nl - 1, -1, -1):
        rs, r, s, ro, so = pyr[lev]
        H, converged, it, rms, vfrac = _level_gn(
            rs if lev == 0 else r,
            r,
            s,
            H,
            so > 0.999,
            (ro > 0.999).to(dt),
            iterations,
            degree,
            tol * 2.0**-lev,
            huber,
            damping,
            presmooth if lev == 0 else 0.0,
        )
        if lev > 0:
            H = S @ H @ Sinv
    h, w = src.shape[-2:]
    accepted = (
        bool(torch.isfinite(H).all()) and vfrac >= min_valid and _corners_shift(H, H0, h, w) <= max_change
    )
    if not accepted:
        return RefineResult(H0, converged, False, it, rms, vfrac)
    return RefineResult(H / H[2, 2], converged, True, it, rms, vfrac)
