"""Raw (Bayer) bursts: DSR, OSR and the raw development pipeline (Gevrekci 2009, chapter IV).

* :func:`dsr` - *demosaic, then super-resolve*: every frame is demosaicked on its own
  (:func:`srtorch.demosaic.demosaic`) and the RGB burst is super-resolved channel by
  channel (:func:`srtorch.solvers.super_resolve`).
* :func:`osr` - *one-step SR*: super-resolution straight from the Bayer samples, the CFA
  sampling being the last factor of the forward operator, ``y_i = M(cfa) D C W_i x``
  (``super_resolve(..., cfa=...)``).
* :func:`process_raw_burst` - a raw burst (DNG, NEF, CR2...) end to end: black/white
  levels (:func:`srtorch.io.read_raw`) -> registration on the green channel -> multi-frame
  demosaicking (:func:`srtorch.demosaic.demosaic_multiframe`) at scale 1, or DSR/OSR at
  scale > 1 -> camera white balance and colour matrix from the file -> linear sRGB and
  display-encoded sRGB; :func:`write_raw_outputs` writes them (16-bit TIFF, EXR, PNG).

Reference: M. Gevrekci, "Super resolution and dynamic range enhancement of image
sequences", PhD dissertation, 2009, chapter IV-D (DSR vs OSR, Figs. 33-34); the colour
pipeline follows dcraw/LibRaw (white balance on the raw samples, ``rgb_cam`` matrix).

Convention:
    Mosaics ``(N, 1, h, w)`` (or ``(B, N, 1, h, w)``) normalised by black and white levels,
    CFA named by the top-left 2x2 block. Homographies ``H_ref_src`` are in **mosaic
    pixels** (full resolution, pixel centres at integers). Registration runs on the green
    channel: by default (``registration_image="green"``) on the bilinearly interpolated
    full-resolution green plane (homographies directly in mosaic pixels); with
    ``"green_half"`` on the half-resolution *green image* ``g`` of each frame,
    ``(h/2, w/2)``: ``g(u, v)`` is the mean of the two green
    samples of the 2x2 block ``(2u..2u+1, 2v..2v+1)``, whose centre is the mosaic point
    ``(2u + 1/2, 2v + 1/2)`` for every Bayer pattern; so ``p_mosaic = T p_green`` with
    ``T = [[2, 0, 1/2], [0, 2, 1/2], [0, 0, 1]]`` and ``H_mosaic = T H_green T⁻¹``
    (:func:`green_to_mosaic_homography`). Colour: ``camera RGB -> linear sRGB`` is
    ``rgb = M cam`` with ``M`` = ``rgb_cam`` (3x3, rows summing to 1, so white-balanced
    white stays white), applied after white balance.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from srtorch.core.checks import BurstError, ShapeError, check_choice, check_finite, check_shape
from srtorch.core.memory import with_freed_memory_reuse
from srtorch.photometric.srgb import srgb_decode, srgb_encode  # re-exported: they live in photometric
from srtorch.pipelines.settings import RAW_SOLVER

__all__ = [
    "RAW_MODES",
    "REGISTRATION_IMAGES",
    "WHITE_BALANCES",
    "RawBurstResult",
    "apply_color_matrix",
    "camera_to_srgb_matrix",
    "dsr",
    "green_image",
    "green_to_mosaic_homography",
    "mosaic_to_green_homography",
    "osr",
    "process_raw_burst",
    "srgb_decode",
    "srgb_encode",
    "white_balance_mosaic",
    "white_balance_multipliers",
    "write_raw_outputs",
]

#: reconstruction modes of :func:`process_raw_burst`
RAW_MODES = ("auto", "single", "multiframe", "dsr", "osr", "handheld")
#: images registration runs on (see the module docstring)
REGISTRATION_IMAGES = ("green", "green_half")
#: white balances of :func:`process_raw_burst`
WHITE_BALANCES = ("camera", "daylight", "none")

#: linear sRGB (D65) -> CIE XYZ, IEC 61966-2-1
_XYZ_FROM_SRGB = (
    (0.4124564, 0.3575761, 0.1804375),
    (0.2126729, 0.7151522, 0.0721750),
    (0.0193339, 0.1191920, 0.9503041),
)


# ----------------------------------------------------------------------------- DSR / OSR


def _check_mosaics(burst: torch.Tensor) -> torch.Tensor:
    x = burst[None] if burst.dim() == 4 else burst
    check_shape(x, "B N 1 h w", name="burst (mosaics)")
    return x


def dsr(
    burst: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    cfa: str,
    *,
    demosaic_method: str | None = None,
    demosaic_options: dict[str, Any] | None = None,
    method: str | None = None,
    psf: Any = 1.0,
    reference: int = 0,
    **sr_options: Any,
):
    """DSR: demosaic every frame, then super-resolve the RGB burst per channel.

    Convention:
        See the module docstring; ``H_ref_src`` in mosaic (LR) pixels.

    Args:
        burst: mosaics ``(B, N, 1, h, w)`` or ``(N, 1, h, w)`` with pattern ``cfa``.
        H_ref_src: ``(B, N, 3, 3)`` or ``(N, 3, 3)`` frame -> reference homographies.
        scale: integer factor ``F``.
        cfa: Bayer pattern of every frame.
        demosaic_method: :data:`srtorch.demosaic.DEMOSAIC_METHODS` key (default its
            ``DEFAULT_METHOD``); ``demosaic_options`` its options.
        method: SR solver (default :data:`srtorch.pipelines.settings.RAW_SOLVER`).
        psf, reference, **sr_options: as :func:`srtorch.solvers.super_resolve`.

    Returns:
        :class:`~srtorch.solvers._loop.SRResult`, ``x`` ``(B, 3, F h, F w)``;
        ``info["pipeline"] == "dsr"``.

    Example:
        >>> z = torch.full((1, 3, 1, 8, 8), 0.5)
        >>> dsr(z, torch.eye(3).repeat(3, 1, 1), 2, "RGGB", method="ibp", max_iter=2).x.shape
        torch.Size([1, 3, 16, 16])
    """
    from srtorch.demosaic import DEFAULT_METHOD as DM
    from srtorch.demosaic import demosaic
    from srtorch.solvers import super_resolve

    z = _check_mosaics(burst)
    B, N, _, h, w = z.shape
    rgb = demosaic(z.reshape(B * N, 1, h, w), cfa, method=demosaic_method or DM, **(demosaic_options or {}))
    res = super_resolve(
        rgb.reshape(B, N, 3, h, w), H_ref_src, scale, psf=psf, method=method or RAW_SOLVER,
        reference=reference, **sr_options,
    )  # fmt: skip
    res.info.update(pipeline="dsr", cfa=cfa, demosaic_method=demosaic_method or DM)
    return res


def osr(
    burst: torch.Tensor,
    H_ref_src: torch.Tensor,
    scale: int,
    cfa: str,
    *,
    demosaic_method: str | None = None,
    method: str | None = None,
    psf: Any = 1.0,
    reference: int = 0,
    **sr_options: Any,
):
    """OSR: super-resolve RGB straight from the Bayer samples (CFA sampling in the model).

    ``super_resolve(burst, H_ref_src, scale, cfa=cfa)``: the forward operator is
    ``M(cfa) D C W_i``; the initial estimate is the reference frame demosaicked with
    ``demosaic_method`` and interpolated to the HR grid.

    Args:
        As :func:`dsr` (``demosaic_method`` only makes the initial estimate).

    Returns:
        :class:`~srtorch.solvers._loop.SRResult`, ``x`` ``(B, 3, F h, F w)``;
        ``info["pipeline"] == "osr"``.

    Example:
        >>> z = torch.full((1, 3, 1, 8, 8), 0.5)
        >>> r = osr(z, torch.eye(3).repeat(3, 1, 1), 2, "RGGB", method="ibp", max_iter=2)
        >>> r.x.shape, bool(torch.allclose(r.x, torch.full_like(r.x, 0.5), atol=1e-4))
        (torch.Size([1, 3, 16, 16]), True)
    """
    from srtorch.demosaic import DEFAULT_METHOD as DM
    from srtorch.solvers import super_resolve

    z = _check_mosaics(burst)
    res = super_resolve(
        z, H_ref_src, scale, psf=psf, method=method or RAW_SOLVER, reference=reference, cfa=cfa,
        demosaic_method=demosaic_method or DM, **sr_options,
    )  # fmt: skip
    res.info.update(pipeline="osr", demosaic_method=demosaic_method or DM)
    return res


# ----------------------------------------------------------------------------- green registration


def green_image(mosaics: torch.Tensor, cfa: str) -> torch.Tensor:
    """Half-resolution green image of Bayer mosaics: the mean of the two greens of each 2x2 block.

    Convention:
        ``(..., 1, h, w)`` -> ``(..., 1, h // 2, w // 2)`` (an odd last row/column is
        dropped); green pixel ``(u, v)`` sits at mosaic point ``(2u + 1/2, 2v + 1/2)``.

    Example:
        >>> z = torch.arange(16.0).view(1, 1, 4, 4)   # RGGB: greens at (0, 1) and (1, 0)
        >>> green_image(z, "RGGB")[0, 0].tolist()
        [[2.5, 4.5], [10.5, 12.5]]
    """
    from srtorch.core.cfa import cfa_channel_index, check_cfa

    idx = cfa_channel_index(check_cfa(cfa))  # channel of (0,0), (0,1), (1,0), (1,1)
    h2, w2 = mosaics.shape[-2] // 2, mosaics.shape[-1] // 2
    z = mosaics[..., : 2 * h2, : 2 * w2]
    blocks = [z[..., r::2, c::2] for r in (0, 1) for c in (0, 1)]
    greens = [b for b, i in zip(blocks, _flat(idx)) if i == 1]
    return 0.5 * (greens[0] + greens[1])


def _flat(idx: Any) -> list[int]:
    t = torch.as_tensor(idx).flatten()
    return [int(v) for v in t]


def _green_T(dtype=torch.float64, device=None) -> torch.Tensor:
    return torch.tensor([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]], dtype=dtype, device=device)


def green_to_mosaic_homography(H_green: torch.Tensor) -> torch.Tensor:
    """``H_mosaic = T H_green T⁻¹``, ``T = [[2, 0, ½], [0, 2, ½], [0, 0, 1]]`` (see the module docstring).

    Example:
        >>> H = torch.eye(3, dtype=torch.float64); H[0, 2] = 1.5   # 1.5 green px to the right
        >>> green_to_mosaic_homography(H)[0, 2].item()               # 3 mosaic px
        3.0
    """
    T = _green_T(H_green.dtype, H_green.device)
    return T @ H_green @ torch.linalg.inv(T)


def mosaic_to_green_homography(H_mosaic: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`green_to_mosaic_homography`: ``H_green = T⁻¹ H_mosaic T``."""
    T = _green_T(H_mosaic.dtype, H_mosaic.device)
    return torch.linalg.inv(T) @ H_mosaic @ T


