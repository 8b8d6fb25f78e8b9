"""Intensity-based homography refinement under a photometric change (Lucas-Kanade / ECC family).

Forward-compositional Gauss-Newton (Lucas & Kanade 1981; Baker & Matthews, IJCV 2004,
doi:10.1023/B:VISI.0000011205.11775.fd) on the 8 homography parameters, solved jointly with a
polynomial intensity mapping per colour channel ``ref_c(H x) ~ sum_k a_ck src_c(x)^k`` (degree 1 =
the gain/offset invariance of ECC, Evangelidis & Psarakis, PAMI 2008; higher degrees absorb the
nonlinear intensity mapping function between exposures of SPEC §1). The mapping is fitted per
channel because a camera response acts per channel: the luma of one exposure is *not* a function
of the luma of another (it depends on the colour), and matching luma biases the geometry on
colourful scenes. Pixels clipped in a channel of either frame (outside ``clip``) carry no
geometric information there and get zero weight; a Huber IRLS weight limits outliers.
Coarse-to-fine over a pyramid; at each level the cost is evaluated on at most ``max_points`` of
the most textured source pixels (warping only those, with the reference's gradients warped
by the chain rule), which bounds the cost per iteration independently of the image size.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from kornia.filters import gaussian_blur2d, spatial_gradient

from srtorch.core.checks import check_choice, check_shape
from srtorch.core.geometry import sample_bilinear

__all__ = [
    "RefineResult",
    "auto_levels",
    "holdout_losses",
    "level_points",
    "prime_reference_cache",
    "refine_homography",
]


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


def auto_levels(size_hw: tuple[int, int], min_size: int = 160) -> int:
    """Pyramid levels such that the coarsest level's short side stays ``>= min_size`` (at least 1).

    Example:
        >>> auto_levels((192, 192)), auto_levels((1000, 1000)), auto_levels((512, 768))
        (1, 3, 2)
    """
    n, s = 1, min(size_hw)
    while s // 2 >= min_size:
        n, s = n + 1, s // 2
    return n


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


def _erode(mask: torch.Tensor, size: int) -> torch.Tensor:
    """Minimum over a ``size`` x ``size`` window (borders see only the image); bool masks stay bool.

    A bool mask is eroded by ANDs of shifted slices, one 1-D pass per axis (several times
    cheaper than ``max_pool2d`` on CPU, same result).
    """
    if mask.dtype != torch.bool:
        p = size // 2
        return -F.max_pool2d(-mask, size, stride=1, padding=p)
    out = mask
    for dim in (-1, -2):
        n = out.shape[dim]
        r = min(size // 2, n - 1)
        acc = out.clone()
        for d in range(1, r + 1):  # out[i] &= in[i + d] and in[i - d] where inside the image
            acc.narrow(dim, 0, n - d).logical_and_(out.narrow(dim, d, n - d))
            acc.narrow(dim, d, n - d).logical_and_(out.narrow(dim, 0, n - d))
        out = acc
    return out


def level_scale(k: int, device=None) -> tuple[torch.Tensor, torch.Tensor]:
    """``S`` mapping pyramid level-``k`` pixel coordinates to level 0 (box pyramid, factor 2), and ``S^-1``.

    Convention:
        coarse pixel ``i`` sits at fine ``2^k i + (2^k - 1) / 2``; a homography between
        level-``k`` frames ``H_k`` is ``S^-1 H S`` of the level-0 one.

    Example:
        >>> S, Sinv = level_scale(1)
        >>> S.tolist()
        [[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]]
    """
    f = float(2**k)
    o = (f - 1) / 2
    S = torch.tensor([[f, 0, o], [0, f, o], [0, 0, 1]], dtype=torch.float64, device=device)
    Sinv = torch.tensor(
        [[1 / f, 0, -o / f], [0, 1 / f, -o / f], [0, 0, 1]], dtype=torch.float64, device=device
    )
    return S, Sinv


def _sample(img: torch.Tensor, px: torch.Tensor, py: torch.Tensor) -> torch.Tensor:
    """Bilinear samples ``(Ch, K)`` of ``img (1, Ch, H, W)`` at pixel coordinates (align_corners=True)."""
    return sample_bilinear(img, px.view(1, 1, -1), py.view(1, 1, -1))[0, :, 0]


def _ref_stack(ref: torch.Tensor, ref_ok: torch.Tensor) -> torch.Tensor:
    """``(1, 4C, H, W)``: the reference, its Sobel gradients (x then y, per pixel) and its valid mask.

    The mask is eroded by 3x3: the gradient and the bilinear sampling see a 1-px neighbourhood.
    """
    g = spatial_gradient(ref, mode="sobel", normalized=True)[0]  # (C, 2, H, W)
    ok = _erode(ref_ok > 0.999, 3).to(ref.dtype)[0]
    return torch.cat([ref[0], g[:, 0], g[:, 1], ok], dim=0)[None]


MODEL_PARAMS = {"translation": (2, 5), "affine": (0, 1, 2, 3, 4, 5), "homography": tuple(range(8))}
"""Indices of the 8 update parameters ``(h00-1, h01, h02, h10, h11-1, h12, h20, h21)`` each model moves."""
MODELS = tuple(MODEL_PARAMS)
BLOCK = 8  # px, the checkerboard blocks of the held-out split


def _textured(src: torch.Tensor, flat: torch.Tensor, max_points: int) -> torch.Tensor:
    """The ``max_points`` candidate pixels (flat indices) with the largest gradient magnitude, sorted."""
    if int(flat.numel()) <= max_points:
        return flat
    gsum = src[0].sum(dim=0)
    gm = torch.zeros_like(gsum)
    gm[1:-1, 1:-1] = (gsum[1:-1, 2:] - gsum[1:-1, :-2]).abs() + (gsum[2:, 1:-1] - gsum[:-2, 1:-1]).abs()
    flat = flat[torch.topk(gm.flatten()[flat], max_points, sorted=False).indices]
    return flat.sort().values


def level_points(src: torch.Tensor, src_ok: torch.Tensor, max_points: int) -> torch.Tensor:
    """The sample points of one level: flat indices of the ``max_points`` most textured valid pixels."""
    return _textured(src, _candidates(src_ok), max_points)


def _candidates(src_ok: torch.Tensor) -> torch.Tensor:
    """Flat indices of the valid source pixels at least 2 px from the border."""
    cand = src_ok.any(dim=1)[0].clone()
    cand[:2], cand[-2:], cand[:, :2], cand[:, -2:] = False, False, False, False
    return torch.nonzero(cand.flatten()).squeeze(1)


def _parity(flat: torch.Tensor, w: int) -> torch.Tensor:
    """0 / 1 checkerboard fold of each flat pixel index, by :data:`BLOCK` x :data:`BLOCK` blocks."""
    return ((flat // w) // BLOCK + (flat % w) // BLOCK) % 2


_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # the distinct (i, j) of sum_c w G_i G_j
_SYM = [0, 1, 2, 1, 3, 4, 2, 4, 5]  # row-major 3x3 (i, j) -> its entry in _PAIRS


def _level_gn(
    ref_stack: torch.Tensor,
    src: torch.Tensor,
    src_ok: torch.Tensor,
    H: torch.Tensor,
    iterations: int,
    degree: int,
    tol: float,
    huber: float,
    damping: float,
    max_points: int,
    model: str = "homography",
    fold: int | None = None,
    points: torch.Tensor | None = None,
) -> tuple[torch.Tensor, bool, int, float, float]:
    """Gauss-Newton at one level on a subsample of textured source pixels.

    ``model`` restricts the update to the parameters of a smaller motion model
    (:data:`MODEL_PARAMS`; from a translation / affine start the estimate stays one);
    ``fold`` (0 or 1) fits on that half of the sample points only (a checkerboard of
    :data:`BLOCK` px blocks, see :func:`holdout_losses`); ``points`` are precomputed sample
    points (:func:`level_points`; they already hold at most ``max_points``).

    Each iteration warps the sample points into the reference, samples the reference and its
    gradient there (``ref_stack``, see :func:`_ref_stack`), refits the per-channel mapping
    ``P_c`` on the valid samples and takes one weighted Gauss-Newton step on
    ``ref_c(H x) - P_c(src_c(x))`` (gradient by the chain rule through ``H``).

    Layout: every per-sample quantity is ``(C, K)`` (channel-major, contiguous) and invalid
    samples get weight 0 instead of being gathered out. The 8x8 normal matrix is assembled
    from the 3 geometric gradient rows ``G = (g_x, g_y, -d)`` and the 3 coordinate rows
    ``B = (x_n, y_n, 1)`` of the Jacobian ``J_(i,a) = G_i B_a``: ``sum_c w G_i G_j`` is
    reduced over channels first, then contracted with the per-point ``B_a B_b`` (fixed per
    level) in one small matrix product, so no ``(K, C, 8)`` Jacobian is materialised.
    Precision: the homography, the point coordinates, the intensity-mapping fit and the 8x8
    system are float64; the per-sample residuals and gradients are in the frames' dtype
    (at least float32; the reference samples come from ``grid_sample`` in that dtype anyway).
    """
    C, h, w = src.shape[1:]
    hr, wr = ref_stack.shape[-2:]
    dev = src.device
    f64 = torch.float64
    wdt = torch.promote_types(src.dtype, torch.float32)  # per-sample working dtype
    # sample points: valid source pixels away from the border, the most textured first
    flat = _candidates(src_ok) if points is None else points
    n_cand = int(flat.numel())
    if n_cand < 16 * (8 + degree + 1):
        return H, False, 0, float("nan"), n_cand / (h * w)
    if points is None:
        flat = _textured(src, flat, max_points)
    if fold is not None:
        flat = flat[_parity(flat, w) == fold]
        n_cand = int(flat.numel())
        if n_cand < 16 * (8 + degree + 1):
            return H, False, 0, float("nan"), n_cand / (h * w)
    idx = MODEL_PARAMS[model]
    ys = (flat // w).to(f64)
    xs = (flat % w).to(f64)
    s = src[0].flatten(1)[:, flat].to(f64)  # (C, K)
    s_ok = src_ok[0].flatten(1)[:, flat]  # (C, K)
    t = 2 * s - 1  # better conditioned basis than s^k
    phi = torch.stack([t**k for k in range(degree + 1)], dim=1)  # (C, D, K)
    dphi = torch.stack([k * t ** max(k - 1, 0) * 2 for k in range(degree + 1)], dim=1)
    cx, cy, sc = (w - 1) / 2, (h - 1) / 2, max(h, w) / 2
    T = torch.tensor([[1 / sc, 0, -cx / sc], [0, 1 / sc, -cy / sc], [0, 0, 1]], dtype=f64, device=dev)
    Tinv = torch.linalg.inv(T)
    xn, yn = (xs - cx) / sc, (ys - cy) / sc
    B = torch.stack([xn, yn, torch.ones_like(xn)])  # (3, K)
    BB = (B[:, None] * B[None]).reshape(9, -1).T  # (K, 9): B_a B_b
    xnw, ynw = xn.to(wdt), yn.to(wdt)
    pts = torch.stack([xs, ys, torch.ones_like(xs)], dim=1)
    eye = torch.eye(degree + 1, dtype=f64, device=dev)
    n_all = s_ok.numel()
    stride = max(1, n_all // 20000)  # robust scale from a strided subset of the samples
    sigma_r = None
    converged, it, rms, vfrac = False, 0, float("nan"), 0.0
    for it in range(1, iterations + 1):
        q = pts @ H.T
        z = q[:, 2]
        px, py = q[:, 0] / z, q[:, 1] / z
        smp = _sample(ref_stack, px, py).to(wdt)  # (4C, K)
        v, gu, gv, okr = smp[:C], smp[C : 2 * C], smp[2 * C : 3 * C], smp[3 * C :]
        inside = (px >= 1) & (px <= wr - 2) & (py >= 1) & (py <= hr - 2)
        valid = s_ok & (okr > 0.999) & inside  # (C, K)
        nv = int(valid.sum())
        vfrac = float(valid.any(dim=0).to(f64).mean()) * n_cand / (h * w)
        if nv < 16 * (8 + degree + 1):
            return H, False, it, float("nan"), vfrac
        m = valid.to(f64)
        # 1. per-channel intensity mapping, least squares on the valid samples (normal equations)
        pw = phi * m[:, None]
        a = torch.linalg.solve(pw @ phi.transpose(1, 2) + 1e-9 * eye, pw @ v.to(f64)[:, :, None])  # (C, D, 1)
        a = a.transpose(1, 2)  # (C, 1, D)
        target = (a @ phi)[:, 0].to(wdt)  # (C, K)
        slope = (a @ dphi)[:, 0].to(wdt)
        # 2. geometric step: d ref(H(x)) / dx by the chain rule, then the homography Jacobian
        Hw = H.to(wdt)
        pxw, pyw, r = px.to(wdt), py.to(wdt), (sc / z).to(wdt)
        gx = (gu * (Hw[0, 0] - pxw * Hw[2, 0]) + gv * (Hw[1, 0] - pyw * Hw[2, 0])) * r
        gy = (gu * (Hw[0, 1] - pxw * Hw[2, 1]) + gv * (Hw[1, 1] - pyw * Hw[2, 1])) * r
        G = (gx, gy, -(gx * xnw + gy * ynw))
        mw = valid.to(wdt)
        e = (v - target) * mw
        wn = mw / (1.0 + slope * slope)
        en = e * wn.sqrt()
        wts = wn
        if sigma_r is not None and huber > 0:
            thr = huber * sigma_r
            wts = wn * (thr / en.abs().clamp_min(thr))  # Huber: 1 inside the threshold
        Gw = [g * wts for g in G]
        P = torch.stack([(Gw[i] * G[j]).sum(dim=0) for i, j in _PAIRS]).to(f64)[_SYM]  # (9, K)
        A = (P @ BB).view(3, 3, 3, 3).permute(0, 2, 1, 3).reshape(9, 9)[:8, :8]
        gvec = (torch.stack([(g * e).sum(dim=0) for g in Gw]).to(f64) @ B.T).reshape(9)[:8]
        A = A + damping * torch.diag(torch.diagonal(A)) + 1e-12 * torch.eye(8, dtype=f64, device=dev)
        try:
            if len(idx) == 8:
                dp = torch.linalg.solve(A, -gvec)
            else:
                ii = torch.tensor(idx, device=dev)
                dp = torch.zeros(8, dtype=f64, device=dev)
                dp[ii] = torch.linalg.solve(A[ii][:, ii], -gvec[ii])
        except RuntimeError:
            return H, False, it, float("nan"), vfrac
        sub = en.T.reshape(-1)[::stride][valid.T.reshape(-1)[::stride]]
        if sub.numel() > 0:
            sigma_r = float(1.4826 * (sub - sub.median()).abs().median()) + 1e-6
        rms = float(((wts * e * e).sum() / wts.sum()).sqrt())
        D = torch.tensor(
            [[1 + dp[0], dp[1], dp[2]], [dp[3], 1 + dp[4], dp[5]], [dp[6], dp[7], 1.0]], dtype=f64, device=dev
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


def holdout_losses(
    ref_stack: torch.Tensor,
    src: torch.Tensor,
    src_ok: torch.Tensor,
    Hs: list[torch.Tensor],
    degree: int,
    max_points: int,
    fold: int | None = 1,
    points: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Dense residual of several estimates on the same sample points: per-block losses and R^2.

    The sample points are those :func:`_level_gn` uses (the ``max_points`` most textured valid
    source pixels); only points valid under *every* estimate count, so the estimates are
    compared on one common set. For each ``H`` the per-channel intensity mapping is fitted on
    the other fold's points (``1 - fold``; all points if ``fold`` is None) and the residual
    ``ref_c(H x) - P_c(src_c(x))`` (weight ``1 / (1 + P_c'^2)``) is evaluated on ``fold``'s points,
    truncated at 3 robust standard deviations (of the worst estimate's residuals), and summed per
    :data:`BLOCK` x :data:`BLOCK` block.

    Returns:
        ``(M, nb)`` per-block losses (float64; ``nb = 0`` when too few points) and the ``(M,)``
        explained variance ``1 - SSE / SST`` of the reference samples on the evaluated points
        (1 = perfect prediction, 0 = no better than the mean).
    """
    C, h, w = src.shape[1:]
    hr, wr = ref_stack.shape[-2:]
    dev, f64 = src.device, torch.float64
    M = len(Hs)
    empty = torch.zeros(M, 0, dtype=f64, device=dev), torch.full((M,), float("nan"), dtype=f64, device=dev)
    flat = level_points(src, src_ok, max_points) if points is None else points
    if int(flat.numel()) < 16 * (degree + 1):
        return empty
    ys, xs = (flat // w).to(f64), (flat % w).to(f64)
    s = src[0].flatten(1)[:, flat].to(f64)
    s_ok = src_ok[0].flatten(1)[:, flat]
    t = 2 * s - 1
    phi = torch.stack([t**k for k in range(degree + 1)], dim=1)  # (C, D, K)
    dphi = torch.stack([k * t ** max(k - 1, 0) * 2 for k in range(degree + 1)], dim=1)
    pts = torch.stack([xs, ys, torch.ones_like(xs)], dim=1)
    vals, valid = [], s_ok.clone()
    ref_vm = torch.cat([ref_stack[:, :C], ref_stack[:, 3 * C :]], dim=1)  # values and mask: no gradients
    for H in Hs:
        q = pts @ H.to(dev, f64).T
        px, py = q[:, 0] / q[:, 2], q[:, 1] / q[:, 2]
        smp = _sample(ref_vm, px, py).to(f64)
        inside = (px >= 1) & (px <= wr - 2) & (py >= 1) & (py <= hr - 2)
        valid &= (smp[C:] > 0.999) & inside
        vals.append(smp[:C])
    par = _parity(flat, w)
    test = valid if fold is None else valid & (par == fold)
    train = valid if fold is None else valid & (par != fold)
    if int(test.sum()) < 16 * (degree + 1) or int(train.sum()) < 16 * (degree + 1):
        return empty
    eye = torch.eye(degree + 1, dtype=f64, device=dev)
    errs = []
    sse, sst = [], []
    mt = test.to(f64)
    for v in vals:
        pw = phi * train.to(f64)[:, None]
        a = torch.linalg.solve(pw @ phi.transpose(1, 2) + 1e-9 * eye, pw @ v[:, :, None]).transpose(1, 2)
        e = (v - (a @ phi)[:, 0]) * mt
        errs.append(e * e / (1.0 + (a @ dphi)[:, 0] ** 2))
        sse.append(float((e * e).sum()))
        mu = (v * mt).sum(dim=1, keepdim=True) / mt.sum(dim=1, keepdim=True).clamp_min(1)
        sst.append(float((((v - mu) * mt) ** 2).sum()))
    err = torch.stack(errs)  # (M, C, K)
    # outliers (moving objects, occlusions) capped at 3 robust SDs of the *worst* estimate's
    # residuals: a scale pooled over the estimates collapses when most of them fit perfectly
    scale = max(float(err[m][test].sqrt().median()) for m in range(M))
    thr = 9.0 * (1.4826 * scale) ** 2 + 1e-12
    err = err.clamp_max(thr).sum(dim=1)  # (M, K)
    bid = (ys // BLOCK) * ((w + BLOCK - 1) // BLOCK) + xs // BLOCK
    keep = test.any(dim=0)
    _, inv = torch.unique(bid[keep], return_inverse=True)
    nb = int(inv.max()) + 1 if inv.numel() else 0
    blocks = torch.zeros(M, nb, dtype=f64, device=dev).index_add_(1, inv, err[:, keep])
    sst_t = torch.tensor(sst, dtype=f64, device=dev)
    r2 = 1.0 - torch.tensor(sse, dtype=f64, device=dev) / sst_t.clamp_min(1e-30)
    r2 = torch.where(sst_t > 1e-10 * float(test.sum()), r2, torch.nan)  # no texture: R^2 undefined
    return blocks, r2


def _check_pair(ref: torch.Tensor, src: torch.Tensor, H_ref_src: torch.Tensor) -> torch.Tensor:
    check_shape(ref, "1 C H W", name="ref")
    check_shape(src, "1 C H W", name="src")
    if ref.shape[1] != src.shape[1]:
        raise ValueError(f"ref and src must have the same channels, got {ref.shape[1]} and {src.shape[1]}")
    H0 = H_ref_src.to(device=src.device, dtype=torch.float64)
    if not bool(torch.isfinite(H0).all()):
        raise ValueError("H_ref_src must be finite")
    return H0


COARSE_VALID = 0.75
"""A coarse pyramid pixel is valid when at least this fraction of its level-0 footprint is."""


def _valid_pyramid(x: torch.Tensor, ok: torch.Tensor, levels: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Box pyramid ``[(x_k, ok_k)]`` of an image and its validity mask (1 = usable), mask-aware.

    Level ``k`` pixel: the mean of the *valid* level-0 pixels of its ``2^k x 2^k`` footprint,
    valid (``ok_k = 1``) when they are at least :data:`COARSE_VALID` of it. The valid
    fraction is pooled as a fraction, so the rule does not compound over levels: requiring
    every pooled pixel to be valid (as before session 6) made a coarse pixel need all
    ``4^k`` pixels of its footprint valid, and 3 % scattered clipped pixels left no valid
    pixel on the coarsest level of a 12 MP frame (whose pyramid has 5 levels: 2000 x 2000
    kept 6 % on its coarsest, 1000 x 1000 69 %), so :func:`select_motion_model` failed with
    "too little valid overlap" on every frame.

    Example:
        >>> x = torch.rand(1, 1, 64, 64)
        >>> ok = torch.ones_like(x)
        >>> ok[..., ::8, ::8] = 0  # 1.6 % scattered invalid pixels
        >>> [float(o.mean()) for _, o in _valid_pyramid(x, ok, 3)]
        [0.984375, 1.0, 1.0]
    """
    pyr = [(x, ok)]
    w = ok
    for _ in range(levels - 1):
        xp = pyr[-1][0]
        if min(xp.shape[-2:]) < 32:
            break
        wx = F.avg_pool2d(xp * w, 2)
        w = F.avg_pool2d(w, 2)
        xc = torch.where(w > 0, wx / w.clamp_min(1e-12), F.avg_pool2d(xp, 2))
        pyr.append((xc, (w >= COARSE_VALID).to(ok.dtype)))
    return pyr


def _prepare(x, mask, levels, clip, presmooth, dt):
    """The ``(x, ok)`` pyramid of one frame (``ok`` in ``dt``): valid inside ``clip`` and ``mask``."""
    rad = int(round(3 * presmooth)) if presmooth > 0 else 0
    ok = ((x > clip[0]) & (x < clip[1])).to(dt)  # smoothed values next to clipped pixels mix in false content
    if mask is not None:
        ok = ok * mask.reshape(x.shape[-2:]).to(dt)
    if rad > 0:
        ok, x = _erode(ok, 2 * rad + 1), _blur(x, presmooth)
    return _valid_pyramid(x, ok, levels)


def _cache_key(ref, levels, clip, presmooth, mask_ref):
    return (levels, tuple(clip), float(presmooth), tuple(ref.shape), mask_ref is None)


def prime_reference_cache(
    ref: torch.Tensor, levels: int, clip: tuple[float, float], reference_cache: dict, presmooth: float = 0.0
) -> dict:
    """Fill ``reference_cache`` with the reference's stacks for ``(levels, clip, presmooth)`` (no mask).

    The same entry :func:`refine_homography` / :func:`~srtorch.registration.select.select_motion_model`
    would build on their first call; primed beforehand, the cache is only read, so calls running
    concurrently (one thread per frame pair) can share it. Returns ``reference_cache``.
    """
    key = _cache_key(ref, levels, clip, presmooth, None)
    if reference_cache.get("key") != key:
        stacks = [_ref_stack(r, ro) for r, ro in _prepare(ref, None, levels, clip, presmooth, ref.dtype)]
        reference_cache.clear()
        reference_cache.update(key=key, stacks=stacks)
    return reference_cache


def _pyramids(ref, src, levels, clip, presmooth, mask_src, mask_ref, reference_cache):
    """The reference's stacks (:func:`_ref_stack`, cached) and the source's ``(x, ok)`` pyramid."""
    key = _cache_key(ref, levels, clip, presmooth, mask_ref)
    if reference_cache is not None and mask_ref is None and reference_cache.get("key") == key:
        ref_pyr = reference_cache["stacks"]
    else:
        ref_pyr = [_ref_stack(r, ro) for r, ro in _prepare(ref, mask_ref, levels, clip, presmooth, src.dtype)]
        if reference_cache is not None and mask_ref is None:
            reference_cache.clear()
            reference_cache.update(key=key, stacks=ref_pyr)
    return ref_pyr, _prepare(src, mask_src, levels, clip, presmooth, src.dtype)


def _src_level(src_pyr, lev: int, clip_margin: int):
    s, so = src_pyr[lev]
    so = so > 0.999
    if clip_margin > 0:
        so = _erode(so, 2 * clip_margin + 1)
    return s, so


def _coarse_to_fine(
    ref_pyr,
    src_pyr,
    H0: torch.Tensor,
    start: int | None,
    *,
    iterations: int,
    degree: int,
    tol: float,
    coarse_tol: float,
    huber: float,
    damping: float,
    max_points: int,
    coarse_points: float,
    clip_margin: int,
    model: str,
):
    """Gauss-Newton from pyramid level ``start`` (``None`` = the coarsest) down to 0; ``H0`` in level-0 px."""
    nl = min(len(ref_pyr), len(src_pyr))
    start = nl - 1 if start is None else min(start, nl - 1)
    S, Sinv = level_scale(1, H0.device)
    H = H0
    for _ in range(start):
        H = Sinv @ H @ S
    converged, it, rms, vfrac = False, 0, float("nan"), 0.0
    for lev in range(start, -1, -1):
        s, so = _src_level(src_pyr, lev, clip_margin)
        mp = max_points if lev == 0 else max(int(max_points * coarse_points), 1)
        tl = (tol if lev == 0 else max(tol, coarse_tol)) * 2.0**-lev  # in level-lev pixels
        H, converged, it, rms, vfrac = _level_gn(
            ref_pyr[lev], s, so, H, iterations, degree, tl, huber, damping, mp, model
        )
        if lev > 0:
            H = S @ H @ Sinv
    return H, converged, it, rms, vfrac


def refine_homography(
    ref: torch.Tensor,
    src: torch.Tensor,
    H_ref_src: torch.Tensor,
    *,
    iterations: int = 30,
    levels: int | None = 1,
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
    max_points: int = 60_000,
    clip_margin: int = 2,
    reference_cache: dict | None = None,
    coarse_points: float = 0.25,
    coarse_tol: float = 0.02,
    model: str = "homography",
) -> RefineResult:
    r"""Refine ``H_ref_src`` so that ``ref_c(H x)`` matches ``P_c(src_c(x))`` for polynomials ``P_c``.

    Minimises :math:`\sum_{x,c} w_c(x)\,\rho\big(\mathrm{ref}_c(H x) - \sum_{k=0}^{d} a_{ck}\,
    \mathrm{src}_c(x)^k\big)` over the homography (forward-compositional Gauss-Newton, normalised
    coordinates) and the coefficients ``a`` (refitted every iteration). ``w_c`` is 0 where
    channel ``c`` of ``src`` or of the warped ``ref`` is outside ``clip`` (saturated / black: no
    information) or outside the masks (source pixels also within ``clip_margin`` of those;
    on a coarse level, pixels with less than :data:`COARSE_VALID` of their footprint valid,
    the others the mean of their valid pixels, see :func:`_valid_pyramid`),
    and ``1 / (1 + P_c'^2)`` otherwise (the noise of the mapped source grows with the
    mapping's slope); ``rho`` is Huber with threshold ``huber`` x
    the robust residual scale (0 = least squares). The finest level uses at most ``max_points``
    source pixels (the largest gradients), the coarser levels ``coarse_points`` of that and stop
    at the looser ``coarse_tol``: they only have to bring the estimate into the finest level's
    basin, whose fixed point is the answer (on the 8 x 1 MP ``srtorch bench`` burst this halves
    the refinement's cost and moves no corner by more than 2e-5 px).

    Convention:
        ``H_ref_src`` maps src pixel coords to ref pixel coords (3x3); images ``(1, C, H, W)``
        (same C, e.g. grey or RGB) on [0, 1]; the result is float64. Pyramid: coarse pixel ``i``
        sits at fine ``2 i + 0.5``.

    Args:
        ref: reference frame.
        src: source frame (any exposure).
        H_ref_src: initial ``(3, 3)`` estimate (e.g. from features + RANSAC).
        iterations: Gauss-Newton iterations per level.
        levels: pyramid levels (1 = full resolution only; ``None`` = :func:`auto_levels`).
        degree: degree of the intensity mapping polynomial.
        clip: intensities outside this range (per channel, in either frame) are ignored.
        presmooth: Gaussian sigma applied to both frames first (0 = off, the default).
        huber: Huber threshold in robust standard deviations (0 = off).
        mask_src: optional ``(H, W)`` valid region of ``src``.
        mask_ref: optional ``(H, W)`` valid region of ``ref``.
        tol: stop when the update moves no image corner by more than this (pixels).
        max_change: reject the refinement if it moves a corner farther than this from the start.
        min_valid: reject if fewer than this fraction of src pixels took part.
        damping: Levenberg-Marquardt damping of the normal equations.
        max_points: source pixels used per level (the most textured ones).
        clip_margin: source pixels within this many pixels (per level) of a clipped / masked one
            are ignored too: next to clipping the mapping is steepest and least reliable
            (2 chosen on held-out Kodak bursts, kodim13-18: 0.031 -> 0.025 LR px with exposure steps).
        reference_cache: optional dict, reused across calls with the same ``ref`` (and options):
            holds the reference's pyramid and gradients (a burst refines every frame against one
            reference).
        coarse_points: fraction of ``max_points`` used on the levels above the finest.
        coarse_tol: ``tol`` of the levels above the finest (full-resolution pixels; the larger
            of the two applies).
        model: ``"homography"`` (8 parameters), ``"affine"`` (6) or ``"translation"`` (2): the
            parameters the update moves (from a start of that model the result stays one).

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
    check_choice(model, MODELS, "model")
    H0 = _check_pair(ref, src, H_ref_src)
    if levels is None:
        levels = auto_levels(tuple(src.shape[-2:]))
    ref_pyr, src_pyr = _pyramids(ref, src, levels, clip, presmooth, mask_src, mask_ref, reference_cache)
    H, converged, it, rms, vfrac = _coarse_to_fine(
        ref_pyr,
        src_pyr,
        H0,
        None,
        iterations=iterations,
        degree=degree,
        tol=tol,
        coarse_tol=coarse_tol,
        huber=huber,
        damping=damping,
        max_points=max_points,
        coarse_points=coarse_points,
        clip_margin=clip_margin,
        model=model,
    )
    h, w = src.shape[-2:]
    accepted = (
        bool(torch.isfinite(H).all()) and vfrac >= min_valid and _corners_shift(H, H0, h, w) <= max_change
    )
    if not accepted:
        return RefineResult(H0, converged, False, it, rms, vfrac)
    return RefineResult(H / H[2, 2], converged, True, it, rms, vfrac)
