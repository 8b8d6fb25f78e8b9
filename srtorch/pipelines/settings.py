"""One description of a burst job, and the one place its defaults are defined.

:class:`JobSettings` holds what a job needs besides its frames: the factor, the solver, the
reference, the photometric and HDR switches, the PSF, the raw-pipeline options, the output bit
depth and the load options (the keys a ``srtorch batch`` manifest's ``settings`` may hold). The
command line (``srtorch enhance``, ``srtorch batch``, ``srtorch demo``), the batch runner and the
Python runner :func:`srtorch.pipelines.runner.run_burst_job` all build one and hand it to the same
function, so that they share every default. The defaults below are the only definitions; the
pipelines (:mod:`.burst_sr`, :mod:`.raw_burst`) and the CLI's help texts read them from here.

This module imports no torch (``srtorch --help`` reads it).

Example:
    >>> s = JobSettings.from_dict({"scale": 3, "method": "sd"})
    >>> s.scale, s.solver(), JobSettings().solver(), JobSettings(hdr=True).solver()
    (3, 'sd', 'cg', 'sd')
    >>> JobSettings.from_dict({"scael": 2})
    Traceback (most recent call last):
    ...
    srtorch.pipelines.settings.SettingsError: unknown setting 'scael' (did you mean 'scale'?); valid: ...
"""

from __future__ import annotations

import difflib
import math
from dataclasses import asdict, dataclass, fields, replace
from typing import Any

__all__ = [
    "DEFAULT_BITS",
    "DEFAULT_SCALE",
    "DEFAULT_SEED",
    "DEFAULT_SOLVER",
    "DISSERTATION_SOLVER",
    "FALLBACK_PSF_SIGMA",
    "HANDHELD",
    "HDR_SOLVER",
    "RAW_SOLVER",
    "SINGLE_FRAME_WARNING",
    "JobSettings",
    "SettingsError",
]

#: the factor of a job that names none (``srtorch batch``, ``srtorch demo``, :class:`JobSettings`)
DEFAULT_SCALE = 2
#: the solver of the intensity-domain pipeline (:func:`srtorch.pipelines.burst_sr.enhance_burst`
#: without ``method``), with :data:`srtorch.pipelines.burst_sr.DEFAULT_SOLVER_OPTIONS`
DEFAULT_SOLVER = "cg"
#: the dissertation's solver (steepest descent with the exact line search, eqs. 3.9-3.11): the default of
#: the stage functions that reproduce its Table 3 (``intensity_domain_sr``, ``irradiance_domain_sr``,
#: ``robust_super_resolve``); the front doors use :data:`DEFAULT_SOLVER`
DISSERTATION_SOLVER = "sd"
#: the solver of joint SR + HDR (``hdr=True``) without ``method``: the dissertation's
HDR_SOLVER = DISSERTATION_SOLVER
#: the SR solver of raw bursts (DSR / OSR, :func:`srtorch.pipelines.raw_burst.process_raw_burst`)
RAW_SOLVER = "map_gmrf"
#: ``method`` that merges by kernel regression (Wronski et al. 2019) instead of solving
HANDHELD = "handheld"
#: the PSF σ (LR pixels) ``psf="auto"`` uses where nothing can be held out to calibrate it (fewer than
#: 3 usable frames, tiny frames) and on raw bursts
FALLBACK_PSF_SIGMA = 1.0
#: bits of integer outputs (PNG/TIFF; JPEG is always 8, EXR float) of every front door
DEFAULT_BITS = 16
#: the seed of the RANSAC sampling in registration (every front door; runs repeat exactly)
DEFAULT_SEED = 0
#: the warning a one-frame job carries in its result and report (the same everywhere)
SINGLE_FRAME_WARNING = (
    "one frame: the result is that frame deblurred and interpolated by the solver, not super-resolution"
)

_PHOTOMETRIC = ("auto", "none", "affine", "imf")
_WEIGHTS = ("hat", "unit", "debevec")
_INTERPOLATIONS = ("bilinear", "bicubic")
_RAW_MODES = ("auto", "single", "multiframe", "dsr", "osr", "handheld")
_WHITE_BALANCES = ("camera", "daylight", "none")