# ----------------------------------------------------------------------------- colour


def camera_to_srgb_matrix(meta: dict[str, Any]) -> tuple[torch.Tensor, str]:
    """The 3x3 ``rgb_cam`` matrix (white-balanced camera RGB -> linear sRGB) from raw metadata.

    In order of preference: the file's ``rgb_xyz_matrix`` (rawpy; dcraw's ``cam_xyz``,
    XYZ -> camera), turned into ``rgb_cam`` as dcraw does (``cam_rgb = cam_xyz · xyz_rgb``,
    rows normalised to sum 1, inverted); else LibRaw's ``color_matrix`` (its ``rgb_cam``,
    first three columns); else the identity.

    Args:
        meta: a :class:`srtorch.io.RawFrame` ``as_dict()`` (or a ``Burst.metadata`` entry).

    Returns:
        ``(M (3, 3) float64, source)`` with source ``"rgb_xyz_matrix"``, ``"color_matrix"``
        or ``"identity"``.

    Example:
        >>> M, src = camera_to_srgb_matrix({"color_matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]]})
        >>> src, M.diagonal().tolist()
        ('color_matrix', [1.0, 1.0, 1.0])
    """
    rx = meta.get("rgb_xyz_matrix")
    if rx is not None:
        cam_xyz = torch.tensor(rx, dtype=torch.float64)[:3, :3]
        if bool(cam_xyz.abs().sum() > 0):
            cam_rgb = cam_xyz @ torch.tensor(_XYZ_FROM_SRGB, dtype=torch.float64)
            s = cam_rgb.sum(1, keepdim=True)
            if bool((s.abs() > 1e-9).all()):
                return torch.linalg.inv(cam_rgb / s), "rgb_xyz_matrix"
    cm = meta.get("color_matrix")
    if cm is not None:
        M = torch.tensor(cm, dtype=torch.float64)[:3, :3]
        if bool(M.abs().sum() > 0) and bool(torch.isfinite(M).all()):
            return M, "color_matrix"
    return torch.eye(3, dtype=torch.float64), "identity"


