"""DSR vs OSR at x2 from synthetic Bayer bursts (dissertation chapter IV-D, Figs. 33-34).

Both through the public functions of :mod:`srtorch.pipelines.raw_burst`, with the same
solver, PSF, iterations and initial estimate (the reference frame demosaicked with
``--demosaic`` and interpolated bicubically):

* DSR (:func:`~srtorch.pipelines.raw_burst.dsr`): demosaic every frame, then per-channel SR
  (:func:`srtorch.solvers.super_resolve` on the RGB burst).
* OSR (:func:`~srtorch.pipelines.raw_burst.osr`): SR straight from the Bayer samples, the
  forward operator ending with the CFA sampling (``super_resolve(..., cfa=pattern)``).

Each with ``ibp`` (iterated back-projection, no prior: the data term alone) and the front
door's default solver. Bursts: :func:`srtorch.synth.synthesize_burst` from Kodak centre crops
(HR ``--crop``), scale 2, Gaussian PSF sigma 1 LR pixel, random sub-pixel motion (shifts up to
2 LR px, rotations up to 0.5 deg), noise sigma 0.01, 8-bit, RGGB. PSNR (8-bit, MSE over the 3
channels, ``--border`` HR pixels excluded) against the noise-free HR reference; true
homographies and PSF given to every method. Nothing is tuned here.

Run: ``python -m benchmarks.demosaic_dsr_osr [--images 6] [--frames 8] [--crop 192] [--iters 20]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from benchmarks.common import data_root, run_metadata, save_json


def _psnr8(x: torch.Tensor, ref: torch.Tensor, border: int) -> float:
    o = (x.clamp(0, 1) * 255).round().double()
    r = (ref.clamp(0, 1) * 255).round().double()
    d = (o - r)[..., border:-border, border:-border]
    return float(10 * torch.log10(255.0**2 / (d**2).mean()))


def main(argv=None) -> dict:
    import cv2

    from srtorch.demosaic import demosaic
    from srtorch.operators import upsample_to_hr
    from srtorch.pipelines.raw_burst import dsr, osr
    from srtorch.solvers.frontdoor import DEFAULT_METHOD
    from srtorch.synth import synthesize_burst

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=6)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--crop", type=int, default=192)
    ap.add_argument("--iters", type=int, default=20, help="ibp iterations")
    ap.add_argument("--border", type=int, default=16)
    ap.add_argument("--demosaic", default="zhang2005", help="single-frame method of DSR and of x0")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.set_grad_enabled(False)
    scale, sigma_lr, pattern = 2, 1.0, "RGGB"
    files = sorted((data_root() / "kodak24").glob("kodim*.png"))[: args.images]
    solvers = {"ibp": {"max_iter": args.iters, "tol": 0.0}, DEFAULT_METHOD: {}}
    names = ["bicubic upsampling of the demosaicked reference (x0)"]
    for m in solvers:
        names += [f"DSR ({m})", f"OSR ({m})"]
    rows: dict[str, list[float]] = {k: [] for k in names}
    secs = {k: 0.0 for k in rows}
    for i, f in enumerate(files):
        im = cv2.imread(str(f))[:, :, ::-1]
        h, w = im.shape[:2]
        c = args.crop + 16
        y0, x0 = (h - c) // 2, (w - c) // 2
        x = (
            torch.from_numpy(np.ascontiguousarray(im[y0 : y0 + c, x0 : x0 + c]) / 255.0)
            .permute(2, 0, 1)
            .float()
        )
        sb = synthesize_burst(
            x,
            args.frames,
            scale,
            psf=sigma_lr,
            cfa=pattern,
            noise_sigma=0.01,
            max_shift=2.0,
            max_rotation_deg=0.5,
            max_scale=0.0,
            max_perspective=0.0,
            margin=4,
            generator=torch.Generator().manual_seed(2000 + i),
        )
        gt, z, H = sb.hr, sb.frames, sb.H_ref_src
        ref = sb.reference
        x0_img = upsample_to_hr(demosaic(z[:, ref], pattern, method=args.demosaic), scale, "bicubic")
        rows[names[0]].append(_psnr8(x0_img, gt, args.border))
        for m, opts in solvers.items():
            for label, fn in (("DSR", dsr), ("OSR", osr)):
                t0 = time.perf_counter()
                res = fn(z, H, scale, pattern, demosaic_method=args.demosaic, method=m, psf=sigma_lr,
                         reference=ref, **opts)  # fmt: skip
                secs[f"{label} ({m})"] += time.perf_counter() - t0
                rows[f"{label} ({m})"].append(_psnr8(res.x, gt, args.border))
        print(
            f"[{i + 1}/{len(files)}] {f.name}: " + ", ".join(f"{k} {v[-1]:.2f}" for k, v in rows.items()),
            flush=True,
        )
    out = {k: {"psnr_db": float(np.mean(v)), "per_image": v, "seconds": secs[k]} for k, v in rows.items()}
    for m in solvers:
        d, o = rows[f"DSR ({m})"], rows[f"OSR ({m})"]
        out[f"DSR - OSR ({m})"] = {
            "delta_db": float(np.mean(d) - np.mean(o)),
            "dsr_wins": int(sum(a > b for a, b in zip(d, o))),
            "images": len(d),
        }
    print(f"\nx{scale}, {args.frames} frames, {len(files)} crops ({args.crop} HR), noise 0.01, PSF 1 LR px")
    print("| method | PSNR dB | s |\n|---|---:|---:|")
    for k in rows:
        print(f"| {k} | {out[k]['psnr_db']:.2f} | {out[k]['seconds']:.1f} |")
    for m in solvers:
        r = out[f"DSR - OSR ({m})"]
        print(f"DSR - OSR ({m}): {r['delta_db']:+.2f} dB, DSR better on {r['dsr_wins']}/{r['images']}")
    payload = {
        "setup": vars(args) | {"scale": scale, "psf_sigma_lr": sigma_lr, "pattern": pattern},
        "results": out,
    }
    print(f"wrote {save_json(f'demosaic_dsr_osr_n{args.frames}', payload)}")
    return payload


if __name__ == "__main__":
    print(run_metadata())
    main()
