"""Real bursts without ground truth (leave-one-frame-out) and an independent synthetic set (issue 14, item 5).

**Real bursts** (``python -m benchmarks.real_bursts``): for ``--heldout`` frames ``j`` per burst, spread
over it (``linspace(1, n-1)``), every method super-resolves the burst *without* frame ``j`` (reference:
frame 0); the HR estimate is pushed through an independent forward model written with OpenCV/numpy only
(:mod:`benchmarks.independent`: warp into frame ``j`` by its homography from registering the whole burst
with ``srtorch.registration.register_burst``, Gaussian blur sigma in {0, 0.25, 0.5, 0.75, 1} LR px, area
downsampling on the standard pixel grid), a residual global translation is absorbed by ECC for every
method alike, and the prediction is scored by PSNR against the real frame ``j`` on the pixels that see
the reference's interior (4 px border). Each method keeps the sigma that suits it best on that burst (one
sigma per method and burst; the per-frame best, as ``../shared/tools/real_burst_loo.py`` picks it, is in
the JSON too). A method that recovered real detail predicts frame ``j``'s other sub-pixel phase better
than any interpolation of one frame can.

Methods, side by side in one process: ``srtorch`` = the default product path, ``enhance_burst(frames, F)``
with its defaults (what ``srtorch enhance --scale F`` runs; ``--extra-options`` adds keyword options);
``--method NAME`` adds ``enhance_burst(..., method=NAME)``; peers: ``bicubic`` (``cv2.resize`` INTER_CUBIC
of the reference), ``shift_add`` (every other frame bicubic-upsampled, warped onto the reference's HR
grid, averaged) and ``median`` (the per-pixel median of the same stack).

**--validate**: the protocol on a synthetic burst with ground truth (OpenCV generator, PSF 0.5 LR px,
noise 0.01, 9 frames): it must rank the truth first, srtorch with the right PSF on the standard grid
second, shift-and-add third and bicubic last. Ground-truth PSNR of every candidate is reported beside.

**--synthetic**: the independent-generator set with ground truth (:func:`benchmarks.independent.make_burst`,
CBSD68 photos, PSF sigma drawn in [0.3, 0.8] LR px, noise in [0.005, 0.02], every second burst JPEG q90,
8 frames, random small homographies), with and without exposure diversity; PSNR against the truth of
the default ``enhance_burst`` (estimated registration, no sigma given), bicubic and shift-and-add (with the
pipeline's estimated homographies; exposure-diverse: each frame tone-matched to the reference first).

Run (``OMP_NUM_THREADS=1``):
    python -m benchmarks.real_bursts                      # real bursts x2 (all) and x3 (MDSP)
    python -m benchmarks.real_bursts --quick              # x2 only, HDR+ crop 400x300 (about a minute)
    python -m benchmarks.real_bursts --validate           # protocol check with ground truth
    python -m benchmarks.real_bursts --synthetic [--quick]
    python -m benchmarks.real_bursts --bursts mdsp/disk --scale 2 --method map_tgv \\
        --extra-options '{"psf": 0.5}' --out real_bursts_psf05
Writes ``benchmarks/results/<out>.json`` (default ``real_bursts`` / ``real_bursts_validate`` /
``real_bursts_synthetic``) and prints one line per case and a summary.
"""

from __future__ import annotations

import argparse
import contextlib
import glob
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from benchmarks import independent as ind
from benchmarks.common import data_root, map_local_options, save_json, split_path_variant

#: the shared real bursts: every MDSP sequence (first 9 frames) and the HDR+ phone burst (centre crop)
MDSP = ("mdsp/Book_case1_small", "mdsp/alpaca", "mdsp/disk", "mdsp/eia_lr", "mdsp/text")
HDRPLUS = "burst_hdrplus_static"
#: centre crop of the HDR+ burst (W x H, LR px; full run / --quick): the full 1600x1200 frames cost minutes
#: per solve on 2 cores
HDRPLUS_CROP = (800, 600)
HDRPLUS_CROP_QUICK = (400, 300)
#: photos of the synthetic set (CBSD68, every 6th file name in sorted order; none is a Kodak photo)
VALIDATE_PHOTO = "101085"
PEERS = ("bicubic", "shift_add", "median")
THREADS = int(os.environ.get("SRTORCH_BENCH_THREADS", "1"))


# ----------------------------------------------------------------------------------------- io


def load_frames(
    folder: Path, max_frames: int, crop: tuple[int, int] | None = None
) -> tuple[list[np.ndarray], list[str]]:
    """The first ``max_frames`` frames of a folder (sorted names): uint8 ``(h, w)`` grey or ``(h, w, 3)`` RGB.

    Grey files (or colour files whose channels are all equal) become 2-D. ``crop = (W, H)`` takes the
    same centre window of every frame when the frames are larger.
    """
    files = sorted(glob.glob(str(folder / "*.png")) + glob.glob(str(folder / "*.jpg")))[:max_frames]
    if len(files) < 3:
        sys.exit(f"{folder}: needs at least 3 frames, found {len(files)}")
    frames = []
    for f in files:
        im = cv2.imread(f, cv2.IMREAD_UNCHANGED)
        if im is None:
            sys.exit(f"{f}: not readable by OpenCV")
        if im.ndim == 3:
            im = im[..., :3]
            im = (
                im[..., 0]
                if (im[..., 0] == im[..., 1]).all() and (im[..., 1] == im[..., 2]).all()
                else im[..., ::-1]
            )
        frames.append(np.ascontiguousarray(im))
    if crop is not None:
        W, H = crop
        h, w = frames[0].shape[:2]
        if w > W or h > H:
            W, H = min(W, w), min(H, h)
            y0, x0 = (h - H) // 2, (w - W) // 2
            frames = [np.ascontiguousarray(f[y0 : y0 + H, x0 : x0 + W]) for f in frames]
    return frames, files


def to_tensor(frames: list[np.ndarray]):
    """uint8 frames -> ``(N, C, h, w)`` float32 tensor on [0, 1] (the product's input)."""
    import torch

    x = np.stack([f if f.ndim == 3 else f[..., None] for f in frames]).astype(np.float32) / 255.0
    return torch.from_numpy(x).permute(0, 3, 1, 2).contiguous()


def from_tensor(img) -> np.ndarray:
    """``(C, H, W)`` tensor on [0, 1] -> 0-255 float64 ``(H, W)`` or ``(H, W, C)``, clipped."""
    a = img.detach().double().clamp(0, 1).cpu().numpy() * 255.0
    return a[0] if a.shape[0] == 1 else np.ascontiguousarray(a.transpose(1, 2, 0))