def white_balance_multipliers(
    meta: dict[str, Any], kind: str | Sequence[float] = "camera"
) -> tuple[list[float], str]:
    """``(R, G, B)`` white-balance multipliers, scaled so that the smallest is 1 (as dcraw).

    ``kind``: ``"camera"`` (the file's as-shot white balance; daylight when absent),
    ``"daylight"``, ``"none"`` or three explicit multipliers.

    Example:
        >>> white_balance_multipliers({"wb_multipliers": (2.0, 1.0, 1.5)})
        ([2.0, 1.0, 1.5], 'camera')
        >>> white_balance_multipliers({}, (1.0, 2.0, 4.0))
        ([1.0, 2.0, 4.0], 'user')
    """

    def ok(v) -> bool:
        return v is not None and len(v) >= 3 and all(math.isfinite(float(a)) and float(a) > 0 for a in v[:3])

    if not isinstance(kind, str):
        wb, src = [float(v) for v in kind], "user"
        if len(wb) != 3 or not ok(wb):
            raise ValueError(f"white balance must be 3 positive multipliers (R, G, B), got {kind!r}")
    else:
        check_choice(kind, WHITE_BALANCES, "white balance")
        wb, src = [1.0, 1.0, 1.0], "none"
        day = meta.get("daylight_wb")
        day = [float(day[0]) / float(day[1]), 1.0, float(day[2]) / float(day[1])] if ok(day) else None
        if kind == "camera" and ok(meta.get("wb_multipliers")):
            wb, src = [float(v) for v in meta["wb_multipliers"][:3]], "camera"
        elif kind in ("camera", "daylight") and day is not None:
            wb, src = day, "daylight"
    m = min(wb)
    return [v / m for v in wb], src


def white_balance_mosaic(
    mosaic: torch.Tensor, cfa: str, wb: Sequence[float], *, clip: bool = True
) -> torch.Tensor:
    """Multiply every Bayer sample by its colour's multiplier (then clip at 1: saturated stays white).

    Example:
        >>> white_balance_mosaic(torch.full((1, 1, 2, 2), 0.25), "RGGB", (2.0, 1.0, 3.0))[0, 0].tolist()
        [[0.5, 0.25], [0.25, 0.75]]
    """
    from srtorch.core.cfa import cfa_masks

    masks = cfa_masks(cfa, mosaic.shape[-2:], dtype=mosaic.dtype, device=mosaic.device)  # (3, h, w)
    gain = (
        masks * torch.tensor([float(v) for v in wb], dtype=mosaic.dtype, device=mosaic.device).view(3, 1, 1)
    ).sum(0)
    out = mosaic * gain
    return out.clamp(0.0, 1.0) if clip else out