class SettingsError(ValueError):
    """A bad job setting: an unknown key or a bad value (a ``ValueError``, with the valid choices)."""


def _error(msg: str) -> Exception:
    return SettingsError(msg)


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        what = name.replace("_", " ")
        raise _error(f"unknown {what} {value!r} (setting {name}); choose one of: {', '.join(choices)}")


def _int(name: str, value: Any, low: int, *, none: bool = False) -> None:
    if value is None and none:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise _error(f"setting {name} must be an integer >= {low}, got {value!r}")


@dataclass(frozen=True)
class JobSettings:
    """What a burst job does to its frames; every field has the one default of all front doors.

    Attributes:
        scale: integer magnification ``F`` (:data:`DEFAULT_SCALE`).
        method: solver name (``srtorch.solvers.SOLVERS``) or ``"handheld"``; ``None``: the path's
            default (:meth:`solver`: :data:`DEFAULT_SOLVER`, :data:`HDR_SOLVER` with ``hdr``,
            :data:`RAW_SOLVER` for raw bursts), with the pipeline's default options.
        reference: reference frame index; ``None``: frame 0, the middle exposure with ``hdr`` and known
            exposure times (the pipeline's rule).
        hdr: joint SR + HDR (solve for radiance).
        photometric: ``auto`` (detect exposure differences), ``none``, ``affine``, ``imf``.
        weights: certainty weights ``hat``, ``unit``, ``debevec``.
        robust: down-weight regions that disagree with the model (moving objects).
        psf_sigma: Gaussian PSF σ in LR pixels (``0``: no optical blur) or ``"auto"`` (calibrated per
            burst, raw DSR / OSR too; :data:`FALLBACK_PSF_SIGMA` for one frame).
        max_iter, interpolation, tile: solver options (``None``: the method's defaults).
        bits: bits of integer outputs (:data:`DEFAULT_BITS`; JPEG is 8).
        seed: seed of the registration's RANSAC (:data:`DEFAULT_SEED`).
        device: torch device the job runs on (``"cuda"``, ``"cpu"``...); ``None``: where the frames are
            (files load on the CPU).
        exposures: exposure times in seconds, in frame order (``None``: EXIF).
        raw_mode, white_balance, demosaic_method: raw bursts only (see
            :func:`srtorch.pipelines.raw_burst.process_raw_burst`).
        roi: ``(x, y, w, h)`` crop of every frame (raw: ``x``, ``y`` even).
        max_frames: use the first ``max_frames`` frames only.
        exposure_table: a file of exposure times (like Memorial's ``image_list.txt``).
        extensions: file extensions a folder of frames is read with.
    """

    scale: int = DEFAULT_SCALE
    method: str | None = None
    reference: int | None = None
    hdr: bool = False
    photometric: str = "auto"
    weights: str = "hat"
    robust: bool = True
    psf_sigma: float | str = "auto"
    max_iter: int | None = None
    interpolation: str | None = None
    tile: int | None = None
    bits: int = DEFAULT_BITS
    seed: int = DEFAULT_SEED
    device: str | None = None
    exposures: tuple[float, ...] | None = None
    raw_mode: str = "auto"
    white_balance: str = "camera"
    demosaic_method: str | None = None
    roi: tuple[int, int, int, int] | None = None
    max_frames: int | None = None
    exposure_table: str | None = None
    extensions: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        """Check every value (one line, naming the setting and the valid choices)."""
        for name in ("exposures", "roi", "extensions"):  # lists from JSON / YAML manifests
            v = getattr(self, name)
            if v is not None and not isinstance(v, tuple):
                if isinstance(v, str) or not hasattr(v, "__iter__"):
                    raise _error(f"setting {name} must be a list, got {v!r}")
                object.__setattr__(self, name, tuple(v))
        _int("scale", self.scale, 1)
        _int("reference", self.reference, 0, none=True)
        _int("max_iter", self.max_iter, 1, none=True)
        _int("tile", self.tile, 0, none=True)
        _int("max_frames", self.max_frames, 1, none=True)
        _int("seed", self.seed, 0)
        if self.device is not None and not isinstance(self.device, str):
            raise _error(f"setting device must be a torch device name such as 'cuda', got {self.device!r}")
        if self.bits not in (8, 16):
            raise _error(f"setting bits must be 8 or 16, got {self.bits!r}")
        for name in ("hdr", "robust"):
            if not isinstance(getattr(self, name), bool):
                raise _error(f"setting {name} must be true or false, got {getattr(self, name)!r}")
        _choice("photometric", self.photometric, _PHOTOMETRIC)
        _choice("weights", self.weights, _WEIGHTS)
        _choice("raw_mode", self.raw_mode, _RAW_MODES)
        _choice("white_balance", self.white_balance, _WHITE_BALANCES)
        if self.interpolation is not None:
            _choice("interpolation", self.interpolation, _INTERPOLATIONS)
        p = self.psf_sigma
        if isinstance(p, str):
            if p.strip().lower() != "auto":
                raise _error(f"setting psf_sigma must be 'auto' or a number >= 0 (LR pixels), got {p!r}")
            object.__setattr__(self, "psf_sigma", "auto")
        elif isinstance(p, bool) or not isinstance(p, (int, float)) or not (math.isfinite(p) and p >= 0):
            raise _error(f"setting psf_sigma must be 'auto' or a number >= 0 (LR pixels), got {p!r}")
        if self.exposures is not None and not all(
            isinstance(t, (int, float)) and not isinstance(t, bool) and t > 0 for t in self.exposures
        ):
            raise _error(f"setting exposures must be positive seconds, got {list(self.exposures)!r}")
        if self.roi is not None and (
            len(self.roi) != 4 or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0
                                          for v in self.roi)
        ):  # fmt: skip
            raise _error(f"setting roi must be [x, y, w, h] of non-negative integers, got {list(self.roi)!r}")
        if self.method == HANDHELD:
            for name in ("max_iter", "interpolation", "tile"):
                if getattr(self, name) is not None:
                    raise _error(f"setting {name} does not apply to method handheld (a merge, not a solver)")
            if self.hdr:
                raise _error("setting hdr does not apply to method handheld (a merge, not a solver)")

    @classmethod
    def keys(cls) -> tuple[str, ...]:
        """The valid setting names."""
        return tuple(f.name for f in fields(cls))

    @classmethod
    def from_dict(cls, data: dict[str, Any], *, ignore: tuple[str, ...] = ()) -> JobSettings:
        """Settings from plain data (a manifest's ``settings``); unknown keys are an error.

        Args:
            data: setting name -> value; ``psf`` is read as ``psf_sigma``.
            ignore: keys that belong to the caller (e.g. ``"task"`` of a batch job), skipped.

        Raises:
            SettingsError: an unknown key (with the closest valid name) or a bad value.
        """
        valid = cls.keys()
        kw: dict[str, Any] = {}
        for k, v in data.items():
            if k in ignore:
                continue
            if k not in valid:
                close = difflib.get_close_matches(str(k), valid, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise _error(f"unknown setting {k!r}{hint}; valid: {', '.join(valid)}")
            kw[k] = v
        return cls(**kw)

    def to_dict(self) -> dict[str, Any]:
        """Plain data (lists for tuples), for reports and manifests."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def replace(self, **changes: Any) -> JobSettings:
        """A copy with ``changes`` applied (checked like the constructor)."""
        return replace(self, **changes)

    def solver(self, *, raw: bool = False) -> str:
        """The solver (or ``"handheld"``) the job runs: ``method``, else the path's default."""
        if self.method is not None:
            return self.method
        if raw:
            return RAW_SOLVER
        return HDR_SOLVER if self.hdr else DEFAULT_SOLVER

    def psf(self) -> float | str | None:
        """The pipelines' ``psf`` argument: ``"auto"``, ``None`` for 0, else σ."""
        if self.psf_sigma == "auto":
            return "auto"
        return float(self.psf_sigma) if self.psf_sigma > 0 else None

    def solver_options(self) -> dict[str, Any]:
        """The solver options these settings set (on top of the method's or the pipeline's defaults)."""
        opts: dict[str, Any] = {}
        if self.max_iter is not None:
            opts["max_iter"] = self.max_iter
        if self.interpolation is not None:
            opts["interpolation"] = self.interpolation
        if self.tile is not None:
            opts["tile"] = self.tile
        return opts
