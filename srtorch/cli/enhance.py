"""``srtorch enhance FRAME... --scale F -o OUT``: multi-frame super-resolution of a burst.

The frames are read in the order given and handed, with the flags as one
:class:`~srtorch.pipelines.settings.JobSettings` (:func:`settings_from_args`), to the job runner
:func:`srtorch.pipelines.runner.run_burst_job`, the function ``srtorch batch``, ``srtorch demo`` and
Python callers run too: registration to the reference (or ``H_ref_src`` from
``--homographies H.json``: a list of 3x3 lists, in low-resolution pixels, one per frame in the
order given, mapping that frame's pixels to the reference's), then
:func:`srtorch.pipelines.burst_sr.enhance_burst`. Frames whose registration failed are left out and
reported. The result is written atomically (16-bit PNG/TIFF unless ``--bits 8``); an input file is
never overwritten. ``--reference`` defaults to the pipeline's choice (frame 0; with ``--hdr`` and
known exposure times the middle exposure).

Solver: without ``--method``, the pipeline's default for every burst, equal exposures or
not (:data:`~srtorch.pipelines.burst_sr.DEFAULT_SOLVER` ``cg`` with
:data:`~srtorch.pipelines.burst_sr.DEFAULT_SOLVER_OPTIONS`: a GMRF prior whose weight follows
the reference's estimated noise (``lam="auto"``; the JSON report gives ``lam`` and
``noise_sigma``), the Fourier preconditioner, 3 iterations; robust re-weighting with
:data:`~srtorch.pipelines.burst_sr.DEFAULT_ROBUST_OPTIONS`); with ``--hdr`` the
dissertation's ``sd``. ``--method NAME`` runs that solver with its own defaults inside
the same pipeline: the certainty weights (``--weights``, hat by default) and the robust
weights apply to it too; ``--no-robust`` turns the latter off, and
``--no-robust --weights uniform`` is one plain solve of the method (what ``enhance`` ran on
equal-exposure bursts before 2026-12-13, session 4, when its default was ``map_gmrf``).
A single frame (deblurring plus interpolation) is solved by the same solver and options,
without certainty (``--weights``) or robust weights, and the report carries a warning
(:func:`srtorch.pipelines.burst_sr.single_frame_sr`; the same in ``batch`` and Python).
``--interpolation`` picks the warp kernel of the observation model.

PSF: without ``--psf-sigma`` (``auto``) the Gaussian PSF width is chosen per burst by
leave-one-frame-out prediction (:func:`srtorch.pipelines.calibrate.calibrate_burst`: on a few
textured crops, every candidate σ reconstructs from the other frames and predicts a held-out one);
the JSON report gives the σ used (``psf_sigma_lr``) and the prediction-error curve
(``calibration``); raw bursts (DSR / OSR) are calibrated on their demosaicked frames. A single
frame uses :data:`FALLBACK_PSF_SIGMA`.

Photometry: without any flag (``--photometric auto``) the frames are checked for
exposure differences (EXIF exposure times, else intensity ratios on the registered
overlap); when they differ, every frame is mapped into the reference's tonal range by
its intensity mapping function. ``--hdr`` solves for high-resolution radiance
(joint SR + HDR) and writes it to ``--radiance OUT.exr`` (or to OUT when it is an
``.exr``), with the tone-mapped image in OUT otherwise.

Raw bursts (every input a raw file: DNG, NEF, CR2...; raw and non-raw inputs cannot be
mixed) go through :func:`srtorch.pipelines.raw_burst.process_raw_burst`: black/white
levels, registration on the green channel, multi-frame demosaicking at ``--scale 1`` or
DSR/OSR above (``--raw-mode``), the camera's white balance and colour matrix, then OUT is
display-encoded sRGB (16-bit for .tif/.png unless ``--bits 8``; an .exr gets linear sRGB
floats) and ``--linear OUT.tif|.exr`` also writes linear sRGB. ``--homographies`` are then
in full-resolution mosaic pixels; ``--roi X,Y,W,H`` (X, Y even) processes a crop. Their
SR solver without ``--method`` is the raw pipeline's (:data:`RAW_DEFAULT_METHOD`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from pathlib import Path

# the one definition of the defaults (the module imports no torch)
from srtorch.pipelines.settings import DEFAULT_BITS, FALLBACK_PSF_SIGMA
from srtorch.pipelines.settings import DEFAULT_SOLVER as DEFAULT_METHOD  # noqa: F401  (a test reads it)
from srtorch.pipelines.settings import RAW_SOLVER as RAW_DEFAULT_METHOD

HELP = "super-resolve a burst of frames (images or raw files) into one larger, sharper image"

#: the names of ``srtorch.solvers.SOLVERS`` and a summary of the pipeline's default options, spelled
#: out so that ``srtorch --help`` does not import torch (a test keeps them in sync); the default
#: solvers and the fallback PSF come from their one definition, :mod:`srtorch.pipelines.settings`
METHODS = (
    "btv",
    "cg",
    "ibp",
    "map_gmrf",
    "map_huber",
    "map_lctv",
    "map_nltgv",
    "map_tgv",
    "map_tikhonov",
    "map_tv",
    "pocs",
    "sd",
)
DEFAULT_SUMMARY = (
    "cg with a GMRF prior (lam auto) weighted by the estimated noise, the Fourier preconditioner and "
    "3 iterations, "
    "robust weights"
)  # DEFAULT_SOLVER_OPTIONS, DEFAULT_ROBUST_OPTIONS
DEMOSAIC_DEFAULT = "zhang2005"  # srtorch.demosaic.DEFAULT_METHOD, the raw path's single-frame start
INTERPOLATIONS = ("bilinear", "bicubic")


def _psf_sigma_arg(text: str) -> str | float:
    """``--psf-sigma``: ``auto`` or a number >= 0."""
    if text.strip().lower() == "auto":
        return "auto"
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected 'auto' or a number >= 0 (LR pixels), got {text!r}"
        ) from None
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected 'auto' or a number >= 0 (LR pixels), got {text!r}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Fill the ``enhance`` parser."""
    from srtorch.cli._common import CERTAINTY_ALIASES, CERTAINTY_NAMES, add_device, add_force, vocabulary

    parser.add_argument("frames", nargs="+", metavar="FRAME", help="input frames (order kept), or one folder")
    parser.add_argument("--scale", "-s", type=int, required=True, help="integer magnification F >= 1")
    parser.add_argument("-o", "--output", required=True, help="output image (.png, .tif, .exr ...)")
    parser.add_argument(
        "--method",
        default=None,
        help=f"solver, one of: {', '.join(METHODS)} (default: the pipeline's, {DEFAULT_SUMMARY}; "
        f"with --hdr sd; raw bursts {RAW_DEFAULT_METHOD}). A named method runs with its own "
        "defaults, with the certainty and robust weights (see --weights, --no-robust); "
        "handheld: kernel-regression merge (Wronski et al. 2019; raw bursts: straight from the "
        "Bayer samples), no solver, no PSF",
    )
    parser.add_argument(
        "--interpolation",
        choices=INTERPOLATIONS,
        default=None,
        help="warp kernel of the observation model (default bilinear; bicubic: a = -0.75, "
        "about 2x the CPU time)",
    )
    parser.add_argument(
        "--reference",
        type=int,
        default=None,
        help="index of the reference frame (default: the pipeline's, 0; with --hdr the middle exposure)",
    )
    parser.add_argument(
        "--homographies", metavar="H.json", help="per-frame 3x3 H_ref_src in LR pixels (JSON list)"
    )
    parser.add_argument(
        "--psf-sigma",
        type=_psf_sigma_arg,
        default="auto",
        metavar="SIGMA|auto",
        help="Gaussian PSF sigma in LR pixels, 0 = no optical blur (default auto: chosen per burst by "
        f"leave-one-frame-out prediction, raw bursts too; one frame: {FALLBACK_PSF_SIGMA:g})",
    )
    parser.add_argument("--iterations", type=int, default=None, help="iterations (default: the method's)")
    parser.add_argument(
        "--tile", type=int, default=None, help="LR tile size (default: auto above 4 MP; 0 = off)"
    )
    parser.add_argument(
        "--bits",
        type=int,
        choices=(8, 16),
        default=None,
        help=f"integer outputs' bits (default {DEFAULT_BITS})",
    )
    parser.add_argument(
        "--json",
        metavar="REPORT",
        help="write a JSON report (solver and options used, frames, iterations, costs, timing)",
    )
    add_force(parser, "OUT and the other outputs")
    add_device(parser)
    parser.add_argument(
        "--photometric",
        choices=("auto", "none", "affine", "imf"),
        default="auto",
        help="photometric model between frames (default auto: detect exposure differences)",
    )
    parser.add_argument("--hdr", action="store_true", help="joint SR + HDR: solve for radiance")
    parser.add_argument("--exposures", metavar="T1,T2,...", help="exposure times in seconds, in frame order")
    parser.add_argument(
        "--weights",
        type=vocabulary("--weights", CERTAINTY_NAMES, CERTAINTY_ALIASES),
        choices=CERTAINTY_NAMES,
        default="hat",
        help="certainty weights of the observed intensities (default hat; uniform: none)",
    )
    parser.add_argument(
        "--no-robust", action="store_true", help="no robust weights (down-weighting of moving regions)"
    )
    parser.add_argument("--radiance", metavar="OUT.exr", help="with --hdr: also write the HR radiance here")
    parser.add_argument(
        "--report", metavar="DIR", help="write an HTML report (inputs, registration, weights, costs, crops)"
    )
    raw = parser.add_argument_group("raw bursts (all inputs raw files)")
    raw.add_argument(
        "--raw-mode",
        choices=("auto", "single", "multiframe", "dsr", "osr", "handheld"),
        default="auto",
        help="auto (default): multi-frame demosaicking at scale 1, DSR (demosaic, then SR) above; "
        "osr: SR straight from the Bayer samples; single: the reference frame only",
    )
    raw.add_argument("--linear", metavar="OUT.tif|.exr", help="also write linear sRGB (16-bit TIFF or EXR)")
    raw.add_argument(
        "--white-balance",
        choices=("camera", "daylight", "none"),
        default="camera",
        help="white balance from the file (default camera: as shot)",
    )
    raw.add_argument(
        "--demosaic-method",
        default=None,
        help=f"single-frame demosaicking method (default {DEMOSAIC_DEFAULT})",
    )
    raw.add_argument("--roi", metavar="X,Y,W,H", help="process this crop of the mosaics (X, Y even)")


