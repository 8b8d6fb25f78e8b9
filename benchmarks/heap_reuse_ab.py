"""Same-process A/B of :func:`srtorch.core.memory.reuse_freed_memory` on the 1 MP pipeline (issues 8 / 14).

``A``: ``SRTORCH_HEAP_REUSE=0`` (glibc's defaults: every block above 32 MiB a fresh ``mmap``, a page
fault per page on its first write); ``B``: the default (the pipelines keep freed memory for reuse).
Runs alternate A, B, A, B ... in one process on the ``srtorch bench`` burst (8 frames, ``--size`` LR,
x2, ``enhance_burst`` defaults), at ``--threads`` torch threads. Each row: wall and process CPU time,
the pipeline's stage times, minor page faults, the run's peak resident memory (``VmHWM``, reset
before every run through ``/proc/self/clear_refs``) and the load average; at the end the outputs are
compared (``torch.equal``; the allocator changes where bytes live, never their values).

``--stage sr`` / ``--stage path``: the SR stage (``intensity_domain_sr``) or the path choice
(``_path_stage``) alone, on the arguments the pipeline passed them (captured from one ``enhance_burst``
run first, then one warm-up call), A plain and B inside ``reuse_freed_memory``. ``--profile N``: also
the top ``N`` functions of each run by own CPU time (cProfile with a process-time clock; its overhead
is in the times then).

Run:  python -m benchmarks.heap_reuse_ab --size 1000 --reps 3 --threads 2
      python -m benchmarks.heap_reuse_ab --stage sr --reps 1 --threads 1 --profile 15
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import pstats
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


def _capture(which: str, frames: torch.Tensor):
    """Run the pipeline once, keep the arguments of its SR stage or path choice; a warm-up call;
    return ``() -> that stage's result`` on them."""
    import srtorch.pipelines.burst_sr as bsr

    name = "intensity_domain_sr" if which == "sr" else "_path_stage"
    orig, seen = getattr(bsr, name), {}

    def spy(*args, **kwargs):
        seen["call"] = (args, dict(kwargs))
        return orig(*args, **kwargs)

    setattr(bsr, name, spy)
    try:
        bsr.enhance_burst(frames, 2, generator=torch.Generator().manual_seed(0))
    finally:
        setattr(bsr, name, orig)
    args, kwargs = seen["call"]
    if which == "path":
        args = list(args)
        args[-2] = {}  # the timings dict
    else:
        kwargs.pop("callback", None)

    def run():
        return orig(*args, **kwargs)

    run()  # warm-up (imports, cached band plans and grids as in the pipeline)
    return run


def _top(prof: cProfile.Profile, n: int, total: float) -> list[dict]:
    """The ``n`` functions with the most own CPU time: name, calls, own s, cumulative s, share of the run."""
    st = pstats.Stats(prof, stream=io.StringIO())
    items = sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:n]
    out = []
    for (file, line, fn), (_, calls, tt, ct, _) in items:
        where = fn if file == "~" else f"{os.path.basename(file)}:{line}({fn})"
        out.append({"function": where, "calls": calls, "own_s": round(tt, 3), "cum_s": round(ct, 3),
                    "share": round(tt / total, 3) if total > 0 else None})  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1000, help="LR side (default 1000: 1 MP)")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--stage", choices=("pipeline", "sr", "path"), default="pipeline")
    ap.add_argument("--profile", type=int, default=0, help="top N functions by own CPU time per run")
    ap.add_argument("--name", default=None, help="JSON name under benchmarks/results/")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    from srtorch.cli.bench import synthetic_scene
    from srtorch.core.memory import HEAP_REUSE_ENV, heap_reuse_available, reuse_freed_memory
    from srtorch.metrics import psnr
    from srtorch.pipelines.burst_sr import enhance_burst
    from srtorch.synth import synthesize_burst

    g = torch.Generator().manual_seed(0)
    scene = synthetic_scene((2 * a.size, 2 * a.size), generator=g)
    sb = synthesize_burst(scene, a.frames, 2, psf=1.0, noise_sigma=0.005, bits=8, margin=0, generator=g)
    frames, truth = sb.frames[0], sb.hr[0]
    del scene, sb
    stage = None if a.stage == "pipeline" else _capture(a.stage, frames)
    rows, outs = [], {}
    for rep in range(a.reps):
        for which, env in (("A", "0"), ("B", "1")):
            os.environ[HEAP_REUSE_ENV] = env
            reset = _reset_peak_rss()
            f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
            prof = cProfile.Profile(time.process_time) if a.profile else None
            t0, c0 = time.perf_counter(), time.process_time()
            if prof is not None:
                prof.enable()
            if stage is None:
                res = enhance_burst(frames, 2, generator=torch.Generator().manual_seed(0))
                image = res.image
            else:
                with reuse_freed_memory():  # a no-op in A (SRTORCH_HEAP_REUSE=0)
                    res = stage()
                image = res.sr.x[0] if a.stage == "sr" else None
            if prof is not None:
                prof.disable()
            row = {
                "variant": which, "heap_reuse": env == "1" and heap_reuse_available(), "rep": rep,
                "stage": a.stage, "wall_s": round(time.perf_counter() - t0, 3),
                "cpu_s": round(time.process_time() - c0, 3),
                "minor_faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0,
                "peak_rss_gib": _peak_rss_gib() if reset else None, "load_avg": os.getloadavg(),
            }  # fmt: skip
            if stage is None:
                row["stages_s"] = {k: round(v, 3) for k, v in res.timings.items()}
                row["psnr_db"] = round(float(psnr(image[None], truth[None], border=8)), 4)
                row["path"] = (res.path_choice or {}).get("path")
            if prof is not None:
                row["profile_top"] = _top(prof, a.profile, row["cpu_s"])
            if image is not None:
                outs.setdefault(which, image)
            rows.append(row)
            print(json.dumps(row), flush=True)
            del res
    os.environ.pop(HEAP_REUSE_ENV, None)
    cmp = None
    if outs:
        A, B = outs["A"].double(), outs["B"].double()
        cmp = {"equal": bool(torch.equal(outs["A"], outs["B"])), "max_abs": float((A - B).abs().max())}
    keys = ("wall_s", "cpu_s")
    best = {w: {k: min(r[k] for r in rows if r["variant"] == w) for k in keys} for w in "AB"}
    med = {
        w: {k: sorted(r[k] for r in rows if r["variant"] == w)[(a.reps - 1) // 2] for k in keys} for w in "AB"
    }
    out = {
        "size": a.size, "frames": a.frames, "threads": a.threads, "reps": a.reps, "stage": a.stage,
        "rows": rows,
        "outputs": cmp, "min": best, "median": med,
        "cpu_ratio_B_over_A": round(best["B"]["cpu_s"] / best["A"]["cpu_s"], 3),
        "wall_ratio_B_over_A": round(best["B"]["wall_s"] / best["A"]["wall_s"], 3),
        "meta": run_metadata(),
    }  # fmt: skip
    summary = ("outputs", "min", "median", "cpu_ratio_B_over_A", "wall_ratio_B_over_A")
    print(json.dumps({k: out[k] for k in summary}))
    save_json(a.name or f"heap_reuse_ab_{a.stage}_{a.size}_t{a.threads}", out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