def register_ecc(frames: list[np.ndarray]) -> list[np.ndarray | None]:
    """``H_ref_src`` by OpenCV ECC alone: translation first, then a homography from it, each frame
    against frame 0 (``None`` where ECC fails). Independent of srtorch; for bursts of equal exposure."""
    g = [ind._grey(f) for f in frames]
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 200, 1e-7)
    out: list[np.ndarray | None] = [np.eye(3)]
    for f in g[1:]:
        try:
            _, Wt = cv2.findTransformECC(
                g[0], f, np.eye(2, 3, dtype=np.float32), cv2.MOTION_TRANSLATION, crit, None, 5
            )
            W = np.eye(3, dtype=np.float32)
            W[:2] = Wt
            _, W = cv2.findTransformECC(g[0], f, W, cv2.MOTION_HOMOGRAPHY, crit, None, 5)
            out.append(np.linalg.inv(W.astype(np.float64)))  # W maps reference -> frame: H_ref_src = W^-1
        except cv2.error:
            out.append(None)
    return out


def register_all(frames: list[np.ndarray], how: str = "srtorch") -> list[np.ndarray | None]:
    """Homographies ``H_ref_src`` (LR px, reference frame 0) from registering the whole burst:
    ``srtorch.registration.register_burst`` (seed 0), or ``how="ecc"``: :func:`register_ecc`."""
    if how == "ecc":
        return register_ecc(frames)
    import torch

    from srtorch.registration import register_burst

    reg = register_burst(to_tensor(frames), reference=0, generator=torch.Generator().manual_seed(0))
    out = []
    for i, H in enumerate(reg.H_ref_src.double().numpy()):
        out.append(H if bool(reg.valid[i]) and np.isfinite(H).all() else None)
    return out


def bicubic(frame: np.ndarray, F: int) -> np.ndarray:
    """The standard upscale: ``cv2.resize(..., INTER_CUBIC)``."""
    x = frame.astype(np.float64)
    return cv2.resize(x, (x.shape[1] * F, x.shape[0] * F), interpolation=cv2.INTER_CUBIC)


# ------------------------------------------------------------------------------------- srtorch


def run_srtorch(
    frames: list[np.ndarray], F: int, method: str | None, options: dict
) -> tuple[np.ndarray, dict]:
    """``enhance_burst`` on the frames (reference 0): the HR image (0-255) and what it ran with."""
    import torch

    from srtorch.pipelines.burst_sr import enhance_burst

    overrides: dict = {}
    if method is not None and method.startswith("path:"):  # the default solver on a forced path
        path, overrides = split_path_variant(method[len("path:") :])  # path:map_local@fallback=0.3
        options = {**options, "path": path}
        method = None
    elif method is not None and method.startswith("candidates:"):  # the path choice among these
        cands, overrides = split_path_variant(method[len("candidates:") :])  # candidates:a,b@fallback=0.3
        options = {**options, "path_options": {"candidates": cands.split(",")}}
        method = None
    elif method is not None and method.startswith("opts:"):  # the default solver with these options
        options = {**options, **method_options(method)}
        method = None
    noisew = None
    if method is not None and method.startswith("noisew:"):  # the default with other IMF noise weights
        noisew, method = method[len("noisew:") :], None
    t0, c0 = time.perf_counter(), time.process_time()
    with map_local_options(overrides), noise_weights(noisew):
        res = enhance_burst(
            to_tensor(frames), F, method=method, generator=torch.Generator().manual_seed(0), **options
        )
    info = {
        "wall_s": round(time.perf_counter() - t0, 3),
        "cpu_s": round(time.process_time() - c0, 3),
        "method": res.method,
        "lam": res.lam,
        "photometric": res.photometric,
        "frames_used": len(res.frames_used),
    }
    # what a self-calibrating pipeline reports
    for k in ("psf_sigma", "psf_sigma_lr", "calibration", "path_choice"):
        v = getattr(res, k, None)
        if v is not None:
            info[k] = v if isinstance(v, (int, float, str, dict, list)) else str(v)
    return from_tensor(res.image), {**info, "_result": res}


@contextlib.contextmanager
def noise_weights(spec: str | None):
    """``srtorch.pipelines.stages.MAPPED_NOISE_WEIGHTS`` for the duration: ``None`` keeps the default,
    ``"off"`` sets ``None`` (certainty only, the default before session 8), ``"cap<m>"`` caps the weight
    at ``m``; restored afterwards."""
    from srtorch.pipelines import stages

    saved = stages.MAPPED_NOISE_WEIGHTS
    if spec == "off":
        stages.MAPPED_NOISE_WEIGHTS = None
    elif spec is not None and spec.startswith("cap"):
        stages.MAPPED_NOISE_WEIGHTS = {**(saved or {}), "max_weight": float(spec[3:])}
    elif spec is not None:
        raise ValueError(f"noisew:{spec}: use noisew:off or noisew:cap<m>")
    try:
        yield
    finally:
        stages.MAPPED_NOISE_WEIGHTS = saved


def method_options(method: str) -> dict:
    """``opts:key=value,...`` (values JSON: numbers, ``null``, objects) -> ``enhance_burst`` keyword options.

    The pairs are split at the commas outside JSON brackets and strings.

    Example:
        >>> method_options("opts:edge=2,reweight=1")
        {'edge': 2, 'reweight': 1}
        >>> method_options('opts:path_options={"candidates":["map","map_edge"]},lam=0.01')
        {'path_options': {'candidates': ['map', 'map_edge']}, 'lam': 0.01}
        >>> method_options('opts:calibration_options={"lam_cap":false,"lam_noise_ref":0.01},edge=2')
        {'calibration_options': {'lam_cap': False, 'lam_noise_ref': 0.01}, 'edge': 2}
    """
    out = {}
    text, parts, depth, quoted, start = method[len("opts:") :], [], 0, False, 0
    for i, ch in enumerate(text):
        if ch == '"' and (i == 0 or text[i - 1] != "\\"):
            quoted = not quoted
        elif not quoted and ch in "[{":
            depth += 1
        elif not quoted and ch in "]}":
            depth -= 1
        elif not quoted and depth == 0 and ch == ",":
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    for kv in parts:
        k, _, v = kv.partition("=")
        out[k.strip()] = json.loads(v)
    return out


#: ``--synthetic --method oracle:true_sigma``: the default pipeline told the burst's true PSF σ (on the
#: homographies the default estimated): how much of the gap to the ground truth is the σ calibration
ORACLE_TRUE_SIGMA = "oracle:true_sigma"