def _load_homographies(path: str, n: int):
    import torch

    from srtorch.core.checks import SrtorchError

    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise
    except (OSError, ValueError) as e:
        raise SrtorchError(f"--homographies {path}: not a readable JSON file ({e})") from None
    if isinstance(data, dict) and "H_ref_src" in data:
        data = data["H_ref_src"]
    try:
        H = torch.tensor(data, dtype=torch.float64)
    except (TypeError, ValueError):
        raise SrtorchError(f"--homographies {path}: expected a list of 3x3 lists of numbers") from None
    if H.dim() != 3 or tuple(H.shape[1:]) != (3, 3):
        raise SrtorchError(f"--homographies {path}: expected a list of 3x3 lists, got shape {tuple(H.shape)}")
    if H.shape[0] != n:
        raise SrtorchError(f"--homographies {path} has {H.shape[0]} homographies for {n} frames")
    if not bool(torch.isfinite(H).all()):
        raise SrtorchError(f"--homographies {path}: holds NaN or infinite values")
    return H


def settings_from_args(args: argparse.Namespace):
    """The :class:`~srtorch.pipelines.settings.JobSettings` of the ``enhance`` flags."""
    from srtorch.pipelines.settings import JobSettings

    from ._common import parse_exposure_times

    return JobSettings(
        scale=args.scale,
        method=args.method,
        reference=args.reference,
        hdr=bool(args.hdr),
        photometric=args.photometric,
        weights="unit" if args.weights == "uniform" else args.weights,  # the pipeline's spelling
        robust=not args.no_robust,
        psf_sigma=args.psf_sigma,
        max_iter=args.iterations,
        interpolation=args.interpolation,
        tile=args.tile,
        bits=args.bits if args.bits is not None else DEFAULT_BITS,
        exposures=tuple(parse_exposure_times(args.exposures)) if args.exposures else None,
        raw_mode=args.raw_mode,
        white_balance=args.white_balance,
        demosaic_method=args.demosaic_method,
        roi=_parse_roi(args.roi) if args.roi else None,
        device=getattr(args, "device", None),  # --device: the computation follows the frames
    )