def apply_color_matrix(rgb: torch.Tensor, M: torch.Tensor) -> torch.Tensor:
    """``out[c] = Σ_k M[c, k] rgb[k]`` per pixel, ``rgb`` ``(..., 3, H, W)``.

    Example:
        >>> M = torch.tensor([[2.0, -1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        >>> apply_color_matrix(torch.tensor([0.5, 0.25, 1.0]).view(3, 1, 1), M).flatten().tolist()
        [0.75, 0.25, 1.0]
    """
    return torch.einsum("ck,...khw->...chw", M.to(dtype=rgb.dtype, device=rgb.device), rgb)


# ----------------------------------------------------------------------------- the pipeline


@dataclass
class RawBurstResult:
    """What :func:`process_raw_burst` returns: the images and every intermediate.

    Attributes:
        image: ``(3, H, W)`` display-encoded sRGB on [0, 1] (what a PNG/JPEG shows).
        linear: ``(3, H, W)`` linear sRGB (after white balance and colour matrix; not clipped).
        camera_rgb: ``(3, H, W)`` linear, white-balanced camera RGB (before the matrix).
        mode: ``"single"``, ``"multiframe"``, ``"dsr"`` or ``"osr"``.
        scale: the factor ``F``.
        cfa: Bayer pattern of the (cropped) mosaics.
        reference: reference frame index (in the input burst).
        H_ref_src: ``(N, 3, 3)`` homographies in mosaic pixels (NaN where failed).
        H_green: ``(N, 3, 3)`` the same on the half-resolution green grid (``T⁻¹ H T``); a
            read-only property computed from ``H_ref_src``.
        registration_image: what registration ran on (``"green"``, ``"green_half"``, ``"given"``).
        status: per-frame registration status.
        frames_used, frames_dropped: input indices used; ``[{"index", "path", "reason"}]`` left out.
        white_balance: ``(R, G, B)`` multipliers used, ``white_balance_source`` where from.
        color_matrix: ``(3, 3)`` camera -> linear sRGB used, ``color_matrix_source`` where from.
        roi: ``(x, y, w, h)`` crop of the mosaics, or ``None``.
        metadata: the reference frame's raw metadata (levels, EXIF, camera).
        paths: the input files.
        sr_info: the solver's report (DSR/OSR), else ``{}``.
        timings: seconds per stage.
    """

    image: torch.Tensor
    linear: torch.Tensor
    camera_rgb: torch.Tensor
    mode: str
    scale: int
    cfa: str
    reference: int
    H_ref_src: torch.Tensor
    status: list[str]
    frames_used: list[int]
    frames_dropped: list[dict[str, Any]]
    white_balance: list[float]
    white_balance_source: str
    color_matrix: torch.Tensor
    color_matrix_source: str
    roi: tuple[int, int, int, int] | None = None
    registration_image: str = "green"
    metadata: dict[str, Any] = field(default_factory=dict)
    paths: list[str] = field(default_factory=list)
    sr_info: dict[str, Any] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def H_green(self) -> torch.Tensor:
        """``(N, 3, 3)`` homographies on the half-resolution green grid, ``T⁻¹ H_ref_src T``."""
        return mosaic_to_green_homography(self.H_ref_src)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready report (no images)."""

        def mat(H: torch.Tensor) -> list:
            return [
                [[v if math.isfinite(v) else None for v in row] for row in h]
                for h in H.double().cpu().tolist()
            ]

        meta_keys = ("black_level", "white_level", "white_level_per_channel", "camera_wb", "daylight_wb",
                     "wb_multipliers", "color_matrix", "rgb_xyz_matrix", "make", "model", "exposure_s",
                     "iso", "f_number", "bits", "crop", "crop_offset", "size_hw",
                     "white_level_gain")  # fmt: skip
        return {
            "mode": self.mode,
            "scale": self.scale,
            "cfa": self.cfa,
            "reference": self.reference,
            "output_size_hw": list(self.image.shape[-2:]),
            "roi": None if self.roi is None else list(self.roi),
            "registration_status": list(self.status),
            "registration_image": self.registration_image,
            "homography_convention": "H_ref_src maps frame to reference pixels, in full-resolution "
            "mosaic pixels; H_green on the half-resolution green grid; H_mosaic = T H_green T^-1, "
            "T = [[2,0,0.5],[0,2,0.5],[0,0,1]]",
            "H_ref_src": mat(self.H_ref_src),
            "H_green": mat(self.H_green),
            "frames_used": list(self.frames_used),
            "frames_dropped": list(self.frames_dropped),
            "white_balance": list(self.white_balance),
            "white_balance_source": self.white_balance_source,
            "color_matrix": self.color_matrix.double().cpu().tolist(),
            "color_matrix_source": self.color_matrix_source,
            "raw_metadata": {k: _jsonable(self.metadata.get(k)) for k in meta_keys if k in self.metadata},
            "paths": list(self.paths),
            "solver": self.sr_info,
            "timings_s": {k: round(v, 4) for k, v in self.timings.items()},
        }


def _jsonable(v: Any) -> Any:
    if isinstance(v, (list, tuple)):
        return [_jsonable(a) for a in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _as_raw_burst(burst: Any, cfa: str | None, metadata: dict[str, Any] | None):
    """``(frames (N, 1, h, w), cfa, metadata of each frame, paths)``."""
    from srtorch.io import Burst, load_burst

    if isinstance(burst, (str, os.PathLike)) or (
        isinstance(burst, Sequence) and not isinstance(burst, torch.Tensor)
    ):
        items = [burst] if isinstance(burst, (str, os.PathLike)) else list(burst)
        burst = load_burst(items if len(items) > 1 else items[0], sort=False)
    if isinstance(burst, Burst):
        if burst.cfa is None:
            raise BurstError("not a raw burst: the frames are demosaicked images (no CFA pattern)")
        return burst.frames, cfa or burst.cfa, list(burst.metadata), list(burst.paths)
    if isinstance(burst, torch.Tensor):
        x = burst[0] if burst.dim() == 5 and burst.shape[0] == 1 else burst
        check_shape(x, "N 1 h w", name="raw burst (mosaics)")
        if cfa is None:
            raise ValueError("a raw burst given as a tensor needs cfa= (e.g. 'RGGB')")
        n = x.shape[0]
        return x, cfa, [dict(metadata or {}) for _ in range(n)], [""] * n
    raise TypeError(
        f"burst must be raw file path(s), an srtorch.io.Burst or a tensor, got {type(burst).__name__}"
    )


def _crop(frames: torch.Tensor, cfa: str, roi: Sequence[int] | None):
    if roi is None:
        return frames, cfa, None
    if len(roi) != 4 or any(int(v) < 0 for v in roi):
        raise ValueError(f"roi must be (x, y, w, h) with non-negative integers, got {roi!r}")
    x, y, w, h = (int(v) for v in roi)
    H, W = frames.shape[-2:]
    if w < 8 or h < 8 or x + w > W or y + h > H:
        raise ValueError(f"roi {tuple(roi)} does not fit in the {W}x{H} mosaics (w, h >= 8)")
    if x % 2 or y % 2:
        raise ValueError(f"roi {tuple(roi)}: x and y must be even on Bayer mosaics (the CFA phase)")
    return frames[..., y : y + h, x : x + w], cfa, (x, y, w, h)


def _levels_stage(frames, pattern, roi, adjust_maximum):
    """Checks, LibRaw's ``adjust_maximum`` gain and the crop: ``(frames, pattern, roi, gain)``."""
    from srtorch.core.cfa import check_cfa

    pattern = check_cfa(pattern)
    if not frames.is_floating_point():
        raise TypeError(f"mosaics must be floating on [0, 1], got {frames.dtype}")
    check_finite(frames, "raw burst")
    peak = float(frames.max()) if frames.numel() else 0.0
    gain = 1.0
    if adjust_maximum > 0 and adjust_maximum < peak < 1.0:
        gain = 1.0 / peak
    frames, pattern, roi_t = _crop(frames, pattern, roi)
    if gain != 1.0:
        frames = (frames * gain).clamp_(max=1.0)
    return frames, pattern, roi_t, gain


