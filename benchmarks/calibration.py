"""PSF self-calibration (issue 14, item 2): does ``psf="auto"`` find the PSF, and does it pay?

Synthetic bursts from the **independent generator** (``../shared/tools/independent_bursts.py``: OpenCV
warp, Gaussian optics, area sensor on the standard grid, noise, 8 bits; no srtorch operator), one burst per
photo with its PSF σ drawn in ``[0.3, 0.8]`` LR px and its noise in ``[0.005, 0.02]`` (seeded), ×2, 8 frames.
Per burst, in one process:

* the σ the default pipeline chose (``enhance_burst`` defaults, estimated registration) and its error;
* PSNR of the default pipeline, of the same pipeline with the true σ (oracle), with the old default
  σ = 1, and of ``cv2.resize(frame_00, INTER_CUBIC)`` (bicubic), on the interior (8 HR px border);
* ``--lam-loo``: the default pipeline with the prior weight chosen by the same criterion
  (``calibration_options={"lam_factors": LAM_FACTORS}``) instead of the noise law;
* ``--lam-scales``: the calibration alone (:func:`srtorch.pipelines.burst_sr.calibrate_psf`, true
  registration) at each calibration prior scale, for choosing ``lam_scale`` (on cbsd68 only; confirm on
  kodak24 with the chosen default).

``--real``: the σ chosen on the real bursts (MDSP, first 9 frames; the HDR+ burst), no ground truth.

``--ablate NAME,...`` (:data:`ABLATIONS`): where the dB are. Per burst the default pipeline, then one change
at a time on the homographies and σ it found (true σ / H, λ factors, robust off, unit weights, CG
iterations, ``map_tgv``, calibration variants ``cal_*`` of :data:`CAL_VARIANTS`; with ``--photometric``
the irradiance path with estimated or true exposure gains, σ, H and response). ``--start``/``--n`` pick
the photos (dev / confirmation splits). Results: ``benchmarks/results/independent.md``.

Usage::

    python -m benchmarks.calibration --set cbsd68 --n 12 [--lam-scales 0.25,0.5,1] [--name calibration_cbsd68]
    python -m benchmarks.calibration --set kodak24 --n 12 --name calibration_kodak24
    python -m benchmarks.calibration --real --name calibration_real
    python -m benchmarks.calibration --budget
    python -m benchmarks.calibration --set cbsd68 --n 8 --ablate true_sigma,lam_x0.5,map_tgv --name NAME
    python -m benchmarks.calibration --set cbsd68 --n 6 --photometric --ablate irr,irr_true_t --name NAME
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import math
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from benchmarks.common import ROOT, data_root, save_json

BORDER = 8  # HR pixels left out of every PSNR
LAM_FACTORS = (0.25, 0.5, 1.0, 2.0, 4.0)  # --lam-loo: the prior weight chosen by the same criterion


def _generator():
    """The shared independent generator (OpenCV/numpy only), imported as a module."""
    path = ROOT.parent / "shared" / "tools" / "independent_bursts.py"
    spec = importlib.util.spec_from_file_location("independent_bursts", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    d = (a.astype(np.float64) - b.astype(np.float64))[BORDER:-BORDER, BORDER:-BORDER]
    return float(10 * math.log10(1.0 / max(np.mean(d * d), 1e-12)))


def _to_np(t: torch.Tensor) -> np.ndarray:
    return t.detach().clamp(0, 1).permute(1, 2, 0).double().cpu().numpy()


def make_burst(
    gen, path: Path, F: int, N: int, sigma: float, noise: float, seed: int, photometric: bool = False
):
    """``(gt (H, W, 3) RGB on [0, 1], frames (N, 3, h, w) tensor, H_ref_src (N, 3, 3), gains)`` as the tool
    writes them (8-bit frames; BGR -> RGB). ``photometric``: exposure gains ×1/4…×4 in linear light, then
    the tool's response (gamma 1/2.2) and clipping; the ground truth stays the photo (the reference's
    tonal range, gain 1)."""
    rng = np.random.default_rng(seed)
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    x, frames, Hs, gains = gen.make(img, F, N, rng, photometric, sigma, noise)
    gt = x[..., ::-1].copy()
    fr = np.stack([f[..., ::-1] for f in frames]).astype(np.float32) / 255.0
    H = torch.tensor(Hs, dtype=torch.float64)
    return gt, torch.from_numpy(fr).permute(0, 3, 1, 2).contiguous(), H, [float(g) for g in gains]


def synthetic(args) -> dict:
    from srtorch.pipelines.burst_sr import DEFAULT_CALIBRATION_OPTIONS, calibrate_psf, enhance_burst

    gen = _generator()
    photos = sorted((data_root() / args.set).glob("*.png"))[: args.n]
    rs = np.random.default_rng(args.seed)
    rows = []
    for k, p in enumerate(photos):
        sigma = float(np.round(rs.uniform(0.3, 0.8), 3))
        noise = float(np.round(rs.uniform(0.005, 0.02), 4))
        gt, frames, H, _ = make_burst(gen, p, args.scale, args.frames, sigma, noise, args.seed + k)
        row: dict = {
            "photo": p.name,
            "sigma_true": sigma,
            "noise": noise,
            "lr_size_hw": list(frames.shape[-2:]),
        }
        up = cv2.resize(frames[0].permute(1, 2, 0).numpy(), None, fx=args.scale, fy=args.scale,
                        interpolation=cv2.INTER_CUBIC)  # fmt: skip
        row["bicubic_psnr"] = psnr(np.clip(up, 0, 1), gt)
        c0 = time.process_time()
        res = enhance_burst(frames, args.scale, generator=torch.Generator().manual_seed(0))
        row["default_cpu_s"] = time.process_time() - c0
        row["sigma_auto"] = res.psf_sigma
        row["sigma_error"] = None if res.psf_sigma is None else res.psf_sigma - sigma
        row["lam_auto"] = res.lam
        row["calibration_s"] = res.timings.get("calibration")
        row["calibration"] = res.calibration
        row["default_psnr"] = psnr(_to_np(res.image), gt)
        Hest = res.H_ref_src
        for name, s in (("true_sigma", sigma), ("sigma_1", 1.0)):
            r2 = enhance_burst(frames, args.scale, homographies=Hest, psf=s)
            row[f"{name}_psnr"] = psnr(_to_np(r2.image), gt)
        if args.lam_loo:
            r3 = enhance_burst(
                frames, args.scale, homographies=Hest, calibration_options={"lam_factors": LAM_FACTORS}
            )
            row["lam_loo_psnr"] = psnr(_to_np(r3.image), gt)
            row["lam_loo"], row["sigma_lam_loo"] = r3.lam, r3.psf_sigma
        for ls in args.lam_scales:
            c1 = time.process_time()
            cal, _ = calibrate_psf(frames, H, args.scale, lam_scale=ls)
            row[f"sigma_lam_scale_{ls:g}"] = cal.psf_sigma
            row[f"calib_cpu_s_lam_scale_{ls:g}"] = time.process_time() - c1
        rows.append(row)
        print(
            f"{p.name}: sigma {sigma:.3f} -> {res.psf_sigma:.3f} (err {row['sigma_error']:+.3f}) "
            f"noise {noise:.4f}; PSNR default {row['default_psnr']:.2f} "
            f"true-sigma {row['true_sigma_psnr']:.2f} sigma1 {row['sigma_1_psnr']:.2f} "
            f"bicubic {row['bicubic_psnr']:.2f}; calib {row['calibration_s']:.2f} s"
            + "".join(f"; ls {ls:g}: {row[f'sigma_lam_scale_{ls:g}']:.3f}" for ls in args.lam_scales),
            flush=True,
        )
    err = np.array([r["sigma_error"] for r in rows])
    gain = np.array([r["default_psnr"] - r["bicubic_psnr"] for r in rows])
    summary = {
        "n": len(rows),
        "sigma_abs_error_mean": float(np.abs(err).mean()),
        "sigma_abs_error_max": float(np.abs(err).max()),
        "sigma_error_mean": float(err.mean()),
        "within_0.15": int((np.abs(err) <= 0.15).sum()),
        "gain_over_bicubic_mean_db": float(gain.mean()),
        "gain_over_bicubic_min_db": float(gain.min()),
        "true_sigma_gain_mean_db": float(np.mean([r["true_sigma_psnr"] - r["bicubic_psnr"] for r in rows])),
        "sigma_1_gain_mean_db": float(np.mean([r["sigma_1_psnr"] - r["bicubic_psnr"] for r in rows])),
        "calibration_s_mean": float(np.mean([r["calibration_s"] for r in rows])),
    }
    if args.lam_loo:
        summary["lam_loo_gain_mean_db"] = float(
            np.mean([r["lam_loo_psnr"] - r["bicubic_psnr"] for r in rows])
        )
    for ls in args.lam_scales:
        e = np.array([r[f"sigma_lam_scale_{ls:g}"] - r["sigma_true"] for r in rows])
        summary[f"lam_scale_{ls:g}"] = {
            "abs_error_mean": float(np.abs(e).mean()),
            "abs_error_max": float(np.abs(e).max()),
            "error_mean": float(e.mean()),
        }
    print(summary)
    opts = dict(DEFAULT_CALIBRATION_OPTIONS)
    return {"set": args.set, "scale": args.scale, "frames": args.frames, "seed": args.seed,
            "calibration_options": opts, "rows": rows, "summary": summary}  # fmt: skip


ABLATIONS = (
    "true_sigma",
    "true_H",
    "sigma_x0.85",
    "sigma_x0.9",
    "sigma_x0.95",
    "iter6",
    "iter10",
    "lam_x0.25",
    "lam_x0.5",
    "lam_x2",
    "lam_x0.125",
    "no_robust",
    "unit_weights",
    "map_tgv",
    "map_tgv_true_sigma",
    "map_tgv_lam_x3",
    "map_tgv_it5",
    "irr",
    "irr_true_t",
    "irr_true_sigma",
    "irr_true_all",
    "int_true_t",
    "irr_true_crf",
    "base",
    "quad",
    "edge2_rw1",
    *(
        f"cal_{k}"
        for k in ("joint3", "joint3_s5", "joint4", "descent", "joint4_ls05", "joint4_sigma", "joint3_sigma")
    ),
)
#: ablation name patterns beside :data:`ABLATIONS` (session 7): the edge-preserving prior at the default's σ
#: and H (``sr_cg`` ``edge``, ``reweight``; λ × f, λ floored at l, n iterations), and the whole default
#: pipeline with ``edge`` / ``reweight`` in ``DEFAULT_SOLVER_OPTIONS``
ABLATION_PATTERNS = (
    "edge<e>[_rw<k>][_lamx<f>][_lo<l>][_it<n>]",
    "full_edge<e>[_rw<k>]",
    "noisew_<off|cap<m>|floor<f>>[_atsigma]",
    "cal_<ls<f>|sf<f>|nocap|lsn<s>|nc<k>|nh<k>|crop<k>>[_...]",
    "<ablation>@<path>",
)
#: (session 8) ``noisew_off``: the whole default pipeline with ``MAPPED_NOISE_WEIGHTS = None`` (certainty
#: only: the default before session 8); ``noisew_cap<m>`` / ``noisew_floor<f>``: the IMF noise weights
#: capped at ``m`` / with the slope floored at ``f`` instead of the default's; ``..._atsigma``: the same at
#: the σ and homographies the default found (the final solve's weights alone). (session 9) ``NAME@PATH``:
#: ablation ``NAME`` of :func:`_ablation_kwargs` with the reconstruction path forced (``enhance_burst``
#: ``path=PATH``, e.g. ``base@map``, ``true_sigma@map_edge``, ``lam_x2@map_edge``)
#: ``cal_<name>`` ablations: the default pipeline (σ calibrated) with these calibration options
CAL_VARIANTS: dict[str, dict] = {
    "joint3": {"lam_grid": (1 / 3, 1.0, 3.0), "lam_scale": 1.0},
    "joint3_s5": {"lam_grid": (1 / 3, 1.0, 3.0), "lam_scale": 1.0, "sigmas": (0.0, 0.3, 0.6, 0.9, 1.2)},
    "joint4": {"lam_grid": (0.25, 0.5, 1.0, 2.0), "lam_scale": 1.0},
    "descent": {"lam_factors": LAM_FACTORS},
    "joint4_ls05": {"lam_grid": (0.25, 0.5, 1.0, 2.0), "lam_scale": 0.5},
    "joint4_sigma": {"lam_grid": (0.25, 0.5, 1.0, 2.0), "lam_scale": 1.0, "lam_keep": True},
    "joint3_sigma": {"lam_grid": (0.1, 0.3, 1.0), "lam_scale": 1.0, "lam_keep": True},
}


def _cal_options(spec: str) -> dict:
    """``cal_<spec>``: a :data:`CAL_VARIANTS` entry, or (session 9) ``_``-joined parts ``ls<f>``
    (``lam_scale``), ``sf<f>`` (``sigma_factor``), ``nocap`` (``lam_cap=False``: the calibration's weight
    follows the noise variance past the final law's cap), ``lsn<s>`` (``lam_noise_ref``), ``nc<k>`` /
    ``nh<k>`` / ``crop<k>`` (``n_crops``, ``n_heldout``, ``crop``)."""
    if spec in CAL_VARIANTS:
        return CAL_VARIANTS[spec]
    out: dict = {}
    for q in spec.split("_"):
        if q.startswith("lsn"):
            out["lam_noise_ref"] = float(q[3:])
        elif q.startswith("ls"):
            out["lam_scale"] = float(q[2:])
        elif q.startswith("sf"):
            out["sigma_factor"] = float(q[2:])
        elif q.startswith("nc"):
            out["n_crops"] = int(q[2:])
        elif q.startswith("nh"):
            out["n_heldout"] = int(q[2:])
        elif q.startswith("crop"):
            out["crop"] = int(q[4:])
        elif q == "nocap":
            out["lam_cap"] = False
        else:
            raise ValueError(f"unknown calibration ablation part {q!r} in cal_{spec}")
    return out


def _ablation_kwargs(name: str, sigma_hat, sigma_true: float, lam: float, H_true, H_est, gains=None) -> dict:
    """``enhance_burst`` keyword arguments of one ablation: one change from the default (at the σ the
    default chose and the homographies it estimated). ``irr*``: exposure-diverse bursts through the
    irradiance path (``exposure_path="auto"``, its own σ calibration), ``_true_t`` with the true
    exposure gains as exposure times, ``_true_sigma`` the true σ, ``_true_all`` true gains, σ and H."""
    kw: dict = {"homographies": H_est, "psf": sigma_hat}
    if name.startswith("irr"):
        kw = {"homographies": H_est, "exposure_path": "auto"}  # psf="auto": the irradiance model's σ
        if name in ("irr_true_t", "irr_true_all"):
            kw["exposure_s"] = gains
        if name in ("irr_true_sigma", "irr_true_all"):
            kw["psf"] = sigma_true
        if name == "irr_true_all":
            kw["homographies"] = H_true
        return kw
    if name.startswith("cal_"):
        return {"homographies": H_est, "calibration_options": _cal_options(name[4:])}
    if name == "base":  # the default SR stage alone, at the default's σ and H (CPU reference)
        return kw
    if name == "quad":  # the quadratic GMRF (the default before session 7), at the default's σ and H
        kw.update(edge=None, reweight=0)
        return kw
    if name.startswith("edge"):  # edge-preserving prior (sr_cg edge / reweight): edge<e>[_rw<k>]
        parts = name[4:].split("_")  # [_lamx<f>: λ × f][_lo<l>: λ floored at l][_it<n>: iterations]
        kw["edge"] = float(parts[0])
        kw["lam"] = lam
        for q in parts[1:]:
            if q.startswith("rw"):
                kw["reweight"] = int(q[2:])
            elif q.startswith("lamx"):
                kw["lam"] = kw["lam"] * float(q[4:])
            elif q.startswith("lo"):
                kw["lam"] = max(kw["lam"], float(q[2:]))
            elif q.startswith("it"):
                kw["max_iter"] = int(q[2:])
            else:
                raise ValueError(f"unknown edge ablation part {q!r} in {name!r}")
        return kw
    if name == "int_true_t":
        kw["exposure_s"] = gains
    elif name == "true_sigma":
        kw["psf"] = sigma_true
    elif name == "true_H":
        kw.update(homographies=H_true, psf=sigma_true)
    elif name.startswith("sigma_x"):  # the calibrated σ scaled
        kw["psf"] = float(sigma_hat) * float(name[7:])
    elif name.startswith("iter"):
        kw["max_iter"] = int(name[4:])
    elif name.startswith("lam_x"):
        kw["lam"] = lam * float(name[5:])
    elif name == "no_robust":
        kw["robust"] = False
    elif name == "unit_weights":
        kw["weights"] = "unit"
    elif name.startswith("map_tgv"):  # the solver's own defaults (lam 3e-4, 15 outer iterations)
        kw["method"] = "map_tgv"
        if name.endswith("true_sigma"):
            kw["psf"] = sigma_true
        elif name.endswith("lam_x3"):
            kw["lam"] = 9e-4
        elif name.endswith("it5"):
            kw["max_iter"] = 5
    else:
        raise ValueError(f"unknown ablation {name!r}; valid: {', '.join(ABLATIONS)}")
    return kw


def _edge_options(spec: str) -> dict:
    """``edge<e>[_rw<k>]`` -> the solver options ``{"edge": e, "reweight": k}``."""
    parts = spec[4:].split("_")
    if not spec.startswith("edge"):
        raise ValueError(f"full_ ablations take edge<e>[_rw<k>], got {spec!r}")
    opts: dict = {"edge": float(parts[0])}
    for q in parts[1:]:
        if not q.startswith("rw"):
            raise ValueError(f"full_ ablations take edge<e>[_rw<k>], got {spec!r}")
        opts["reweight"] = int(q[2:])
    return opts


@contextlib.contextmanager
def _default_options(opts: dict):
    """``burst_sr.DEFAULT_SOLVER_OPTIONS`` updated by ``opts`` for the duration (the calibration, the
    path choice and the final solve all read it), restored afterwards."""
    from srtorch.pipelines import burst_sr

    saved = dict(burst_sr.DEFAULT_SOLVER_OPTIONS)
    burst_sr.DEFAULT_SOLVER_OPTIONS.update(opts)
    try:
        yield
    finally:
        burst_sr.DEFAULT_SOLVER_OPTIONS.clear()
        burst_sr.DEFAULT_SOLVER_OPTIONS.update(saved)


@contextlib.contextmanager
def _noise_weights(spec: str):
    """``stages.MAPPED_NOISE_WEIGHTS`` set by ``noisew_off`` / ``noisew_cap<m>`` / ``noisew_floor<f>`` for the
    duration, restored afterwards (the calibration, the path choice and the final solve all read it)."""
    from srtorch.pipelines import stages

    saved = stages.MAPPED_NOISE_WEIGHTS
    v = spec[len("noisew_") :]
    if v == "off":
        stages.MAPPED_NOISE_WEIGHTS = None
    elif v.startswith("cap"):
        stages.MAPPED_NOISE_WEIGHTS = {**(saved or {}), "max_weight": float(v[3:])}
    elif v.startswith("floor"):
        stages.MAPPED_NOISE_WEIGHTS = {**(saved or {}), "floor": float(v[5:])}
    else:
        raise ValueError(f"unknown ablation {spec!r}: noisew_off, noisew_cap<m>, noisew_floor<f>")
    try:
        yield
    finally:
        stages.MAPPED_NOISE_WEIGHTS = saved


def _irradiance_oracle(frames, H, F: int, gains, sigma: float, lam_intensity: float) -> torch.Tensor:
    """The pipeline's irradiance path (:func:`srtorch.pipelines.burst_hdr.reference_range_sr`, default
    solver, robust stage, ``lam`` = max(the intensity noise law, ``IRRADIANCE_LAM``)) with the true
    response (the tool's gamma 1/2.2), exposure gains, σ and homographies."""
    from srtorch.photometric.response import CameraResponse
    from srtorch.pipelines.burst_hdr import IRRADIANCE_LAM, reference_range_sr
    from srtorch.pipelines.burst_sr import DEFAULT_ROBUST_OPTIONS, DEFAULT_SOLVER, DEFAULT_SOLVER_OPTIONS

    opts = {**DEFAULT_SOLVER_OPTIONS, "lam": max(float(lam_intensity), IRRADIANCE_LAM)}
    crf = CameraResponse.gamma(2.2, channels=frames.shape[1])
    out = reference_range_sr(
        frames, H.to(frames.dtype), F, gains, crf, method=DEFAULT_SOLVER, psf=sigma, robust=True,
        robust_options=DEFAULT_ROBUST_OPTIONS, **opts,
    )  # fmt: skip
    img = out["image"]
    return img[0] if img.dim() == 4 else img


def _path_of(res) -> str | None:
    """The reconstruction path an ``enhance_burst`` result took (``None``: no path stage)."""
    pc = getattr(res, "path_choice", None)
    return None if not pc else pc.get("path")


def ablate(args) -> dict:
    """Where the dB are: the default pipeline, then one change at a time (``--ablate NAME,...``), on the
    same bursts as :func:`synthetic`; PSNR gains over bicubic, process CPU seconds of each run."""
    from srtorch.pipelines.burst_sr import enhance_burst

    gen = _generator()
    photos = sorted((data_root() / args.set).glob("*.png"))
    rs = np.random.default_rng(args.seed)
    draws = [(float(np.round(rs.uniform(0.3, 0.8), 3)), float(np.round(rs.uniform(0.005, 0.02), 4)))
             for _ in photos]  # fmt: skip
    pick = range(len(photos))[args.start : args.start + args.n]
    rows = []
    for k in pick:
        p, (sigma, noise) = photos[k], draws[k]
        gt, frames, H, gains = make_burst(
            gen, p, args.scale, args.frames, sigma, noise, args.seed + k, args.photometric
        )
        up = cv2.resize(frames[0].permute(1, 2, 0).numpy(), None, fx=args.scale, fy=args.scale,
                        interpolation=cv2.INTER_CUBIC)  # fmt: skip
        bic = psnr(np.clip(up, 0, 1), gt)
        c0 = time.process_time()
        res = enhance_burst(frames, args.scale, generator=torch.Generator().manual_seed(0))
        row: dict = {"photo": p.name, "index": k, "sigma_true": sigma, "noise": noise, "bicubic_psnr": bic,
                     "gains": gains,
                     "sigma_auto": res.psf_sigma, "lam_auto": res.lam, "noise_sigma_est": res.noise_sigma,
                     "default": {"gain_db": psnr(_to_np(res.image), gt) - bic,
                                 "cpu_s": time.process_time() - c0, "path": _path_of(res)}}  # fmt: skip
        for name in args.ablate:
            if name == "irr_true_crf":  # the irradiance path told everything: response, gains, σ, H
                c1 = time.process_time()
                img = _irradiance_oracle(frames, H, args.scale, gains, sigma, res.lam)
                row[name] = {"gain_db": psnr(_to_np(img), gt) - bic, "cpu_s": time.process_time() - c1}
                continue
            if name.startswith("noisew_"):  # the whole default pipeline with other IMF noise weights
                c1 = time.process_time()  # (..._atsigma: at the default's σ and H, the final solve alone)
                at = name.endswith("_atsigma")
                kw = {"homographies": res.H_ref_src, "psf": res.psf_sigma} if at else {}
                with _noise_weights(name.removesuffix("_atsigma")):
                    r2 = enhance_burst(frames, args.scale, generator=torch.Generator().manual_seed(0), **kw)
                row[name] = {"gain_db": psnr(_to_np(r2.image), gt) - bic, "cpu_s": time.process_time() - c1,
                             "psf_sigma": r2.psf_sigma, "lam": r2.lam}  # fmt: skip
                continue
            if name.startswith("full_"):  # the whole default pipeline with these default solver options
                c1 = time.process_time()
                with _default_options(_edge_options(name[5:])):
                    r2 = enhance_burst(frames, args.scale, generator=torch.Generator().manual_seed(0))
                row[name] = {"gain_db": psnr(_to_np(r2.image), gt) - bic, "cpu_s": time.process_time() - c1,
                             "psf_sigma": r2.psf_sigma, "lam": r2.lam}  # fmt: skip
                continue
            base, _, forced = name.partition("@")  # NAME@PATH: the same ablation on a forced path
            kw = _ablation_kwargs(base, res.psf_sigma, sigma, res.lam, H, res.H_ref_src, gains)
            if forced:
                kw["path"] = forced
            c1 = time.process_time()
            r2 = enhance_burst(frames, args.scale, **kw)
            row[name] = {"gain_db": psnr(_to_np(r2.image), gt) - bic, "cpu_s": time.process_time() - c1,
                         "psf_sigma": r2.psf_sigma, "lam": r2.lam, "path": _path_of(r2)}  # fmt: skip
        rows.append(row)
        print(
            f"{p.name} s{sigma:.3f}->{res.psf_sigma:.3f} n{noise:.4f} lam {res.lam:.2e} "
            + " ".join(
                f"{n} {row[n]['gain_db']:+.2f}"
                + (f" (s {row[n]['psf_sigma']:.3f})" if n.startswith(("noisew_", "full_", "cal_")) else "")
                for n in ("default", *args.ablate)
            ),
            flush=True,
        )
    summary = {n: {"gain_db_mean": float(np.mean([r[n]["gain_db"] for r in rows])),
                   "delta_db_mean": float(np.mean([r[n]["gain_db"] - r["default"]["gain_db"] for r in rows])),
                   "cpu_s_mean": float(np.mean([r[n]["cpu_s"] for r in rows]))}
               for n in ("default", *args.ablate)}  # fmt: skip
    for n in ("default", *args.ablate):  # σ errors where the run calibrated its own σ
        sig = [r["sigma_auto"] if n == "default" else r[n].get("psf_sigma") for r in rows]
        if n == "default" or n.startswith(("noisew_", "full_", "cal_")):
            e = np.array([s - r["sigma_true"] for s, r in zip(sig, rows)], dtype=float)
            summary[n].update(sigma_error_mean=float(e.mean()), sigma_abs_error_mean=float(np.abs(e).mean()),
                              sigma_abs_error_max=float(np.abs(e).max()),
                              within_0_15=int((np.abs(e) <= 0.15).sum()))  # fmt: skip
    print(summary)
    return {"set": args.set, "scale": args.scale, "frames": args.frames, "seed": args.seed,
            "photometric": args.photometric, "indices": list(pick), "rows": rows,
            "summary": summary}  # fmt: skip


def real(args) -> dict:
    """The σ ``psf="auto"`` picks on the real bursts: registration (the pipeline's), then
    :func:`calibrate_psf` on the usable frames (equal exposures: no photometric mapping)."""
    from srtorch.io import load_burst
    from srtorch.pipelines.burst_sr import calibrate_psf, register_frames

    root = data_root()
    dirs = [d for d in sorted((root / "mdsp").iterdir()) if d.is_dir()] + [root / "burst_hdrplus_static"]
    rows = []
    for d in dirs:
        files = sorted(p for p in d.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))[
            : args.max_frames
        ]
        frames = load_burst([str(f) for f in files], sort=False).frames
        H, valid, _ = register_frames(frames, 0, generator=torch.Generator().manual_seed(0))
        used = [i for i in range(len(files)) if bool(valid[i])]
        c0 = time.process_time()
        cal, lam = calibrate_psf(frames[used], H[used], args.scale)
        row = {"burst": d.name, "frames": len(files), "frames_used": len(used),
               "lr_size_hw": list(frames.shape[-2:]), "sigma_auto": cal.psf_sigma, "lam_final": lam,
               "calibration": cal.to_dict(), "calibration_cpu_s": time.process_time() - c0}  # fmt: skip
        rows.append(row)
        curve = " ".join(f"{e * 1e4:.3f}" for e in cal.sigma_errors)
        print(f"{d.name}: sigma {cal.psf_sigma} (MSE x1e4 over 0..1.2: {curve})", flush=True)
    return {"scale": args.scale, "rows": rows}


