"""The one way to run a burst job: load -> pipeline (register, photometric, calibrate, solve) -> write.

:func:`run_burst_job` is what ``srtorch enhance``, ``srtorch batch`` (task ``enhance``),
``srtorch demo`` and a Python caller run; they differ only in the :class:`JobSettings` they build
(from flags, a manifest row, nothing) and the :class:`JobOutputs` they name. The steps:

1. :func:`load_job_burst`: the frames (files, a folder, a :class:`srtorch.io.Burst` or a tensor) with
   the load settings (``exposures`` / ``exposure_table``, ``max_frames``, ``roi``, ``extensions``);
2. the pipeline: raw (Bayer) bursts go to :func:`srtorch.pipelines.raw_burst.process_raw_burst`,
   every other burst to :func:`srtorch.pipelines.burst_sr.enhance_burst` with the settings'
   defaults (:mod:`srtorch.pipelines.settings`) and a RANSAC seeded by ``settings.seed``;
3. :func:`write_job_outputs`: the image, the bicubic baseline, the radiance / linear sRGB, each
   atomically, never over an input;
4. :meth:`JobResult.report`: the same JSON-ready report for every front door (the pipeline's
   ``to_dict()``, the settings, the frames with their status, the outputs, the warnings, the
   timings), written to ``outputs.json`` when named.

One frame is enhanced like any burst (the same solver and options, no certainty or robust weights,
the fallback PSF), with :data:`~srtorch.pipelines.settings.SINGLE_FRAME_WARNING` in the result and
the report; ``hdr`` and ``handheld`` need at least 2 frames.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from srtorch.core.checks import BurstError, SrtorchError
from srtorch.pipelines.settings import HANDHELD, JobSettings

__all__ = ["JobFailed", "JobOutputs", "JobResult", "load_job_burst", "run_burst_job", "write_job_outputs"]


class JobFailed(SrtorchError):
    """The input was fine but the job made no usable result (e.g. non-finite values); CLI exit code 1."""


_HDR_SUFFIXES = (".exr", ".hdr")


@dataclass(frozen=True)
class JobOutputs:
    """Where a job writes (every entry optional; ``None``: not written).

    Attributes:
        image: the result: display / tone-mapped image (``.png``, ``.tif``...), or with ``hdr`` and an
            ``.exr`` / ``.hdr`` name the HR radiance; for raw bursts the display-encoded sRGB (``.exr``:
            linear floats).
        bicubic: the reference frame interpolated to the same grid (the baseline).
        radiance: with ``hdr``: the HR radiance (float EXR).
        linear: raw bursts: linear sRGB (``.tif`` 16-bit, ``.exr`` float).
        json: the JSON report (:meth:`JobResult.report`).
        protect: paths never to overwrite (the inputs are protected anyway).
    """

    image: str | os.PathLike | None = None
    bicubic: str | os.PathLike | None = None
    radiance: str | os.PathLike | None = None
    linear: str | os.PathLike | None = None
    json: str | os.PathLike | None = None
    protect: tuple[str, ...] = ()


@dataclass
class JobResult:
    """What :func:`run_burst_job` returns: the pipeline's result, the settings, outputs and timings.

    Attributes:
        settings: the :class:`JobSettings` the job ran with.
        result: :class:`srtorch.pipelines.burst_sr.EnhanceResult` or, for raw bursts,
            :class:`srtorch.pipelines.raw_burst.RawBurstResult` (every intermediate).
        kind: ``"enhance"`` or ``"raw"``.
        paths: the input file of every frame (empty strings for tensors).
        size_lr_hw: the input frames' size.
        outputs: the files written, in order.
        warnings: what the user should know (one frame, frames left out...).
        timings: seconds: ``load``, ``register``, ``solve`` (the rest of the pipeline), ``write`` (the
            pipeline's own stages are in ``result.timings``).
    """

    settings: JobSettings
    result: Any
    kind: str
    paths: list[str]
    size_lr_hw: list[int]
    outputs: list[Path] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    @property
    def image(self) -> torch.Tensor:
        """The result image ``(C, F h, F w)`` on [0, 1]."""
        return self.result.image

    def frames_report(self) -> list[dict[str, Any]]:
        """Per input frame: path, registration status, used, ``H_ref_src`` (``None`` for NaN)."""
        res = self.result
        used = set(res.frames_used)
        H = res.H_ref_src.double().cpu().tolist()
        return [
            {
                "path": self.paths[i],
                "status": str(res.status[i]),
                "used": i in used,
                "H_ref_src": [[float(v) if math.isfinite(float(v)) else None for v in row] for row in H[i]],
            }
            for i in range(len(self.paths))
        ]

    def report(self) -> dict[str, Any]:
        """The JSON-ready report every front door writes (no images)."""
        res = self.result
        rep = res.to_dict()
        rep.update({"settings": self.settings.to_dict(), "scale": self.settings.scale,
                    "output": [str(p) for p in self.outputs], "size_lr_hw": list(self.size_lr_hw),
                    "size_hr_hw": list(res.image.shape[-2:]), "frames": self.frames_report(),
                    "warnings": list(self.warnings), "timing_s": dict(self.timings)})  # fmt: skip
        if self.kind == "raw":
            rep.update({"bits": self.settings.bits, "input_frames": len(self.paths),
                        "pipeline": "raw pipeline: process_raw_burst"})  # fmt: skip
            return rep
        from srtorch.pipelines.burst_sr import DEFAULT_ROBUST_OPTIONS

        single = res.sr_info.get("path") == "single frame"
        robust = res.robust_weights is not None
        default = self.settings.method is None and not self.settings.hdr
        rep.update(
            {
                "solver_options": res.sr_info.get("options", {}),
                "robust_options": (dict(DEFAULT_ROBUST_OPTIONS) if default else {}) if robust else None,
                # the front door that ran; "path" stays the path choice of enhance_burst's report
                "pipeline": "single frame: super_resolve" if single else "pipeline: enhance_burst",
                "psf_sigma_lr": res.psf_sigma,
                "psf_sigma_requested": self.settings.psf_sigma,
            }
        )
        return rep


def load_job_burst(frames: Any, settings: JobSettings | None = None, *, min_frames: int = 1):
    """The burst of a job, with its load settings; the frame order given is kept.

    Args:
        frames: a file, a folder, a list of files, an :class:`srtorch.io.Burst` or an ``(N, C, h, w)``
            tensor on [0, 1].
        settings: ``exposures`` (seconds, in frame order) or ``exposure_table`` (a file; relative to the
            first frame's folder), ``max_frames`` (the first K), ``roi`` ``(x, y, w, h)`` (a crop of
            every frame; even ``x``, ``y`` on raw frames) and ``extensions``.
        min_frames: fewer frames are a :class:`~srtorch.core.checks.BurstError`.

    Returns:
        :class:`srtorch.io.Burst`.

    Example:
        >>> b = load_job_burst(torch.rand(3, 1, 8, 10), JobSettings(max_frames=2, roi=(2, 1, 4, 5)))
        >>> tuple(b.frames.shape)
        (2, 1, 5, 4)
    """
    from srtorch.io import Burst, load_burst, read_exposure_table

    st = settings or JobSettings()
    if isinstance(frames, Burst):
        burst = frames
    elif isinstance(frames, torch.Tensor):
        x = frames[0] if frames.dim() == 5 and frames.shape[0] == 1 else frames
        burst = Burst(frames=x, exposure_s=[None] * x.shape[0], paths=[""] * x.shape[0])
    else:
        if isinstance(frames, (str, os.PathLike)):
            frames = [frames]
        frames = [str(f) for f in frames]
        if st.max_frames:
            frames = frames[: st.max_frames]
        exposure = None
        if st.exposure_table:
            table = Path(st.exposure_table)
            if not table.is_absolute() and frames:
                table = Path(frames[0]).parent / table
            exposure = read_exposure_table(table)
        exts = list(st.extensions) if st.extensions is not None else None
        src = frames if len(frames) != 1 else frames[0]  # one entry may be a folder
        burst = load_burst(src, exposure_s=exposure, min_frames=min_frames, sort=False, extensions=exts)
    if st.max_frames and burst.n_frames > st.max_frames:
        burst = _subset(burst, slice(0, st.max_frames))
    if burst.n_frames < min_frames:
        raise BurstError(f"a burst needs at least {min_frames} frame(s), got {burst.n_frames}")
    if st.exposures is not None:
        if len(st.exposures) != burst.n_frames:
            raise BurstError(f"exposures needs {burst.n_frames} positive times (one per frame, in the "
                               f"order given), got {len(st.exposures)}")  # fmt: skip
        burst = _with(burst, exposure_s=list(st.exposures))
    if st.roi is not None and burst.cfa is None:  # raw bursts: the raw pipeline crops (after its levels)
        burst = _crop(burst, st.roi)
    return burst


def _with(burst, **changes):
    from srtorch.io import Burst

    kw = {"frames": burst.frames, "exposure_s": burst.exposure_s, "cfa": burst.cfa,
          "metadata": burst.metadata, "paths": burst.paths}  # fmt: skip
    kw.update(changes)
    return Burst(**kw)


def _subset(burst, idx: slice):
    return _with(burst, frames=burst.frames[idx], exposure_s=list(burst.exposure_s)[idx],
                 metadata=list(burst.metadata)[idx], paths=list(burst.paths)[idx])  # fmt: skip


def _crop(burst, roi: Sequence[int]):
    x, y, w, h = (int(v) for v in roi)
    H, W = burst.frames.shape[-2:]
    if w < 1 or h < 1 or x + w > W or y + h > H:
        raise BurstError(f"roi {list(roi)} does not fit in the {W}x{H} frames")
    if burst.cfa is not None and (x % 2 or y % 2):
        raise BurstError(f"roi {list(roi)}: x and y must be even on raw (Bayer) frames")
    return _with(burst, frames=burst.frames[..., y : y + h, x : x + w].contiguous())


def _enhance(burst, st: JobSettings, homographies, callback, tile_callback, generator):
    """Step 2 for non-raw bursts: :func:`srtorch.pipelines.burst_sr.enhance_burst` with ``st``."""
    from srtorch.pipelines.burst_sr import enhance_burst

    for name in ("raw_mode", "white_balance", "demosaic_method"):
        if getattr(st, name) != getattr(JobSettings, name):
            raise SrtorchError(f"setting {name} is only for raw (Bayer) bursts")
    extra = {"tile_callback": tile_callback} if tile_callback is not None and st.method != HANDHELD else {}
    opts = st.solver_options()
    if st.method != HANDHELD:  # the warp kernel of the observation model, named in the report
        opts.setdefault("interpolation", "bilinear")
    return enhance_burst(
        burst,
        st.scale,
        reference=st.reference,
        method=st.method,
        photometric=st.photometric,
        weights=st.weights,
        hdr=st.hdr,
        homographies=homographies,
        robust=st.robust,
        psf=st.psf(),
        callback=callback,
        generator=generator,
        **extra,
        **opts,
    )


def _raw(burst, st: JobSettings, homographies, generator):
    """Step 2 for raw bursts: :func:`srtorch.pipelines.raw_burst.process_raw_burst` with ``st``."""
    from srtorch.pipelines.raw_burst import process_raw_burst

    if st.hdr:
        raise SrtorchError("hdr is not supported for raw bursts")
    return process_raw_burst(
        burst,
        st.scale,
        mode=st.raw_mode,
        roi=st.roi,
        reference=0 if st.reference is None else st.reference,
        homographies=homographies,
        white_balance=st.white_balance,
        demosaic_method=st.demosaic_method,
        method=st.method,
        psf=st.psf(),
        generator=generator,
        **st.solver_options(),
    )


def write_job_outputs(job: JobResult, outputs: JobOutputs, protect: Sequence[str] = ()) -> list[Path]:
    """Step 3: write what ``outputs`` names (atomically; inputs and ``protect`` never overwritten).

    Integer files get ``settings.bits`` (JPEG 8); EXR/HDR names get floats.
    """
    from srtorch.io import write_image

    res, st = job.result, job.settings
    prot = [*map(str, protect), *map(str, outputs.protect), *[p for p in job.paths if p]]
    written: list[Path] = []
    if job.kind == "raw":
        from srtorch.pipelines.raw_burst import write_raw_outputs

        if outputs.image is not None:
            written += write_raw_outputs(
                res, outputs.image, linear=outputs.linear, bits=st.bits, protect=prot
            )
        return written

    def bits(p) -> int | None:
        s = Path(p).suffix.lower()
        return None if s in _HDR_SUFFIXES else (8 if s in (".jpg", ".jpeg") else st.bits)

    if outputs.image is not None:
        hdr_file = Path(outputs.image).suffix.lower() in _HDR_SUFFIXES
        if hdr_file and res.radiance is not None:
            written.append(write_image(outputs.image, res.radiance, bits=None, protect=prot))
        else:
            written.append(write_image(outputs.image, res.image.clamp(0, 1), bits=bits(outputs.image),
                                       protect=prot))  # fmt: skip
    if outputs.bicubic is not None:
        written.append(write_image(outputs.bicubic, res.bicubic, bits=bits(outputs.bicubic), protect=prot))
    if outputs.radiance is not None and res.radiance is not None:
        written.append(write_image(outputs.radiance, res.radiance, bits=None, protect=prot))
    return written


def run_burst_job(
    frames: Any,
    settings: JobSettings | dict[str, Any] | None = None,
    *,
    outputs: JobOutputs | None = None,
    homographies: torch.Tensor | None = None,
    callback: Callable | None = None,
    tile_callback: Callable | None = None,
) -> JobResult:
    """Run one burst job end to end and return everything it made.

    Args:
        frames: files, a folder or an ``(N, C, h, w)`` tensor on [0, 1] (loaded by :func:`load_job_burst`
            with the load settings), or an :class:`srtorch.io.Burst`, used as it is (already loaded).
        settings: a :class:`JobSettings`, or a dict of settings (unknown keys are an error); ``None``:
            the defaults.
        outputs: files to write (:class:`JobOutputs`); ``None``: nothing is written.
        homographies: ``(N, 3, 3)`` ``H_ref_src`` in LR pixels (raw: mosaic pixels) to skip
            registration; non-finite rows mark frames as failed.
        callback: the solver's per-iteration callback ``(k, x, info)``.
        tile_callback: ``(done, total)`` when the solver runs tiled.

    Returns:
        :class:`JobResult` (``.result`` holds the pipeline's intermediates, ``.report()`` the report).

    Raises:
        JobFailed: no usable result (the reference frame did not register, non-finite values).
        SrtorchError / ValueError: bad settings, an unusable burst (``BurstError``), ``hdr`` or
            ``handheld`` with one frame.

    Example:
        >>> g = torch.Generator().manual_seed(0)
        >>> frames = torch.rand(3, 1, 16, 16, generator=g)
        >>> job = run_burst_job(frames, {"max_iter": 2}, homographies=torch.eye(3).repeat(3, 1, 1))
        >>> job.image.shape, job.result.method, job.kind
        (torch.Size([1, 32, 32]), 'cg', 'enhance')
        >>> run_burst_job(frames[:1], {"max_iter": 1}).warnings[0].startswith("one frame")
        True
    """
    from srtorch.io import Burst

    st = settings if isinstance(settings, JobSettings) else JobSettings.from_dict(settings or {})
    t0 = time.perf_counter()
    burst = frames if isinstance(frames, Burst) else load_job_burst(frames, st)
    t_load = time.perf_counter() - t0
    if st.device is not None:  # the job runs where the settings say; outputs are written from there
        burst = _with(burst, frames=burst.frames.to(torch.device(st.device)))
    paths = [str(p) for p in burst.paths] or [""] * burst.n_frames
    n = burst.n_frames
    if st.reference is not None and not 0 <= st.reference < n:
        raise BurstError(f"reference {st.reference} is not a frame index (0..{n - 1})")
    if burst.cfa is None and burst.frames.shape[1] not in (1, 3):
        raise BurstError(f"frames must be grey or RGB (1 or 3 channels), got {burst.frames.shape[1]}")
    if n == 1 and (st.hdr or st.method == HANDHELD) and burst.cfa is None:
        what = "hdr" if st.hdr else "method handheld"
        raise BurstError(f"{what} needs a burst of at least 2 frames, got 1")
    generator = torch.Generator().manual_seed(st.seed)  # RANSAC samples on the CPU (seeded runs repeat)
    from srtorch.pipelines.burst_sr import ReferenceUnusable

    t1 = time.perf_counter()
    try:
        if burst.cfa is not None:
            kind, res = "raw", _raw(burst, st, homographies, generator)
        else:
            kind, res = "enhance", _enhance(burst, st, homographies, callback, tile_callback, generator)
    except ReferenceUnusable as e:
        raise JobFailed(str(e)) from None
    t_run = time.perf_counter() - t1
    job = JobResult(settings=st, result=res, kind=kind, paths=paths, size_lr_hw=list(burst.frames.shape[-2:]))
    job.warnings = list(getattr(res, "warnings", []) or [])
    if kind == "raw" and len(res.frames_used) == 1 and n > 1 and res.mode != "single":
        job.warnings.append("only one usable frame: the result is that frame demosaicked, not multi-frame")
    if not bool(torch.isfinite(res.image).all()):
        raise JobFailed(f"method {getattr(res, 'method', None) or kind} produced non-finite values")
    t2 = time.perf_counter()
    if outputs is not None:
        job.outputs = write_job_outputs(job, outputs)
    t_reg = float(res.timings.get("registration", 0.0))
    job.timings = {"load": t_load, "register": t_reg, "solve": max(t_run - t_reg, 0.0),
                   "write": time.perf_counter() - t2}  # fmt: skip
    if outputs is not None and outputs.json is not None:
        from srtorch.io.atomic import write_json_atomic

        write_json_atomic(outputs.json, job.report())
    return job
