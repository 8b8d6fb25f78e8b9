"""Same-process A/B of :func:`srtorch.core.memory.reuse_freed_memory` on the 1 MP pipeline (issues 8 / 14).

``A``: ``SRTORCH_HEAP_REUSE=0`` (glibc's defaults: every block above 32 MiB a fresh ``mmap``, a page
fault per page on its first write); ``B``: the default (the pipelines keep freed memory for reuse).
Runs alternate A, B, A, B ... in one process on the ``srtorch bench`` burst (8 frames, ``--size`` LR,
x2, ``enhance_burst`` defaults), at ``--threads`` torch threads. Each row: wall and process CPU time,
the pipeline's stage times, minor page faults, the run's peak resident memory (``VmHWM``, reset
before every run through ``/proc/self/clear_refs``) and the load average; at the end the outputs are
compared (``torch.equal``; the allocator changes where bytes live, never their values).

Run:  python -m benchmarks.heap_reuse_ab --size 1000 --reps 3 --threads 2
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time

import torch

from benchmarks.common import run_metadata, save_json


def _reset_peak_rss() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _peak_rss_gib() -> float | None:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return round(int(line.split()[1]) / 2**20, 3)
    except OSError:
        pass
    return None


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1000, help="LR side (default 1000: 1 MP)")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--name", default=None, help="JSON name under benchmarks/results/")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    from srtorch.cli.bench import synthetic_scene
    from srtorch.core.memory import HEAP_REUSE_ENV, heap_reuse_available
    from srtorch.metrics import psnr
    from srtorch.pipelines.burst_sr import enhance_burst
    from srtorch.synth import synthesize_burst

    g = torch.Generator().manual_seed(0)
    scene = synthetic_scene((2 * a.size, 2 * a.size), generator=g)
    sb = synthesize_burst(scene, a.frames, 2, psf=1.0, noise_sigma=0.005, bits=8, margin=0, generator=g)
    frames, truth = sb.frames[0], sb.hr[0]
    del scene, sb
    rows, outs = [], {}
    for rep in range(a.reps):
        for which, env in (("A", "0"), ("B", "1")):
            os.environ[HEAP_REUSE_ENV] = env
            reset = _reset_peak_rss()
            f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            t0, c0 = time.perf_counter(), time.process_time()
            res = enhance_burst(frames, 2, generator=torch.Generator().manual_seed(0))
            row = {
                "variant": which, "heap_reuse": env == "1" and heap_reuse_available(), "rep": rep,
                "wall_s": round(time.perf_counter() - t0, 3), "cpu_s": round(time.process_time() - c0, 3),
                "stages_s": {k: round(v, 3) for k, v in res.timings.items()},
                "minor_faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0,
                "peak_rss_gib": _peak_rss_gib() if reset else None,
                "psnr_db": round(float(psnr(res.image[None], truth[None], border=8)), 4),
                "path": (res.path_choice or {}).get("path"), "load_avg": os.getloadavg(),
            }  # fmt: skip
            outs.setdefault(which, res.image)
            rows.append(row)
            print(json.dumps(row), flush=True)
            del res
    os.environ.pop(HEAP_REUSE_ENV, None)
    A, B = outs["A"].double(), outs["B"].double()
    cmp = {"equal": bool(torch.equal(outs["A"], outs["B"])), "max_abs": float((A - B).abs().max())}
    keys = ("wall_s", "cpu_s")
    best = {w: {k: min(r[k] for r in rows if r["variant"] == w) for k in keys} for w in "AB"}
    med = {
        w: {k: sorted(r[k] for r in rows if r["variant"] == w)[(a.reps - 1) // 2] for k in keys} for w in "AB"
    }
    out = {
        "size": a.size, "frames": a.frames, "threads": a.threads, "reps": a.reps, "rows": rows,
        "outputs": cmp, "min": best, "median": med,
        "cpu_ratio_B_over_A": round(best["B"]["cpu_s"] / best["A"]["cpu_s"], 3),
        "wall_ratio_B_over_A": round(best["B"]["wall_s"] / best["A"]["wall_s"], 3),
        "meta": run_metadata(),
    }  # fmt: skip
    summary = ("outputs", "min", "median", "cpu_ratio_B_over_A", "wall_ratio_B_over_A")
    print(json.dumps({k: out[k] for k in summary}))
    save_json(a.name or f"heap_reuse_ab_{a.size}_t{a.threads}", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
