"""Quality and accuracy metrics used by every test and benchmark.

Convention:
    Images are ``(B, C, H, W)`` in ``[0, data_range]``; metrics return one value
    per batch item, shape ``(B,)``. ``border`` crops that many pixels from every
    side before measuring. Points are ``(K, 2)`` tensors of ``(x, y)``; sizes are
    ``(h, w)``; ``H_b_a`` maps pixel coordinates of image ``a`` to image ``b``.
"""

from __future__ import annotations

import torch

from srtorch.core.checks import ShapeError, check_shape

__all__ = ["corner_error", "cpsnr", "mse", "psnr", "repeatability", "ssim"]


def _crop(x: torch.Tensor, border: int) -> torch.Tensor:
    if border < 0:
        raise ValueError(f"border must be >= 0, got {border}")
    if border == 0:
        return x
    h, w = x.shape[-2:]
    if 2 * border >= min(h, w):
        raise ValueError(f"border {border} leaves nothing of a {h}x{w} image")
    return x[..., border:-border, border:-border]


def _pair(x: torch.Tensor, y: torch.Tensor, border: int) -> tuple[torch.Tensor, torch.Tensor]:
    check_shape(x, "B C H W", name="x")
    check_shape(y, "B C H W", name="y")
    if x.shape != y.shape:
        raise ShapeError(f"x and y must have the same shape, got {tuple(x.shape)} and {tuple(y.shape)}")
    return _crop(x, border), _crop(y, border)


def mse(x: torch.Tensor, y: torch.Tensor, *, border: int = 0) -> torch.Tensor:
    """Mean squared error over channels and pixels, per batch item ``(B,)``.

    Example:
        >>> mse(torch.zeros(1, 3, 4, 4), torch.full((1, 3, 4, 4), 0.5))
        tensor([0.2500])
    """
    x, y = _pair(x, y, border)
    return ((x - y) ** 2).flatten(1).mean(1)


def cpsnr(x: torch.Tensor, y: torch.Tensor, *, data_range: float = 1.0, border: int = 0) -> torch.Tensor:
    """Colour PSNR in dB: one MSE over all channels jointly, ``10 log10(range² / MSE)``.

    This is the demosaicking literature's CPSNR (the MSE of R, G and B averaged,
    then converted). For one channel it equals :func:`psnr`. Identical images
    give ``inf``.

    Example:
        >>> x = torch.zeros(1, 3, 8, 8)
        >>> round(float(cpsnr(x, x + 0.1)[0]), 2)
        20.0
    """
    m = mse(x, y, border=border)
    return 10 * torch.log10(data_range**2 / m)


def psnr(x: torch.Tensor, y: torch.Tensor, *, data_range: float = 1.0, border: int = 0) -> torch.Tensor:
    """PSNR in dB over all channels and pixels, per batch item (same as :func:`cpsnr`).

    Example:
        >>> x = torch.zeros(2, 1, 8, 8)
        >>> psnr(x, x + 0.01).round()
        tensor([40., 40.])
    """
    return cpsnr(x, y, data_range=data_range, border=border)


def ssim(
    x: torch.Tensor,
    y: torch.Tensor,
    *,
    data_range: float = 1.0,
    border: int = 0,
    window_size: int = 11,
) -> torch.Tensor:
    """Mean SSIM (kornia's, Gaussian window) per batch item ``(B,)``.

    Border pixels whose window reaches outside the (cropped) image are excluded.

    Example:
        >>> x = torch.rand(1, 1, 32, 32, generator=torch.Generator().manual_seed(0))
        >>> float(ssim(x, x)[0])
        1.0
    """
    import kornia

    x, y = _pair(x, y, border)
    if min(x.shape[-2:]) < window_size:
        raise ShapeError(
            f"ssim needs images of at least {window_size}x{window_size} pixels (the window) after the "
            f"border crop, got {tuple(x.shape[-2:])}; pass a smaller window_size"
        )
    smap = kornia.metrics.ssim(x, y, window_size, max_val=data_range, padding="valid")
    return smap.flatten(1).mean(1)