def _check_args(args: argparse.Namespace) -> Path:
    """Flag checks before any reading; returns OUT (its folder made)."""
    from srtorch.core.checks import SrtorchError
    from srtorch.solvers import SOLVERS

    if args.method is not None and args.method != "handheld":
        SOLVERS[args.method]  # unknown method: error listing the choices, before any reading
    if args.method == "handheld":
        for flag, name in ((args.iterations, "--iterations"), (args.interpolation, "--interpolation"),
                           (args.tile, "--tile"), (args.hdr or None, "--hdr")):  # fmt: skip
            if flag is not None:
                raise SrtorchError(f"{name} does not apply to --method handheld (a merge, not a solver)")
    if args.scale < 1:
        raise SrtorchError(f"--scale must be an integer >= 1, got {args.scale}")
    out = Path(args.output)
    for p in map(Path, args.frames):
        if p.exists() and out.exists() and p.resolve() == out.resolve():
            raise SrtorchError(f"output {out} is one of the input frames; choose another name")
    if out.exists() and not args.force:
        raise SrtorchError(f"output {out} exists; pass --force to overwrite it")
    out.parent.mkdir(parents=True, exist_ok=True)  # before the work, not after it
    return out


def _check_raw_args(args: argparse.Namespace, out: Path) -> None:
    from srtorch.core.checks import SrtorchError

    for flag, name in ((args.hdr, "--hdr"), (args.report, "--report"), (args.radiance, "--radiance")):
        if flag:
            raise SrtorchError(f"{name} is not supported for raw bursts")
    if args.linear and Path(args.linear).resolve() == out.resolve():
        raise SrtorchError("--linear must differ from OUT")


