"""Multi-frame demosaicking across noise levels: the ``settings="auto"`` threshold (AUTO_MIN_SIGMA).

8-frame synthetic Bayer bursts as in :mod:`benchmarks.demosaic_kodak` (256 px centre crops,
``srtorch.synth.synthesize_burst``: scale 1, no blur, shifts up to 2 px, rotations up to 0.5 deg,
8-bit, RGGB, seed ``1000 + index``), true ``H_ref_src``, CPSNR (8-bit, 10-px border) against the
noise-free reference. For each noise sigma and image: the burst's estimated sigma
(:func:`srtorch.demosaic.estimate_burst_noise_sigma`), the dissertation's parameters and
:func:`srtorch.demosaic.noise_adapted_settings` of the *estimated* sigma (at sigma 0.01 also of
the true one); ``settings="auto"`` is, per image, the first below the threshold and the second
at or above it, so every threshold's mean follows from the JSON.

Run: ``python -m benchmarks.demosaic_mf_noise --set kodak24 --first 0 --last 12 --sigmas 0 0.001
0.002 0.003 0.005 0.01`` (JSON ``benchmarks/results/NAME.json``, default
``demosaic_mf_noise_<set>_<first>_<last>``).
"""

from __future__ import annotations

import argparse
import os

import numpy as np
import torch

from benchmarks.common import data_root, run_metadata, save_json
from benchmarks.demosaic_kodak import cpsnr8

THRESHOLDS = (0.0025, 0.003, 0.0035, 0.004, 0.005)


def main(argv=None) -> dict:
    import cv2

    from srtorch.demosaic import demosaic_multiframe, estimate_burst_noise_sigma
    from srtorch.synth import synthesize_burst

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="kodak24")
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--last", type=int, default=12)
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.001, 0.002, 0.01])
    ap.add_argument("--crop", type=int, default=256)
    ap.add_argument("--name", default=None)
    args = ap.parse_args(argv)
    torch.set_grad_enabled(False)
    files = sorted((data_root() / args.set).glob("*.png"))[args.first : args.last]
    out: dict = {"set": args.set, "images": [f.name for f in files], "load_average_start": os.getloadavg()}
    out["rows"] = {}
    for sig in args.sigmas:
        rows: dict = {"sigma_hat": [], "dissertation": [], "noise_adapted_hat": [], "noise_adapted_true": []}
        for i, f in enumerate(files):
            rgb8 = cv2.imread(str(f))[:, :, ::-1].copy()
            h, w = rgb8.shape[:2]
            c = args.crop
            y0, x0 = (h - c) // 2, (w - c) // 2
            x = torch.from_numpy(rgb8[y0 : y0 + c + 16, x0 : x0 + c + 16] / 255.0).permute(2, 0, 1).float()
            sb = synthesize_burst(
                x, 8, 1, psf=None, cfa="RGGB", noise_sigma=sig, max_shift=2.0, max_rotation_deg=0.5,
                max_scale=0.0, max_perspective=0.0, margin=8,
                generator=torch.Generator().manual_seed(1000 + args.first + i),
            )  # fmt: skip
            gt8 = np.round(sb.hr[0].permute(1, 2, 0).double().numpy() * 255).astype(np.uint8)
            z, H, ref = sb.frames, sb.H_ref_src, sb.reference
            s_hat = estimate_burst_noise_sigma(z, H, "RGGB", ref=ref)
            rows["sigma_hat"].append(s_hat)
            runs = {"dissertation": {"settings": "dissertation"}}
            runs["noise_adapted_hat"] = {"settings": "noise_adapted", "noise_sigma": s_hat}
            if sig > 0:
                runs["noise_adapted_true"] = {"settings": "noise_adapted", "noise_sigma": sig}
            for k, kw in runs.items():
                o = demosaic_multiframe(z, H, "RGGB", ref=ref, **kw)
                rows[k].append(cpsnr8(o[0].permute(1, 2, 0).double().numpy(), gt8))
        sh, di, na = (np.array(rows[k]) for k in ("sigma_hat", "dissertation", "noise_adapted_hat"))
        rows["auto_by_threshold"] = {str(t): float(np.where(sh < t, di, na).mean()) for t in THRESHOLDS}
        out["rows"][str(sig)] = rows
        means = {k: round(float(np.mean(v)), 3) for k, v in rows.items() if isinstance(v, list) and v}
        print(f"sigma {sig}: {means} auto: {rows['auto_by_threshold']}", flush=True)
    out["load_average_end"] = os.getloadavg()
    out["metadata"] = run_metadata()
    name = args.name or f"demosaic_mf_noise_{args.set}_{args.first}_{args.last}"
    print(f"wrote {save_json(name, out)}")
    return out


if __name__ == "__main__":
    main()