def method_label(method: str | None) -> str:
    if method == ORACLE_TRUE_SIGMA:
        return "srtorch_oracle_true_sigma"
    if method is not None and method.startswith("opts:"):
        return f"srtorch_{method[len('opts:'):]}"
    if method is not None and method.startswith("path:"):
        return f"srtorch_{method[len('path:'):]}"
    if method is not None and method.startswith("candidates:"):
        return "srtorch_candidates" + ("@" + method.partition("@")[2] if "@" in method else "")
    if method is not None and method.startswith("noisew:"):
        return f"srtorch_noisew_{method[len('noisew:'):]}"
    return "srtorch" if method is None else f"srtorch_{method}"


def srtorch_grid_shift(F: int) -> float:
    """HR px by which srtorch's output grid is offset from the standard grid (0, or ``(F-1)/2`` on the
    old offset-0 grid): measured by comparing ``srtorch.operators.upsample_to_hr`` with ``cv2.resize``."""
    import torch

    from srtorch.operators import upsample_to_hr

    g = np.random.default_rng(0)
    lr = cv2.GaussianBlur(g.random((32, 32)) * 255, (0, 0), 2.0)
    ours = upsample_to_hr(torch.from_numpy(lr)[None, None], F, "bicubic")[0, 0].numpy()
    ref = bicubic(lr, F)
    best = None
    for s in (0.0, (F - 1) / 2):
        shifted = shift_image(ours, s)
        e = float(np.mean((shifted[8:-8, 8:-8] - ref[8:-8, 8:-8]) ** 2))
        if best is None or e < best[0]:
            best = (e, s)
    return best[1]


def shift_image(img: np.ndarray, s: float) -> np.ndarray:
    """``out(x) = img(x - s)`` in both axes (bicubic, reflected borders)."""
    if s == 0:
        return img
    h, w = img.shape[:2]
    M = np.float64([[1, 0, s], [0, 1, s]])
    out = cv2.warpAffine(
        img.astype(np.float64), M, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT
    )
    return out[..., None] if img.ndim == 3 and out.ndim == 2 else out


# ------------------------------------------------------------------------------ leave-one-out


def _print(msg: str) -> None:
    print(msg, flush=True)


def heldout_indices(n: int, k: int) -> list[int]:
    """``k`` held-out frames spread over ``1..n-1`` (frame 0 is the reference).

    Example:
        >>> heldout_indices(9, 3)
        [1, 4, 8]
    """
    return sorted({int(round(x)) for x in np.linspace(1, n - 1, k)})


def summarise(scores: dict[str, list[list[float]]], sigmas, shifts: dict | None = None) -> dict[str, dict]:
    """Per method: the sigma that suits it best on this burst (mean over held-out frames), its PSNR and
    the mean translation the scorer absorbed at that sigma (LR px; a grid offset shows here)."""
    out = {}
    sig = [round(float(v), 6) for v in sigmas]
    # on a finer grid than the default one, the default grid's figure too (its sigmas a subset)
    finer = sig != list(ind.SIGMAS) and set(ind.SIGMAS) <= set(sig)
    sub = [sig.index(v) for v in ind.SIGMAS] if finer else None
    for name, per_frame in scores.items():
        a = np.asarray(per_frame)  # (heldout, sigma)
        if a.size == 0:
            continue
        m = a.mean(axis=0)
        k = int(np.argmax(m))
        out[name] = {
            "psnr_db": round(float(m[k]), 3),
            "sigma_lr": float(sigmas[k]),
            "psnr_db_sigma_per_frame": round(float(a.max(axis=1).mean()), 3),
            "psnr_db_per_heldout": [round(float(v), 3) for v in a[:, k]],
        }
        if sub is not None:
            kc = sub[int(np.argmax(m[sub]))]
            out[name]["psnr_db_default_grid"] = round(float(m[kc]), 3)
            out[name]["sigma_lr_default_grid"] = float(sigmas[kc])
        if shifts is not None and name in shifts:
            t = np.asarray(shifts[name])[:, k]  # (heldout, 2)
            out[name]["translation_lr_px"] = [round(float(v), 3) for v in t.mean(axis=0)]
    return out


def loo_burst(
    frames: list[np.ndarray],
    F: int,
    methods: list[str | None],
    options: dict,
    heldout: int,
    *,
    candidates_fn=None,
    sigmas=ind.SIGMAS,
    refold: bool = True,
    registration: str = "srtorch",
    log=None,
) -> dict:
    """Leave-one-frame-out scores of every method on one burst (see the module docstring).

    ``refold``: absorb the residual translation inside the forward model
    (:func:`benchmarks.independent.score_prediction`); ``False``: resample the LR prediction once, as
    ``real_burst_loo.py``.

    ``candidates_fn(keep, j)`` may add HR candidates (name -> 0-255 image), e.g. the ground truth.
    """
    log = log or _print
    n = len(frames)
    Hs = register_all(frames, registration)
    ok = [i for i in range(1, n) if Hs[i] is not None]
    if not ok:
        raise RuntimeError("no frame besides the reference registered: nothing to hold out")
    # held-out frames spread over the frames whose homography is known (the forward model needs it)
    # (with every frame registered: linspace(1, n-1), as real_burst_loo.py)
    held = sorted({ok[p - 1] for p in heldout_indices(len(ok) + 1, heldout)})
    shape = frames[0].shape[:2]
    scores: dict[str, list[list[float]]] = {}
    shifts: dict[str, list[list[list[float]]]] = {}
    runs: dict[str, list[dict]] = {}
    hr_out: dict[str, list[np.ndarray]] = {}
    for j in held:
        # srtorch gets every other frame, as a user would give them (it registers and drops frames itself);
        # the peers use the frames whose homography is known
        others = [frames[i] for i in range(n) if i != j]
        keep = [i for i in range(n) if i != j and Hs[i] is not None]
        kf, kH = [frames[i] for i in keep], [Hs[i] for i in keep]
        real = frames[j].astype(np.float64)
        mask = ind.valid_mask(Hs[j], real.shape[:2], shape)
        cands: dict[str, np.ndarray] = {}
        for m in methods:
            hr, info = run_srtorch(others, F, m, options)
            info.pop("_result")
            cands[method_label(m)] = hr
            runs.setdefault(method_label(m), []).append({"heldout": j, **info})
        cands["bicubic"] = bicubic(frames[0], F)
        stack = ind.warp_stack(kf, kH, F, shape)
        cands["shift_add"] = np.mean(stack, axis=0)
        cands["median"] = np.median(stack, axis=0)
        if candidates_fn is not None:
            cands.update(candidates_fn(others, j))
        for name, hr in cands.items():
            ps, ts = ind.score_prediction(hr, Hs[j], F, real, mask, sigmas, refold=refold)
            scores.setdefault(name, []).append(ps)
            shifts.setdefault(name, []).append(ts)
            hr_out.setdefault(name, []).append(hr)
        log(f"  held-out {j}: " + ", ".join(f"{k} {max(v[-1]):.2f}" for k, v in scores.items()))
    return {
        "frames": n,
        "heldout": held,
        "registration_failed": [i for i, H in enumerate(Hs) if H is None],
        "scores_by_sigma": {k: [[round(x, 3) for x in row] for row in v] for k, v in scores.items()},
        "sigmas_lr": list(sigmas),
        "methods": summarise(scores, sigmas, shifts),
        "forward_registration": registration,
        "translation_absorbed": "refolded into the forward model" if refold else "LR resampling (ECC, once)",
        "srtorch_runs": runs,
        "_hr": hr_out,
    }


