"""Local (tile) alignment of a burst: dense per-frame motion on the reference grid.

Coarse-to-fine tile alignment on an area-pooled pyramid (Hasinoff et al. 2016, HDR+ §4:
L2 block matching with a parabola sub-pixel fit at the coarse levels, L1 at the finest,
tiles overlapping by half), refined per tile by inverse-compositional Lucas-Kanade steps
(Wronski et al. 2019, §5), on top of the global homography when one is given; the tile
offsets are interpolated to a smooth dense field. Departures from HDR+: the coarser
level's offsets are interpolated bilinearly to the finer tiles (HDR+ picks the best of
three neighbouring tiles), and a noise-calibrated Gaussian prior keeps textureless tiles
at their coarse prediction (``prior``). References: ``Hasinoff2016``
(doi:10.1145/2980179.2980254) and ``Wronski2019`` (doi:10.1145/3306346.3323024) in
``BIBLIOGRAPHY.bib``; the IPOL study of the latter (Lafenetre et al. 2023) was not used:
this is derived from the papers.

Interface (stable; the kernel-regression merge consumes it)::

    al = align_local(frames, reference, H_ref_src=None)
    al.flow_src_ref      # (N, 2, h, w) [or (B, N, 2, h, w)], LR pixels, on the REFERENCE grid
    al.tile_confidence   # (N, ty, tx) in [0, 1], one per tile of the finest level
    al.flow_ref_src()    # (N, 2, h, w): the inverse field, on each FRAME's grid (for FlowWarp)

Convention:
    Frames ``(N, C, h, w)`` or ``(B, N, C, h, w)``, **photometrically normalised**
    (equal exposure, or mapped into the reference's range by
    :mod:`srtorch.photometric` first: the matching costs compare raw intensities).
    Colour frames are aligned on their channel mean. Pixel centres at integer
    coordinates; channel 0 of a flow is ``x`` (column), channel 1 is ``y``.
    For a reference pixel ``p`` the same scene point sits in frame ``k`` at
    ``p + flow_src_ref[k, :, p]`` (source position minus reference position). The
    field is the **full** motion: it includes the global homography when
    ``H_ref_src`` is given (``H_ref_src`` maps frame pixels to reference pixels, as
    everywhere in srtorch), and the reference frame's own field is exactly zero.
    Dense fields are the tile offsets (minus the homography's displacement)
    interpolated bilinearly between tile centres (replicated beyond the outer
    centres), plus the homography's exact displacement; with ``snap`` a pixel may
    take one neighbouring tile's offset instead (piecewise at motion boundaries).
    ``al.confidence_map()`` interpolates the tile confidence the same way.

Tiles: the finest level is cut into ``T x T`` tiles at a stride of ``S = T / 2`` (tile
``(i, j)`` covers rows ``i S ... i S + T - 1``; the image is padded by replication to hold
the last tile), centres at ``(j S + (T - 1) / 2, i S + (T - 1) / 2)``. Coarser levels use
tiles of ``coarse_tile`` (default ``T``) on images reduced by ``factors``; a level smaller
than two tiles (or eight search radii) is dropped. Everything is whole-image tensor work:
each level resamples the frame once by the current field (``grid_sample``), every candidate
shift is a shifted view of it, and the per-tile costs and Lucas-Kanade sums are tile
sums (one pass of ``S x S`` block sums, four blocks per tile). The only Python loops run
over pyramid levels, candidate shifts, Lucas-Kanade iterations, ``snap``'s five candidates,
chunks of frames (``max_pixels`` bounds the memory of one chunk) and, for the final
homography composition, frames (one frame's temporaries at a time).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from srtorch.core.checks import ShapeError, check_finite, check_shape, check_tensor
from srtorch.core.geometry import homography_flow, pixel_grid_to_normalized  # homography_flow: re-exported
from srtorch.core.threads import map_pieces, resolve_workers

__all__ = ["LocalAlignment", "align_local", "invert_flow", "homography_flow"]


@dataclass
class LocalAlignment:
    """Result of :func:`align_local` (shapes without the optional leading batch ``B``).

    Attributes:
        flow_src_ref: ``(N, 2, h, w)`` full motion in LR pixels on the reference grid:
            reference pixel ``p`` is seen in frame ``k`` at ``p + flow_src_ref[k, :, p]``.
        tile_offsets: ``(N, 2, ty, tx)`` full displacement at the finest tile centres.
        tile_centres: ``(ty, tx, 2)`` ``(x, y)`` of the tile centres on the reference grid.
        tile_confidence: ``(N, ty, tx)`` in ``[0, 1]``: ``exp(-(r / r0)^2)`` with ``r`` the
            tile's mean absolute residual after alignment and ``r0 = 3 x`` the median
            residual of all tiles of all non-reference frames (a robust burst-wide noise
            scale); 1 for the reference frame.
        tile_residual: ``(N, ty, tx)`` mean absolute residual of each aligned tile, in the
            frames' units.
        tile_size: ``T`` (finest level), ``tile_stride``: ``T / 2``.
        reference: the reference index.
        H_ref_src: the homographies the alignment started from (or ``None``).
        tile_local: ``(N, ty, tx)`` bool with ``fallback``: the tiles that kept their local offset
            (``False``: the tile follows the homography alone); ``None`` without ``fallback``.
    """

    flow_src_ref: torch.Tensor
    tile_offsets: torch.Tensor
    tile_centres: torch.Tensor
    tile_confidence: torch.Tensor
    tile_residual: torch.Tensor
    tile_size: int
    tile_stride: int
    reference: int
    H_ref_src: torch.Tensor | None = None
    tile_local: torch.Tensor | None = None

    def flow_ref_src(self, iters: int = 8) -> torch.Tensor:
        """The inverse motion on each frame's own grid (see :func:`invert_flow`).

        Frame ``k``'s pixel ``q`` shows the reference point ``q + flow_ref_src[k, :, q]``;
        this is the field :class:`srtorch.operators.FlowWarp` and
        ``burst_operator(..., flow_ref_src=)`` take.
        """
        init = None
        if self.H_ref_src is not None:
            h, w = self.flow_src_ref.shape[-2:]
            init = homography_flow(self.H_ref_src, (h, w))
        return invert_flow(self.flow_src_ref, iters=iters, init=init)

    def confidence_map(self) -> torch.Tensor:
        """``(N, 1, h, w)`` tile confidence interpolated like the flow (bilinear between centres)."""
        h, w = self.flow_src_ref.shape[-2:]
        lead = self.tile_confidence.shape[:-2]
        c = self.tile_confidence.reshape(-1, 1, *self.tile_confidence.shape[-2:])
        out = _tiles_to_dense(c, self.tile_centres, (h, w))
        return out.reshape(*lead, 1, h, w)


# --------------------------------------------------------------------------- helpers


def _pixel_grid(size: tuple[int, int], dtype, device) -> torch.Tensor:
    """``(2, h, w)`` pixel coordinates ``(x, y)``."""
    h, w = size
    ys = torch.arange(h, dtype=dtype, device=device)
    xs = torch.arange(w, dtype=dtype, device=device)
    return torch.stack([xs.expand(h, w), ys[:, None].expand(h, w)])


def _apply_h(H: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
    """Apply ``(..., 3, 3)`` homographies to ``(..., 2, h, w)`` points -> ``(..., 2, h, w)``."""
    x, y = pts[..., 0, :, :], pts[..., 1, :, :]
    Hx = H[..., None, None, :, :]  # broadcast over pixels
    d = Hx[..., 2, 0] * x + Hx[..., 2, 1] * y + Hx[..., 2, 2]
    d = torch.where(d.abs() > 1e-12, d, torch.full_like(d, 1e-12))
    u = (Hx[..., 0, 0] * x + Hx[..., 0, 1] * y + Hx[..., 0, 2]) / d
    v = (Hx[..., 1, 0] * x + Hx[..., 1, 1] * y + Hx[..., 1, 2]) / d
    return torch.stack([u, v], dim=-3)


def _sample(img: torch.Tensor, pos: torch.Tensor, padding: str = "border") -> torch.Tensor:
    """Bilinear samples of ``img`` ``(M, C, h, w)`` at pixel positions ``pos`` ``(M, 2, ph, pw)``."""
    grid = pixel_grid_to_normalized(pos[:, 0], pos[:, 1], img.shape[-2:], img.dtype)
    return F.grid_sample(img, grid, mode="bilinear", padding_mode=padding, align_corners=True)


def invert_flow(
    flow_src_ref: torch.Tensor, *, iters: int = 8, init: torch.Tensor | None = None
) -> torch.Tensor:
    """Invert a dense motion field by fixed-point iteration: ``g(q) = -f(q + g(q))``.

    ``f = flow_src_ref`` lives on the reference grid (``p -> p + f(p)`` in the frame);
    the result ``g = flow_ref_src`` lives on the frame's grid (``q -> q + g(q)`` in the
    reference). Exact for translations; for smooth fields the error shrinks by the
    field's Lipschitz constant per iteration. ``f`` is sampled bilinearly, replicated
    beyond the border.

    Args:
        flow_src_ref: ``(..., 2, h, w)``.
        iters: fixed-point iterations.
        init: optional start ``(..., 2, h, w)`` (e.g. the homography's exact inverse
            field from :func:`homography_flow`); default ``-f``.

    Example:
        >>> f = torch.zeros(1, 2, 4, 5); f[:, 0] = 0.75
        >>> invert_flow(f)[0, 0, 0, 0].item()
        -0.75
    """
    check_tensor(flow_src_ref, "flow_src_ref")
    if flow_src_ref.ndim < 3 or flow_src_ref.shape[-3] != 2:
        raise ShapeError(f"flow_src_ref must have shape (..., 2, h, w), got {tuple(flow_src_ref.shape)}")
    lead, (h, w) = flow_src_ref.shape[:-3], flow_src_ref.shape[-2:]
    f = flow_src_ref.reshape(-1, 2, h, w)
    g = -f if init is None else init.to(f).expand_as(flow_src_ref).reshape(-1, 2, h, w)
    q = _pixel_grid((h, w), f.dtype, f.device)
    for _ in range(int(iters)):
        g = -_sample(f, q + g)
    return g.reshape(*lead, 2, h, w)


def _tiles_to_dense(t: torch.Tensor, centres: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """Bilinear interpolation of ``(M, C, ty, tx)`` tile values between tile centres onto ``size``."""
    ty, tx = t.shape[-2:]
    h, w = size
    dev, dt = t.device, t.dtype
    cx = centres[0, :, 0].to(dt)
    cy = centres[:, 0, 1].to(dt)
    # fractional tile index of every pixel (piecewise linear in the centres)
    ix = _frac_index(torch.arange(w, dtype=dt, device=dev), cx)
    iy = _frac_index(torch.arange(h, dtype=dt, device=dev), cy)
    gx = (ix * (2.0 / max(tx - 1, 1)) - 1.0) if tx > 1 else torch.zeros_like(ix)
    gy = (iy * (2.0 / max(ty - 1, 1)) - 1.0) if ty > 1 else torch.zeros_like(iy)
    grid = torch.stack([gx.expand(h, w), gy[:, None].expand(h, w)], dim=-1)
    grid = grid[None].expand(t.shape[0], h, w, 2)
    if tx == 1 and ty == 1:
        return t.expand(t.shape[0], t.shape[1], h, w).clone()
    return F.grid_sample(t, grid, mode="bilinear", padding_mode="border", align_corners=True)


def _frac_index(x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """Fractional index of positions ``x`` in the increasing knots ``c`` (clamped to the ends)."""
    if c.numel() == 1:
        return torch.zeros_like(x)
    j = torch.searchsorted(c.contiguous(), x.contiguous()).clamp(1, c.numel() - 1)
    c0, c1 = c[j - 1], c[j]
    return ((j - 1).to(x.dtype) + (x - c0) / (c1 - c0)).clamp(0, c.numel() - 1)


def _pyramid(img: torch.Tensor, factors: Sequence[int]) -> list[torch.Tensor]:
    """Pyramid ``[finest, ...]`` of ``(M, 1, h, w)`` by area pooling (``f x f`` box means).

    Area pooling keeps the standard pixel grid: pixel ``j`` of a level reduced by ``f`` sits at
    ``f j + (f - 1) / 2`` of the level below (a partial box at the border is averaged alone).
    """
    levels = [img]
    for f in factors[1:]:
        x = levels[-1]
        levels.append(F.avg_pool2d(x, f, ceil_mode=True) if f > 1 else x)
    return levels


def _subpixel(costs: torch.Tensor, iy: torch.Tensor, ix: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Separable parabola fit around the integer minimum (HDR+ §4's quadratic refinement, per axis)."""
    n = costs.shape[-1]
    c = costs.flatten(-2)

    def at(dy, dx):
        yy = (iy + dy).clamp(0, n - 1)
        xx = (ix + dx).clamp(0, n - 1)
        return c.gather(-1, (yy * n + xx)[..., None])[..., 0]

    c0 = at(0, 0)
    ox = torch.zeros_like(c0)
    oy = torch.zeros_like(c0)
    inside_x = (ix > 0) & (ix < n - 1)
    inside_y = (iy > 0) & (iy < n - 1)
    cl, cr = at(0, -1), at(0, 1)
    cu, cd = at(-1, 0), at(1, 0)
    den_x = cl - 2 * c0 + cr
    den_y = cu - 2 * c0 + cd
    ox = torch.where(inside_x & (den_x > 0), 0.5 * (cl - cr) / den_x.clamp_min(1e-20), ox).clamp(-0.5, 0.5)
    oy = torch.where(inside_y & (den_y > 0), 0.5 * (cu - cd) / den_y.clamp_min(1e-20), oy).clamp(-0.5, 0.5)
    return ox, oy


