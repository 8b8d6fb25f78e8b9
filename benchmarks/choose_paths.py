"""The per-burst path choice (issue 15 item 3) against the ground truth of every path.

Bursts from :func:`benchmarks.handheld.make_burst` (OpenCV/numpy only: random sub-pixel
homographies, PSF σ 0.5 LR px, area sensor, noise 0.01, 8 bits; ``--moving``: a disc moving by
its own ±3 LR px per frame). For every burst, in one process: ``enhance_burst`` (estimated
registration, given to every run alike) on each forced path (``path=``, :mod:`srtorch.pipelines.choose`)
with its ground-truth PSNR (whole image, and inside the moving object), then
:func:`srtorch.pipelines.choose.choose_path` with the homography candidates and with the flow
candidates (held-out prediction PSNR of each). The summary gives, per rule (candidate set and
margin), the ground-truth PSNR of the chosen path against the oracle and against ``map``.

Run:  python -m benchmarks.choose_paths --set kodak24 --limit 4 [--moving]     (tuning)
      python -m benchmarks.choose_paths --set cbsd68 --limit 8 [--moving]      (confirmation)
"""

from __future__ import annotations

import argparse
import json
import os
import time

import cv2
import numpy as np
import torch

from benchmarks.common import data_root, run_metadata, save_json
from benchmarks.handheld import make_burst, psnr

THREADS = int(os.environ.get("SRTORCH_BENCH_THREADS", "1"))
ALL_PATHS = (
    "map", "handheld", "map_from_handheld", "map_blend", "handheld_local", "map_blend_local", "map_local",
)  # fmt: skip
RULES = {
    "homography": ("map", "handheld", "map_from_handheld", "map_blend"),
    "flow": ("map", "handheld", "map_blend", "handheld_local", "map_blend_local", "map_local"),
}
MARGINS = (0.0, 0.02, 0.05)


def run(a) -> dict:
    from srtorch.pipelines import enhance_burst
    from srtorch.pipelines.burst_sr import DEFAULT_ROBUST_OPTIONS, certainty_weights, solver_lam
    from srtorch.pipelines.choose import choose_path
    from srtorch.registration import register_burst

    folder = data_root() / a.set
    paths = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".png", ".jpg", ".tif"))
    paths = paths[a.skip : a.skip + a.limit]
    rng = np.random.default_rng(a.seed)
    F = a.scale
    rows = []
    for p in paths:
        img = cv2.cvtColor(cv2.imread(str(p), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        gt, frames, _, obj = make_burst(img, F, a.frames, rng, moving=a.moving)
        B = 4 * F
        ft = torch.tensor(np.stack(frames), dtype=torch.float32).permute(0, 3, 1, 2).contiguous()
        H = register_burst(ft, reference=0, generator=torch.Generator().manual_seed(0)).H_ref_src.float()
        row: dict = {"image": p.stem}
        hl, wl = frames[0].shape[:2]
        bic = cv2.resize(frames[0], (wl * F, hl * F), interpolation=cv2.INTER_CUBIC)
        row["gt_bicubic"] = psnr(bic, gt, B)
        if a.moving:
            row["gt_bicubic_object"] = psnr(bic, gt, B, obj)
        psf = None
        for path in ALL_PATHS:
            c0 = time.process_time()
            res = enhance_burst(ft, F, homographies=H, path=path)
            row[f"cpu_{path}"] = time.process_time() - c0
            out = res.image.permute(1, 2, 0).numpy()
            row[f"gt_{path}"] = psnr(out, gt, B)
            if a.moving:
                row[f"gt_{path}_object"] = psnr(out, gt, B, obj)
            psf = res.psf_sigma
        c0 = time.process_time()
        auto = enhance_burst(ft, F, homographies=H)
        row["cpu_auto"] = time.process_time() - c0
        row["auto_path"] = auto.path_choice["path"]
        row["psf_sigma"] = psf
        # the choice itself with each candidate set (the pipeline's options)
        opts, _, _ = solver_lam("cg", {"prior": "gmrf", "lam": "auto", "precondition": "fourier", "tau": 0.01,
                                       "max_iter": 3}, ft[0])  # fmt: skip
        for rule, cands in RULES.items():
            c0 = time.process_time()
            ch = choose_path(ft, H, F, weights=certainty_weights(ft, "hat"), psf=psf, candidates=cands,
                             sr_options=opts, robust_options=DEFAULT_ROBUST_OPTIONS)  # fmt: skip
            row[f"cpu_choice_{rule}"] = time.process_time() - c0
            row[f"loo_{rule}"] = ch.psnr
        rows.append(row)
        print(json.dumps({k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()}),
              flush=True)  # fmt: skip
    return {"rows": rows, "summary": summarise(rows, a.moving)}


def summarise(rows: list[dict], moving: bool) -> dict:
    out: dict = {}
    for rule, cands in RULES.items():
        for m in MARGINS:
            picks = []
            for r in rows:
                loo = r[f"loo_{rule}"]
                cs = [c for c in cands if c in loo]  # *_local dropped where the flow predicts worse
                best = max(cs, key=lambda c: (loo[c], -cs.index(c)))
                mse = {c: 10 ** (-loo[c] / 10) for c in cs}
                picks.append(best if best == "map" or mse[best] < (1 - m) * mse["map"] else "map")
            key = f"{rule}_margin{m}"
            out[key] = {
                "picks": picks,
                "gt": float(np.mean([r[f"gt_{p}"] for r, p in zip(rows, picks)])),
                **({"gt_object": float(np.mean([r[f"gt_{p}_object"] for r, p in zip(rows, picks)]))}
                   if moving else {}),  # fmt: skip
            }
    for pth in ALL_PATHS:
        out[f"always_{pth}"] = {"gt": float(np.mean([r[f"gt_{pth}"] for r in rows]))}
        if moving:
            out[f"always_{pth}"]["gt_object"] = float(np.mean([r[f"gt_{pth}_object"] for r in rows]))
    out["bicubic"] = {"gt": float(np.mean([r["gt_bicubic"] for r in rows]))}
    if moving:
        out["bicubic"]["gt_object"] = float(np.mean([r["gt_bicubic_object"] for r in rows]))
    out["oracle"] = {"gt": float(np.mean([max(r[f"gt_{p}"] for p in ALL_PATHS) for r in rows]))}
    out["auto"] = {"picks": [r["auto_path"] for r in rows],
                   "gt": float(np.mean([r[f"gt_{r['auto_path']}"] for r in rows]))}  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="kodak24")
    ap.add_argument("--limit", type=int, default=4)
    ap.add_argument("--skip", type=int, default=0)
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--moving", action="store_true")
    ap.add_argument("--name", default="")
    a = ap.parse_args()
    torch.set_num_threads(THREADS)
    out = run(a)
    print("SUMMARY", json.dumps(out["summary"], indent=1))
    out["args"] = vars(a)
    out["meta"] = run_metadata()
    out["load_avg"] = os.getloadavg()
    save_json(a.name or f"choose_paths_{a.set}{'_moving' if a.moving else ''}", out)


if __name__ == "__main__":
    main()