def sigma_grid(step: float | None) -> tuple[float, ...]:
    """The blur widths the scorer tries (LR px): :data:`benchmarks.independent.SIGMAS` (0 … 1 by 0.25), or
    0 … 1 by ``step`` (``--sigma-step``).

    Example:
        >>> sigma_grid(None), len(sigma_grid(0.05)), sigma_grid(0.5)
        ((0.0, 0.25, 0.5, 0.75, 1.0), 21, (0.0, 0.5, 1.0))
    """
    if step is None:
        return tuple(ind.SIGMAS)
    if not 0 < step <= 1:
        sys.exit(f"--sigma-step must be in (0, 1], got {step}")
    return tuple(round(step * i, 6) for i in range(int(round(1 / step)) + 1) if step * i <= 1 + 1e-9)


def margins(summary: dict[str, dict], label: str) -> dict[str, float]:
    s = summary[label]["psnr_db"]
    return {f"vs_{p}_db": round(s - summary[p]["psnr_db"], 3) for p in PEERS if p in summary}


# --------------------------------------------------------------------------------------- modes


def parse_crop(text: str | None) -> tuple[int, int] | None:
    if not text:
        return None
    try:
        W, H = (int(v) for v in text.lower().split("x"))
    except ValueError:
        sys.exit(f"--crop expects WxH (e.g. 512x384), got {text!r}")
    return W, H


def real_mode(a: argparse.Namespace, methods, options) -> dict:
    root = data_root()
    bursts = a.bursts or [*MDSP, HDRPLUS]
    scales = a.scale or ([2] if a.quick else [2, 3])
    out: dict = {
        "mode": "real",
        "protocol": __doc__.split("\n\n")[1],
        "options": options,
        "methods": [method_label(m) for m in methods],
        "max_frames": a.max_frames,
        "heldout_per_burst": a.heldout,
        "cases": [],
    }
    labels = [method_label(m) for m in methods]
    for F in scales:
        for b in bursts:
            if F == 3 and b == HDRPLUS and not a.bursts:
                continue  # x3 is reported on MDSP (the HDR+ crop at x3 on request: --bursts ... --scale 3)
            crop = parse_crop(a.crop) if a.crop else None
            if crop is None and b == HDRPLUS:
                crop = HDRPLUS_CROP_QUICK if a.quick else HDRPLUS_CROP
            frames, files = load_frames(root / b, a.max_frames, crop)
            print(f"{b} x{F}: {len(frames)} frames {frames[0].shape}", flush=True)
            c0 = time.process_time()
            r = loo_burst(
                frames, F, methods, options, a.heldout, refold=not a.lr_align, registration=a.registration,
                sigmas=sigma_grid(a.sigma_step),
            )
            r.pop("_hr")
            case = {
                "burst": b,
                "scale": F,
                "size_lr_hw": list(frames[0].shape[:2]),
                "crop_wh": crop,
                **r,
                "cpu_s": round(time.process_time() - c0, 1),
            }
            for lab in labels:
                case[f"margins_{lab}"] = margins(r["methods"], lab)
            out["cases"].append(case)
            s = r["methods"]
            print(
                f"{b} x{F}: "
                + ", ".join(
                    f"{k} {v['psnr_db']:.2f} (s {v['sigma_lr']}"
                    + (f"; grid 0.25: {v['psnr_db_default_grid']:.2f})" if "psnr_db_default_grid" in v
                       else ")")
                    for k, v in s.items()
                )
                + (f" | srtorch - shift_add {case['margins_srtorch']['vs_shift_add_db']:+.2f} dB"
                   if "margins_srtorch" in case else ""),
                flush=True,
            )
    out["summary"] = real_summary(out["cases"], labels)
    return out


def real_summary(cases: list[dict], labels: list[str]) -> dict:
    summ: dict = {}
    for F in sorted({c["scale"] for c in cases}):
        cs = [c for c in cases if c["scale"] == F]
        row: dict = {"bursts": [c["burst"] for c in cs]}
        for lab in labels:
            ms = [c[f"margins_{lab}"] for c in cs]
            row[lab] = {
                "mean_vs_bicubic_db": round(float(np.mean([m["vs_bicubic_db"] for m in ms])), 3),
                "mean_vs_shift_add_db": round(float(np.mean([m["vs_shift_add_db"] for m in ms])), 3),
                "min_vs_shift_add_db": round(float(np.min([m["vs_shift_add_db"] for m in ms])), 3),
                "beats_both_on_every_burst": bool(
                    all(m["vs_bicubic_db"] > 0 and m["vs_shift_add_db"] > 0 for m in ms)
                ),
            }
        summ[f"x{F}"] = row
        for lab in labels:
            r = row[lab]
            print(
                f"x{F} {lab}: mean vs bicubic {r['mean_vs_bicubic_db']:+.2f} dB, vs shift-and-add "
                f"{r['mean_vs_shift_add_db']:+.2f} dB (min {r['min_vs_shift_add_db']:+.2f}), beats both on "
                f"every burst: {r['beats_both_on_every_burst']}"
            )
    return summ


def _photo(name: str) -> np.ndarray:
    p = data_root() / "cbsd68" / f"{name}.png"
    im = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if im is None:
        sys.exit(f"{p}: missing (the CBSD68 photos of the shared data)")
    return np.ascontiguousarray(im[..., ::-1])


def gt_psnr(est: np.ndarray, gt: np.ndarray, border: int) -> float:
    e, g = np.clip(est, 0, 255)[border:-border, border:-border], gt[border:-border, border:-border]
    return ind.psnr_masked(e, g)


