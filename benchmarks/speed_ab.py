"""Same-process A/B timing of the session-7 speed changes (issues 8 / 14 and 15).

``A`` is the code of a baseline tree (``--base``, default ``/work/main``): the functions this
session changed are loaded from that tree's files and patched in; ``B`` is this tree. Runs
alternate A, B, A, B ... in one process (same data, same load), one ``torch`` thread count
(``--threads``), and compare the outputs (``torch.equal``, max abs difference, PSNR between
them). Cases: ``pipeline`` (``enhance_burst`` defaults on the ``srtorch bench`` burst:
8 frames, ``--size`` LR, x2) and ``handheld`` (``benchmarks.handheld_speed``'s stages:
``register_burst`` + ``align_local`` + ``merge_Wronski2019``).

Run:  python -m benchmarks.speed_ab --case pipeline --size 1000 --reps 2 --threads 1
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import time
from pathlib import Path

import torch

from benchmarks.common import run_metadata, save_json

#: (module, attribute, file under the base tree): the functions this session changed
PATCHES = [
    ("srtorch.operators.functional.warp", "homography_grid", "srtorch/operators/functional/warp.py"),
    ("srtorch.operators.warp", "homography_grid", "srtorch/operators/functional/warp.py"),
    ("srtorch.operators.warp", "warp_adjoint_chunks", "srtorch/operators/functional/warp.py"),
    ("srtorch.operators.functional.warp", "warp_adjoint_chunks", "srtorch/operators/functional/warp.py"),
    ("srtorch.pipelines.robust", "reference_difference_weights", "srtorch/pipelines/robust.py"),
    ("srtorch.solvers.frontdoor", "coverage_mask", "srtorch/solvers/frontdoor.py"),
    ("srtorch.solvers", "coverage_mask", "srtorch/solvers/frontdoor.py"),
]


def _load(base: str, rel: str, tag: str):
    spec = importlib.util.spec_from_file_location(f"_ab_{tag}", str(Path(base) / rel))
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class Variant:
    """Swap the patched attributes between this tree's (``B``) and the base tree's (``A``)."""

    def __init__(self, base: str) -> None:
        self.new, self.old = {}, {}
        cache: dict[str, object] = {}
        for modname, attr, rel in PATCHES:
            mod = importlib.import_module(modname)
            if rel not in cache:
                cache[rel] = _load(base, rel, rel.replace("/", "_").replace(".", "_"))
            self.new[(modname, attr)] = getattr(mod, attr)
            self.old[(modname, attr)] = getattr(cache[rel], attr)

        self.cpu: dict[str, float] = {}  # process CPU seconds inside the patched functions (nested included)
        self.new = {k: self._timed(k[1], f) for k, f in self.new.items()}
        self.old = {k: self._timed(k[1], f) for k, f in self.old.items()}

    def _timed(self, name: str, f):
        def wrapped(*args, **kwargs):
            c = time.process_time()
            try:
                return f(*args, **kwargs)
            finally:
                self.cpu[name] = self.cpu.get(name, 0.0) + time.process_time() - c

        return wrapped

    def use(self, which: str) -> None:
        src = self.old if which == "A" else self.new
        for (modname, attr), f in src.items():
            setattr(importlib.import_module(modname), attr, f)
        self.cpu = {}


def pipeline_case(size: int):
    from srtorch.cli.bench import synthetic_scene
    from srtorch.pipelines.burst_sr import enhance_burst
    from srtorch.synth import synthesize_burst

    g = torch.Generator().manual_seed(0)
    scene = synthetic_scene((2 * size, 2 * size), generator=g)
    sb = synthesize_burst(scene, 8, 2, psf=1.0, noise_sigma=0.005, bits=8, margin=0, generator=g)
    frames = sb.frames[0]

    def run():
        res = enhance_burst(frames, 2, generator=torch.Generator().manual_seed(0))
        return res.image, {k: round(v, 3) for k, v in res.timings.items()}

    return run


def handheld_case(size: int):
    from benchmarks.handheld_speed import make_frames
    from srtorch.registration import align_local, register_burst
    from srtorch.solvers.wronski2019 import merge_Wronski2019

    frames, _ = make_frames(8, size * size / 1e6)

    def run():
        t = {}
        t0 = time.perf_counter()
        reg = register_burst(frames, reference=0, generator=torch.Generator().manual_seed(0))
        t1 = time.perf_counter()
        flow = align_local(frames, 0, H_ref_src=reg.H_ref_src.float()).flow_src_ref
        t2 = time.perf_counter()
        out = merge_Wronski2019(frames, 2, flow=flow)
        t3 = time.perf_counter()
        t.update(registration=round(t1 - t0, 3), align=round(t2 - t1, 3), merge=round(t3 - t2, 3))
        return out.image, t

    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=("pipeline", "handheld"), default="pipeline")
    ap.add_argument("--size", type=int, default=1000, help="LR side (default 1000: 1 MP)")
    ap.add_argument("--reps", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--base", default="/work/main", help="baseline tree (A): e.g. the branch point, unpacked")
    ap.add_argument("--name", default=None)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    var = Variant(a.base)
    run = (pipeline_case if a.case == "pipeline" else handheld_case)(a.size)
    rows, outs = [], {}
    for rep in range(a.reps):
        for which in ("A", "B"):
            var.use(which)
            t0, c0 = time.perf_counter(), time.process_time()
            img, stages = run()
            row = {"variant": which, "rep": rep, "wall_s": round(time.perf_counter() - t0, 3),
                   "cpu_s": round(time.process_time() - c0, 3), "stages_s": stages,
                   "patched_cpu_s": {k: round(v, 3) for k, v in var.cpu.items()},
                   "load_avg": os.getloadavg()}  # fmt: skip
            outs.setdefault(which, img)
            rows.append(row)
            print(json.dumps(row), flush=True)
    A, B = outs["A"].double(), outs["B"].double()
    mse = float((A - B).square().mean())
    psnr = float("inf") if mse == 0 else 10 * torch.log10(torch.tensor(1.0 / mse)).item()
    cmp = {"equal": bool(torch.equal(outs["A"], outs["B"])), "max_abs": float((A - B).abs().max()),
           "psnr_A_vs_B_db": psnr}  # fmt: skip
    best = {w: {k: min(r[k] for r in rows if r["variant"] == w) for k in ("wall_s", "cpu_s")} for w in "AB"}
    out = {"case": a.case, "size": a.size, "threads": a.threads, "rows": rows, "outputs": cmp, "min": best,
           "cpu_ratio_B_over_A": round(best["B"]["cpu_s"] / best["A"]["cpu_s"], 3),
           "base": a.base, "patched": [f"{m}.{x}" for m, x, _ in PATCHES],
           "meta": run_metadata()}  # fmt: skip
    print(json.dumps({"outputs": cmp, "min": best, "cpu_ratio_B_over_A": out["cpu_ratio_B_over_A"]}))
    save_json(a.name or f"speed_ab_{a.case}_{a.size}_t{a.threads}_s7", out)


if __name__ == "__main__":
    sys.exit(main())