def _homographies(args: argparse.Namespace, burst, reference: int):
    """``--homographies`` (checked; a warning when the reference's is not the identity), else ``None``."""
    import torch

    if not args.homographies:
        return None
    H = _load_homographies(args.homographies, burst.n_frames)
    eye = torch.eye(3, dtype=H.dtype)
    if burst.cfa is None and not args.quiet and not torch.allclose(H[reference] / H[reference, 2, 2], eye,
                                                                   atol=1e-6):  # fmt: skip
        print(
            f"warning: the homography of the reference frame {reference} is not the identity; "
            "H.json must map every frame to the reference (check --reference)",
            file=sys.stderr,
        )
    return H


def run(args: argparse.Namespace) -> int:
    """Run ``srtorch enhance``; returns the exit code.

    Steps: check the flags -> :func:`settings_from_args` -> load the burst
    (:func:`srtorch.pipelines.runner.load_job_burst`) -> :func:`srtorch.pipelines.runner.run_burst_job`
    (the pipeline and the images) -> the JSON and HTML reports and the messages.
    """
    from srtorch.cli import EXIT_FAILED, EXIT_OK
    from srtorch.pipelines.runner import JobFailed, JobOutputs, load_job_burst, run_burst_job

    from ._common import write_json_atomic

    out = _check_args(args)
    st = settings_from_args(args)
    t0 = time.perf_counter()
    burst = load_job_burst(args.frames, st.replace(exposures=None))
    t_load = time.perf_counter() - t0
    n = burst.n_frames
    if st.exposures is not None:
        if len(st.exposures) != n:
            from srtorch.core.checks import SrtorchError

            raise SrtorchError(f"--exposures needs {n} positive times (one per frame), got {args.exposures}")
        burst = dataclasses.replace(burst, exposure_s=list(st.exposures))
    if st.reference is not None and not 0 <= st.reference < n:
        from srtorch.core.checks import SrtorchError

        raise SrtorchError(f"--reference {st.reference} is not a frame index (0..{n - 1})")
    if burst.is_raw:
        _check_raw_args(args, out)
    H = _homographies(args, burst, st.reference or 0)
    protect = (*map(str, args.frames), *map(str, burst.paths))
    outputs = JobOutputs(image=out, radiance=args.radiance if args.hdr else None,
                         linear=args.linear if burst.is_raw else None, protect=protect)  # fmt: skip
    if not args.quiet:
        if burst.is_raw:
            print(f"raw burst: {n} frame(s), CFA {burst.cfa}, scale {args.scale} ...", file=sys.stderr)
        elif H is None and n > 1:
            print(f"registering {n} frames to frame {st.reference or 0} ...", file=sys.stderr)
    bar, on_iter, on_tile = _progress(args, f"enhance ({st.solver(raw=burst.is_raw)})")
    try:
        job = run_burst_job(
            burst, st, outputs=outputs, homographies=H, callback=on_iter, tile_callback=on_tile
        )
    except JobFailed as e:
        return _fail(args, str(e))
    finally:
        if bar is not None:
            bar.close()
    job.timings["load"] = t_load
    if args.json:
        write_json_atomic(args.json, job.report())
    if args.report and job.kind == "enhance" and _write_report(args, job.result, burst) != EXIT_OK:
        return EXIT_FAILED
    if not args.quiet:
        _summary(job, n)
    return EXIT_OK