def validate_protocol(
    img: np.ndarray,
    F: int = 2,
    *,
    frames: int = 9,
    heldout: int = 3,
    crop: int = 240,
    seed: int = 0,
    psf: float = 0.5,
    noise: float = 0.01,
    options: dict | None = None,
    methods=(None,),
    refold: bool = True,
    log=_print,
) -> dict:
    """The protocol on a burst with ground truth (:func:`benchmarks.independent.make_burst` of ``img``).

    Candidates beside the methods and peers: ``truth`` (the ground truth itself), ``srtorch_true_psf``
    (``enhance_burst`` told the true PSF) and ``srtorch_true_psf_std_grid`` (the same image moved onto the
    standard grid when srtorch's output grid is offset, :func:`srtorch_grid_shift`). ``ranking_ok``: the
    protocol ranks truth > srtorch (true PSF, standard grid) > shift-and-add > bicubic.
    """
    options = dict(options or {})
    burst = ind.make_burst(
        img, F, frames, np.random.default_rng(seed), crop=crop, psf_sigma_lr=psf, noise=noise
    )
    shift = srtorch_grid_shift(F)
    gt = burst.gt
    border = 4 * F

    def extra(others, j):
        hr, _ = run_srtorch(others, F, None, {**options, "psf": psf})
        # the same HR image as the product wrote it, and moved onto the standard grid
        return {"truth": gt, "srtorch_true_psf_std_grid": shift_image(hr, shift), "srtorch_true_psf": hr}

    log(
        f"validate x{F}: crop {crop}, {frames} frames, psf {psf}, noise {noise}; "
        f"srtorch grid shift {shift} HR px"
    )
    r = loo_burst(
        burst.frames, F, list(methods), options, heldout, candidates_fn=extra, refold=refold, log=log
    )
    gtm = {
        name: round(float(np.mean([gt_psnr(h, gt, border) for h in hrs])), 3)
        for name, hrs in r.pop("_hr").items()
    }
    s = r["methods"]
    order = ["truth", "srtorch_true_psf_std_grid", "shift_add", "bicubic"]
    vals = [s[k]["psnr_db"] for k in order]
    ok = all(vals[i] > vals[i + 1] for i in range(len(vals) - 1))
    for k, v in s.items():
        log(
            f"  {k:28s} prediction {v['psnr_db']:.2f} dB (sigma {v['sigma_lr']}), "
            f"ground truth {gtm[k]:.2f} dB"
        )
    log(
        f"ranking truth > srtorch (true PSF, std grid) > shift-and-add > bicubic: {ok} "
        f"({' > '.join(f'{v:.2f}' for v in vals)})"
    )
    return {
        "crop": crop,
        "burst": burst.params(),
        "srtorch_grid_shift_hr_px": shift,
        "ranking": order,
        "ranking_ok": ok,
        "gt_psnr_db": gtm,
        "gt_border_hr_px": border,
        **r,
    }


def validate_mode(a: argparse.Namespace, methods, options) -> dict:
    """``--validate``: :func:`validate_protocol` on a CBSD68 photo (not one of the synthetic set's)."""
    F = (a.scale or [2])[0]
    r = validate_protocol(
        _photo(VALIDATE_PHOTO),
        F,
        frames=a.max_frames,
        heldout=a.heldout,
        crop=160 if a.quick else 240,
        seed=a.seed,
        options=options,
        methods=methods,
        refold=not a.lr_align,
    )
    return {"mode": "validate", "photo": VALIDATE_PHOTO, **r}


def synthetic_photos(quick: bool) -> list[str]:
    names = sorted(Path(p).stem for p in glob.glob(str(data_root() / "cbsd68" / "*.png")))
    names = [n for n in names if n != VALIDATE_PHOTO]
    return names[::6][: (3 if quick else 12)]


