"""CPU cost of the edge-preserving prior in the pipeline's SR stage (issue 14 quality, session 7).

The ``srtorch bench`` burst of the pipeline-time row (8 x 1000 x 1000, x2, synthetic PSF 1 LR px,
noise 0.005, 8 bits), its true homographies and σ = 0.9 LR px given (no registration, no
calibration: what is timed is what the solver options change), then ``enhance_burst`` with the
default solver options and with each variant, **interleaved** (A B A B ... in one process, so that
the machine's load hits every variant alike). Per run: process CPU seconds of the whole call and
the wall seconds of its SR stage (``timings["sr"]``) and of the path choice (``timings["path"]``
when reported).

Usage::

    python -m benchmarks.edge_prior_cost --variants '{"edge1": {"edge": 1.0}}' --repeats 2 --name NAME
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import torch

from benchmarks.common import save_json


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default='{"edge1": {"edge": 1.0}}', help="JSON: name -> solver options")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--size", type=int, default=1000, help="LR side (pixels)")
    ap.add_argument("--name", default="edge_prior_cost")
    args = ap.parse_args()
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    from srtorch.cli.bench import synthetic_scene
    from srtorch.pipelines.burst_sr import enhance_burst
    from srtorch.synth import synthesize_burst

    g = torch.Generator().manual_seed(0)
    h = w = args.size
    scene = synthetic_scene((2 * h, 2 * w), generator=g)
    sb = synthesize_burst(scene, 8, 2, psf=1.0, noise_sigma=0.005, bits=8, margin=0, generator=g)
    frames, H = sb.frames[0], sb.H_ref_src[0].to(sb.frames.dtype)
    variants = {"default": {}, **json.loads(args.variants)}
    runs: dict[str, list[dict]] = {k: [] for k in variants}
    for opts in variants.values():  # warm-up (imports, lazy initialisation) on a crop, not recorded
        enhance_burst(frames[..., :96, :96].contiguous(), 2, homographies=H, psf=0.9, **opts)
    for rep in range(args.repeats):
        for name, opts in variants.items():
            c0, t0 = time.process_time(), time.perf_counter()
            res = enhance_burst(frames, 2, homographies=H, psf=0.9, **opts)
            cpu, wall = time.process_time() - c0, time.perf_counter() - t0
            d = (res.image - sb.hr[0])[..., 8:-8, 8:-8]
            row = {"cpu_s": cpu, "wall_s": wall, "timings": dict(res.timings),
                   "psnr": float(-10 * torch.log10(d.pow(2).mean())), "load": os.getloadavg()[0]}  # fmt: skip
            runs[name].append(row)
            sr = res.timings.get("sr", float("nan"))
            print(f"rep {rep} {name}: cpu {cpu:.1f} s wall {wall:.1f} s sr {sr:.1f} s "
                  f"psnr {row['psnr']:.2f} load {row['load']:.1f}", flush=True)  # fmt: skip
    base = np.median([r["cpu_s"] for r in runs["default"]])
    summary = {k: {"cpu_s_median": float(np.median([r["cpu_s"] for r in v])),
                   "cpu_ratio": float(np.median([r["cpu_s"] for r in v]) / base),
                   "sr_wall_s_median": float(np.median([r["timings"].get("sr", np.nan) for r in v])),
                   "psnr": v[0]["psnr"]} for k, v in runs.items()}  # fmt: skip
    print(summary)
    out = {"lr_size_hw": [h, w], "frames": 8, "threads": torch.get_num_threads(), "variants": variants,
           "runs": runs, "summary": summary, "load_average": os.getloadavg(),
           "command": "python -m benchmarks.edge_prior_cost " + " ".join(sys.argv[1:])}  # fmt: skip
    print(save_json(args.name, out))


if __name__ == "__main__":
    main()
