"""Registration on a 2x-downscaled copy of the burst (issue 15 (b) exploration; not a default).

The hand-held path's budget (8 x 1 MP, <= 5 s on 2 cores, alignment included) is spent for a
third on ``register_burst`` (global homographies), which the local alignment refines anyway.
This measures, on two 8-frame 1 MP bursts with known motion, the CPU time and the corner
error (``srtorch.metrics.corner_error``: mean over the 4 corners, LR px, against the truth;
max and mean over frames) of ``register_burst`` on the full frames and on their 2 x 2 box
means (homographies moved back to the full grid by ``scale_homography(H, 2)``: full pixel
``2 x + 1/2``). Bursts: ``benchmarks.handheld_speed``'s frames (a smooth random image,
translations) and the ``srtorch bench`` burst (a mirror-tiled Kodak photo, sub-pixel
homographies).

Run:  python -m benchmarks.register_downscaled [--threads 1]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import torch
import torch.nn.functional as F

from benchmarks.common import run_metadata, save_json


def bursts():
    from benchmarks.handheld_speed import make_frames
    from srtorch.cli.bench import synthetic_scene
    from srtorch.synth import synthesize_burst

    fr, H = make_frames(8, 1.0)
    yield "handheld_speed (translations)", fr, H.double()
    g = torch.Generator().manual_seed(0)
    scene = synthetic_scene((2000, 2000), generator=g)
    sb = synthesize_burst(scene, 8, 2, psf=1.0, noise_sigma=0.005, bits=8, margin=0, generator=g)
    yield "bench (homographies)", sb.frames[0], sb.H_ref_src[0].double()


def main() -> None:
    from srtorch.metrics import corner_error
    from srtorch.operators import scale_homography
    from srtorch.registration import register_burst

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    rows = []
    for name, fr, Ht in bursts():
        size = tuple(fr.shape[-2:])
        for factor in (1, 2):
            x = fr if factor == 1 else F.avg_pool2d(fr, factor)
            c0, t0 = time.process_time(), time.perf_counter()
            reg = register_burst(x, reference=0, generator=torch.Generator().manual_seed(0))
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
            H = reg.H_ref_src.double()
            if factor > 1:
                H = scale_homography(H, factor)
            ok = reg.valid
            err = corner_error(H[ok], Ht[ok], size)
            row = {"burst": name, "factor": factor, "cpu_s": round(cpu, 3), "wall_s": round(wall, 3),
                   "valid": int(ok.sum()), "corner_err_max_px": round(float(err.max()), 4),
                   "corner_err_mean_px": round(float(err.mean()), 4), "models": reg.model,
                   "load_avg": os.getloadavg()}  # fmt: skip
            rows.append(row)
            print(json.dumps(row), flush=True)
    save_json("register_downscaled_s7", {"rows": rows, "threads": a.threads, "meta": run_metadata()})


if __name__ == "__main__":
    main()