def _apply_h(H: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    ph = torch.cat([pts, torch.ones_like(pts[..., :1])], -1)
    q = ph @ H.transpose(-1, -2)
    return q[..., :2] / q[..., 2:3]


def corner_error(H_est: torch.Tensor, H_true: torch.Tensor, size_hw: tuple[int, int]) -> torch.Tensor:
    """Mean distance (pixels) between the image corners mapped by ``H_est`` and by ``H_true``.

    Args:
        H_est: estimated homographies ``(..., 3, 3)``.
        H_true: true homographies, same shape.
        size_hw: ``(h, w)`` of the source image; corners at ``(0, 0)``, ``(w-1, 0)``,
            ``(w-1, h-1)``, ``(0, h-1)`` (pixel centres).

    Returns:
        ``(...)`` mean corner error.

    Example:
        >>> H = torch.eye(3)
        >>> T = torch.tensor([[1.0, 0, 0.5], [0, 1, 0], [0, 0, 1]])
        >>> corner_error(T, H, (10, 20))
        tensor(0.5000)
    """
    if H_est.shape[-2:] != (3, 3) or H_true.shape[-2:] != (3, 3):
        raise ShapeError(f"homographies must be (..., 3, 3), got {tuple(H_est.shape)}, {tuple(H_true.shape)}")
    h, w = size_hw
    dt = torch.promote_types(H_est.dtype, H_true.dtype)
    c = torch.tensor([[0, 0], [w - 1, 0], [w - 1, h - 1], [0, h - 1]], dtype=dt, device=H_est.device)
    a = _apply_h(H_est.to(dt), c)
    b = _apply_h(H_true.to(dt), c)
    return (a - b).norm(dim=-1).mean(-1)


def _inside(pts: torch.Tensor, size: tuple[int, int] | None, mask: torch.Tensor | None) -> torch.Tensor:
    keep = torch.ones(pts.shape[0], dtype=torch.bool, device=pts.device)
    if size is not None:
        h, w = size
        keep &= (pts[:, 0] >= 0) & (pts[:, 0] <= w - 1) & (pts[:, 1] >= 0) & (pts[:, 1] <= h - 1)
    if mask is not None:
        m = mask.reshape(mask.shape[-2:]).bool()
        hm, wm = m.shape
        xi = pts[:, 0].round().long()
        yi = pts[:, 1].round().long()
        ok = (xi >= 0) & (xi < wm) & (yi >= 0) & (yi < hm)
        inm = torch.zeros_like(keep)
        inm[ok] = m[yi[ok], xi[ok]]
        keep &= inm
    return keep


def repeatability(
    points_a: torch.Tensor,
    points_b: torch.Tensor,
    H_b_a: torch.Tensor | None = None,
    *,
    radius: float = 1.0,
    size_a: tuple[int, int] | None = None,
    size_b: tuple[int, int] | None = None,
    mask_a: torch.Tensor | None = None,
    mask_b: torch.Tensor | None = None,
) -> dict[str, float]:
    """Repeatability of interest points, the dissertation's protocol (SPEC §2).

    Points of ``a`` are mapped into ``b`` by ``H_b_a`` (identity when ``None``).
    Only points inside the common region count: a point of ``a`` counts when its
    image lies inside ``b`` (``size_b``) and ``mask_b``, and inside ``mask_a``;
    a point of ``b`` counts when its pre-image lies inside ``a`` and both masks.
    A point of ``a`` is *repeated* when some counted point of ``b`` lies within
    Chebyshev distance ``radius`` (``radius=1``: its 3×3 neighbourhood).
    ``rate = N / min(N1, N2)``.

    Args:
        points_a: ``(K1, 2)`` points ``(x, y)`` in image ``a``.
        points_b: ``(K2, 2)`` points in image ``b``.
        H_b_a: ``(3, 3)`` homography from ``a`` to ``b``.
        radius: Chebyshev distance in pixels for a repeat.
        size_a: ``(h, w)`` of ``a`` (limits the pre-images of ``b``'s points).
        size_b: ``(h, w)`` of ``b``.
        mask_a: ``(h, w)`` valid region of ``a`` (nonzero = valid).
        mask_b: ``(h, w)`` valid region of ``b``.

    Returns:
        ``{"rate", "n_repeated", "n_a", "n_b"}``; ``rate`` is 0 when a side has no points.

    Example:
        >>> a = torch.tensor([[10.0, 10.0], [20.0, 5.0], [3.0, 3.0]])
        >>> b = torch.tensor([[11.0, 9.0], [40.0, 40.0]])
        >>> repeatability(a, b)
        {'rate': 0.5, 'n_repeated': 1, 'n_a': 3, 'n_b': 2}
    """
    for p, n in ((points_a, "points_a"), (points_b, "points_b")):
        check_shape(p, "K 2", name=n)
    dt = torch.float64
    pa = points_a.to(dt)
    pb = points_b.to(dt)
    H = torch.eye(3, dtype=dt, device=pa.device) if H_b_a is None else H_b_a.to(dt).reshape(3, 3)
    pa_in_b = _apply_h(H, pa) if len(pa) else pa
    pb_in_a = _apply_h(torch.linalg.inv(H), pb) if len(pb) else pb
    keep_a = _inside(pa, size_a, mask_a) & _inside(pa_in_b, size_b, mask_b)
    keep_b = _inside(pb, size_b, mask_b) & _inside(pb_in_a, size_a, mask_a)
    qa = pa_in_b[keep_a]
    qb = pb[keep_b]
    n_a, n_b = int(qa.shape[0]), int(qb.shape[0])
    if n_a == 0 or n_b == 0:
        return {"rate": 0.0, "n_repeated": 0, "n_a": n_a, "n_b": n_b}
    n_rep = 0
    for chunk in torch.split(qa, 4096):
        d = (chunk[:, None, :] - qb[None, :, :]).abs().amax(-1)
        n_rep += int((d <= radius + 1e-9).any(1).sum())
    rate = min(1.0, n_rep / min(n_a, n_b))
    return {"rate": rate, "n_repeated": n_rep, "n_a": n_a, "n_b": n_b}