def _summary(job, n: int) -> None:
    """The closing messages on stderr: frames left out, warnings, photometry, what was written."""
    res = job.result
    if res.frames_dropped:
        bad = "; ".join(f"{d['path']} ({d['reason']})" for d in res.frames_dropped)
        print(f"left out {len(res.frames_dropped)} frame(s): {bad}", file=sys.stderr)
    for w in job.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if job.kind == "enhance" and len(res.frames_used) == 1 and n > 1:
        print("only one usable frame: the result is deblurred interpolation, not SR", file=sys.stderr)
    if job.kind == "enhance" and res.detection.get("photometric"):
        print(f"exposure differences found ({res.detection['source']}): used intensity mapping",
              file=sys.stderr)  # fmt: skip
    h, w = res.image.shape[-2:]
    what = res.mode if job.kind == "raw" else f"{res.photometric}, {res.method}"
    print(f"wrote {', '.join(map(str, job.outputs))} ({w}x{h}, {len(res.frames_used)}/{n} frames, {what}, "
          f"{sum(job.timings.values()):.1f} s)", file=sys.stderr)  # fmt: skip


def _progress(args: argparse.Namespace, desc: str):
    """``(bar, callback, tile_callback)``: a tqdm bar over solver iterations (``None`` with -q)."""
    bar = None
    if not args.quiet:
        from tqdm.auto import tqdm

        bar = tqdm(desc=desc, leave=False, dynamic_ncols=True, file=sys.stderr)

    def on_iter(k, x, info):
        if bar is not None and bar.total is None:  # untiled: one tick per iteration
            bar.update(1)
            cost = info.get("cost")
            if isinstance(cost, float) and math.isfinite(cost):  # cg(track=False) reports NaN
                bar.set_postfix(cost=f"{cost:.4g}")

    def on_tile(done, total):
        if bar is not None:
            bar.total = total
            bar.n = done
            bar.refresh()

    return bar, on_iter, on_tile


def _parse_roi(text: str) -> tuple[int, int, int, int]:
    from srtorch.core.checks import SrtorchError

    try:
        vals = tuple(int(v) for v in text.replace(" ", "").split(","))
    except ValueError:
        vals = ()
    if len(vals) != 4:
        raise SrtorchError(f"--roi expects X,Y,W,H (4 integers), got {text!r}")
    return vals  # type: ignore[return-value]


def _write_report(args, result, burst) -> int:
    """Write the HTML report; a failure keeps the image and exits 1 with the reason."""
    from srtorch.cli import EXIT_FAILED, EXIT_OK
    from srtorch.report import write_report

    try:
        page = write_report(result, args.report, inputs=burst, title=f"srtorch enhance {args.output}")
    except Exception as e:  # the image is already written; say why the report is not
        print(f"srtorch enhance: report not written: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT_FAILED
    if not args.quiet:
        print(f"report: {page}", file=sys.stderr)
    return EXIT_OK


def _fail(args: argparse.Namespace, msg: str) -> int:
    from srtorch.cli import EXIT_FAILED

    print(f"srtorch enhance: {msg}", file=sys.stderr)
    return EXIT_FAILED
