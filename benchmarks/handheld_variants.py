"""Options of the kernel-regression merge (``method="handheld"``) side by side, on real and synthetic bursts.

Two modes, every variant in the same process (quality only; timings are not compared):

- ``--real``: the real-bursts protocol (``benchmarks.real_bursts.loo_burst``: 9 frames, 3 held-out,
  each variant at its best blur σ) with ``enhance_burst(method="handheld", **variant)``; bicubic and
  shift-and-add beside.
- ``--synthetic``: ``benchmarks.handheld``'s OpenCV generator (moving object, parallax or static), the
  homographies estimated by ``register_burst``; ``merge_Wronski2019(**variant)`` with those homographies and
  with the local flow on top; ground-truth PSNR whole image and inside the object (``--parallax``: far /
  near layer).

Example::

    python -m benchmarks.handheld_variants --real --bursts mdsp/disk mdsp/text \\
        --variants '{"s7": {"fill_rejected": false}, "default": {}}'
    python -m benchmarks.handheld_variants --synthetic --set cbsd68 --limit 6 --moving \\
        --variants '{"s7": {"fill_rejected": false}, "default": {}}'
"""

from __future__ import annotations

import argparse
import json

import cv2
import numpy as np
import torch

from benchmarks.common import data_root, run_metadata, save_json


def real(bursts: list[str], variants: dict, F: int) -> dict:
    from benchmarks import real_bursts as rb

    out = {}
    for b in bursts:
        crop = (400, 300) if "hdrplus" in b else None
        frames, _ = rb.load_frames(data_root() / b, 9, crop)
        row = {}
        for name, opts in variants.items():
            r = rb.loo_burst(frames, F, ["handheld"], dict(opts), 3, log=lambda m: None)["methods"]
            row[name] = r["srtorch_handheld"]["psnr_db"]
            row["shift_add"], row["bicubic"] = r["shift_add"]["psnr_db"], r["bicubic"]["psnr_db"]
        out[b] = row
        print(b, json.dumps({k: round(v, 2) for k, v in row.items()}), flush=True)
    return out


def synthetic(
    st: str, limit: int, moving: bool, variants: dict, F: int, seed: int, parallax: bool = False
) -> dict:
    from benchmarks.handheld import _align_local, make_burst, make_parallax_burst, psnr
    from srtorch.registration import register_burst
    from srtorch.solvers.wronski2019 import merge_Wronski2019

    files = sorted(p for p in (data_root() / st).iterdir() if p.suffix.lower() in (".png", ".jpg", ".tif"))
    rng = np.random.default_rng(seed)
    rows = {}
    for p in files[:limit]:
        img = cv2.cvtColor(cv2.imread(str(p), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        if parallax:  # the near layer (benchmarks.handheld --parallax: texture of the photo 17 places on)
            p2 = files[(files.index(p) + 17) % len(files)]
            img2 = cv2.cvtColor(cv2.imread(str(p2), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            gt, frames, _, obj = make_parallax_burst(img, img2, F, 8, rng, noise=0.01, psf=0.5)
            masks = {"": None, "_far": 1 - obj, "_near": obj}
        else:
            gt, frames, _, obj = make_burst(img, F, 8, rng, moving=moving, noise=0.01, psf=0.5)
            masks = {"": None, "_object": obj} if moving else {"": None}
        ft = torch.tensor(np.stack(frames), dtype=torch.float32).permute(0, 3, 1, 2).contiguous()
        H = register_burst(ft, reference=0, generator=torch.Generator().manual_seed(0)).H_ref_src.float()
        flow = _align_local()(ft, 0, H_ref_src=H).flow_src_ref
        B = 4 * F
        row = {}
        for name, o in variants.items():
            for mot, kw in (("H", {"H_ref_src": H}), ("flow", {"flow": flow})):
                est = merge_Wronski2019(ft, F, **kw, **o).image.permute(1, 2, 0).numpy()
                for mk, m in masks.items():
                    row[f"{name}_{mot}{mk}"] = psnr(est, gt, B, m)
        hl, wl = frames[0].shape[:2]
        bic = cv2.resize(frames[0], (wl * F, hl * F), interpolation=cv2.INTER_CUBIC)
        for mk, m in masks.items():
            row[f"bicubic{mk}"] = psnr(bic, gt, B, m)
        rows[p.stem] = row
        print(p.stem, json.dumps({k: round(v, 2) for k, v in row.items()}), flush=True)
    keys = next(iter(rows.values())).keys()
    mean = {k: round(float(np.mean([r[k] for r in rows.values()])), 3) for k in keys}
    print("MEAN", json.dumps(mean))
    return {"rows": rows, "mean": mean}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    mode = ap.add_mutually_exclusive_group(required=True)
    mode.add_argument("--real", action="store_true")
    mode.add_argument("--synthetic", action="store_true")
    ap.add_argument("--variants", required=True, help="JSON: name -> merge options")
    ap.add_argument("--bursts", nargs="+", default=["mdsp/disk", "mdsp/text"])
    ap.add_argument("--set", default="cbsd68")
    ap.add_argument("--limit", type=int, default=6)
    ap.add_argument("--moving", action="store_true")
    ap.add_argument("--parallax", action="store_true", help="two depth layers (handheld.py --parallax)")
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--name", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    variants = json.loads(a.variants)
    if a.real:
        res = {"mode": "real", "bursts": real(a.bursts, variants, a.scale)}
    else:
        res = {"mode": "synthetic", "set": a.set, "moving": a.moving, "parallax": a.parallax,
               **synthetic(a.set, a.limit, a.moving, variants, a.scale, a.seed, a.parallax)}  # fmt: skip
    res.update(variants=variants, meta=run_metadata())
    if a.name:
        save_json(a.name, res)


if __name__ == "__main__":
    main()