def _green_registration_stage(frames, pattern, reference, homographies, mode, registration_image, generator,
                              options):  # fmt: skip
    """Registration on the sRGB-encoded green plane: ``(H_ref_src (mosaic px), valid, status, image)``."""
    from srtorch.pipelines.burst_sr import register_frames

    n = frames.shape[0]
    if homographies is not None:
        Hm, valid, status = register_frames(frames, reference, homographies)
        return Hm, valid, status, "given"
    if n == 1 or mode == "single":  # nothing to register: the reference frame alone
        Hm = torch.full((n, 3, 3), float("nan"), dtype=torch.float64, device=frames.device)
        Hm[reference] = torch.eye(3, dtype=torch.float64, device=frames.device)
        valid = torch.zeros(n, dtype=torch.bool, device=frames.device)
        valid[reference] = True
        status = ["reference" if i == reference else "unused: mode single" for i in range(n)]
        return Hm, valid, status, "none"
    check_choice(registration_image, REGISTRATION_IMAGES, "registration image")
    if registration_image == "green_half":
        green = srgb_encode(green_image(frames, pattern))
    else:
        from srtorch.demosaic.bilinear import green_bilinear

        green = srgb_encode(green_bilinear(frames, pattern))
    Hr, valid, status = register_frames(green, reference, None, generator=generator, **(options or {}))
    Hm = green_to_mosaic_homography(Hr) if registration_image == "green_half" else Hr
    return Hm, valid, status, registration_image


def _colour_stage(meta, white_balance, color_matrix):
    """The white balance and the camera -> linear sRGB matrix: ``(wb, wb source, M, M source)``."""
    wb, wb_src = white_balance_multipliers(meta, white_balance)
    if isinstance(color_matrix, str):
        check_choice(color_matrix, ("auto", "none"), "color matrix")
        M, m_src = (
            camera_to_srgb_matrix(meta)
            if color_matrix == "auto"
            else (torch.eye(3, dtype=torch.float64), "identity")
        )
    else:
        M = torch.as_tensor(color_matrix, dtype=torch.float64)
        if tuple(M.shape) != (3, 3):
            raise ShapeError(f"color_matrix must be 3x3, got {tuple(M.shape)}")
        m_src = "user"
    return wb, wb_src, M, m_src


