"""The one front door of the super-resolution stage: :func:`super_resolve` over :data:`SOLVERS`.

Convention:
    Burst ``(B, N, C, h, w)`` in ``[0, 1]``; ``H_ref_src`` ``(B, N, 3, 3)`` or
    ``(N, 3, 3)`` maps frame pixels to reference pixels, in **low-resolution**
    pixels; the standard pixel grid: LR pixel ``i`` is centred at HR ``F i + (F − 1)/2``
    (``H_hr = T H T⁻¹``, :func:`srtorch.operators.scale_homography`); the output is
    ``(B, C, F h, F w)`` on the grid of the
    reference frame.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import Any

import torch

from srtorch.core.checks import ShapeError, check_finite, check_shape, check_tensor
from srtorch.core.registry import Registry
from srtorch.solvers._loop import Callback, SRResult, check_weights_shape
from srtorch.solvers.bredies2010 import sr_tgv_Bredies2010
from srtorch.solvers.cg import sr_cg
from srtorch.solvers.farsiu2004 import sr_btv_Farsiu2004
from srtorch.solvers.farsiu2006 import sr_lumchrom_Farsiu2006
from srtorch.solvers.irani1991 import sr_backprojection_Irani1991
from srtorch.solvers.map_priors import sr_map
from srtorch.solvers.peyre2008 import sr_nltgv_Peyre2008
from srtorch.solvers.pocs import sr_pocs
from srtorch.solvers.steepest_descent import sr_steepest_descent_Gevrekci2009
from srtorch.solvers.tiling import run_tiled
from srtorch.solvers.vogel1996 import sr_tv_Vogel1996

__all__ = [
    "DEFAULT_METHOD",
    "SOLVERS",
    "coverage_mask",
    "make_operator",
    "resolve_tile",
    "super_resolve",
    "super_resolve_tiled",
    "takes_prediction",
]

#: method name -> solver ``f(op, y, x0, *, weights, max_iter, tol, differentiable, callback, **options)``
SOLVERS: Registry = Registry("SR method")
SOLVERS.add("ibp", sr_backprojection_Irani1991)
SOLVERS.add("sd", sr_steepest_descent_Gevrekci2009)
SOLVERS.add("cg", sr_cg)
SOLVERS.add("map_tikhonov", functools.partial(sr_map, prior="tikhonov"))
SOLVERS.add("map_gmrf", functools.partial(sr_map, prior="gmrf"))
SOLVERS.add("map_huber", functools.partial(sr_map, prior="huber"))
SOLVERS.add("btv", sr_btv_Farsiu2004)
SOLVERS.add("pocs", sr_pocs)
SOLVERS.add("map_tv", sr_tv_Vogel1996)
SOLVERS.add("map_lctv", sr_lumchrom_Farsiu2006)
SOLVERS.add("map_tgv", sr_tgv_Bredies2010)
SOLVERS.add("map_nltgv", sr_nltgv_Peyre2008)

#: the methods that return their prediction ``H x`` in ``info["Ax"]`` and take it back as ``Ax0``
#: (a warm restart saves one forward operator); see :func:`takes_prediction`
PREDICTION_METHODS = frozenset({"sd", "cg"})


def takes_prediction(method: str) -> bool:
    """Whether ``method`` returns ``info["Ax"]`` and accepts ``Ax0=`` (untiled): the one question a
    caller that re-runs a solver (the robust stage) asks, answered without inspecting signatures.

    Example:
        >>> takes_prediction("cg"), takes_prediction("map_huber")
        (True, False)
    """
    SOLVERS[method]  # unknown names raise, listing the choices
    return method in PREDICTION_METHODS


#: largest output (HR pixels) :func:`super_resolve` accepts by default (~1.07 gigapixels)
MAX_OUTPUT_PIXELS = 1 << 30

#: HR outputs larger than this (pixels) are tiled by default, in LR tiles of :data:`AUTO_TILE`
AUTO_TILE_HR_PIXELS = 4_000_000
AUTO_TILE = 256

#: the method :func:`super_resolve` uses by default (best on the held-out tuning image)
DEFAULT_METHOD = "map_gmrf"


def resolve_tile(tile: int | None, hr_size: tuple[int, int]) -> int:
    """The LR tile size :func:`super_resolve` uses: ``tile``, or for ``None`` :data:`AUTO_TILE` when the
    HR output exceeds :data:`AUTO_TILE_HR_PIXELS` pixels, else 0 (no tiling).

    Example:
        >>> resolve_tile(None, (4000, 3000)), resolve_tile(None, (1000, 1000)), resolve_tile(64, (10, 10))
        (256, 0, 64)
    """
    if tile is not None:
        return tile
    return AUTO_TILE if hr_size[0] * hr_size[1] > AUTO_TILE_HR_PIXELS else 0


def _psf_kernel(psf: torch.Tensor | float | None, scale: int, dtype, device) -> torch.Tensor | None:
    from srtorch.operators import gaussian_psf

    if psf is None:
        return None
    if isinstance(psf, torch.Tensor):
        if psf.dim() not in (2, 3):
            raise ShapeError(f"psf must be a (kh, kw) or (C, kh, kw) kernel, got {tuple(psf.shape)}")
        check_finite(psf, "psf")
        return psf.to(dtype=dtype, device=device)
    sigma = float(psf)
    if not sigma > 0:
        raise ValueError(f"psf sigma must be > 0 (in LR pixels), got {psf}")
    return gaussian_psf(sigma * scale, dtype=dtype, device=device)


def make_operator(
    H_ref_src: torch.Tensor,
    scale: int,
    psf: torch.Tensor | float | None,
    hr_size: tuple[int, int],
    *,
    dtype: torch.dtype,
    device: torch.device,
    cfa: str | None = None,
    interpolation: str = "bilinear",
):
    """The burst operator ``D C W_i`` for LR homographies; a float ``psf`` is a Gaussian σ in LR pixels.

    With ``cfa`` (a Bayer pattern such as ``"RGGB"``, named by the top-left 2x2 block of
    every frame) the operator ends with the CFA sampling: ``M(cfa) D C W_i`` maps an RGB
    HR image ``(B, 3, H, W)`` to mosaics ``(B, N, 1, h, w)`` (one-step SR, "OSR").
    ``interpolation`` is the warp's kernel (``"bilinear"``, default, or ``"bicubic"``).

    Example:
        >>> op = make_operator(torch.eye(3)[None], 2, 1.0, (8, 8), dtype=torch.float32,
        ...                    device=torch.device("cpu"), cfa="RGGB")
        >>> op.A(torch.rand(1, 3, 8, 8)).shape
        torch.Size([1, 1, 1, 4, 4])
    """
    from srtorch.operators import burst_operator

    k = _psf_kernel(psf, scale, dtype, device)
    return burst_operator(
        H_ref_src.to(dtype=dtype, device=device), scale, k, hr_size, cfa, interpolation=interpolation
    )


def coverage_mask(
    H_ref_src: torch.Tensor,
    lr_size: tuple[int, int],
    hr_size: tuple[int, int],
    scale: int,
    margin: float,
) -> torch.Tensor:
    """Which frame pixels the model ``D C W_i x`` explains: ``(B, N, 1, h, w)`` of 0/1.

    A frame pixel ``p`` is kept when its footprint on the reference HR grid (the
    ``F x F`` HR pixels around ``H_ref_src p`` on the standard grid, centre
    ``F q + (F - 1) / 2`` for ``q = H_ref_src p``) lies at least ``margin`` HR pixels
    inside the HR image, so that the whole PSF footprint sees the scene (outside it
    the warp reads zeros). Pixels that see beyond the reference field of view (or beyond a
    tile) get weight 0 instead of pulling the estimate towards black.

    Example:
        >>> m = coverage_mask(torch.eye(3)[None], (4, 5), (8, 10), 2, margin=1.0)
        >>> m.shape, m[0, 0, 0].sum().item()  # LR rows 1..2, columns 1..3 are interior
        (torch.Size([1, 1, 1, 4, 5]), 6.0)
    """
    from srtorch.operators.functional.warp import project_rows, row_bands

    Hb = H_ref_src if H_ref_src.dim() == 4 else H_ref_src[None]
    cdt = torch.float64 if Hb.dtype == torch.float64 else torch.float32
    Hb = Hb.to(cdt)
    h, w = lr_size
    Hh, Wh = hr_size
    out_dtype = H_ref_src.dtype if H_ref_src.is_floating_point() else cdt
    key = None
    if Hb.device.type == "cpu":  # a robust solve asks for the same mask once per round
        key = (tuple(Hb.detach().flatten().tolist()), tuple(Hb.shape), cdt, (h, w), tuple(hr_size),
               int(scale), float(margin))  # fmt: skip
        hit = _COVERAGE.get(key)
        if hit is not None:
            return hit.to(out_dtype)
    half = (scale - 1) / 2.0  # the footprint reaches (F - 1) / 2 HR pixels either side of its centre
    m = margin + half
    ys = torch.arange(h, dtype=cdt, device=Hb.device)[:, None]
    xs = torch.arange(w, dtype=cdt, device=Hb.device)[None, :]
    B, N = Hb.shape[:2]
    c = Hb[..., None, None]  # (B, N, 3, 3, 1, 1): every frame's coefficients at once
    inside = torch.empty(B, N, h, w, dtype=torch.bool, device=Hb.device)
    for rows in row_bands(h, B * N * w, Hb.device):
        qx, qy, z = project_rows(c, xs, ys[rows])
        ok = z.abs() > 1e-12
        zs = torch.where(ok, z, torch.ones_like(z))
        u = qx / zs * scale + half
        v = qy / zs * scale + half
        inside[:, :, rows] = ok & (u >= m) & (u <= Wh - 1 - m) & (v >= m) & (v <= Hh - 1 - m)
    inside = inside.reshape(*Hb.shape[:2], 1, h, w)
    if key is not None:
        if len(_COVERAGE) >= _COVERAGE_SIZE:
            _COVERAGE.pop(next(iter(_COVERAGE)))
        _COVERAGE[key] = inside
    return inside.to(out_dtype)


#: the masks of the last few calls on the CPU (boolean, never handed out: every call converts)
_COVERAGE: dict[tuple, torch.Tensor] = {}
_COVERAGE_SIZE = 8


def _psf_margin(k: torch.Tensor | None) -> float:
    if k is None:
        return 1.0
    return float(max(k.shape[-2] // 2, k.shape[-1] // 2)) + 1.0


def super_resolve(
    burst: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    *,
    psf: torch.Tensor | float | None = 1.0,
    method: str = DEFAULT_METHOD,
    weights: torch.Tensor | None = None,
    frame_mask: torch.Tensor | None = None,
    reference: int = 0,
    init: str = "bicubic",
    x0: torch.Tensor | None = None,
    tile: int | None = None,
    halo: int = 16,
    max_iter: int | None = None,
    tol: float | None = None,
    differentiable: bool = False,
    callback: Callback | None = None,
    tile_callback: Any = None,
    max_output_pixels: int | None = MAX_OUTPUT_PIXELS,
    cfa: str | None = None,
    demosaic_method: str | None = None,
    interpolation: str = "bilinear",
    **options: Any,
) -> SRResult:
    """Super-resolve a registered burst by ``F`` with one of the :data:`SOLVERS`.

    Builds the observation model ``y_i = D(F) C(psf) W(H_i) x`` (SPEC §1) with
    :func:`srtorch.operators.burst_operator`, starts from the reference frame
    interpolated to the HR grid (:func:`srtorch.operators.upsample_to_hr`),
    zero-weights the frame pixels the model cannot explain (:func:`coverage_mask`),
    and runs the method. Large frames are cut into overlapping tiles with seamless
    blending (:mod:`srtorch.solvers.tiling`): memory then grows with the tile,
    not the frame.

    Convention:
        See the module docstring. A single frame (``N = 1``) is accepted: SR then
        reduces to deblurring plus interpolation (one frame carries no
        sub-pixel diversity, so aliasing cannot be undone).

    Args:
        burst: frames ``(B, N, C, h, w)`` (floating, finite).
        H_ref_src: ``(B, N, 3, 3)`` or ``(N, 3, 3)`` frame -> reference homographies
            in LR pixels (the reference frame's is the identity).
        scale: integer factor ``F >= 1``.
        psf: Gaussian σ in **LR** pixels (float), a ``(kh, kw)`` / ``(C, kh, kw)``
            kernel on the HR grid, or ``None`` (no blur).
        method: one of ``SOLVERS`` (``ibp``, ``sd``, ``cg``, ``map_tikhonov``,
            ``map_gmrf``, ``map_huber``, ``btv``, ``pocs``).
        weights: per-pixel certainty ``(B, N, C|1, h, w)`` (broadcast), or ``None``.
        frame_mask: ``(N,)`` or ``(B, N)`` booleans; ``False`` drops a frame (e.g.
            registration status ``"failed"``). The reference must be kept.
        reference: index of the reference frame (the initial estimate).
        init: interpolation of the initial estimate (``bicubic``, ``bilinear``, ``nearest``).
        x0: explicit initial estimate ``(B, C, F h, F w)`` (overrides ``init``).
        tile: LR tile size for tiled processing; ``None`` tiles automatically when
            the HR output exceeds 4 MP (tile 256), ``0`` never tiles.
        halo: LR pixels of overlap added around each tile (half of it is blended).
        max_iter, tol: iteration control (``None`` = the method's default).
        differentiable: autograd path (keeps the graph; not with tiling).
        callback: per-iteration ``callback(k, x, info)``, returning ``True`` stops.
        tile_callback: ``tile_callback(done, total)`` after each tile.
        max_output_pixels: refuse outputs with more HR pixels (``F² h w``) than this
            before allocating anything (default 2³⁰); ``None`` for no limit.
        cfa: one-step SR from Bayer mosaics ("OSR", dissertation chapter IV-D): the
            burst is ``(B, N, 1, h, w)`` mosaics with this pattern (``"RGGB"``...,
            the top-left 2x2 block of every frame), the forward operator is
            ``M(cfa) D C W_i`` and the output is RGB ``(B, 3, F h, F w)``; the
            initial estimate is the demosaicked reference, interpolated. No tiling
            (a tile crop would shift the CFA phase): ``tile`` must be ``None`` or 0.
        demosaic_method: with ``cfa``, the :func:`srtorch.demosaic.demosaic` method of
            the initial estimate (default :data:`srtorch.demosaic.DEFAULT_METHOD`).
        interpolation: the warp ``W(H_i)`` of the observation model, ``"bilinear"``
            (default) or ``"bicubic"`` (4x4 cubic convolution, ``a = -0.75``).
        **options: method options (e.g. ``lam``, ``T``); unknown ones raise ``TypeError``.

    Returns:
        :class:`~srtorch.solvers._loop.SRResult` with ``x`` ``(B, C, F h, F w)``
        (``C = 3`` with ``cfa``) and ``info`` (``reference``, ``frames_used``,
        ``tiles``, ``scale``; ``cfa`` with ``cfa``).

    Raises:
        ShapeError: wrong shapes. ValueError: NaNs, unknown method (listing the
        choices), bad reference, scale < 1. TypeError: unknown options.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> burst = torch.rand(1, 3, 1, 12, 12, generator=g)
        >>> H = torch.eye(3).repeat(3, 1, 1)
        >>> super_resolve(burst, H, 2, method="sd", max_iter=2).x.shape
        torch.Size([1, 1, 24, 24])
        >>> super_resolve(burst, H, 2, method="sd", max_iter=2, cfa="RGGB").x.shape  # OSR
        torch.Size([1, 3, 24, 24])
    """
    t0 = time.perf_counter()
    solver = SOLVERS[method]
    p = _check_problem(
        burst, H_ref_src, scale, options=options, cfa=cfa, demosaic_method=demosaic_method, tile=tile,
        reference=reference, weights=weights, frame_mask=frame_mask, max_output_pixels=max_output_pixels,
        x0=x0, interpolation=interpolation,
    )  # fmt: skip
    if p.tile and (p.h > p.tile + 2 * halo or p.w > p.tile + 2 * halo):
        if p.cfa is not None:
            raise ValueError(
                f"tiling is not supported with cfa={p.cfa!r} (a tile crop shifts the CFA phase); pass tile=0"
            )
        if differentiable:
            raise ValueError("differentiable=True is not supported with tiling; pass tile=0")
        common = dict(psf=psf, method=method, reference=p.reference, init=init, max_iter=max_iter, tol=tol)
        if p.interpolation != "bilinear":  # the tiles' own operators (tiling forwards unknown keywords)
            common["interpolation"] = p.interpolation
        res = super_resolve_tiled(
            burst,
            p.Hs,
            p.F,
            weights=p.weights,
            x0=x0,
            tile=p.tile,
            halo=halo,
            tile_callback=tile_callback,
            callback=callback,
            **common,
            **options,
        )
        res.info.update(frames_used=p.frames_used, scale=p.F, reference=p.reference)
        res.time_s = time.perf_counter() - t0
        return res
    op, wts = _operator_and_weights(burst, p, psf)
    if x0 is None:
        x0 = _initial_estimate(burst, p, init, demosaic_method)
    kw: dict[str, Any] = dict(weights=wts, differentiable=differentiable, callback=callback)
    if max_iter is not None:
        kw["max_iter"] = max_iter
    if tol is not None:
        kw["tol"] = tol
    res = solver(op, burst, x0, **kw, **options)
    return _finish(res, p, method, differentiable, t0)


@dataclasses.dataclass(frozen=True)
class _Problem:
    """A checked :func:`super_resolve` call: the sizes, factor, homographies and frame weights it solves."""

    B: int
    N: int
    C: int
    h: int
    w: int
    F: int
    C_out: int
    cfa: str | None
    interpolation: str
    Hs: torch.Tensor  # (B, N, 3, 3)
    reference: int
    weights: torch.Tensor | None  # the caller's weights times the frame mask
    frames_used: list[int]
    tile: int  # resolved (0: not tiled)

    @property
    def hr_size(self) -> tuple[int, int]:
        return (self.F * self.h, self.F * self.w)


def _check_problem(
    burst, H_ref_src, scale, *, options, cfa, demosaic_method, tile, reference, weights, frame_mask,
    max_output_pixels, x0, interpolation,
) -> _Problem:  # fmt: skip
    """The validation step of :func:`super_resolve` (every check and error message of its docstring)."""
    from srtorch.operators import check_factor
    from srtorch.operators.functional.warp import check_interpolation

    if isinstance(options.get("lam"), str):  # e.g. the pipeline's DEFAULT_SOLVER_OPTIONS
        raise ValueError(
            f"lam={options['lam']!r}: super_resolve needs a number; 'auto' is resolved by the pipeline "
            "(enhance_burst, intensity_domain_sr) or by srtorch.pipelines.burst_sr.resolve_lam"
        )
    F = check_factor(scale)
    interpolation = check_interpolation(interpolation)
    s = check_shape(burst, "B N C h w", name="burst")
    B, N, C, h, w = s["B"], s["N"], s["C"], s["h"], s["w"]
    C_out = C
    if cfa is not None:
        from srtorch.core.cfa import check_cfa

        cfa = check_cfa(cfa)
        if C != 1:
            raise ShapeError(f"with cfa={cfa!r} the burst must be (B, N, 1, h, w) mosaics, got C = {C}")
        if h < 5 or w < 5:
            raise ShapeError(f"with cfa the frames must be at least 5x5 (to demosaic x0), got {h}x{w}")
        C_out = 3
        if tile is None:
            tile = 0  # never tiled automatically (see the tiled branch of super_resolve)
    elif demosaic_method is not None:
        raise ValueError("demosaic_method is only used with cfa=...")
    if not burst.is_floating_point():
        raise TypeError(f"burst must be a floating tensor in [0, 1], got {burst.dtype}")
    check_finite(burst, "burst")
    Hs = _check_homographies(H_ref_src, B, N)
    if not 0 <= int(reference) < N:
        raise ValueError(f"reference must be a frame index in [0, {N - 1}], got {reference}")
    reference = int(reference)
    if weights is not None:
        check_weights_shape(weights, burst, "the burst")
    weights, frames_used = _mask_frames(weights, frame_mask, burst, reference)
    hr_size = (F * h, F * w)
    if max_output_pixels is not None and hr_size[0] * hr_size[1] > max_output_pixels:
        raise ValueError(
            f"output too large: scale {F} makes {hr_size[0]}x{hr_size[1]} HR pixels from {h}x{w} frames, "
            f"above max_output_pixels={max_output_pixels}; lower the scale or raise the limit"
        )
    if x0 is not None:
        check_shape(x0, "B C H W", name="x0", B=B, C=C_out, H=hr_size[0], W=hr_size[1])
    return _Problem(
        B=B, N=N, C=C, h=h, w=w, F=F, C_out=C_out, cfa=cfa, interpolation=interpolation, Hs=Hs,
        reference=reference, weights=weights, frames_used=frames_used, tile=resolve_tile(tile, hr_size),
    )  # fmt: skip


def _check_homographies(H_ref_src: torch.Tensor, B: int, N: int) -> torch.Tensor:
    """``(B, N, 3, 3)`` homographies (from ``(N, 3, 3)`` or ``(1|B, N, 3, 3)``), finite and non-singular."""
    check_tensor(H_ref_src, "H_ref_src")
    Hs = H_ref_src if H_ref_src.dim() == 4 else (H_ref_src[None] if H_ref_src.dim() == 3 else H_ref_src)
    check_shape(Hs, "B N 3 3", name="H_ref_src", N=N)
    if Hs.shape[0] not in (1, B):
        raise ShapeError(f"H_ref_src has {Hs.shape[0]} batch items, the burst {B}")
    check_finite(Hs, "H_ref_src")
    Hn = Hs.detach().to(torch.float64)
    Hn = Hn / Hn[..., 2:3, 2:3].where(Hn[..., 2:3, 2:3].abs() > 1e-12, torch.ones_like(Hn[..., 2:3, 2:3]))
    det = torch.linalg.det(Hn)
    if bool((det.abs() < 1e-9).any()):
        bad = sorted({int(k) for k in torch.nonzero(det.abs() < 1e-9)[:, -1].tolist()})
        raise ValueError(
            f"H_ref_src of frame(s) {bad} is singular (determinant ~0): not a usable homography; "
            "leave such frames out of the burst or re-register them"
        )
    return Hs.expand(B, N, 3, 3)


def _mask_frames(weights, frame_mask, burst: torch.Tensor, reference: int) -> tuple[Any, list[int]]:
    """``frame_mask`` folded into the weights: ``(weights, frames used per batch item)``."""
    B, N = burst.shape[:2]
    if frame_mask is None:
        return weights, [N] * B
    fm = torch.as_tensor(frame_mask, device=burst.device).bool()
    if fm.dim() == 1:
        fm = fm[None].expand(B, N)
    if tuple(fm.shape) != (B, N):
        raise ShapeError(f"frame_mask must have shape (N,) or (B, N) = ({B}, {N}), got {tuple(fm.shape)}")
    if not bool(fm[:, reference].all()):
        raise ValueError(f"frame_mask drops the reference frame {reference}")
    fw = fm.to(burst.dtype).view(B, N, 1, 1, 1)
    return (fw if weights is None else weights * fw), fm.sum(1).tolist()


def _operator_and_weights(burst: torch.Tensor, p: _Problem, psf: Any) -> tuple[Any, torch.Tensor]:
    """The observation model of an untiled solve and its data weights (times the coverage mask)."""
    k = _psf_kernel(psf, p.F, burst.dtype, burst.device)
    op = make_operator(
        p.Hs,
        p.F,
        k,
        p.hr_size,
        dtype=burst.dtype,
        device=burst.device,
        cfa=p.cfa,
        interpolation=p.interpolation,
    )
    cov = coverage_mask(p.Hs, (p.h, p.w), p.hr_size, p.F, _psf_margin(k)).to(
        dtype=burst.dtype, device=burst.device
    )
    wts = cov if p.weights is None else p.weights.to(dtype=burst.dtype, device=burst.device) * cov
    return op, wts


def _initial_estimate(
    burst: torch.Tensor, p: _Problem, init: str, demosaic_method: str | None
) -> torch.Tensor:
    """``x0``: the reference interpolated to the HR grid (with ``cfa``: demosaicked first)."""
    from srtorch.operators import upsample_to_hr

    if p.cfa is not None:
        from srtorch.demosaic import DEFAULT_METHOD as DEMOSAIC_DEFAULT
        from srtorch.demosaic import demosaic

        rgb = demosaic(burst[:, p.reference].detach(), p.cfa, method=demosaic_method or DEMOSAIC_DEFAULT)
        return upsample_to_hr(rgb, p.F, init)
    return upsample_to_hr(burst[:, p.reference], p.F, init)


def _finish(res: SRResult, p: _Problem, method: str, differentiable: bool, t0: float) -> SRResult:
    """The result step of an untiled :func:`super_resolve`: its ``info``, its time, the divergence check."""
    res.method = method
    res.info.update(frames_used=p.frames_used, tiles=1, scale=p.F, reference=p.reference)
    if p.cfa is not None:
        res.info["cfa"] = p.cfa
    res.time_s = time.perf_counter() - t0
    if not differentiable and not math.isfinite(float(res.x.detach().abs().max())):
        raise ValueError(
            f"method {method!r} diverged (non-finite result); lower its step or use another method"
        )
    return res


def super_resolve_tiled(
    burst: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    *,
    tile: int = 256,
    halo: int = 16,
    weights: torch.Tensor | None = None,
    x0: torch.Tensor | None = None,
    tile_callback: Any = None,
    reference: int = 0,
    **kwargs: Any,
) -> SRResult:
    """Super-resolve ``burst`` tile by tile and blend (:mod:`srtorch.solvers.tiling`); arguments as
    :func:`super_resolve`.

    Returns:
        :class:`~srtorch.solvers._loop.SRResult` whose ``x`` is the blended image,
        ``history`` the concatenated per-tile histories (``info["tile_iterations"]``
        lists the iterations of each tile), ``info["tiles"]`` the tile count.

    Example:
        >>> burst = torch.full((1, 2, 1, 20, 20), 0.5)
        >>> H = torch.eye(3).repeat(2, 1, 1); H[1, 0, 2] = 0.5
        >>> res = super_resolve_tiled(burst, H, 2, tile=8, halo=4, method="cg", max_iter=3)
        >>> res.info["tiles"], bool(torch.allclose(res.x, torch.full_like(res.x, 0.5), atol=1e-3))
        (9, True)
    """
    return run_tiled(
        super_resolve,
        burst,
        H_ref_src,
        scale,
        tile=tile,
        halo=halo,
        weights=weights,
        x0=x0,
        tile_callback=tile_callback,
        reference=reference,
        **kwargs,
    )