def budget(args) -> dict:
    """The pipeline-time row with calibration: the ``srtorch bench`` burst (8 x 1000 x 1000, x2, synthetic
    PSF 1 LR px, noise 0.005, 8 bits), estimated registration; process CPU seconds of the whole default
    pipeline and of its calibration step (:func:`calibrate_psf` timed alone on the same frames)."""
    from srtorch.cli.bench import synthetic_scene
    from srtorch.pipelines.burst_sr import calibrate_psf, enhance_burst
    from srtorch.synth import synthesize_burst

    g = torch.Generator().manual_seed(0)
    h, w = 1000, 1000
    scene = synthetic_scene((2 * h, 2 * w), generator=g)
    sb = synthesize_burst(scene, 8, 2, psf=1.0, noise_sigma=0.005, bits=8, margin=0, generator=g)
    frames = sb.frames[0]
    c0, t0 = time.process_time(), time.perf_counter()
    res = enhance_burst(frames, 2, generator=torch.Generator().manual_seed(0))
    cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    c1, t1 = time.process_time(), time.perf_counter()
    calibrate_psf(frames, res.H_ref_src.to(frames.dtype), 2)
    ccpu, cwall = time.process_time() - c1, time.perf_counter() - t1
    out = {"lr_size_hw": [h, w], "frames": 8, "threads": torch.get_num_threads(), "pipeline_cpu_s": cpu,
           "pipeline_wall_s": wall, "stages_wall_s": res.timings, "calibration_cpu_s": ccpu,
           "calibration_wall_s": cwall, "calibration_cpu_share": ccpu / cpu, "sigma_auto": res.psf_sigma,
           "calibration": res.calibration}  # fmt: skip
    print({k: v for k, v in out.items() if k != "calibration"}, flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="cbsd68", help="photo folder under the shared data (cbsd68, kodak24)")
    ap.add_argument("--n", type=int, default=12, help="photos (first N, sorted)")
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--lam-scales", default="", help="comma list: calibration-only runs at these lam_scale")
    ap.add_argument("--lam-loo", action="store_true", help="also: lam chosen by leave-one-frame-out")
    ap.add_argument("--real", action="store_true", help="real bursts (MDSP first 9 frames, HDR+)")
    ap.add_argument(
        "--budget", action="store_true", help="CPU time of the calibration in the 8 x 1 MP pipeline"
    )
    ap.add_argument("--max-frames", type=int, default=9)
    ap.add_argument(
        "--ablate",
        default="",
        help=f"comma list of one-change ablations ({', '.join(ABLATIONS + ABLATION_PATTERNS)})",
    )
    ap.add_argument("--start", type=int, default=0, help="--ablate: first photo index (sorted)")
    ap.add_argument(
        "--photometric", action="store_true", help="--ablate: exposure-diverse bursts (gains x1/4..x4)"
    )
    ap.add_argument(
        "--name", default=None, help="JSON name under benchmarks/results (default calibration_<set>)"
    )
    args = ap.parse_args()
    args.lam_scales = [float(v) for v in args.lam_scales.split(",") if v.strip()]
    args.ablate = [v.strip() for v in args.ablate.split(",") if v.strip()]
    t0 = time.perf_counter()
    if args.budget:
        out = budget(args)
    elif args.real:
        out = real(args)
    else:
        out = ablate(args) if args.ablate else synthetic(args)
    out["wall_s"] = time.perf_counter() - t0
    out["load_average"] = os.getloadavg()
    out["command"] = "python -m benchmarks.calibration " + " ".join(sys.argv[1:])
    name = args.name or (
        "calibration_budget"
        if args.budget
        else ("calibration_real" if args.real else f"calibration_{args.set}")
    )
    print(save_json(name, out))


if __name__ == "__main__":
    main()
