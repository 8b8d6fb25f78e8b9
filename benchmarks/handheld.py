"""Kernel-regression merge (``method="handheld"``, Wronski et al. 2019) against its peers.

Bursts come from a generator written with OpenCV/numpy only (no srtorch operator): a photo
is the ground truth on the HR grid; each frame warps it by a random sub-pixel homography
(shift up to ±2 LR px, rotation up to ±1°; ``cv2.warpPerspective`` bicubic, the motion
conjugated to the HR grid by the standard map LR ``i`` ↔ HR ``F i + (F−1)/2``), blurs it
with a Gaussian PSF (σ 0.5 LR px), integrates each LR pixel's ``F × F`` footprint
(``cv2.resize(INTER_AREA)``), adds Gaussian noise (σ 0.01) and quantises to 8 bits. With
``--moving`` an object (a disc of radius 1/6 of the short side, cut from the same photo)
moves by its own random offset of up to ±3 LR px per frame over the warped background.
With ``--raw`` the frames are mosaicked (RGGB) after the motion, then noised. With
``--parallax`` the bursts are ``benchmarks/handheld_align.py``'s two depth layers (OpenCV/numpy
only): the far layer (the photo) moves by a random hand-shake affine map (±3 LR px, ±0.5°,
±0.5 % scale), the near one (below a tilted line, textured from the photo 17 places further in
the set) by the same map plus its own 2-5 LR px translation; PSF σ 0.5 LR px, area sensor, noise
0.01, 8 bits; ground truth the reference's scene on the HR grid; PSNR whole / far layer / near
layer (the layers as the reference sees them); ``shift_add`` warps by the far layer's maps.
``--paths`` adds ``enhance_burst(path=...)`` peers (forced paths, e.g. ``map_local``;
``map_local@fallback=0.3`` runs it with those ``MAP_LOCAL_OPTIONS``), ``--candidates`` the path
choice among other candidates (``auto_candidates``; an ``@`` suffix on the last one sets
``MAP_LOCAL_OPTIONS`` the same way), ``--paths-only`` skips the default itself; ``--variants NAME=JSON``
adds the default with other ``enhance_burst`` options (peer ``var_NAME``, e.g. ``calibration_options``).

Compared in one process, PSNR against the ground truth (border of 4F HR px cropped; inside
the object's disc on every frame's position for ``--moving``):
  * ``bicubic``: ``cv2.resize(reference, INTER_CUBIC)``;
  * ``shift_add``: every frame bicubic-upsampled, warped onto the reference by its homography
    (OpenCV), averaged;
  * ``default``: ``srtorch.pipelines.enhance_burst`` with its defaults (estimated registration);
  * ``handheld``: :func:`srtorch.solvers.wronski2019.merge_Wronski2019` with the homographies
    of ``srtorch.registration`` (the same estimate as the pipeline's), and with the true ones;
  * raw: ``handheld`` from the mosaics vs ``process_raw_burst`` DSR (``mode="dsr"``: each frame
    demosaicked, then the default SR solver) and OSR.

Run:  python -m benchmarks.handheld --set kodak24 --limit 8          (tuning set)
      python -m benchmarks.handheld --set cbsd68 --limit 20          (test set)
      python -m benchmarks.handheld --set cbsd68 --limit 20 --moving
      python -m benchmarks.handheld --set cbsd68 --limit 10 --raw
      python -m benchmarks.handheld --set cbsd68 --limit 8 --parallax --map-peer --paths map_local
      python -m benchmarks.handheld --speed                          (time/memory vs frames, pixels)
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from benchmarks.common import (
    data_root,
    map_local_options,
    run_metadata,
    save_json,
    split_path_variant,
)

THREADS = int(os.environ.get("SRTORCH_BENCH_THREADS", "1"))


# ----------------------------------------------------------------------------- generator (OpenCV/numpy)


def _S(F: int) -> np.ndarray:
    return np.array([[F, 0, (F - 1) / 2], [0, F, (F - 1) / 2], [0, 0, 1]], dtype=np.float64)


def make_burst(img: np.ndarray, F: int, n: int, rng: np.random.Generator, *, psf: float = 0.5,
               noise: float = 0.01, moving: bool = False, raw: bool = False,
               static_twin: bool = False):  # fmt: skip
    """(gt (H, W, 3) float, frames list of (h, w, 3) or (h, w) float, H_ref_src list, object masks).

    ``static_twin`` (RGB only): a fifth item, the same frames rendered without the moving object (the same
    hand shake and the same noise draws; ``benchmarks.handheld_object_diag``).
    """
    if static_twin and raw:
        raise ValueError("static_twin is for RGB bursts")
    h, w = img.shape[:2]
    h, w = (h // (2 * F)) * 2 * F, (w // (2 * F)) * 2 * F
    x = img[:h, :w].astype(np.float64) / 255.0
    hl, wl = h // F, w // F
    S = _S(F)
    rad = min(h, w) / 6
    cy0, cx0 = h / 2, w / 2
    yy, xx = np.arange(h)[:, None] - cy0, np.arange(w)[None] - cx0
    obj_mask = (yy**2 + xx**2 <= rad**2).astype(np.float64)
    frames, Hs, masks, static = [], [], [], []
    for k in range(n):
        if k == 0:
            H_lr = np.eye(3)
        else:
            ang = np.deg2rad(rng.uniform(-1, 1))
            tx, ty = rng.uniform(-2, 2, 2)
            c, s = np.cos(ang), np.sin(ang)
            cx, cy = wl / 2, hl / 2
            R = np.array([[c, -s, cx - c * cx + s * cy], [s, c, cy - s * cx - c * cy], [0, 0, 1]])
            H_lr = np.array([[1, 0, tx], [0, 1, ty], [0, 0, 1]]) @ R  # reference LR -> frame LR
        H_hr = S @ H_lr @ np.linalg.inv(S)
        warped = cv2.warpPerspective(x, H_hr, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
        m_lr = np.zeros((hl, wl))
        rigid = warped
        if moving:
            # the object: the disc of the ground truth, moved by its own offset (in frame coordinates)
            ox, oy = (0.0, 0.0) if k == 0 else tuple(rng.uniform(-3, 3, 2) * F)
            T = np.array([[1, 0, ox], [0, 1, oy], [0, 0, 1]], dtype=np.float64)
            obj = cv2.warpPerspective(x, T, (w, h), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
            om = cv2.warpPerspective(obj_mask, T, (w, h), flags=cv2.INTER_LINEAR)[..., None]
            warped = om * obj + (1 - om) * warped
            m_lr = cv2.resize(om[..., 0], (wl, hl), interpolation=cv2.INTER_AREA)
        blurred = cv2.GaussianBlur(warped, (0, 0), psf * F) if psf > 0 else warped
        lr = cv2.resize(blurred, (wl, hl), interpolation=cv2.INTER_AREA)
        if raw:  # RGGB (channel order of x is RGB)
            mos = np.empty((hl, wl))
            mos[0::2, 0::2] = lr[0::2, 0::2, 0]
            mos[0::2, 1::2] = lr[0::2, 1::2, 1]
            mos[1::2, 0::2] = lr[1::2, 0::2, 1]
            mos[1::2, 1::2] = lr[1::2, 1::2, 2]
            lr = mos
        nz = rng.normal(0, noise, lr.shape)
        frames.append(np.clip(np.round((lr + nz) * 255), 0, 255) / 255.0)
        if static_twin:
            b = cv2.GaussianBlur(rigid, (0, 0), psf * F) if psf > 0 else rigid
            lr_s = cv2.resize(b, (wl, hl), interpolation=cv2.INTER_AREA) + nz
            static.append(np.clip(np.round(lr_s * 255), 0, 255) / 255.0)
        Hs.append(np.linalg.inv(H_lr))
        masks.append(m_lr)
    return (x, frames, Hs, obj_mask, static) if static_twin else (x, frames, Hs, obj_mask)


def make_parallax_burst(img: np.ndarray, img2: np.ndarray, F: int, n: int, rng: np.random.Generator, *,
                        psf: float = 0.5, noise: float = 0.01):  # fmt: skip
    """Two depth layers (``benchmarks.handheld_align.make_burst(kind="parallax")``): ``(gt (H, W, 3)
    float, frames list of (h, w, 3) float, H_ref_src list (the far layer's maps, frame -> reference),
    near-layer mask (H, W) float on the HR grid of the reference)``."""
    from benchmarks.handheld_align import make_burst as make_layers

    fr, _, _, _, bg, gt, near = make_layers(img, img2, "parallax", n, F, rng, psf=psf, noise=noise, hr=True)
    Hs = [np.linalg.inv(np.vstack([A, [0.0, 0.0, 1.0]])) for A in bg]
    return gt, [f.astype(np.float64) / 255.0 for f in fr], Hs, near.astype(np.float64)


def psnr(a: np.ndarray, b: np.ndarray, border: int, mask: np.ndarray | None = None) -> float:
    d = (np.clip(a, 0, 1) - b)[border:-border, border:-border]
    if mask is not None:
        m = mask[border:-border, border:-border] > 0.5
        d = d[m]
    return float(10 * np.log10(1.0 / max(np.mean(d**2), 1e-12)))


def shift_add(frames: list[np.ndarray], Hs: list[np.ndarray], F: int) -> np.ndarray:
    hl, wl = frames[0].shape[:2]
    S = _S(F)
    acc = np.zeros((hl * F, wl * F, 3))
    cnt = np.zeros((hl * F, wl * F, 1))
    for f, H in zip(frames, Hs):
        up = cv2.resize(f, (wl * F, hl * F), interpolation=cv2.INTER_CUBIC)
        Hh = S @ H @ np.linalg.inv(S)  # frame HR -> reference HR
        acc += cv2.warpPerspective(up, Hh, (wl * F, hl * F), flags=cv2.INTER_CUBIC, borderValue=0)
        cnt += cv2.warpPerspective(np.ones((hl * F, wl * F)), Hh, (wl * F, hl * F), flags=cv2.INTER_LINEAR,
                                   borderValue=0)[..., None]  # fmt: skip
    ref = cv2.resize(frames[0], (wl * F, hl * F), interpolation=cv2.INTER_CUBIC)
    return np.where(cnt > 0.5, acc / np.maximum(cnt, 1e-6), ref)


# ----------------------------------------------------------------------------- quality


def _align_local():
    """``align_local`` of ``srtorch.registration.local`` (issue 15 item 1) when present, else ``None``.

    Before that module is on this branch, ``SRTORCH_ALIGN_LOCAL_FILE=path/to/local.py`` loads it
    from another checkout (it depends on ``srtorch.core.checks`` only).
    """
    try:
        from srtorch.registration.local import align_local

        return align_local
    except ImportError:
        pass
    path = os.environ.get("SRTORCH_ALIGN_LOCAL_FILE")
    if not path:
        return None
    import importlib.util

    spec = importlib.util.spec_from_file_location("srtorch_align_local_ext", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod.align_local


def run_quality(a) -> dict:
    from srtorch.pipelines import enhance_burst
    from srtorch.registration import register_burst
    from srtorch.solvers.wronski2019 import merge_Wronski2019

    folder = data_root() / a.set
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".tif"))
    paths = files[: a.limit]
    rng = np.random.default_rng(a.seed)
    F = a.scale
    kernel = json.loads(a.kernel) if a.kernel else None
    rob = json.loads(a.robustness) if a.robustness else None
    rows = []
    for p in paths:
        img = cv2.cvtColor(cv2.imread(str(p), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        if a.crop:
            cy, cx = img.shape[0] // 2, img.shape[1] // 2
            r = a.crop // 2
            img = img[max(cy - r, 0) : cy + r, max(cx - r, 0) : cx + r]
        if a.parallax:
            p2 = files[(files.index(p) + 17) % len(files)]
            img2 = cv2.cvtColor(cv2.imread(str(p2), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            if a.crop:
                img2 = img2[max(cy - r, 0) : cy + r, max(cx - r, 0) : cx + r]
            gt, frames, Hs, obj = make_parallax_burst(img, img2, F, a.frames, rng, noise=a.noise, psf=a.psf)
        else:
            gt, frames, Hs, obj = make_burst(img, F, a.frames, rng, moving=a.moving, raw=a.raw, noise=a.noise,
                                             psf=a.psf)  # fmt: skip
        B = 4 * F
        row: dict = {"image": p.stem}
        t_true = torch.tensor(np.stack(Hs), dtype=torch.float32)
        if a.raw:
            ft = torch.tensor(np.stack(frames), dtype=torch.float32)[:, None]
            row.update(_raw_methods(ft, t_true, F, gt, B, kernel, rob, a))
        else:
            ft = torch.tensor(np.stack(frames), dtype=torch.float32).permute(0, 3, 1, 2).contiguous()
            if a.parallax:
                masks = {"all": None, "far": 1 - obj, "near": obj}
            else:
                masks = {"all": None, "object": obj} if a.moving else {"all": None}
            split = a.moving or a.parallax

            def score(name, out, row=row, masks=masks, gt=gt, B=B, split=split):
                for mk, m in masks.items():
                    row[f"{name}_{mk}" if split else name] = psnr(out, gt, B, m)

            hl, wl = frames[0].shape[:2]
            score("bicubic", cv2.resize(frames[0], (wl * F, hl * F), interpolation=cv2.INTER_CUBIC))
            score("shift_add", shift_add(frames, Hs, F))
            t0 = time.process_time()
            reg = register_burst(ft, reference=0, generator=torch.Generator().manual_seed(0))
            H_est = reg.H_ref_src.to(torch.float32)
            row["cpu_registration"] = time.process_time() - t0
            t0 = time.process_time()
            hh = merge_Wronski2019(ft, F, H_ref_src=H_est, kernel=kernel, robustness=rob)
            row["cpu_handheld"] = time.process_time() - t0
            row["handheld_calibration_max"] = max(hh.calibration)  # the noise-floor calibration (1: none)
            score("handheld", hh.image.permute(1, 2, 0).numpy())
            hht = merge_Wronski2019(ft, F, H_ref_src=t_true, kernel=kernel, robustness=rob)
            score("handheld_trueH", hht.image.permute(1, 2, 0).numpy())
            align_local = _align_local()
            if align_local is not None:  # local alignment on top of the estimated homographies
                t0 = time.process_time()
                al = align_local(ft, 0, H_ref_src=H_est)
                row["cpu_align_local"] = time.process_time() - t0
                hl_ = merge_Wronski2019(ft, F, flow=al.flow_src_ref, kernel=kernel, robustness=rob)
                score("handheld_local", hl_.image.permute(1, 2, 0).numpy())
            if not a.no_default:
                if not a.paths_only:
                    t0 = time.process_time()
                    res = enhance_burst(ft, F, homographies=H_est)
                    row["cpu_default_sr"] = time.process_time() - t0
                    score("default", res.image.permute(1, 2, 0).numpy())
                    if res.path_choice is not None:
                        row["default_path"] = res.path_choice["path"]
                    row["default_psf"] = res.psf_sigma
                if a.map_peer:  # the session-5 default (path="map") in the same process
                    t0 = time.process_time()
                    res = enhance_burst(ft, F, homographies=H_est, path="map")
                    row["cpu_default_map"] = time.process_time() - t0
                    score("default_map", res.image.permute(1, 2, 0).numpy())
                if a.candidates:  # the path choice among other candidates (a default under study)
                    cands, ov = split_path_variant(",".join(a.candidates))  # ... map_local@fallback=0.3
                    t0 = time.process_time()
                    with map_local_options(ov):
                        res = enhance_burst(ft, F, homographies=H_est,
                                            path_options={"candidates": cands.split(",")})  # fmt: skip
                    row["cpu_auto_candidates"] = time.process_time() - t0
                    score("auto_candidates", res.image.permute(1, 2, 0).numpy())
                    row["auto_candidates_path"] = res.path_choice["path"]
                for spec in a.variants:  # the default with other enhance_burst options (under study)
                    vname, _, vjson = spec.partition("=")
                    t0 = time.process_time()
                    res = enhance_burst(ft, F, homographies=H_est, **json.loads(vjson))
                    row[f"cpu_var_{vname}"] = time.process_time() - t0
                    score(f"var_{vname}", res.image.permute(1, 2, 0).numpy())
                    if res.path_choice is not None:
                        row[f"var_{vname}_path"] = res.path_choice["path"]
                    row[f"var_{vname}_psf"] = res.psf_sigma
                for pth in a.paths:  # forced paths of the pipeline, e.g. map_local, map_local@fallback=0.3
                    name, ov = split_path_variant(pth)
                    t0 = time.process_time()
                    with map_local_options(ov):
                        res = enhance_burst(ft, F, homographies=H_est, path=name)
                    row[f"cpu_path_{pth}"] = time.process_time() - t0
                    score(f"path_{pth}", res.image.permute(1, 2, 0).numpy())
        rows.append(row)
        print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}),
              flush=True)  # fmt: skip
    keys = [k for k in rows[0] if k != "image" and not isinstance(rows[0][k], str)]
    mean = {k: float(np.mean([r[k] for r in rows])) for k in keys}
    print("MEAN", json.dumps({k: round(v, 3) for k, v in mean.items()}))
    return {"rows": rows, "mean": mean}


def _raw_methods(ft, H, F, gt, B, kernel, rob, a) -> dict:
    from srtorch.pipelines.raw_burst import process_raw_burst
    from srtorch.solvers.wronski2019 import merge_Wronski2019

    out: dict = {}
    t0 = time.process_time()
    hh = merge_Wronski2019(ft, F, H_ref_src=H, cfa="RGGB", kernel=kernel, robustness=rob)
    out["cpu_handheld"] = time.process_time() - t0
    out["handheld_calibration_max"] = max(hh.calibration)
    out["handheld"] = psnr(hh.image.permute(1, 2, 0).numpy(), gt, B)
    for mode in ("dsr", "osr") if not a.no_default else ():
        t0 = time.process_time()
        extra = {} if a.peer_psf is None else {"psf": a.peer_psf}
        res = process_raw_burst(ft, F, mode=mode, cfa="RGGB", homographies=H, white_balance="none",
                                color_matrix="none", adjust_maximum=0, **extra)  # fmt: skip
        out[f"cpu_{mode}"] = time.process_time() - t0
        out[mode] = psnr(res.camera_rgb.permute(1, 2, 0).numpy(), gt, B)
    hl, wl = ft.shape[-2:]
    from srtorch.demosaic import demosaic

    rgb = demosaic(ft[:1], "RGGB")[0].permute(1, 2, 0).numpy().astype(np.float64)
    out["demosaic_bicubic"] = psnr(cv2.resize(rgb, (wl * F, hl * F), interpolation=cv2.INTER_CUBIC), gt, B)
    return out


# ----------------------------------------------------------------------------- speed


def _speed_one(n: int, mp: float, F: int, seed: int) -> dict:
    from srtorch.registration import register_burst
    from srtorch.solvers.wronski2019 import merge_Wronski2019

    g = torch.Generator().manual_seed(seed)
    side = int(round((mp * 1e6) ** 0.5))
    base = torch.rand(1, 3, side // 8 + 2, side // 8 + 2, generator=g)
    img = torch.nn.functional.interpolate(base, size=(side + 8, side + 8), mode="bicubic",
                                          align_corners=False)  # fmt: skip
    frames = torch.stack([img[0, :, (k % 3) : (k % 3) + side, (k // 3) : (k // 3) + side] for k in range(n)])
    frames = (frames + 0.01 * torch.randn(frames.shape, generator=g)).clamp(0, 1).contiguous()
    t0, c0 = time.perf_counter(), time.process_time()
    reg = register_burst(frames, reference=0, generator=torch.Generator().manual_seed(0))
    t1, c1 = time.perf_counter(), time.process_time()
    out = merge_Wronski2019(frames, F, H_ref_src=reg.H_ref_src.to(frames.dtype))
    t2, c2 = time.perf_counter(), time.process_time()
    del out
    return {"frames": n, "mp": side * side / 1e6, "wall_registration": t1 - t0, "cpu_registration": c1 - c0,
            "wall_merge": t2 - t1, "cpu_merge": c2 - c1,
            "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20}  # fmt: skip


def run_speed(a) -> dict:
    rows = []
    for n, mp in a.speed_cases:
        # a fresh process per case: the peak RSS is the case's own
        cmd = [sys.executable, "-m", "benchmarks.handheld", "--speed-one", str(n), str(mp)]
        env = {**os.environ, "OMP_NUM_THREADS": str(THREADS)}
        r = subprocess.run(cmd, capture_output=True, text=True, env=env)
        row = json.loads(r.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(json.dumps({k: round(v, 3) for k, v in row.items()}), flush=True)
    from benchmarks.handheld_speed import bandwidth_gbs

    bw = bandwidth_gbs(torch.get_num_threads())
    return {"rows": rows, "bandwidth_gbs": bw}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="cbsd68")
    ap.add_argument("--limit", type=int, default=10)
    ap.add_argument("--crop", type=int, default=0)
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--noise", type=float, default=0.01)
    ap.add_argument("--psf", type=float, default=0.5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--moving", action="store_true")
    ap.add_argument("--raw", action="store_true")
    ap.add_argument("--parallax", action="store_true", help="two depth layers (handheld_align's generator)")
    ap.add_argument("--paths", nargs="*", default=[], help="forced enhance_burst paths to add as peers")
    ap.add_argument("--candidates", nargs="*", default=[],
                    help="also path='auto' among these candidates (peer 'auto_candidates')")  # fmt: skip
    ap.add_argument("--variants", nargs="*", default=[],
                    help="NAME=JSON: also enhance_burst(**JSON) (peer 'var_NAME'), e.g. "
                         "'mc={\"calibration_options\": {\"motion_crops\": true}}'")  # fmt: skip
    ap.add_argument("--no-default", action="store_true", help="skip the (slow) pipeline peers")
    ap.add_argument(
        "--paths-only",
        action="store_true",
        help="of the pipeline peers run only --map-peer, --candidates and --paths (not the default)",
    )
    ap.add_argument("--map-peer", action="store_true",
                    help="also enhance_burst(path='map'), the default before the path choice")  # fmt: skip
    ap.add_argument("--peer-psf", type=float, default=None, help="raw: PSF sigma (LR px) of DSR/OSR")
    ap.add_argument("--kernel", default="", help="JSON overrides of DEFAULT_KERNEL (tuning)")
    ap.add_argument("--robustness", default="", help="JSON overrides of DEFAULT_ROBUSTNESS (tuning)")
    ap.add_argument("--speed", action="store_true")
    ap.add_argument("--speed-one", nargs=2, type=float, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--name", default="")
    a = ap.parse_args()
    if a.parallax and (a.moving or a.raw):
        ap.error("--parallax is a burst kind of its own: not with --moving or --raw")
    torch.set_num_threads(THREADS)
    if a.speed_one:
        print(json.dumps(_speed_one(int(a.speed_one[0]), a.speed_one[1], 2, 0)))
        return
    if a.speed:
        a.speed_cases = [(2, 1.0), (4, 1.0), (8, 1.0), (8, 0.25), (8, 0.5)]
        out = run_speed(a)
        name = a.name or "handheld_speed"
    else:
        out = run_quality(a)
        kind = "".join(f"_{k}" for k in ("moving", "parallax", "raw") if getattr(a, k))
        name = a.name or f"handheld_{a.set}{kind}"
    out["args"] = {k: v for k, v in vars(a).items() if k != "speed_cases"}
    out["meta"] = run_metadata()
    out["load_avg"] = os.getloadavg()
    save_json(name, out)
    print("saved", Path("benchmarks/results") / f"{name}.json")


if __name__ == "__main__":
    main()