def _profile_sigma(z_ref: torch.Tensor, pattern: str, wb, prof) -> float:
    """RMS noise sigma of the white-balanced reference mosaic ``z_ref`` (h, w) from the raw noise
    profile ``(alpha, beta)`` (variance ``alpha x + beta`` of the raw value ``x``, per channel or one)."""
    from srtorch.core.cfa import cfa_channel_index

    idx = torch.tensor(cfa_channel_index(pattern))
    h, w = z_ref.shape
    chan = idx[torch.arange(h)[:, None] % 2, torch.arange(w)[None] % 2].to(z_ref.device)
    a_, b_ = (v.to(z_ref.device) for v in _balanced_profile(wb, prof))
    var = a_[chan] * z_ref.double().clamp_min(0) + b_[chan]
    return float(var.mean().sqrt())


def _balanced_profile(wb, prof) -> tuple[torch.Tensor, torch.Tensor]:
    """The raw noise profile ``(alpha, beta)`` (one value or one per channel) after white balance by
    ``wb``: ``var(g x) = g alpha (g x) + g^2 beta``, per channel, float64 ``(3,)`` each."""
    g = torch.tensor([float(v) for v in wb[:3]], dtype=torch.float64)
    a_, b_ = (torch.as_tensor(v, dtype=torch.float64).expand(3) for v in prof)
    return g * a_, g * g * b_


def _reconstruction_stage(mode, z, Hu, F, pattern, ref, meta, wb, demosaic_method, demosaic_options, method,
                          psf, sr_options):  # fmt: skip
    """Camera RGB from the white-balanced used mosaics ``z``: ``(camera RGB (3, F h, F w), solver info)``."""
    from srtorch.operators import upsample_to_hr

    sr_info: dict[str, Any] = {}
    if mode == "single":
        from srtorch.demosaic import DEFAULT_METHOD as DM
        from srtorch.demosaic import demosaic

        rgb = demosaic(z[ref : ref + 1], pattern, method=demosaic_method or DM, **(demosaic_options or {}))
        if F > 1:
            rgb = upsample_to_hr(rgb, F, "bicubic")
        return rgb[0], sr_info
    if mode == "handheld":
        from srtorch.solvers.wronski2019 import merge_Wronski2019

        prof = meta.get("noise_profile")  # (alpha, beta) on the normalised raw scale, if known
        if prof is not None:
            prof = tuple(v.tolist() for v in _balanced_profile(wb, prof))
        mres = merge_Wronski2019(z, F, H_ref_src=Hu, reference=ref, cfa=pattern, noise_profile=prof,
                                 **sr_options)  # fmt: skip
        return mres.image.clamp_min(0), mres.to_dict()
    if mode == "multiframe":
        from srtorch.demosaic import demosaic_multiframe

        opts = dict(demosaic_options or {})
        prof = meta.get("noise_profile")  # known noise: its sigma replaces the burst's estimate
        if prof is not None and "noise_sigma" not in opts:
            opts["noise_sigma"] = _profile_sigma(z[ref, 0], pattern, wb, prof)
        cam = demosaic_multiframe(z[None], Hu[None], pattern, ref=ref, **opts)[0]
        return cam, sr_info
    calibration = None
    if isinstance(psf, str):
        psf, calibration = _raw_psf(psf, z, Hu, F, pattern, ref, demosaic_method, demosaic_options)
    fn = dsr if mode == "dsr" else osr
    extra = {"demosaic_options": demosaic_options} if mode == "dsr" else {}
    res = fn(z[None], Hu, F, pattern, demosaic_method=demosaic_method, method=method, psf=psf, reference=ref,
             **extra, **sr_options)  # fmt: skip
    info = {**res.to_dict(), "psf_sigma": psf if psf is None else float(psf)}
    if calibration is not None:
        info["calibration"] = calibration
    return res.x[0], info


def _raw_psf(psf, z, Hu, F, pattern, ref, demosaic_method, demosaic_options) -> tuple[Any, dict[str, Any]]:
    """``psf="auto"`` of DSR / OSR: ``(σ in mosaic pixels or None for no blur, calibration report)``.

    The PSF belongs to the camera, so it is chosen as for RGB bursts: every used frame demosaicked
    (the single-frame method DSR uses), then :func:`srtorch.pipelines.burst_sr.calibrate_psf`
    (leave-one-frame-out prediction with the default solver). Bursts too small to hold a frame out
    (:func:`srtorch.pipelines.stages.calibration_skip_reason`) get
    :data:`~srtorch.pipelines.settings.FALLBACK_PSF_SIGMA`, with the reason in the report.
    """
    from srtorch.demosaic import DEFAULT_METHOD as DM
    from srtorch.demosaic import demosaic
    from srtorch.pipelines.burst_sr import calibrate_psf
    from srtorch.pipelines.settings import FALLBACK_PSF_SIGMA
    from srtorch.pipelines.stages import calibration_skip_reason

    if psf != "auto":
        raise ValueError(f"psf must be a number, None or 'auto', got {psf!r}")
    t0 = time.perf_counter()
    rgb = demosaic(z, pattern, method=demosaic_method or DM, **(demosaic_options or {}))
    skipped = calibration_skip_reason(rgb)
    if skipped is not None:
        return FALLBACK_PSF_SIGMA, {"psf": FALLBACK_PSF_SIGMA, "skipped": skipped}
    cal, _ = calibrate_psf(rgb, Hu, F, reference=ref)
    return cal.psf, {**cal.to_dict(), "seconds": time.perf_counter() - t0}


