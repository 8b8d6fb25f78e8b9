"""Homography warp by bilinear (default) or bicubic interpolation, and its exact adjoint (functional core).

Convention:
    ``H_ref_src`` maps pixel coordinates ``(x, y)`` of a source frame to those of
    the reference frame (homogeneous 3x3, ``h33 = 1``), pixel centres at integer
    coordinates (``align_corners=True``). Warping the reference image ``x`` gives
    the source frame ``frame(p) = x(H_ref_src p)``, i.e. kornia's
    ``warp_perspective(x, inverse(H_ref_src), dsize, align_corners=True)``.
    Interpolation is bilinear by default (``interpolation="bicubic"``: Keys' cubic
    convolution with ``a = -0.75``, 4x4 taps, as ``grid_sample(mode="bicubic")``);
    samples outside the reference image count as zero (each tap separately,
    exactly as ``grid_sample(padding_mode="zeros")``).

The adjoint is the transpose of the same interpolation: every source pixel's
value is scattered back to the reference pixels it was read from (four taps
bilinear, sixteen bicubic), with the same weights (``grid_sample``'s input
gradient). It is exact, borders included, and differentiable in both the data
and the homography.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F

from srtorch.core.checks import ShapeError, check_choice, check_shape, check_tensor
from srtorch.core.dtypes import linalg_dtype

__all__ = [
    "INTERPOLATIONS",
    "Interpolation",
    "check_interpolation",
    "grid_transform",
    "homography_grid",
    "identity_frames",
    "normalize_homographies",
    "project_rows",
    "row_bands",
    "scale_homography",
    "warp_adjoint_chunks",
    "warp_adjoint_with_grid",
    "warp_chunks",
    "warp_homography",
    "warp_homography_adjoint",
    "warp_with_grid",
]


Interpolation = Literal["bilinear", "bicubic"]
#: interpolation kernels of the warp, by name -> ``grid_sampler_2d`` mode code
INTERPOLATIONS: dict[str, int] = {"bilinear": 0, "bicubic": 2}


def check_interpolation(interpolation: str) -> str:
    """Validate an interpolation name (``"bilinear"`` or ``"bicubic"``).

    Example:
        >>> check_interpolation("bicubic")
        'bicubic'
    """
    return check_choice(interpolation, tuple(INTERPOLATIONS), "warp interpolation")


def grid_transform(factor: float, *, dtype=torch.float64, device=None) -> torch.Tensor:
    """The map ``T`` from LR to HR pixel coordinates on the standard grid: ``x_hr = F x_lr + (F - 1) / 2``.

    Convention:
        LR pixel ``i`` covers HR pixels ``F i .. F i + F - 1`` (OpenCV ``resize``, torch
        ``interpolate(align_corners=False)``); pixel centres sit at integer coordinates
        on each grid.

    Example:
        >>> grid_transform(2)
        tensor([[2.0000, 0.0000, 0.5000],
                [0.0000, 2.0000, 0.5000],
                [0.0000, 0.0000, 1.0000]], dtype=torch.float64)
    """
    f = float(factor)
    if not f > 0:
        raise ValueError(f"scale factor must be > 0, got {factor!r}")
    o = (f - 1.0) / 2.0
    return torch.tensor([[f, 0.0, o], [0.0, f, o], [0.0, 0.0, 1.0]], dtype=dtype, device=device)


def scale_homography(H_lr: torch.Tensor, factor: float) -> torch.Tensor:
    """Express a homography given in low-resolution pixels on the high-resolution grid.

    ``H_hr = T H_lr T^-1`` with ``T`` = :func:`grid_transform` (``x_hr = F x_lr + (F-1)/2``),
    normalised to ``h33 = 1``.

    Convention:
        The standard pixel grid: the sensor integrates LR pixel ``i`` over HR pixels
        ``F i .. F i + F - 1``, so the centre of LR pixel ``i`` is HR coordinate
        ``F i + (F - 1) / 2``. A translation by ``t`` LR pixels becomes ``F t`` HR pixels.

    Args:
        H_lr: ``(..., 3, 3)`` homographies in low-resolution pixel coordinates.
        factor: the scale ``F`` (HR pixels per LR pixel).

    Returns:
        ``(..., 3, 3)`` homographies in high-resolution pixel coordinates (float32 for
        half-precision input: ``linalg_dtype``; the warp builds its grid from them).

    Example:
        >>> H = torch.tensor([[1.0, 0.0, 0.5], [0.0, 1.0, -0.25], [0.0, 0.0, 1.0]])
        >>> scale_homography(H, 2)[:2, 2]
        tensor([ 1.0000, -0.5000])
        >>> R = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # about LR (0, 0)
        >>> scale_homography(R, 2)[:2, 2]  # about HR (0.5, 0.5)
        tensor([1., 0.])
    """
    check_tensor(H_lr, "H_lr")
    if H_lr.shape[-2:] != (3, 3):
        raise ShapeError(f"H_lr must have shape (..., 3, 3), got {tuple(H_lr.shape)}")
    dt = linalg_dtype(H_lr)  # half precision: the product in float32 (the offsets do not round exactly)
    T = grid_transform(factor, dtype=dt, device=H_lr.device)
    Ti = grid_transform(1.0 / float(factor), dtype=dt, device=H_lr.device)
    Ti[:2, 2] = -(float(factor) - 1.0) / (2.0 * float(factor))
    Hh = T @ H_lr.to(dt) @ Ti
    return Hh / Hh[..., 2:3, 2:3]


def normalize_homographies(H_ref_src: torch.Tensor, batch: int | None = None) -> torch.Tensor:
    """Return homographies as ``(B, N, 3, 3)``; ``(N, 3, 3)`` is shared by every batch item.

    Example:
        >>> normalize_homographies(torch.eye(3).expand(4, 3, 3), batch=2).shape
        torch.Size([2, 4, 3, 3])
    """
    check_tensor(H_ref_src, "H_ref_src")
    if H_ref_src.ndim == 3:
        H_ref_src = H_ref_src[None]
    check_shape(H_ref_src, "B N 3 3", name="H_ref_src")
    if batch is not None and H_ref_src.shape[0] != batch:
        if H_ref_src.shape[0] != 1:
            raise ShapeError(f"H_ref_src has {H_ref_src.shape[0]} batch items but the image has {batch}")
        H_ref_src = H_ref_src.expand(batch, *H_ref_src.shape[1:])
    return H_ref_src


def homography_grid(
    H_ref_src: torch.Tensor,
    in_size: tuple[int, int],
    out_size: tuple[int, int],
    dtype: torch.dtype | None = None,
) -> torch.Tensor:
    """Sampling grid of ``grid_sample`` for a batch of homographies, frames stacked along rows.

    Args:
        H_ref_src: ``(B, N, 3, 3)`` homographies mapping output (source-frame)
            pixels to input (reference) pixels.
        in_size: ``(H, W)`` of the reference image sampled from (each at least 2).
        out_size: ``(h, w)`` of each warped frame.
        dtype: dtype of the grid (default: that of ``H_ref_src``). Coordinates are
            computed in the wider of the two, and at least float32.

    Returns:
        ``(B, N * h, w, 2)`` normalised coordinates (``align_corners=True``).
        Output points whose homogeneous coordinate vanishes are placed outside.

    Example:
        >>> g = homography_grid(torch.eye(3)[None, None], (3, 5), (3, 5))
        >>> g[0, 0, 0].tolist(), g[0, 2, 4].tolist()
        ([-1.0, -1.0], [1.0, 1.0])
    """
    Hh, Wh = in_size
    h, w = out_size
    if Hh < 2 or Wh < 2:
        raise ShapeError(f"the warped image must be at least 2x2 pixels, got {Hh}x{Wh}")
    B, N = H_ref_src.shape[:2]
    cdt = linalg_dtype(H_ref_src)
    if dtype is not None and dtype.is_floating_point:  # e.g. float32 H for a float64 image
        cdt = torch.promote_types(cdt, dtype)
    dev = H_ref_src.device
    # fold the normalisation x -> 2 x / (W - 1) - 1 into the homography (one matmul, one division)
    Nrm = torch.tensor(
        [[2.0 / (Wh - 1), 0.0, -1.0], [0.0, 2.0 / (Hh - 1), -1.0], [0.0, 0.0, 1.0]], dtype=cdt, device=dev
    )
    Hn = Nrm @ H_ref_src.to(cdt)  # (B, N, 3, 3)
    ys = torch.arange(h, device=dev, dtype=cdt)[:, None]
    xs = torch.arange(w, device=dev, dtype=cdt)[None, :]
    out_dt = dtype or H_ref_src.dtype
    tiny = torch.finfo(cdt).eps
    c = Hn[..., None, None]  # (B, N, 3, 3, 1, 1)
    if torch.is_grad_enabled() and Hn.requires_grad:  # full tensors: autograd keeps them anyway
        qx, qy, z = project_rows(c, xs, ys)
        bad = z.abs() <= tiny
        z = torch.where(bad, torch.ones_like(z), z)
        gx = torch.where(bad, torch.full_like(z, -4.0), qx / z)
        gy = torch.where(bad, torch.full_like(z, -4.0), qy / z)
        return torch.stack([gx, gy], -1).to(out_dt).reshape(B, N * h, w, 2)
    affine = bool(((Hn[..., 2, 0] == 0) & (Hn[..., 2, 1] == 0) & (Hn[..., 2, 2] == 1)).all())
    out = torch.empty(B, N, h, w, 2, dtype=out_dt, device=dev)
    for rows in row_bands(h, B * N * w, dev):
        qx, qy, z = project_rows(c, xs, ys[rows], projective=not affine)
        if z is not None:  # (for affine maps z = 1 exactly: q / z = q)
            bad = z.abs() <= tiny
            if bool(bad.any()):  # points at infinity go outside (zero)
                z = torch.where(bad, torch.ones_like(z), z)
                qx = torch.where(bad, torch.full_like(z, -4.0), qx / z)
                qy = torch.where(bad, torch.full_like(z, -4.0), qy / z)
            else:
                qx, qy = qx / z, qy / z
        o = out[:, :, rows]
        o[..., 0] = qx
        o[..., 1] = qy
    return out.reshape(B, N * h, w, 2)


def project_rows(
    c: torch.Tensor, xs: torch.Tensor, ys: torch.Tensor, *, projective: bool = True
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """``H p`` for the pixels ``p = (x, y, 1)`` of a block of rows, every frame at once.

    ``c`` is ``(B, N, 3, 3, 1, 1)`` (homographies viewed for broadcasting), ``xs`` is ``(1, w)`` and
    ``ys`` is ``(r, 1)``. Each coordinate is ``(x h_i0 + y h_i1) + h_i2``: the same operations, in the
    same order, as the ``(P, 3) @ (3, 3)`` product of the points. No point list and no
    ``(B, N, P, 3)`` product is materialised. Returns ``(qx, qy, z)``, each ``(B, N, r, w)``;
    ``z`` is ``None`` when ``projective`` is false.
    """
    qx = (xs * c[:, :, 0, 0] + ys * c[:, :, 0, 1]) + c[:, :, 0, 2]
    qy = (xs * c[:, :, 1, 0] + ys * c[:, :, 1, 1]) + c[:, :, 1, 2]
    z = (xs * c[:, :, 2, 0] + ys * c[:, :, 2, 1]) + c[:, :, 2, 2] if projective else None
    return qx, qy, z


def row_bands(h: int, row_elems: int, device: torch.device) -> list[slice]:
    """Slices of ``h`` rows in bands of about ``2^16`` elements (``row_elems`` per row) on the CPU.

    Small temporaries the allocator reuses cost less than fresh full-size ones, which pay in page
    faults. Elsewhere there is one band: a GPU has no page faults to avoid, and pays per kernel
    launch.
    """
    rows = max(1, min(h, (1 << 16) // max(row_elems, 1))) if device.type == "cpu" else h
    return [slice(r0, r0 + rows) for r0 in range(0, h, rows)]


def warp_homography(
    x: torch.Tensor,
    H_ref_src: torch.Tensor,
    out_size: tuple[int, int] | None = None,
    *,
    interpolation: Interpolation = "bilinear",
) -> torch.Tensor:
    """Warp the reference image into every frame: ``frame_k(p) = x(H_ref_src[k] p)``.

    Convention:
        See the module docstring: ``H_ref_src`` maps frame pixels to reference
        pixels, bilinear, zero outside, ``align_corners=True``; equal to kornia's
        ``warp_perspective(x, inverse(H_ref_src[k]), out_size, align_corners=True)``.

    Args:
        x: ``(B, C, H, W)`` reference image.
        H_ref_src: ``(B, N, 3, 3)`` or ``(N, 3, 3)`` homographies in the pixel
            coordinates of the grid ``x`` lives on.
        out_size: ``(h, w)`` of the frames; default ``(H, W)``.
        interpolation: ``"bilinear"`` (default) or ``"bicubic"`` (``grid_sample``'s
            cubic convolution, ``a = -0.75``, zero outside tap by tap).

    Returns:
        ``(B, N, C, h, w)`` frames.

    Example:
        >>> x = torch.arange(12.0).reshape(1, 1, 3, 4)
        >>> T = torch.tensor([[[1.0, 0, 1], [0, 1, 0], [0, 0, 1]]])  # frame(x, y) = ref(x + 1, y)
        >>> warp_homography(x, T)[0, 0, 0]
        tensor([[ 1.,  2.,  3.,  0.],
                [ 5.,  6.,  7.,  0.],
                [ 9., 10., 11.,  0.]])
    """
    check_shape(x, "B C H W", name="x")
    B, C, Hh, Wh = x.shape
    Hs = normalize_homographies(H_ref_src, B)
    N = Hs.shape[1]
    h, w = out_size if out_size is not None else (Hh, Wh)
    grid = homography_grid(Hs, (Hh, Wh), (h, w), dtype=x.dtype)
    return warp_with_grid(x, grid, N, identity_frames(Hs, (Hh, Wh), (h, w)), interpolation=interpolation)


def identity_frames(
    H_ref_src: torch.Tensor, in_size: tuple[int, int], out_size: tuple[int, int]
) -> torch.Tensor | None:
    """``(B, N)`` mask of frames whose homography is exactly the identity, or ``None``.

    Such frames are copied exactly instead of resampled (normalised grid coordinates
    are not exact in floating point, so sampling at "integer" positions
    would mix in ~1e-16 (float64) to ~1e-5 (float32, large images) of the
    neighbours). ``None`` when the sizes differ, when no frame is the identity, or
    when ``H_ref_src`` is being differentiated (the resampling path carries the
    gradient with respect to ``H``).

    Example:
        >>> H = torch.eye(3).repeat(1, 2, 1, 1); H[0, 1, 0, 2] = 0.5
        >>> identity_frames(H, (4, 4), (4, 4))
        tensor([[ True, False]])
    """
    if tuple(in_size) != tuple(out_size) or (H_ref_src.requires_grad and torch.is_grad_enabled()):
        return None
    eye = torch.eye(3, dtype=H_ref_src.dtype, device=H_ref_src.device)
    mask = (H_ref_src == eye).all(-1).all(-1)
    return mask if bool(mask.any()) else None


def warp_with_grid(
    x: torch.Tensor,
    grid: torch.Tensor,
    n_frames: int,
    identity: torch.Tensor | None = None,
    *,
    channel_major: bool = False,
    interpolation: Interpolation = "bilinear",
) -> torch.Tensor:
    """:func:`warp_homography` with a precomputed :func:`homography_grid` ``(B, N h, w, 2)``.

    ``identity`` is an optional ``(B, N)`` mask of :func:`identity_frames` copied exactly
    (both kernels interpolate: weight 1 at the sample, 0 at the other taps).
    ``channel_major=True`` returns the contiguous ``(B, C, N, h, w)`` layout instead of
    the ``(B, N, C, h, w)`` view (saves a copy when the next step does not care).
    ``interpolation``: ``"bilinear"`` (default) or ``"bicubic"``.
    """
    B, C = x.shape[:2]
    h, w = grid.shape[1] // n_frames, grid.shape[2]
    mode = check_interpolation(interpolation)
    out = F.grid_sample(x, grid.to(x.dtype), mode=mode, padding_mode="zeros", align_corners=True)
    out = out.reshape(B, C, n_frames, h, w)
    if identity is not None:
        for b, k in _pairs(identity, B, n_frames):  # usually one frame: the reference
            out[b, :, k] = x[b]
    return out if channel_major else out.transpose(1, 2)


def _pairs(identity: torch.Tensor, B: int, N: int) -> list[tuple[slice | int, int]]:
    """``(batch index or slice, frame)`` of the identity frames (one slice when shared by the batch)."""
    m = identity.expand(B, N)
    shared = bool((m == m[:1]).all())
    if shared:
        return [(slice(None), int(k)) for k in torch.nonzero(m[0]).flatten().tolist()]
    return [(int(b), int(k)) for b, k in torch.nonzero(m).tolist()]


def warp_homography_adjoint(
    y: torch.Tensor,
    H_ref_src: torch.Tensor,
    in_size: tuple[int, int],
    *,
    interpolation: Interpolation = "bilinear",
) -> torch.Tensor:
    """Exact adjoint of :func:`warp_homography`: scatter every frame back and sum over frames.

    Args:
        y: ``(B, N, C, h, w)`` frames.
        H_ref_src: ``(B, N, 3, 3)`` or ``(N, 3, 3)`` homographies (as in the forward map).
        in_size: ``(H, W)`` of the reference image.
        interpolation: that of the forward map (``"bilinear"`` or ``"bicubic"``).

    Returns:
        ``(B, C, H, W)``.

    Example:
        >>> x = torch.rand(1, 2, 4, 5, dtype=torch.float64)
        >>> y = torch.rand(1, 3, 2, 4, 5, dtype=torch.float64)
        >>> H = torch.eye(3, dtype=torch.float64).repeat(3, 1, 1)
        >>> H[:, 0, 2] = torch.tensor([0.3, -0.7, 1.2])
        >>> lhs = (warp_homography(x, H) * y).sum()
        >>> rhs = (x * warp_homography_adjoint(y, H, (4, 5))).sum()
        >>> bool(torch.isclose(lhs, rhs, rtol=1e-12))
        True
    """
    check_shape(y, "B N C h w", name="y")
    B, N, C, h, w = y.shape
    Hh, Wh = in_size
    Hs = normalize_homographies(H_ref_src, B)
    if Hs.shape[1] != N:
        raise ShapeError(f"y has {N} frames but H_ref_src has {Hs.shape[1]}")
    grid = homography_grid(Hs, (Hh, Wh), (h, w), dtype=y.dtype)
    ident = identity_frames(Hs, (Hh, Wh), (h, w))
    return warp_adjoint_with_grid(y, grid, in_size, ident, interpolation=interpolation)


def warp_adjoint_with_grid(
    y: torch.Tensor,
    grid: torch.Tensor,
    in_size: tuple[int, int],
    identity: torch.Tensor | None = None,
    *,
    interpolation: Interpolation = "bilinear",
) -> torch.Tensor:
    """:func:`warp_homography_adjoint` with a precomputed :func:`homography_grid` (and identity mask)."""
    # the frames as channel-major chunks of one (T = 1): the same scatter as warp_adjoint_chunks
    return warp_adjoint_chunks(y.transpose(1, 2), grid, in_size, 1, identity, interpolation=interpolation)


def warp_chunks(
    x: torch.Tensor,
    grid: torch.Tensor,
    n_frames: int,
    chunks: int,
    identity: torch.Tensor | None = None,
    *,
    interpolation: Interpolation = "bilinear",
) -> torch.Tensor:
    """:func:`warp_with_grid` of one image into ``N`` frames, as ``T = chunks`` batch items.

    ``grid_sample`` parallelises over its batch only; the ``N`` frames of a single
    image (``B = 1``) are therefore sampled as ``T`` batch items of ``N / T`` frames
    each, from the same (expanded, not copied) image. Every output pixel is computed
    exactly as by :func:`warp_with_grid`.

    Args:
        x: ``(1, C, H, W)`` (any ``B`` when ``chunks == 1``).
        grid: ``(1, N h, w, 2)`` (or ``(B, N h, w, 2)`` when ``chunks == 1``).
        n_frames: ``N``; ``chunks`` must divide it.
        chunks: ``T``.
        identity: optional ``(1, N)`` mask of frames copied exactly.
        interpolation: ``"bilinear"`` (default) or ``"bicubic"``.

    Returns:
        ``(B T, C, N / T, h, w)``: frame ``k`` at ``[k // (N / T), :, k % (N / T)]``.

    Example:
        >>> H = torch.eye(3).repeat(1, 4, 1, 1); H[0, :, 0, 2] = torch.tensor([0.0, 0.5, 1.0, 1.5])
        >>> x = torch.rand(1, 2, 5, 6)
        >>> g = homography_grid(H, (5, 6), (5, 6))
        >>> z = warp_chunks(x, g, 4, 2)
        >>> ref = warp_with_grid(x, g, 4, channel_major=True)[0]  # (C, N, h, w)
        >>> z.shape, bool(torch.equal(z.transpose(0, 1).reshape(2, 4, 5, 6), ref))
        (torch.Size([2, 2, 2, 5, 6]), True)
    """
    T, N = int(chunks), int(n_frames)
    if T == 1:
        if grid.shape[0] != x.shape[0]:
            grid = grid.expand(x.shape[0], *grid.shape[1:])
        return warp_with_grid(x, grid, N, identity, channel_major=True, interpolation=interpolation)
    mode = check_interpolation(interpolation)
    if x.shape[0] != 1 or grid.shape[0] != 1 or N % T:
        raise ShapeError(f"chunked warp needs one image and T | N, got B={x.shape[0]}, N={N}, T={T}")
    C = x.shape[1]
    h, w = grid.shape[1] // N, grid.shape[2]
    n = N // T
    out = F.grid_sample(
        x.expand(T, *x.shape[1:]),
        grid.to(x.dtype).reshape(T, n * h, w, 2),
        mode=mode,
        padding_mode="zeros",
        align_corners=True,
    ).reshape(T, C, n, h, w)
    if identity is not None:
        for _, k in _pairs(identity[:1], 1, N):
            out[k // n, :, k % n] = x[0]
    return out


def warp_adjoint_chunks(
    z: torch.Tensor,
    grid: torch.Tensor,
    in_size: tuple[int, int],
    chunks: int,
    identity: torch.Tensor | None = None,
    *,
    overwrite: bool = False,
    interpolation: Interpolation = "bilinear",
) -> torch.Tensor:
    """Exact adjoint of :func:`warp_chunks`: ``(B T, C, N / T, h, w)`` -> ``(B, C, H, W)``.

    Each chunk is scattered back by ``grid_sample``'s input gradient (in parallel over
    the chunks) and the chunks are summed. Identity frames are added directly (they
    were copied); ``overwrite=True`` allows zeroing them in ``z`` in place.
    ``interpolation`` must be that of the forward map.

    Example:
        >>> H = torch.eye(3, dtype=torch.float64).repeat(1, 4, 1, 1); H[0, 1:, 0, 2] = 0.3
        >>> g = homography_grid(H, (5, 6), (5, 6))
        >>> ident = identity_frames(H, (5, 6), (5, 6))
        >>> x = torch.rand(1, 2, 5, 6, dtype=torch.float64)
        >>> z = torch.rand(2, 2, 2, 5, 6, dtype=torch.float64)
        >>> lhs = (warp_chunks(x, g, 4, 2, ident) * z).sum()
        >>> bool(torch.isclose(lhs, (x * warp_adjoint_chunks(z, g, (5, 6), 2, ident)).sum(), rtol=1e-12))
        True
    """
    T = int(chunks)
    mode = INTERPOLATIONS[check_interpolation(interpolation)]
    BT, C, n, h, w = z.shape
    B = BT // T
    N = n * T
    Hh, Wh = in_size
    grid = grid.to(z.dtype)
    if T == 1:
        if grid.shape[0] != B:
            grid = grid.expand(B, *grid.shape[1:])
    else:
        grid = grid.reshape(T, n * h, w, 2)
    pairs = _pairs(identity, B, N) if identity is not None else []
    copied = None
    if pairs:
        if not overwrite or (z.requires_grad and torch.is_grad_enabled()):
            z = z.clone(memory_format=torch.contiguous_format)
        copied = z.new_zeros(B, C, Hh, Wh)
        for b, k in pairs:
            if T == 1:
                copied[b] = copied[b] + z[b, :, k]
                z[b, :, k] = 0
            else:  # B == 1
                copied[0] = copied[0] + z[k // n, :, k % n]
                z[k // n, :, k % n] = 0
    if z.device.type != "cpu" or (torch.is_grad_enabled() and (z.requires_grad or grid.requires_grad)):
        shape_ref = z.new_zeros(BT, C, Hh, Wh)  # a real zero tensor: double backward needs strides
    else:
        # the input gradient does not depend on the input's values, only the (discarded) grid
        # gradient reads them: one zero seen through stride-0 views (no full-size buffer to
        # zero, and those reads hit one cache line); the same result, bit for bit
        shape_ref = z.new_zeros(1, 1, 1, 1).expand(BT, C, Hh, Wh)
    gx, _ = torch.ops.aten.grid_sampler_2d_backward(
        z.reshape(BT, C, n * h, w), shape_ref, grid, mode, 0, True, [True, False]
    )
    if T > 1:
        gx = gx.sum(0, keepdim=True)
    return gx if copied is None else gx + copied