def tone_match(src: np.ndarray, ref: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Map ``src`` into ``ref``'s tonal range by matching quantiles on ``mask`` (per channel; a peer's
    photometric step, numpy only)."""
    out = np.empty_like(src)
    q = np.linspace(0, 1, 257)
    chans = [None] if src.ndim == 2 else range(src.shape[2])
    for c in chans:
        s = src if c is None else src[..., c]
        r = ref if c is None else ref[..., c]
        qs, qr = np.quantile(s[mask], q), np.quantile(r[mask], q)
        qs = np.maximum.accumulate(qs + np.arange(qs.size) * 1e-9)
        mapped = np.interp(s, qs, qr)
        if c is None:
            out = mapped
        else:
            out[..., c] = mapped
    return out


def shift_add_tonal(frames, Hs, F, shape, photometric: bool) -> np.ndarray:
    """Shift-and-add peer; exposure-diverse bursts: each warped frame tone-matched to the reference
    first, clipped pixels (0 or 255 in the frame) left out of the average."""
    stack = ind.warp_stack(frames, Hs, F, shape)
    if not photometric:
        return np.mean(stack, axis=0)
    ref = stack[0]
    acc, cnt = np.zeros_like(ref), np.zeros(ref.shape[:2] + ((1,) if ref.ndim == 3 else ()))
    for k, st in enumerate(stack):
        w = ((st > 2) & (st < 253)).all(axis=2, keepdims=True) if st.ndim == 3 else (st > 2) & (st < 253)
        m = (w[..., 0] if st.ndim == 3 else w) & (
            ((ref > 2) & (ref < 253)).all(axis=2) if ref.ndim == 3 else (ref > 2) & (ref < 253)
        )
        mapped = st if k == 0 else tone_match(st, ref, m)
        acc += mapped * w
        cnt += w
    return np.where(cnt > 0, acc / np.maximum(cnt, 1), ref)


def synthetic_mode(a: argparse.Namespace, methods, options) -> dict:
    F = (a.scale or [2])[0]
    n = 8
    photos = synthetic_photos(a.quick)
    rng = np.random.default_rng(a.seed)
    cases = []
    labels = [method_label(m) for m in methods]
    for i, name in enumerate(photos):
        psf, noise = float(rng.uniform(0.3, 0.8)), float(rng.uniform(0.005, 0.02))
        jpeg = 90 if i % 2 == 1 else None
        seed = int(rng.integers(1 << 31))
        img = _photo(name)
        for photometric in (False, True):
            b = ind.make_burst(
                img,
                F,
                n,
                np.random.default_rng(seed),
                psf_sigma_lr=psf,
                noise=noise,
                jpeg_quality=jpeg,
                photometric=photometric,
            )
            border = 4 * F
            case = {
                "photo": name,
                "photometric": photometric,
                **b.params(),
                "size_hr": list(b.gt.shape[:2]),
                "psnr_db": {},
                "srtorch_runs": {},
            }
            H_est = None
            first = None
            for m in methods:
                if m is not None and m.startswith("noisew:") and first is not None and first[1] == "none":
                    # the IMF noise weights act only on bursts mapped photometrically: the same run
                    case["psnr_db"][method_label(m)] = case["psnr_db"][first[0]]
                    case["srtorch_runs"][method_label(m)] = {"same_as": first[0], "photometric": "none"}
                    continue
                if m == ORACLE_TRUE_SIGMA:  # diagnosis: the default at the true σ, the default's homographies
                    if first is None:
                        raise SystemExit(f"--method {ORACLE_TRUE_SIGMA} needs the default run first")
                    import torch

                    H0 = torch.as_tensor(case["srtorch_runs"][first[0]]["_H"])
                    hr, info = run_srtorch(b.frames, F, None, {**options, "psf": psf, "homographies": H0})
                else:
                    hr, info = run_srtorch(b.frames, F, m, options)
                if first is None:
                    first = (method_label(m), info.get("photometric"))
                res = info.pop("_result")
                if H_est is None:
                    H_est = [h if np.isfinite(h).all() else None for h in res.H_ref_src.double().numpy()]
                case["psnr_db"][method_label(m)] = round(gt_psnr(hr, b.gt, border), 3)
                case["srtorch_runs"][method_label(m)] = info
                info["_H"] = res.H_ref_src.double().tolist()  # for ORACLE_TRUE_SIGMA (dropped below)
            case["psnr_db"]["bicubic"] = round(gt_psnr(bicubic(b.frames[0], F), b.gt, border), 3)
            ok = [k for k, h in enumerate(H_est) if h is not None]
            sa = shift_add_tonal(
                [b.frames[k] for k in ok], [H_est[k] for k in ok], F, b.frames[0].shape[:2], photometric
            )
            case["psnr_db"]["shift_add"] = round(gt_psnr(sa, b.gt, border), 3)
            sa_true = shift_add_tonal(b.frames, b.H_ref_src, F, b.frames[0].shape[:2], photometric)
            case["psnr_db"]["shift_add_true_H"] = round(gt_psnr(sa_true, b.gt, border), 3)
            case["registration_err_lr_px"] = round(corner_error(H_est, b.H_ref_src, b.frames[0].shape[:2]), 4)
            for info in case["srtorch_runs"].values():
                info.pop("_H", None)
            cases.append(case)
            p = case["psnr_db"]
            print(
                f"{name} {'exposure-diverse' if photometric else 'equal exposure'} "
                f"psf {psf:.2f} noise {noise:.4f} "
                f"jpeg {jpeg}: "
                + ", ".join(f"{k} {v:.2f}" for k, v in p.items())
                + (f" | gain over bicubic {p['srtorch'] - p['bicubic']:+.2f} dB" if "srtorch" in p else ""),
                flush=True,
            )
    summ = {}
    for photometric in (False, True):
        cs = [c for c in cases if c["photometric"] == photometric]
        key = "exposure_diverse" if photometric else "equal_exposure"
        summ[key] = {
            lab: {
                "mean_gain_over_bicubic_db": round(
                    float(np.mean([c["psnr_db"][lab] - c["psnr_db"]["bicubic"] for c in cs])), 3
                ),
                "min_gain_over_bicubic_db": round(
                    float(np.min([c["psnr_db"][lab] - c["psnr_db"]["bicubic"] for c in cs])), 3
                ),
                "mean_vs_shift_add_db": round(
                    float(np.mean([c["psnr_db"][lab] - c["psnr_db"]["shift_add"] for c in cs])), 3
                ),
            }
            for lab in labels
        }
        summ[key]["shift_add_gain_over_bicubic_db"] = round(
            float(np.mean([c["psnr_db"]["shift_add"] - c["psnr_db"]["bicubic"] for c in cs])), 3
        )
        for lab in labels:
            r = summ[key][lab]
            print(
                f"{key} x{F} {lab}: mean gain over bicubic {r['mean_gain_over_bicubic_db']:+.2f} dB "
                f"(min {r['min_gain_over_bicubic_db']:+.2f}), vs SA {r['mean_vs_shift_add_db']:+.2f}"
            )
    return {
        "mode": "synthetic",
        "scale": F,
        "frames": n,
        "photos": photos,
        "seed": a.seed,
        "cases": cases,
        "summary": summ,
    }


def corner_error(H_est, H_true, shape) -> float:
    """Mean over frames of the largest corner displacement (LR px), estimated vs true ``H_ref_src``."""
    h, w = shape
    pts = np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], dtype=np.float64).T
    errs = []
    for He, Ht in zip(H_est, H_true):
        if He is None:
            continue
        pe, pt = He @ pts, np.asarray(Ht) @ pts
        errs.append(float(np.max(np.hypot(*(pe[:2] / pe[2] - pt[:2] / pt[2])))))
    return float(np.mean(errs)) if errs else float("nan")


def _tools_dir() -> Path:
    d = data_root().parent / "tools"
    if not (d / "independent_bursts.py").is_file() or not (d / "real_burst_loo.py").is_file():
        sys.exit(f"--check-tools needs the outside tools in {d} (independent_bursts.py, real_burst_loo.py)")
    return d


def check_generator(F: int, photos: list[str], photometric: bool, seed: int) -> list[dict]:
    """Same parameters in :func:`benchmarks.independent.make_burst` and ``independent_bursts.py``: compare
    frame 0 pixel by pixel (same photo window; the difference should be the two noise draws,
    ``sqrt(2) x noise`` rms) and the ground-truth PSNR of bicubic and of shift-and-add (true H) on the
    same HR window."""
    import subprocess
    import tempfile

    tool = _tools_dir() / "independent_bursts.py"
    psf, noise = 0.5, 0.01
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="srtorch_gen_"))
    for name in photos:
        src = data_root() / "cbsd68" / f"{name}.png"
        cmd = [
            sys.executable,
            str(tool),
            str(tmp),
            str(src),
            "--scale",
            str(F),
            "--frames",
            "8",
            "--seed",
            str(seed),
            "--psf",
            str(psf),
            "--noise",
            str(noise),
        ] + (["--photometric"] if photometric else [])
        subprocess.run(cmd, check=True, capture_output=True)
        d = tmp / name
        meta = json.loads((d / "meta.json").read_text())
        t_frames = [cv2.imread(str(d / f"frame_{k:02d}.png"), cv2.IMREAD_COLOR)[..., ::-1] for k in range(8)]
        t_gt = cv2.imread(str(d / "gt.png"), cv2.IMREAD_COLOR)[..., ::-1].astype(np.float64)
        img = _photo(name)
        mine = ind.make_burst(
            img, F, 8, np.random.default_rng(seed), psf_sigma_lr=psf, noise=noise, photometric=photometric
        )
        crop = mine.gt.shape[0]
        oy, ox = (img.shape[0] - crop) // 2, (img.shape[1] - crop) // 2
        row: dict = {"photo": name, "photometric": photometric, "crop_hr": crop}
        if oy % F == 0 and ox % F == 0:
            t0 = t_frames[0][oy // F : (oy + crop) // F, ox // F : (ox + crop) // F].astype(np.float64)
            d0 = t0 - mine.frames[0].astype(np.float64)
            inner = (slice(4, -4), slice(4, -4))
            row["frame0_rms_diff_255"] = round(float(np.sqrt(np.mean(d0[inner] ** 2))), 3)
            row["frame0_mean_diff_255"] = round(float(np.mean(d0[inner])), 3)
            row["expected_rms_noise_only_255"] = round(float(np.sqrt(2 * (noise * 255) ** 2 + 2 / 12)), 3)
        win = (slice(oy, oy + crop), slice(ox, ox + crop))
        border = 4 * F
        t_shape = t_frames[0].shape[:2]
        row["tool_bicubic_db"] = round(gt_psnr(bicubic(t_frames[0], F)[win], t_gt[win], border), 3)
        row["ours_bicubic_db"] = round(gt_psnr(bicubic(mine.frames[0], F), mine.gt, border), 3)
        sa_t = shift_add_tonal(t_frames, [np.asarray(H) for H in meta["H_ref_src"]], F, t_shape, photometric)
        row["tool_shift_add_true_H_db"] = round(gt_psnr(sa_t[win], t_gt[win], border), 3)
        sa_m = shift_add_tonal(mine.frames, mine.H_ref_src, F, mine.frames[0].shape[:2], photometric)
        row["ours_shift_add_true_H_db"] = round(gt_psnr(sa_m, mine.gt, border), 3)
        print("generator check: " + json.dumps(row), flush=True)
        rows.append(row)
    return rows


def check_scorer(burst: str, F: int, max_frames: int) -> dict:
    """``real_burst_loo.py`` (CLI ``srtorch register`` / ``enhance``) and this scorer on one burst."""
    import subprocess

    tool = _tools_dir() / "real_burst_loo.py"
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}"}
    r = subprocess.run(
        [sys.executable, str(tool), str(F), str(data_root() / burst), "--max-frames", str(max_frames - 1)],
        capture_output=True,
        text=True,
        env=env,
        check=True,
    )
    line = next(ln for ln in r.stdout.splitlines() if ln.startswith("{"))
    t = json.loads(line)
    frames, _ = load_frames(data_root() / burst, max_frames)
    ours = loo_burst(frames, F, [None], {}, 3)
    ours.pop("_hr")
    m = ours["methods"]
    lr = loo_burst(frames, F, [None], {}, 3, refold=False)  # the tool's LR resampling (ECC still masked)
    lr.pop("_hr")
    row = {
        "burst": burst,
        "scale": F,
        "tool": t,
        "ours_heldout": ours["heldout"],
        "ours_sigma_per_frame_db": {
            k: m[k]["psnr_db_sigma_per_frame"] for k in ("srtorch", "bicubic", "shift_add")
        },
        "ours_db": {k: m[k]["psnr_db"] for k in ("srtorch", "bicubic", "shift_add")},
    }
    row["ours_lr_align_sigma_per_frame_db"] = {
        k: lr["methods"][k]["psnr_db_sigma_per_frame"] for k in ("srtorch", "bicubic", "shift_add")
    }
    row["diff_db"] = {
        k: round(row["ours_sigma_per_frame_db"][k] - t[f"{k}_db"], 3)
        for k in ("srtorch", "bicubic", "shift_add")
    }
    print("scorer check: " + json.dumps(row), flush=True)
    return row


def check_tools_mode(a: argparse.Namespace) -> dict:
    F = (a.scale or [2])[0]
    photos = synthetic_photos(True)
    gen = check_generator(F, photos, False, a.seed) + check_generator(F, photos, True, a.seed)
    scorer = [check_scorer(b, F, a.max_frames) for b in (a.bursts or ["mdsp/text"])]
    return {"mode": "check_tools", "scale": F, "generator": gen, "scorer": scorer}


def markdown(res: dict) -> str:
    """Markdown tables of a result (any mode), as in ``benchmarks/results/real_bursts.md``."""
    L: list[str] = []
    mode = res.get("mode")
    if mode == "real":
        labels = res["methods"]
        for F in sorted({c["scale"] for c in res["cases"]}):
            cs = [c for c in res["cases"] if c["scale"] == F]
            names = [*labels, "bicubic", "shift_add", "median"]
            head = [f"x{F} burst [held-out]", *names, *(f"{lab} - shift_add" for lab in labels)]
            head += [*(f"{lab} - bicubic" for lab in labels), "srtorch shift absorbed (LR px)"]
            L.append("| " + " | ".join(head) + " |")
            L.append("|---" * (len(names) + 2 * len(labels) + 2) + "|")
            for c in cs:
                m = c["methods"]
                cells = [f"{m[k]['psnr_db']:.2f} (σ {m[k]['sigma_lr']:g})" for k in names]
                cells += [f"{c[f'margins_{lab}']['vs_shift_add_db']:+.2f}" for lab in labels]
                cells += [f"{c[f'margins_{lab}']['vs_bicubic_db']:+.2f}" for lab in labels]
                t = m["srtorch"].get("translation_lr_px", ["", ""])
                L.append(
                    f"| {c['burst']} {c['heldout']} | " + " | ".join(cells) + f" | {t[0]:+.2f}, {t[1]:+.2f} |"
                )
            row = res["summary"][f"x{F}"]
            for lab in labels:
                r = row[lab]
                L.append(
                    f"\nx{F} {lab}: mean vs shift-and-add **{r['mean_vs_shift_add_db']:+.2f} dB** "
                    f"(min {r['min_vs_shift_add_db']:+.2f}), vs bicubic {r['mean_vs_bicubic_db']:+.2f} dB; "
                    f"beats both on every burst: {'yes' if r['beats_both_on_every_burst'] else 'no'}\n"
                )
    elif mode == "validate":
        L.append(
            "| candidate | prediction of held-out frames dB (σ) | ground-truth PSNR dB "
            "| shift absorbed (LR px) |"
        )
        L.append("|---|---|---|---|")
        for k, v in res["methods"].items():
            t = v.get("translation_lr_px", [0, 0])
            L.append(
                f"| {k} | {v['psnr_db']:.2f} ({v['sigma_lr']:g}) | {res['gt_psnr_db'][k]:.2f} | "
                f"{t[0]:+.2f}, {t[1]:+.2f} |"
            )
        L.append(
            f"\nranking truth > srtorch (true PSF, standard grid) > shift-and-add > bicubic: "
            f"{'holds' if res['ranking_ok'] else 'FAILS'}\n"
        )
    elif mode == "synthetic":
        labels = [k for k in res["cases"][0]["psnr_db"] if k.startswith("srtorch")]
        cols = [*labels, "bicubic", "shift_add", "shift_add_true_H"]
        L.append(
            "| photo | exposures | σ psf | noise | JPEG | " + " | ".join(cols) + " | srtorch - bicubic |"
        )
        L.append("|---" * (len(cols) + 6) + "|")
        for c in res["cases"]:
            p = c["psnr_db"]
            L.append(
                f"| {c['photo']} | {'diverse' if c['photometric'] else 'equal'} | {c['psf_sigma_lr']:.2f} | "
                f"{c['noise']:.4f} | {c['jpeg_quality'] or '-'} | "
                + " | ".join(f"{p[k]:.2f}" for k in cols)
                + f" | {p['srtorch'] - p['bicubic']:+.2f} |"
            )
        for key, v in res["summary"].items():
            for lab in labels:
                L.append(
                    f"\n{key}: {lab} mean gain over bicubic "
                    f"**{v[lab]['mean_gain_over_bicubic_db']:+.2f} dB** "
                    f"(min {v[lab]['min_gain_over_bicubic_db']:+.2f}), vs shift-and-add "
                    f"{v[lab]['mean_vs_shift_add_db']:+.2f}; shift-and-add over bicubic "
                    f"{v['shift_add_gain_over_bicubic_db']:+.2f}\n"
                )
    return "\n".join(L)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument(
        "--validate", action="store_true", help="protocol check on a synthetic burst with ground truth"
    )
    mode.add_argument(
        "--synthetic", action="store_true", help="the independent-generator set with ground truth"
    )
    mode.add_argument(
        "--check-tools",
        action="store_true",
        help="compare the generator and the scorer with ../shared/tools "
        "(independent_bursts.py, real_burst_loo.py)",
    )
    ap.add_argument(
        "--bursts", nargs="+", help=f"folders under the shared data (default: {', '.join(MDSP)}, {HDRPLUS})"
    )
    ap.add_argument(
        "--scale", type=int, nargs="+", help="factors (default 2 3; x3 on MDSP only unless --bursts)"
    )
    ap.add_argument(
        "--method", nargs="+", default=[],
        help="named solvers run beside the default (enhance_burst method=); path:NAME runs the default "
        "solver on a forced path (enhance_burst path=NAME, e.g. path:map; path:map_local@fallback=0.3 with "
        "those MAP_LOCAL_OPTIONS for this run, also after candidates:); candidates:A,B,... the path "
        "choice among those candidates; opts:KEY=JSON,... the default solver with these enhance_burst "
        "options (e.g. opts:edge=2,reweight=1); noisew:off / noisew:cap<m> the default with the IMF noise "
        "weights off / capped (stages.MAPPED_NOISE_WEIGHTS; --synthetic: not rerun where the default "
        "found no exposure difference, the code path is then the same); --synthetic only: oracle:true_sigma, "
        "the default told the burst's true PSF sigma (diagnosis)"
    )
    ap.add_argument(
        "--extra-options",
        default="{}",
        help="JSON dict of enhance_burst keyword options for every srtorch run",
    )
    ap.add_argument("--heldout", type=int, default=3, help="held-out frames per burst (default 3)")
    ap.add_argument(
        "--max-frames", type=int, default=9, help="frames read per burst, held-out one included (default 9)"
    )
    ap.add_argument(
        "--crop",
        help="centre crop WxH of every burst larger than it (default: HDR+ 800x600, --quick 400x300)",
    )
    ap.add_argument("--seed", type=int, default=0, help="seed of the synthetic bursts")
    ap.add_argument(
        "--lr-align",
        action="store_true",
        help="absorb the residual translation by resampling the LR prediction once (real_burst_loo.py's way) "
        "instead of folding it into the forward model",
    )
    ap.add_argument(
        "--quick", action="store_true", help="a few minutes: x2 only, a smaller HDR+ crop, fewer photos"
    )
    ap.add_argument(
        "--out", help="JSON name in benchmarks/results (default real_bursts[_validate|_synthetic])"
    )
    ap.add_argument(
        "--registration",
        choices=("srtorch", "ecc"),
        default="srtorch",
        help="homographies of the forward model and the peers: srtorch register_burst on the whole burst "
        "(default) or OpenCV ECC (independent of srtorch)",
    )
    ap.add_argument(
        "--sigma-step",
        type=float,
        help="real bursts: the scorer's blur widths 0 … 1 LR px by this step (default: 0, 0.25 … 1); the "
        "default grid's figures are reported beside (psnr_db_default_grid)",
    )
    ap.add_argument(
        "--skip-default", action="store_true",
        help="real bursts: run only the --method entries, not the default srtorch (saves its cost)",
    )
    ap.add_argument("--markdown", metavar="JSON", help="print the markdown tables of a result file and exit")
    a = ap.parse_args(argv)
    if a.markdown:
        print(markdown(json.loads(Path(a.markdown).read_text())))
        return 0
    try:
        options = json.loads(a.extra_options)
    except ValueError as e:
        sys.exit(f"--extra-options must be a JSON object: {e}")
    if not isinstance(options, dict):
        sys.exit("--extra-options must be a JSON object, e.g. '{\"psf\": 0.5}'")
    import torch

    torch.set_num_threads(THREADS)
    cv2.setNumThreads(THREADS)
    methods: list[str | None] = [*a.method] if a.skip_default else [None, *a.method]
    if not methods:
        sys.exit("--skip-default needs --method")
    t0, c0 = time.perf_counter(), time.process_time()
    if a.validate:
        res, name = validate_mode(a, methods, options), "real_bursts_validate"
    elif a.check_tools:
        res, name = check_tools_mode(a), "real_bursts_check_tools"
    elif a.synthetic:
        res, name = synthetic_mode(a, methods, options), "real_bursts_synthetic"
    else:
        res, name = real_mode(a, methods, options), "real_bursts"
    res["command"] = "python -m benchmarks.real_bursts " + " ".join(sys.argv[1:] if argv is None else argv)
    res["wall_s"], res["cpu_s"] = round(time.perf_counter() - t0, 1), round(time.process_time() - c0, 1)
    res["load_average"] = [round(x, 2) for x in os.getloadavg()]
    path = save_json(a.out or name, res)
    print(f"wrote {path} ({res['wall_s']} s wall, {res['cpu_s']} s CPU, load {res['load_average']})")
    if a.validate:
        return 0 if res["ranking_ok"] else 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