def _raw_mode(scale: int, mode: str, method: str | None) -> tuple[int, str, str | None]:
    """``(F, mode, method)`` of :func:`process_raw_burst`: ``"auto"`` and ``method="handheld"`` resolved."""
    from srtorch.operators import check_factor

    F = check_factor(scale)
    check_choice(mode, RAW_MODES, "raw mode")
    if method == "handheld" and mode in ("auto", "handheld"):
        mode, method = "handheld", None
    elif method == "handheld":
        raise ValueError(f"method 'handheld' is its own raw mode; it does not combine with mode {mode!r}")
    if mode == "auto":
        mode = "multiframe" if F == 1 else "dsr"
    if mode == "multiframe" and F != 1:
        raise ValueError(
            "mode 'multiframe' is multi-frame demosaicking at scale 1; use 'dsr' or 'osr' for scale > 1"
        )
    return F, mode, method


@with_freed_memory_reuse
def process_raw_burst(
    burst: Any,
    scale: int = 1,
    *,
    mode: str = "auto",
    reference: int = 0,
    cfa: str | None = None,
    metadata: dict[str, Any] | None = None,
    roi: Sequence[int] | None = None,
    homographies: torch.Tensor | None = None,
    white_balance: str | Sequence[float] = "camera",
    color_matrix: str | torch.Tensor = "auto",
    adjust_maximum: float = 0.75,
    demosaic_method: str | None = None,
    demosaic_options: dict[str, Any] | None = None,
    method: str | None = None,
    psf: Any = "auto",
    registration_options: dict[str, Any] | None = None,
    registration_image: str = "green",
    generator: torch.Generator | None = None,
    **sr_options: Any,
) -> RawBurstResult:
    """A raw burst end to end: levels -> green registration -> demosaic / SR -> colour -> sRGB.

    Stages: the mosaics (black/white-normalised by :func:`srtorch.io.read_raw`) are
    optionally cropped (``roi``); the green plane of every frame (full resolution, or the
    half-resolution :func:`green_image` whose homographies are converted to mosaic pixels
    by :func:`green_to_mosaic_homography`; sRGB-encoded so that features in the shadows
    count) is registered to the reference
    (:func:`srtorch.pipelines.burst_sr.register_frames`, i.e.
    :func:`srtorch.registration.register_burst`); frames that do not register are
    left out and reported. The white balance is applied to the raw samples (clipped at 1,
    as dcraw), then: ``scale == 1`` -> multi-frame POCS demosaicking
    (:func:`srtorch.demosaic.demosaic_multiframe`; single-frame demosaicking with one
    usable frame); ``scale > 1`` -> :func:`dsr` (default, the dissertation's choice) or
    :func:`osr`. Last, the colour matrix (:func:`camera_to_srgb_matrix`) gives linear sRGB
    and the sRGB transfer function the display image.

    Args:
        burst: raw file path(s) (a folder, a file, a list), an :class:`srtorch.io.Burst` of
            raw frames, or mosaics ``(N, 1, h, w)`` with ``cfa`` and ``metadata``.
        scale: integer factor ``F`` (1: demosaicking only).
        mode: ``"auto"`` (``multiframe`` at scale 1, ``dsr`` above), ``"handheld"``
            (kernel-regression merge of the Bayer samples, Wronski et al. 2019: demosaicking,
            denoising and SR in one pass, any scale; ``method="handheld"`` selects it too;
            ``**sr_options`` are the merge's; ``metadata["noise_profile"] = (α, β)`` sets its
            noise model), ``"single"`` (the
            reference frame alone, demosaicked and interpolated; no registration, the other
            frames are reported as unused), ``"multiframe"`` (scale 1 only), ``"dsr"`` or ``"osr"``.
        reference: reference frame index.
        cfa, metadata: for tensor input: the pattern and the raw metadata (white balance,
            colour matrix; see :class:`srtorch.io.RawFrame`).
        roi: ``(x, y, w, h)`` crop of the mosaics (``x``, ``y`` even), e.g. to preview.
        homographies: ``(N, 3, 3)`` ``H_ref_src`` in mosaic pixels, to skip registration.
        white_balance: ``"camera"``, ``"daylight"``, ``"none"`` or ``(R, G, B)`` multipliers.
        color_matrix: ``"auto"`` (from the metadata), ``"none"`` (identity: camera RGB) or a
            ``(3, 3)`` camera -> linear sRGB matrix.
        adjust_maximum: LibRaw's ``adjust_maximum_thr``: when the largest normalised sample
            of the burst (before ``roi``) lies in ``(adjust_maximum, 1)``, it is taken as the
            true saturation level and the mosaics are divided by it (files whose stated
            white level is above what the sensor reaches); ``0`` keeps the file's level.
        demosaic_method, demosaic_options: single-frame method (DSR, OSR's initial estimate,
            ``single``) and options (``multiframe``: options of ``demosaic_multiframe``).
        method, psf, **sr_options: SR solver, PSF (Gaussian σ in mosaic pixels; ``"auto"``: chosen per
            burst on the demosaicked frames as for RGB bursts, ``sr_info["calibration"]``; ``None``: no
            blur) and solver options (``max_iter``, ``lam``...); DSR/OSR only, not the demosaicking modes.
        registration_options: options of :func:`srtorch.registration.register_burst`.
        registration_image: ``"green"`` (full-resolution bilinear green plane; default:
            about 4x more accurate than the half-resolution image on held-out synthetic
            bursts, 0.008 vs 0.034 px) or ``"green_half"`` (:func:`green_image`, homographies
            converted with :func:`green_to_mosaic_homography`).
        generator: randomness of the registration (RANSAC).

    Returns:
        :class:`RawBurstResult`.

    Raises:
        BurstError: not a raw burst, bad reference, or the reference frame is unusable.
        ValueError: unknown mode / white balance, bad roi, ``multiframe`` with ``scale > 1``.

    Example:
        >>> from srtorch.synth import synthesize_burst
        >>> g = torch.Generator().manual_seed(0)
        >>> sb = synthesize_burst(torch.rand(3, 40, 40, generator=g), 3, 1, cfa="RGGB", generator=g)
        >>> res = process_raw_burst(sb.frames[0], cfa="RGGB", homographies=sb.H_ref_src[0],
        ...                         demosaic_options={"n_iter": 1})
        >>> res.mode, res.image.shape, res.color_matrix_source
        ('multiframe', torch.Size([3, 40, 40]), 'identity')
    """
    F, mode, method = _raw_mode(scale, mode, method)
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    frames, pattern, metas, paths = _as_raw_burst(burst, cfa, metadata)
    frames, pattern, roi_t, gain = _levels_stage(frames, pattern, roi, adjust_maximum)
    n = frames.shape[0]
    if not 0 <= int(reference) < n:
        raise BurstError(f"reference {reference} is not a frame index (0..{n - 1})")
    timings["load"] = time.perf_counter() - t0
    meta = {**metas[reference], "white_level_gain": gain}

    t1 = time.perf_counter()
    Hm, valid, status, reg_img = _green_registration_stage(
        frames, pattern, reference, homographies, mode, registration_image, generator, registration_options
    )
    timings["registration"] = time.perf_counter() - t1
    if not bool(valid[reference]):
        from srtorch.pipelines.burst_sr import ReferenceUnusable

        raise ReferenceUnusable(f"the reference frame {reference} is not usable")
    used = [i for i in range(n) if bool(valid[i])]
    dropped = [{"index": i, "path": paths[i], "reason": status[i]} for i in range(n) if not bool(valid[i])]
    ref_new = used.index(reference)

    wb, wb_src, M, m_src = _colour_stage(meta, white_balance, color_matrix)
    z = white_balance_mosaic(frames[used], pattern, wb)  # white balance on the raw samples
    Hu = Hm[used].to(dtype=frames.dtype)

    t2 = time.perf_counter()
    if mode == "multiframe" and len(used) == 1:
        mode = "single"
    with torch.no_grad():
        cam, sr_info = _reconstruction_stage(mode, z, Hu, F, pattern, ref_new, meta, wb, demosaic_method,
                                             demosaic_options, method, psf, sr_options)  # fmt: skip
    timings[mode] = time.perf_counter() - t2
    lin = apply_color_matrix(cam, M)
    image = srgb_encode(lin)
    timings["total"] = time.perf_counter() - t0
    return RawBurstResult(
        image=image,
        linear=lin,
        camera_rgb=cam,
        mode=mode,
        scale=F,
        cfa=pattern,
        reference=int(reference),
        H_ref_src=Hm.to(torch.float64),
        status=list(status),
        frames_used=used,
        frames_dropped=dropped,
        white_balance=wb,
        white_balance_source=wb_src,
        color_matrix=M,
        color_matrix_source=m_src,
        roi=roi_t,
        registration_image=reg_img,
        metadata=dict(meta),
        paths=list(paths),
        sr_info=sr_info,
        timings=timings,
    )


def write_raw_outputs(
    result: RawBurstResult,
    output: str | os.PathLike,
    *,
    linear: str | os.PathLike | None = None,
    bits: int | None = 16,
    protect: Sequence[str | os.PathLike] = (),
) -> list[Path]:
    """Write the result: ``output`` display-encoded sRGB (``.exr``/``.hdr``: linear float instead),
    ``linear`` (optional) linear sRGB (``.tif``/``.png``: 16-bit integer, clipped; ``.exr``: float).

    Returns:
        The written paths.
    """
    from srtorch.io import write_image

    out = Path(output)
    written = []
    prot = list(protect) + list(result.paths)
    if out.suffix.lower() in (".exr", ".hdr"):
        written.append(write_image(out, result.linear, bits=None, float_type="float", protect=prot))
    else:
        b = 8 if out.suffix.lower() in (".jpg", ".jpeg") else bits
        written.append(write_image(out, result.image, bits=b, protect=prot))
    if linear is not None:
        lp = Path(linear)
        if lp.suffix.lower() in (".exr", ".hdr"):
            written.append(write_image(lp, result.linear, bits=None, float_type="float", protect=prot))
        else:
            written.append(write_image(lp, result.linear.clamp(0, 1), bits=16, protect=prot))
    return written
