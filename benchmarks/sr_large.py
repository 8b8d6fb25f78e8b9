"""Large-frame check: a 12 MP x 8-frame burst at x2 on the CPU, tiled; peak memory and time.

The output is 3464 x 3464 (12.0 MP) from 8 frames of 1732 x 1732 RGB (random
band-limited content, sub-pixel homographies). Peak memory is the process's
``ru_maxrss`` (resident set high-water mark; it includes the Python/torch
baseline, reported separately), which sees torch's CPU allocations (tracemalloc
does not). ``--iters`` limits the iterations to keep the run short; time scales
linearly with iterations and tiles, memory does not depend on either.

Run:  python -m benchmarks.sr_large [--method sd] [--iters 1] [--lr 1732]
"""

from __future__ import annotations

import argparse
import resource
import sys
import time

import torch

from benchmarks.common import save_json
from benchmarks.sr_kodak import THREADS, _about_centre, random_homographies


def main(argv=None) -> int:
    from srtorch.solvers import super_resolve

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--method", default="sd")
    ap.add_argument("--iters", type=int, default=1)
    ap.add_argument("--lr", type=int, default=1732, help="LR frame side (1732 -> 12.0 MP output at x2)")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--tile", type=int, default=256)
    a = ap.parse_args(argv)
    torch.set_num_threads(THREADS)
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    g = torch.Generator().manual_seed(0)
    n, h = a.frames, a.lr
    small = torch.rand(n, 3, h // 8, h // 8, generator=g)
    y = torch.nn.functional.interpolate(small, size=(h, h), mode="bilinear", align_corners=True)[None]
    H = torch.stack([_about_centre(Hi, (h - 1) / 2) for Hi in random_homographies(n, g)]).float()
    after_data = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    done = []
    t = time.perf_counter()
    res = super_resolve(
        y, H, 2, method=a.method, max_iter=a.iters, tile=a.tile, tile_callback=lambda d, tot: done.append(d)
    )
    dt = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    out = {
        "method": a.method,
        "iterations": a.iters,
        "frames": n,
        "lr_hw": [h, h],
        "hr_mp": 4 * h * h / 1e6,
        "tiles": res.info["tiles"],
        "time_s": dt,
        "s_per_tile": dt / max(res.info["tiles"], 1),
        "rss_baseline_mib": base,
        "rss_after_data_mib": after_data,
        "peak_rss_mib": peak,
        "finite": bool(torch.isfinite(res.x).all()),
    }
    print(out)
    print(save_json("sr_large", out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