# --------------------------------------------------------------------------- main


def align_local(
    frames: torch.Tensor,
    reference: int = 0,
    H_ref_src: torch.Tensor | None = None,
    *,
    tile: int = 16,
    coarse_tile: int | None = None,
    factors: Sequence[int] = (1, 2, 4, 4),
    radius: Sequence[int] | int = (1, 3, 4, 4),
    lk_iters: int = 3,
    prior: float | tuple[float | None, float | None] | None = (0.125, 0.25),
    snap: float | None = None,
    fallback: float | None = None,
    fallback_shift: float = 0.15,
    max_pixels: int = 1 << 23,
    workers: int | None = None,
) -> LocalAlignment:
    """Align every frame of a burst to the reference, tile by tile, coarse to fine.

    Math:
        Per pyramid level (coarse to fine) and tile ``t`` of the reference, the integer
        offset ``u_t = argmin_{|u - u0| <= r} sum_{p in t} |I_k(p + u) - I_ref(p)|^q``
        (``q = 2`` at the coarse levels, ``q = 1`` at the finest; ``u0`` the coarser level's
        offsets interpolated to the tile), sub-pixel by a parabola through the costs (L2 levels),
        then ``lk_iters`` inverse-compositional Lucas-Kanade steps per tile at the finest
        level, ``u <- u - (J^T J)^{-1} J^T (I_k(p + u) - I_ref(p))`` with ``J`` the
        reference tile's gradient. With ``H_ref_src`` the frame is first resampled
        onto the reference by its homography and the offsets are residuals to it.

    Convention:
        See the module docstring: photometrically normalised frames, ``flow_src_ref`` on
        the reference's LR grid, full motion, ``(x, y)`` channels, LR pixels.

    Args:
        frames: ``(N, C, h, w)`` or ``(B, N, C, h, w)`` float frames, ``N >= 2``.
        reference: index of the reference frame.
        H_ref_src: optional ``(N, 3, 3)`` / ``(B, N, 3, 3)`` global homographies in LR
            pixels (frame -> reference), e.g. from :func:`register_burst`.
        tile: finest tile size ``T`` (even, >= 4; HDR+ uses 16, 32 for large frames).
        coarse_tile: tile size of the coarser levels (even, >= 4; default ``T``).
        factors: pyramid reduction between successive levels, finest first (``factors[0]``
            is 1); HDR+'s ``(1, 2, 4, 4)``. Levels smaller than two tiles are dropped.
        radius: search radius per level, finest first (an int applies to every level);
            default ``(1, 3, 4, 4)``: HDR+'s ±4 at the coarse levels and ±1 at the finest,
            but ±3 at the level reduced by 2 (on the tuning photos below, mean EPE 0.278 ->
            0.267 px, in the moving region 0.510 -> 0.491; and half that level's cost).
        lk_iters: Lucas-Kanade iterations per tile at the finest level (0: none).
        prior: standard deviation (pixels of each level) of a Gaussian prior on a tile's
            offset around its coarse prediction (the homography at the coarsest level),
            weighed against the matching cost by the noise of the reference (estimated
            per level, :func:`_noise_sigma`): where a tile has no texture above the noise
            the offset stays at the prediction instead of following noise; along an edge
            only the across-edge component moves. A pair is ``(finest level, coarser
            levels)``; ``None``: plain HDR+ / Lucas-Kanade. The default ``(0.125, 0.25)``
            was chosen on CBSD68 photos 0-7 of ``benchmarks/handheld_align.py`` (4 frames,
            both motion kinds; with ``radius=(1, 2, 4, 4)``: mean EPE 0.304 px without the
            prior, 0.258 with it) and checked on photos 8-15 (``benchmarks/results/handheld.md``).
        snap: motion-boundary refinement: per pixel, one of the four surrounding tiles'
            offsets, or the global motion alone (the homography, or zero), replaces the
            interpolated field where it lowers the 5x5 mean absolute residual by more than
            ``snap`` noise standard deviations (``None``: off; the field is then smooth).
            Makes the field piecewise (not smooth) at motion boundaries; about doubles the
            cost (8 x 1 MP: 8.6 vs 4.2 CPU s, contended). ``0.25`` was chosen on CBSD68
            photos 0-3 (moving-region EPE 0.507 -> 0.422 px).
        fallback: fall back to the global motion (the homography; zero motion without one) in every
            tile whose local offset does not clearly predict the reference better: after the
            Lucas-Kanade steps, per tile ``t`` of the finest level, ``E_1`` = sum of squared
            differences between the reference and the frame warped by the (interpolated) local field
            and ``E_0`` = the same with the homography alone, over the samples inside both; the
            tile keeps its offset only where ``E_1 < (1 - fallback) E_0`` (a relative drop larger
            than ``fallback``: fitting two parameters to noise or to aliasing of a rigid scene lowers
            ``E`` by a small fraction, a moving object's misalignment by most of it) and the offset
            is at least ``fallback_shift`` LR px long; the other tiles' offsets are set to 0 and
            the kept ones interpolated as usual (so the field is the homography wherever no tile
            nearby moved). ``None`` (default): every tile keeps its offset.
        fallback_shift: residual offsets (to the homography) shorter than this, in LR px, are set
            to 0 when ``fallback`` is on.
        max_pixels: frames are processed in chunks of at most this many pixels (at least one
            frame per chunk); peak memory is a few dozen bytes per pixel of a chunk.
        workers: frames aligned at once: with ``workers > 1`` (``None``, the default:
            ``torch.get_num_threads()`` on the CPU, 1 elsewhere) the chunks are single frames
            aligned concurrently, one thread each and per operation (the 1-thread result, bit for
            bit; no per-operation thread barriers); 1: one chunk after the other, all threads per
            operation. 8 x 1 MP at 2 threads: 0.92-1.00 s against 1.15-1.45 s
            (``benchmarks/results/handheld.md``, session 8).

    Returns:
        :class:`LocalAlignment`.

    Raises:
        ShapeError: frames not ``(N, C, h, w)`` / ``(B, N, C, h, w)``, or ``H_ref_src`` of the
            wrong shape.
        ValueError: a single frame, a bad reference index, NaN / inf, bad options.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> ref = torch.rand(1, 1, 64, 80, generator=g)
        >>> ref = torch.nn.functional.avg_pool2d(ref, 3, 1, 1, count_include_pad=False)
        >>> moved = torch.roll(ref, shifts=(2, -3), dims=(-2, -1))  # frame(p) = ref(p - (-3, 2))
        >>> al = align_local(torch.cat([ref, moved]), 0)
        >>> al.flow_src_ref.shape
        torch.Size([2, 2, 64, 80])
        >>> [round(v, 1) for v in al.flow_src_ref[1, :, 32, 40].tolist()]
        [-3.0, 2.0]
    """
    check_tensor(frames, "frames")
    batched = frames.ndim == 5
    if not batched:
        check_shape(frames, "N C h w", name="frames")
        frames = frames[None]
    check_shape(frames, "B N C h w", name="frames")
    B, N, C, h, w = frames.shape
    if N < 2:
        raise ValueError(f"align_local needs at least 2 frames, got {N}")
    if not frames.is_floating_point():
        raise ValueError(f"frames must be floating point, got {frames.dtype}")
    if not isinstance(reference, int) or isinstance(reference, bool) or not -N <= reference < N:
        raise ValueError(f"reference must be a frame index in [0, {N}), got {reference!r}")
    reference = reference % N
    check_finite(frames, "frames")
    T = int(tile)
    if T < 4 or T % 2:
        raise ValueError(f"tile must be an even size >= 4, got {tile}")
    Tc = T if coarse_tile is None else int(coarse_tile)
    if Tc < 4 or Tc % 2:
        raise ValueError(f"coarse_tile must be an even size >= 4, got {coarse_tile}")
    factors = [int(f) for f in factors]
    if not factors or factors[0] != 1 or any(f < 1 for f in factors):
        raise ValueError(f"factors must start with 1 and be >= 1, got {list(factors)}")
    radii = [int(radius)] * len(factors) if isinstance(radius, int) else [int(r) for r in radius]
    if len(radii) != len(factors) or any(r < 0 for r in radii):
        raise ValueError(f"radius must be >= 0, one per level ({len(factors)}), got {radius!r}")
    if h < 2 or w < 2:
        raise ShapeError(f"frames must be at least 2x2 pixels, got {h}x{w}")
    prior = prior if isinstance(prior, tuple | list) else (prior, prior)
    if len(prior) != 2 or any(p is not None and not p > 0 for p in prior):
        raise ValueError(f"prior must be > 0 or None (or a (finest, coarse) pair of them), got {prior!r}")
    prior = (prior[0], prior[1])
    if fallback is not None and not (isinstance(fallback, (int, float)) and 0 <= fallback < 1):
        raise ValueError(f"fallback must be a relative drop in [0, 1) or None, got {fallback!r}")
    if not (isinstance(fallback_shift, (int, float)) and fallback_shift >= 0):
        raise ValueError(f"fallback_shift must be >= 0 LR px, got {fallback_shift!r}")
    fb = None if fallback is None else (float(fallback), float(fallback_shift))
    dev = frames.device
    cdt = frames.dtype if frames.dtype in (torch.float32, torch.float64) else torch.float32
    Hs = None
    if H_ref_src is not None:
        check_tensor(H_ref_src, "H_ref_src")
        Hs = H_ref_src[None] if H_ref_src.ndim == 3 else H_ref_src
        check_shape(Hs, "B N 3 3", name="H_ref_src", N=N)
        if Hs.shape[0] not in (1, B):
            raise ShapeError(f"H_ref_src has {Hs.shape[0]} batch items but frames have {B}")
        check_finite(Hs, "H_ref_src")
        Hs = Hs.to(device=dev).expand(B, N, 3, 3)

    # keep the levels that hold at least two tiles in each direction
    cum, keep = 1, []
    for i, f in enumerate(factors):
        cum *= f
        side = min(math.ceil(h / cum), math.ceil(w / cum))
        if i == 0 or side >= max(2 * Tc, 8 * radii[i]):
            keep.append(i)
        else:
            break
    factors = [factors[i] for i in keep]
    radii = [radii[i] for i in keep]

    grey = frames.to(cdt).mean(2)  # (B, N, h, w)
    ref = grey[:, reference]  # (B, h, w)
    alt_idx = [k for k in range(N) if k != reference]
    # chunk the non-reference frames (b, k) pairs to bound memory
    pairs = [(b, k) for b in range(B) for k in alt_idx]
    (ty, hp), (tx, wp) = _tile_count(h, T, T // 2), _tile_count(w, T, T // 2)
    per = max(1, int(max_pixels) // (hp * wp))
    cy = torch.arange(ty, dtype=cdt, device=dev) * (T // 2) + (T - 1) / 2
    cx = torch.arange(tx, dtype=cdt, device=dev) * (T // 2) + (T - 1) / 2
    centres = torch.stack([cx.expand(ty, tx), cy[:, None].expand(ty, tx)], -1)

    offs = torch.zeros(B, N, 2, ty, tx, dtype=cdt, device=dev)  # residual offsets to the homography
    resid = torch.zeros(B, N, ty, tx, dtype=cdt, device=dev)
    kept = None if fb is None else torch.zeros(B, N, ty, tx, dtype=torch.bool, device=dev)
    res_dense = None
    workers = min(resolve_workers(workers, dev), len(pairs))
    if workers > 1:  # one frame per chunk, chunks concurrently (one thread each and per operation)
        per = 1

    def run(start: int):
        chunk = pairs[start : start + per]
        bi = torch.tensor([p[0] for p in chunk], device=dev)
        ki = torch.tensor([p[1] for p in chunk], device=dev)
        alt = grey[bi, ki]  # (M, h, w)
        Hc = None if Hs is None else Hs[bi, ki]
        # one burst's chunk: its reference once, broadcast over the frames (not a copy per frame)
        rc = ref[bi[:1]] if len({p[0] for p in chunk}) == 1 else ref[bi]
        return bi, ki, _align_chunk(rc, alt, Hc, T, factors, radii, int(lk_iters), prior, Tc, snap, fb)

    for bi, ki, (u, r, dense, kp) in map_pieces(run, range(0, len(pairs), per), workers):
        offs[bi, ki] = u
        if kept is not None:
            kept[bi, ki] = kp
        resid[bi, ki] = r
        if dense is not None:
            if res_dense is None:
                res_dense = torch.zeros(B, N, 2, h, w, dtype=cdt, device=dev)
            res_dense[bi, ki] = dense

    # dense field: residual offsets interpolated between centres, composed with the homography
    if res_dense is None:
        res_dense = _tiles_to_dense(offs.reshape(B * N, 2, ty, tx), centres, (h, w)).reshape(B, N, 2, h, w)
    p = _pixel_grid((h, w), cdt, dev)
    if Hs is None:
        flow = res_dense
        tile_full = offs
    else:
        H_src_ref = torch.linalg.inv(Hs.to(torch.float64)).to(cdt)
        flow = res_dense  # composed in place, one frame at a time (temporaries of one frame only)
        for b in range(B):
            for k in range(N):
                flow[b, k] = _apply_h(H_src_ref[b, k], p + flow[b, k]) - p
        cpts = centres.permute(2, 0, 1)
        tile_full = _apply_h(H_src_ref, cpts + offs) - cpts
    flow[:, reference] = 0
    tile_full[:, reference] = 0

    others = resid[:, alt_idx]
    r0 = 3 * others.median().clamp_min(torch.finfo(cdt).tiny)
    conf = torch.exp(-((resid / r0) ** 2))
    conf[:, reference] = 1.0

    def out(x: torch.Tensor) -> torch.Tensor:
        return x if batched else x[0]

    return LocalAlignment(
        flow_src_ref=out(flow.to(frames.dtype) if frames.dtype != cdt else flow),
        tile_offsets=out(tile_full),
        tile_centres=centres,
        tile_confidence=out(conf),
        tile_residual=out(resid),
        tile_size=T,
        tile_stride=T // 2,
        reference=reference,
        H_ref_src=None if H_ref_src is None else out(Hs),
        tile_local=None if kept is None else out(kept),
    )


def _align_chunk(
    ref: torch.Tensor,
    alt: torch.Tensor,
    H: torch.Tensor | None,
    T: int,
    factors: Sequence[int],
    radii: Sequence[int],
    lk_iters: int,
    prior: tuple[float | None, float | None],
    coarse_tile: int,
    snap: float | None = None,
    fallback: tuple[float, float] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None, torch.Tensor | None]:
    """Residual offsets ``(M, 2, ty, tx)``, residuals ``(M, ty, tx)``, the snapped dense field (or
    ``None``) and the tiles that kept their offset (``(M, ty, tx)`` bool with ``fallback``, else ``None``)
    of ``M`` frame pairs.

    ``ref`` is ``(M, h, w)``, or ``(1, h, w)`` when every pair has the same reference (broadcast:
    its pyramid, gradients and noise level are computed once).

    Every level works on whole images: the frame is resampled once by the current field
    (tile offsets interpolated between centres), each candidate shift is a shifted view of
    it, and the per-tile costs are tile sums of ``S x S`` block sums; Lucas-Kanade sums use
    the interpolation's own tent weights (a Jacobi step on the interpolated field).
    """
    M, h, w = alt.shape
    dt, dev = alt.dtype, alt.device
    S = T // 2
    Hinv = None if H is None else torch.linalg.inv(H.to(torch.float64)).to(dt)
    if Hinv is not None:  # resample the frame onto the reference by its homography (coarse levels)
        alt_w = _sample(alt[:, None], homography_flow(Hinv, (h, w)).add_(_pixel_grid((h, w), dt, dev)))[:, 0]
    else:
        alt_w = alt
    ref_py = _pyramid(ref[:, None], factors)
    alt_py = _pyramid(alt_w[:, None], factors)
    sigma0 = _noise_sigma(ref)  # (M,); area pooling by f divides white noise by f
    cum = [1]
    for f in factors[1:]:
        cum.append(cum[-1] * f)
    U = None  # (M, 2, ty, tx) residual offsets in the current level's pixels
    Tfin, Tc = T, coarse_tile
    for lev in range(len(factors) - 1, -1, -1):
        T = Tfin if lev == 0 else coarse_tile
        S = T // 2
        hl, wl = ref_py[lev].shape[-2:]
        (ty, hp), (tx, wp) = _tile_count(hl, T, S), _tile_count(wl, T, S)
        R = _pad(ref_py[lev], (0, wp - wl, 0, hp - hl))[:, 0]
        A = _pad(alt_py[lev], (0, wp - wl, 0, hp - hl))[:, 0]
        if U is None:
            U = torch.zeros(M, 2, ty, tx, dtype=dt, device=dev)
        else:
            U = _upsample_offsets(U * factors[lev + 1], factors[lev + 1], T, S, Tc, Tc // 2, (ty, tx))
        Tc = T
        r = radii[lev]
        if r == 0:
            continue
        pts = _pixel_grid((hp, wp), dt, dev)
        Aw = _sample(A[:, None], pts + _offsets_dense(U, T, S, (hp, wp)))  # (M, 1, hp, wp)
        Ap = F.pad(Aw, (r, r, r, r), mode="replicate")[:, 0]
        n = 2 * r + 1
        norm = "l1" if lev == 0 else "l2"
        costs = R.new_empty(M, n, n, ty, tx)
        for dy in range(n):
            for dx in range(n):
                d = Ap[:, dy : dy + hp, dx : dx + wp] - R
                d = d.abs() if norm == "l1" else d * d
                costs[:, dy, dx] = _tile_sum(d, T, S)
        s_l = prior[0] if lev == 0 else prior[1]
        if s_l is not None:  # Gaussian prior on the shift from the coarse prediction
            sig = (sigma0 / cum[lev])[:, None, None, None, None]  # (M, 1, 1, 1, 1)
            d = torch.arange(-r, r + 1, device=dev, dtype=dt)
            pen = (d[:, None] ** 2 + d[None, :] ** 2)[None, :, :, None, None]
            # negative log-likelihood of the costs, in their units (L2: 4 sigma^2, L1: sigma)
            lam = (2 * sig**2 if norm == "l2" else sig / 2) / s_l**2
            costs = costs + lam * pen
        c = costs.permute(0, 3, 4, 1, 2)  # (M, ty, tx, n, n)
        flat = c.flatten(-2).argmin(-1)
        iy, ix = flat // n, flat % n
        best = torch.stack([ix - r, iy - r], 1).to(dt)
        if norm == "l2":
            ox, oy = _subpixel(c, iy, ix)
            best = best + torch.stack([ox, oy], 1)
        U = U + best
    # Lucas-Kanade at the finest level, on the original frame (homography composed, one interpolation)
    T, S = Tfin, Tfin // 2
    (ty, hp), (tx, wp) = _tile_count(h, T, S), _tile_count(w, T, S)
    R = _pad(ref[:, None], (0, wp - w, 0, hp - h))[:, 0]
    pts = _pixel_grid((hp, wp), dt, dev)
    src = alt[:, None] if Hinv is not None else alt_w[:, None]
    if Hinv is not None:
        # phi(p + f) = phi(p) + J(p) f up to the second-order perspective term (|f|^2 |h_2| ~ 1e-5 px)
        q0 = homography_flow(Hinv, (hp, wp)).add_(pts)  # (M, 2, hp, wp)
        Hx = Hinv[:, :, :, None, None]
        if bool((Hinv[:, 2, :2] == 0).all()):  # affine: a constant Jacobian
            J = Hinv[:, :2, :2] / Hinv[:, 2:, 2:]  # (M, 2, 2)
        else:
            d = Hx[:, 2, 0] * pts[0] + Hx[:, 2, 1] * pts[1] + Hx[:, 2, 2]
            J = [[(Hx[:, i, j] - q0[:, i] * Hx[:, 2, j]) / d for j in range(2)] for i in range(2)]

    inside = torch.zeros(1, hp, wp, dtype=dt, device=dev)
    inside[:, :h, :w] = 1  # padding rows / columns carry no information

    def warped(U: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The frame sampled by the field, and the mask of samples inside it (and the reference)."""
        return warped_field(_offsets_dense(U, T, S, (hp, wp)))

    def warped_field(f: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        # the sample positions q, written straight into the grid_sample grid (normalised after the mask)
        grid = torch.empty(f.shape[0], hp, wp, 2, dtype=dt, device=dev)
        qx, qy = grid[..., 0], grid[..., 1]
        if Hinv is None:
            torch.add(pts[0], f[:, 0], out=qx)
            torch.add(pts[1], f[:, 1], out=qy)
        elif isinstance(J, torch.Tensor):
            for i, qi in enumerate((qx, qy)):
                torch.addcmul(q0[:, i], J[:, i, 0, None, None], f[:, 0], out=qi)
                qi.addcmul_(J[:, i, 1, None, None], f[:, 1])
        else:
            for i, qi in enumerate((qx, qy)):
                torch.addcmul(q0[:, i], J[i][0], f[:, 0], out=qi)
                qi.addcmul_(J[i][1], f[:, 1])
        ok = (qx >= 0) & (qx <= w - 1) & (qy >= 0) & (qy <= h - 1)
        qx.mul_(2.0 / max(w - 1, 1)).sub_(1.0)
        qy.mul_(2.0 / max(h - 1, 1)).sub_(1.0)
        Iw = F.grid_sample(src, grid, mode="bilinear", padding_mode="border", align_corners=True)[:, 0]
        return Iw, ok.to(dt).mul_(inside)

    if lk_iters > 0:
        gy, gx = _gradients(R)
        gxx, gxy, gyy = gx * gx, gx * gy, gy * gy
        U0 = U.clone()
        lam = None
        if prior[0] is not None:  # MAP: sum e^2 + (2 sigma^2 / s^2) |u - u0|^2 (e has variance 2 sigma^2)
            lam = (2 * sigma0**2 / prior[0] ** 2)[:, None, None]
        for it in range(lk_iters):
            Iw, m = warped(U)
            e = (Iw - R) * m
            if it == 0:  # the Hessian over the samples inside the frame (at the start)
                a, b, c = (_tile_sum(g * m, T, S) for g in (gxx, gxy, gyy))
                if lam is not None:
                    a, c = a + lam, c + lam
                det = a * c - b * b
                tr = a + c
                ok = det > 1e-6 * tr * tr + torch.finfo(dt).tiny  # well-conditioned tiles only
                det = torch.where(ok, det, torch.ones_like(det))
            bx, by = _tile_sum(gx * e, T, S), _tile_sum(gy * e, T, S)
            if lam is not None:
                bx, by = bx + lam * (U[:, 0] - U0[:, 0]), by + lam * (U[:, 1] - U0[:, 1])
            dx = (c * bx - b * by) / det
            dy = (a * by - b * bx) / det
            d = torch.stack([dx, dy], 1).clamp(-1.0, 1.0)
            U = U - torch.where(ok[:, None], d, torch.zeros_like(d))
    keep = None
    if fallback is not None:  # keep a tile's offset only where it clearly predicts better than the homography
        tau, min_shift = fallback
        I1, m1 = warped(U)
        I0, m0 = warped(torch.zeros_like(U))
        both = m1 * m0
        e1 = _tile_sum((I1 - R).square_().mul_(both), T, S)
        e0 = _tile_sum((I0 - R).square_().mul_(both), T, S)
        del I1, I0, m1, m0, both
        keep = (e1 < (1 - tau) * e0) & (U.norm(dim=1) >= min_shift)
        U = U * keep[:, None].to(dt)
    Iw, m = warped(U)
    res = _tile_sum((Iw - R).abs() * m, T, S) / _tile_sum(m, T, S).clamp_min(1.0)
    if snap is None:
        return U, res, None, keep
    # per pixel: keep the smooth field, or take one of the four surrounding tiles' offsets (or the
    # global motion) where it explains the 5x5 neighbourhood better by > snap sigma (motion boundaries)
    fs = _offsets_dense(U, T, S, (hp, wp))
    ty, tx = U.shape[-2:]
    ix = ((torch.arange(wp, device=dev, dtype=dt) - (T - 1) / 2) / S).clamp(0, tx - 1).floor().long()
    iy = ((torch.arange(hp, device=dev, dtype=dt) - (T - 1) / 2) / S).clamp(0, ty - 1).floor().long()
    ix0, iy0 = ix.clamp(max=max(tx - 2, 0)), iy.clamp(max=max(ty - 2, 0))
    ix1, iy1 = (ix0 + 1).clamp(max=tx - 1), (iy0 + 1).clamp(max=ty - 1)

    def local_cost(f: torch.Tensor) -> torch.Tensor:
        Iw, m = warped_field(f)
        num = F.avg_pool2d(((Iw - R).abs() * m)[:, None], 5, 1, 2, count_include_pad=False)
        den = F.avg_pool2d(m[:, None], 5, 1, 2, count_include_pad=False).clamp_min(1e-3)
        return (num / den)[:, 0]

    best_c = local_cost(fs)
    best_f = fs
    thr = snap * sigma0[:, None, None]
    cands = [U[:, :, ry][:, :, :, rx] for ry in (iy0, iy1) for rx in (ix0, ix1)]
    for fc in [*cands, torch.zeros_like(fs)]:  # ... or the global motion alone
        cc = local_cost(fc)
        take = cc < best_c - thr
        best_f = torch.where(take[:, None], fc, best_f)
        best_c = torch.where(take, cc + thr, best_c)
    return U, res, best_f[:, :, :h, :w], keep


def _pad(x: torch.Tensor, pads: tuple[int, int, int, int]) -> torch.Tensor:
    """Replicate padding (``F.pad``), or ``x`` itself when nothing is added (no copy)."""
    return x if not any(pads) else F.pad(x, pads, mode="replicate")


def _tile_count(n: int, T: int, S: int) -> tuple[int, int]:
    """Number of tiles (starts ``0, S, 2S, ...``) covering ``n`` pixels, and the padded length."""
    k = 1 if n <= T else math.ceil((n - T) / S) + 1
    return k, (k - 1) * S + T


def _tile_sum(x: torch.Tensor, T: int, S: int) -> torch.Tensor:
    """Sums ``(M, ty, tx)`` of ``(M, hp, wp)`` over every ``T x T`` tile (stride ``S``).

    With ``T = 2 S`` and ``hp = (ty + 1) S`` (:func:`_tile_count`) a tile is 2 x 2 blocks of
    ``S x S``: one pass over the image for the block sums, then four shifted adds of blocks.
    """
    if T != 2 * S or x.shape[-2] % S or x.shape[-1] % S:
        return F.avg_pool2d(x[:, None], T, S)[:, 0] * (T * T)
    b = F.avg_pool2d(x[:, None], S, S)[:, 0] * (S * S)
    return (b[:, :-1, :-1] + b[:, 1:, :-1]) + (b[:, :-1, 1:] + b[:, 1:, 1:])


def _offsets_dense(U: torch.Tensor, T: int, S: int, size: tuple[int, int]) -> torch.Tensor:
    """Tile offsets ``(M, 2, ty, tx)`` interpolated bilinearly between tile centres onto ``size``.

    Centres sit at ``j S + (T - 1) / 2``; for ``T = 2 S`` and ``size = ((ty + 1) S, (tx + 1) S)``
    that is ``interpolate(scale S, align_corners=False)`` (centres at ``j S + (S - 1) / 2``)
    shifted by ``S / 2``, both replicated beyond the outer centres.
    """
    ty, tx = U.shape[-2:]
    h, w = size
    if T == 2 * S and S % 2 == 0 and (h, w) == ((ty + 1) * S, (tx + 1) * S):
        up = F.interpolate(U, size=(ty * S, tx * S), mode="bilinear", align_corners=False)
        return F.pad(up, (S // 2, S // 2, S // 2, S // 2), mode="replicate")
    dt, dev = U.dtype, U.device
    ix = ((torch.arange(w, dtype=dt, device=dev) - (T - 1) / 2) / S).clamp(0, tx - 1)
    iy = ((torch.arange(h, dtype=dt, device=dev) - (T - 1) / 2) / S).clamp(0, ty - 1)
    gx = ix * (2.0 / (tx - 1)) - 1.0 if tx > 1 else torch.zeros_like(ix)
    gy = iy * (2.0 / (ty - 1)) - 1.0 if ty > 1 else torch.zeros_like(iy)
    grid = torch.stack([gx.expand(h, w), gy[:, None].expand(h, w)], dim=-1)
    return F.grid_sample(
        U, grid[None].expand(U.shape[0], h, w, 2), mode="bilinear", padding_mode="border", align_corners=True
    )


def _upsample_offsets(
    U: torch.Tensor, f: int, T: int, S: int, Tc: int, Sc: int, size: tuple[int, int]
) -> torch.Tensor:
    """Offsets of a coarser level's tiles (``Tc``, ``Sc``; already scaled by ``f``) at the finer
    level's tile centres (``T``, ``S``).

    Fine tile centre ``j S + (T - 1) / 2`` sits at coarse pixel ``(. - (f - 1) / 2) / f`` (area
    pooling keeps the standard grid); the coarse field is interpolated bilinearly there.
    """
    ty, tx = size
    cy = (torch.arange(ty, dtype=U.dtype, device=U.device) * S + (T - 1) / 2 - (f - 1) / 2) / f
    cx = (torch.arange(tx, dtype=U.dtype, device=U.device) * S + (T - 1) / 2 - (f - 1) / 2) / f
    pty, ptx = U.shape[-2:]
    iy = ((cy - (Tc - 1) / 2) / Sc).clamp(0, pty - 1)
    ix = ((cx - (Tc - 1) / 2) / Sc).clamp(0, ptx - 1)
    gx = ix * (2.0 / (ptx - 1)) - 1.0 if ptx > 1 else torch.zeros_like(ix)
    gy = iy * (2.0 / (pty - 1)) - 1.0 if pty > 1 else torch.zeros_like(iy)
    grid = torch.stack([gx.expand(ty, tx), gy[:, None].expand(ty, tx)], dim=-1)
    return F.grid_sample(
        U,
        grid[None].expand(U.shape[0], ty, tx, 2),
        mode="bilinear",
        padding_mode="border",
        align_corners=True,
    )


def _noise_sigma(img: torch.Tensor) -> torch.Tensor:
    """Robust noise standard deviation of each ``(M, h, w)`` image (``(M,)``).

    The median absolute response to the 3x3 second-difference mask ``[1 -2 1]^T [1 -2 1]``
    (Immerkaer 1996; its coefficients' squares sum to 36), scaled by 1.4826 / 6 for a
    Gaussian: texture mostly lands in the tail of the distribution, not at its median.
    """
    dx = img[:, :, :-2] - 2 * img[:, :, 1:-1] + img[:, :, 2:]
    r = dx[:, :-2] - 2 * dx[:, 1:-1] + dx[:, 2:]
    step = max(1, int(math.sqrt(r[0].numel() / 65536)))  # the median of >= ~64k samples
    return 1.4826 / 6 * r[:, ::step, ::step].abs().flatten(1).median(1).values


def _gradients(img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Central-difference gradients ``(d/dy, d/dx)`` of ``(M, h, w)`` (one-sided at the border)."""
    g = torch.gradient(img, dim=(-2, -1))
    return g[0], g[1]
