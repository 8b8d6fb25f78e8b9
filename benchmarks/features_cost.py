"""Cost of CIFT-Harris (m contrast centres) vs one Harris pass on a 1 MP image, 1 and 2 threads.

The dissertation: CIFT costs about m x Harris. Target here: <= 0.5 m x (the whole stack at most
half as expensive as m separate Harris passes). Measured in one process, the peers interleaved
repeat by repeat (so that load drift hits them alike), with 1 and then 2 torch threads:

* ``kornia Harris``: ``kornia.feature.harris_response`` (the reference "one Harris");
* ``srtorch Harris``: :func:`srtorch.features.harris_response` (the same numbers, tested);
* ``strip kernels, m=1``: :func:`srtorch.features.harris.harris_stack` on the image itself
  (the fused strip kernels without batching, to separate the kernel gain from the batching gain);
* ``CIFT m=21`` (default ``impl="auto"`` = strips on CPU), ``CIFT m=21 batched`` (the M stretches
  in the batch of one kornia-style call, the differentiable / GPU path), ``loop over centres``
  (one Harris call per centre: what "m x Harris" means); and the reduced settings m = 11, 6.

Reported: median wall and process-CPU seconds, ratio to one kornia Harris and that ratio / m,
and the load average before and after.

Run: ``python -m benchmarks.features_cost [--size 1024] [--repeats 5] [--threads 1,2] [--device cpu|cuda]``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import kornia
import torch

from benchmarks.common import save_json, sync
from srtorch.features import cift_response, contrast_stretch, harris_response, normalize_intensity
from srtorch.features.harris import harris_stack


def cift_loop(x: torch.Tensor, m: int, gamma: float) -> torch.Tensor:
    """The unbatched way: one Harris call per centre (what 'm x Harris' means)."""
    xn = normalize_intensity(x)
    c = torch.linspace(0, 1, m, device=x.device, dtype=x.dtype)
    return torch.cat([harris_response(contrast_stretch(xn, c[j : j + 1], gamma)) for j in range(m)], dim=1)


def interleaved(fns: dict, repeats: int, device) -> dict:
    """Median wall and process-CPU seconds of each fn, the fns run in turn within every repeat."""
    for f in fns.values():  # warm-up
        f()
    sync(device)
    wall = {k: [] for k in fns}
    cpu = {k: [] for k in fns}
    for _ in range(repeats):
        for k, f in fns.items():
            sync(device)
            t0, c0 = time.perf_counter(), time.process_time()
            f()
            sync(device)
            wall[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)
    return {
        k: {"median_s": statistics.median(wall[k]), "cpu_s": statistics.median(cpu[k]), "wall_all": wall[k]}
        for k in fns
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", default="1,2")
    args = ap.parse_args()
    dev = torch.device(args.device)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 1, args.size, args.size, generator=g).to(dev)
    res = {"size": [args.size, args.size], "device": str(dev), "load_before": os.getloadavg()}
    fns = {
        "kornia Harris": lambda: kornia.feature.harris_response(x, 0.04),
        "srtorch Harris": lambda: harris_response(x),
        "strip kernels, m=1": lambda: harris_stack(x),
        "CIFT m=21 (default)": lambda: cift_response(x, 21, 50.0),
        "CIFT m=21 batched": lambda: cift_response(x, 21, 50.0, impl="batched"),
        "CIFT m=11 gamma 25": lambda: cift_response(x, 11, 25.0),
        "CIFT m=6 gamma 12": lambda: cift_response(x, 6, 12.0),
    }
    slow = {"loop over centres, m=21": lambda: cift_loop(x, 21, 50.0)}
    ms = {
        "CIFT m=21 (default)": 21,
        "CIFT m=21 batched": 21,
        "CIFT m=11 gamma 25": 11,
        "CIFT m=6 gamma 12": 6,
    }
    ms["loop over centres, m=21"] = 21
    with torch.inference_mode():
        for nt in [int(t) for t in args.threads.split(",")]:
            torch.set_num_threads(nt)
            t = interleaved(fns, args.repeats, dev)
            t.update(interleaved(slow, max(1, args.repeats // 3), dev))
            base = t["kornia Harris"]["median_s"]
            for k, v in t.items():
                v["ratio_to_harris"] = v["median_s"] / base
                if k in ms:
                    v["m"] = ms[k]
                    v["ratio_over_m"] = v["ratio_to_harris"] / ms[k]
                line = f"[{nt} thr] {k:26s} {v['median_s']:7.3f} s (cpu {v['cpu_s']:7.3f})"
                line += f" {v['ratio_to_harris']:6.2f} x"
                print(line + (f" = {v['ratio_over_m']:.2f} m" if k in ms else ""), flush=True)
            res[f"threads_{nt}"] = t
    res["load_after"] = os.getloadavg()
    print("load average before / after:", res["load_before"], res["load_after"])
    print(save_json(f"features_cost_{dev.type}", res))


if __name__ == "__main__":
    main()
