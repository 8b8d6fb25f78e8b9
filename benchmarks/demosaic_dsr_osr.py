"""DSR vs OSR at x2 from synthetic Bayer bursts (dissertation chapter IV-D, Figs. 33-34).

* DSR: demosaic every frame (single-frame ``gevrekci2009``), then per-channel iterated
  back-projection (``srtorch.solvers.super_resolve(method="ibp")``).
* OSR: no demosaicking; the forward operator ends with the CFA sampling
  (``srtorch.operators.burst_operator(..., cfa=pattern)``) and the residuals on the Bayer
  samples are back-projected (``sr_backprojection_Irani1991``), starting from the
  bilinear upsampling of the demosaicked reference frame.

Bursts: :func:`srtorch.synth.synthesize_burst` from Kodak centre crops (HR ``--crop``),
scale 2, Gaussian PSF sigma 1 LR pixel, random sub-pixel motion, noise sigma 0.01, 8-bit,
RGGB. PSNR (8-bit, MSE over the 3 channels, ``--border`` HR pixels excluded) against the
noise-free HR reference. Both solvers use the true homographies and PSF, 20 iterations.

Run: ``python -m benchmarks.demosaic_dsr_osr [--images 6] [--frames 8] [--crop 192]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
import torch.nn.functional as F

from benchmarks.common import data_root, run_metadata, save_json


def _psnr8(x: torch.Tensor, ref: torch.Tensor, border: int) -> float:
    o = (x.clamp(0, 1) * 255).round().double()
    r = (ref.clamp(0, 1) * 255).round().double()
    d = (o - r)[..., border:-border, border:-border]
    return float(10 * torch.log10(255.0**2 / (d**2).mean()))


def _backproject(op, y: torch.Tensor, x0: torch.Tensor, iters: int) -> torch.Tensor:
    """Normalised back-projection ``x += A^T (y - A x) / A^T A 1`` (Jacobi step, safe for A >= 0)."""
    d = op.A_adjoint(op.A(torch.ones_like(x0))).clamp_min(1e-3)
    x = x0
    for _ in range(iters):
        x = x + op.A_adjoint(y - op.A(x)) / d
    return x


def main(argv=None) -> dict:
    import cv2

    from srtorch.demosaic import demosaic
    from srtorch.operators import burst_operator
    from srtorch.operators.functional.blur import gaussian_psf
    from srtorch.solvers import super_resolve
    from srtorch.synth import synthesize_burst

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=6)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--crop", type=int, default=192)
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--border", type=int, default=16)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.set_grad_enabled(False)
    scale, sigma_lr, pattern = 2, 1.0, "RGGB"
    files = sorted((data_root() / "kodak24").glob("kodim*.png"))[: args.images]
    rows = {
        "bilinear-upsampled single-frame demosaic (reference)": [],
        "DSR (srtorch.solvers ibp)": [],
        "DSR (normalised back-projection)": [],
        "OSR (normalised back-projection)": [],
    }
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
        b, n, _, lh, lw = z.shape
        hr_size = (lh * scale, lw * scale)
        t0 = time.perf_counter()
        rgb = demosaic(z.reshape(b * n, 1, lh, lw), pattern, method="gevrekci2009").reshape(b, n, 3, lh, lw)
        t_dm = time.perf_counter() - t0
        up = F.interpolate(rgb[:, sb.reference], size=hr_size, mode="bilinear", align_corners=True)
        rows["bilinear-upsampled single-frame demosaic (reference)"].append(_psnr8(up, gt, args.border))
        t0 = time.perf_counter()
        dsr = super_resolve(rgb, H, scale, psf=sigma_lr, method="ibp", max_iter=args.iters, tol=0.0).x
        secs["DSR (srtorch.solvers ibp)"] += t_dm + time.perf_counter() - t0
        rows["DSR (srtorch.solvers ibp)"].append(_psnr8(dsr, gt, args.border))
        k = gaussian_psf(sigma_lr * scale, dtype=z.dtype)
        t0 = time.perf_counter()
        op_rgb = burst_operator(H, scale, k, hr_size)
        dsr2 = _backproject(op_rgb, rgb, up, args.iters)
        secs["DSR (normalised back-projection)"] += t_dm + time.perf_counter() - t0
        rows["DSR (normalised back-projection)"].append(_psnr8(dsr2, gt, args.border))
        t0 = time.perf_counter()
        # srtorch.solvers' prepare() wants x0 and y with the same channels, which a CFA operator
        # (3 -> 1) breaks; the same back-projection loop as DSR is used instead.
        op_cfa = burst_operator(H, scale, k, hr_size, cfa=pattern)
        osr = _backproject(op_cfa, z, up, args.iters)
        secs["OSR (normalised back-projection)"] += time.perf_counter() - t0
        rows["OSR (normalised back-projection)"].append(_psnr8(osr, gt, args.border))
        print(
            f"[{i + 1}/{len(files)}] {f.name}: " + ", ".join(f"{k} {v[-1]:.2f}" for k, v in rows.items()),
            flush=True,
        )
    out = {k: {"psnr_db": float(np.mean(v)), "per_image": v, "seconds": secs[k]} for k, v in rows.items()}
    print(f"\nx{scale}, {args.frames} frames, {len(files)} crops ({args.crop} HR), noise 0.01, PSF 1 LR px")
    print("| method | PSNR dB |\n|---|---:|")
    for k, r in out.items():
        print(f"| {k} | {r['psnr_db']:.2f} |")
    payload = {
        "setup": vars(args) | {"scale": scale, "psf_sigma_lr": sigma_lr, "pattern": pattern},
        "results": out,
    }
    print(f"wrote {save_json(f'demosaic_dsr_osr_n{args.frames}', payload)}")
    return payload


if __name__ == "__main__":
    print(run_metadata())
    main()
