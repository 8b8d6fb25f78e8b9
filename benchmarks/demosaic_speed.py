"""Demosaicking speed: srtorch POCS methods vs colour-demosaicing's Menon 2007, same process.

For every Kodak image (RGGB mosaic, float32 for srtorch, float64 for colour-demosaicing, as in
``benchmarks.demosaic_kodak``) the methods are called one after the other (interleaved, so load
changes hit all of them alike) with 1 thread and then with 2 threads (torch); wall time and
process CPU time are summed and divided by the megapixels. CPSNR (8-bit, 10-px border) is
reported too, so quality and speed come from the same calls. colour-demosaicing is numpy/scipy:
its thread count is what the BLAS/OpenMP environment gives (it does no multi-threaded work).

Run: ``python -m benchmarks.demosaic_speed`` (all 24 images; ``--images N`` for a subset,
``--threads 1 2`` for the thread counts). JSON: ``benchmarks/results/demosaic_speed.json``.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from benchmarks.common import data_root, run_metadata, save_json
from benchmarks.demosaic_kodak import cpsnr8


def _strips_everywhere(fn):
    """``fn()`` with RI / MLRI in strips at any thread count (off by default; for a quiet verdict)."""
    from srtorch.demosaic import kiku2013

    old = kiku2013.STRIPS_AT_ANY_THREADS
    kiku2013.STRIPS_AT_ANY_THREADS = True
    try:
        return fn()
    finally:
        kiku2013.STRIPS_AT_ANY_THREADS = old


def main(argv=None) -> dict:
    import colour_demosaicing as cd
    import cv2

    from srtorch.demosaic import demosaic, mosaic

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=24)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--name", default="demosaic_speed")
    ap.add_argument(
        "--skip", nargs="+", default=(), help="leave out the srtorch rows whose name contains these"
    )
    args = ap.parse_args(argv)
    torch.set_grad_enabled(False)
    files = sorted((data_root() / "kodak24").glob("kodim*.png"))[: args.images]
    methods = {
        "srtorch gevrekci2009 (default: zhang2005 init, dissertation parameters)": (
            lambda z: demosaic(z, "RGGB", method="gevrekci2009")
        ),
        "srtorch gunturk2002 (default)": lambda z: demosaic(z, "RGGB", method="gunturk2002"),
        "srtorch zhang2005": lambda z: demosaic(z, "RGGB", method="zhang2005"),
        "srtorch kiku2013 (RI)": lambda z: demosaic(z, "RGGB", method="kiku2013"),
        "srtorch kiku2014 (MLRI)": lambda z: demosaic(z, "RGGB", method="kiku2014"),
        "srtorch kiku2014 (MLRI, strips at any thread count)": lambda z: _strips_everywhere(
            lambda: demosaic(z, "RGGB", method="kiku2014")
        ),
        "srtorch monno2015 (ARI)": lambda z: demosaic(z, "RGGB", method="monno2015"),
        "colour-demosaicing Menon2007": None,
    }
    methods = {k: v for k, v in methods.items() if v is None or not any(s in k for s in args.skip)}
    out: dict = {"images": [f.name for f in files], "by_threads": {}}
    for nt in args.threads:
        torch.set_num_threads(nt)
        cv2.setNumThreads(nt)
        load0 = os.getloadavg()
        wall = dict.fromkeys(methods, 0.0)
        cpu = dict.fromkeys(methods, 0.0)
        psnr = {k: [] for k in methods}
        mp = 0.0
        demosaic(torch.rand(1, 1, 64, 64), "RGGB", method="gevrekci2009")  # warm-up
        for f in files:
            rgb8 = cv2.imread(str(f))[:, :, ::-1].copy()
            mp += rgb8.shape[0] * rgb8.shape[1] / 1e6
            z = mosaic(torch.from_numpy(rgb8 / 255.0).permute(2, 0, 1)[None].float(), "RGGB")
            cfa = z[0, 0].double().numpy()
            for k, fn in methods.items():
                t0, c0 = time.perf_counter(), time.process_time()
                res = cd.demosaicing_CFA_Bayer_Menon2007(cfa, "RGGB") if fn is None else fn(z)
                wall[k] += time.perf_counter() - t0
                cpu[k] += time.process_time() - c0
                res = res if fn is None else res[0].permute(1, 2, 0).double().numpy()
                psnr[k].append(cpsnr8(res, rgb8))
        ref_w, ref_c = wall["colour-demosaicing Menon2007"], cpu["colour-demosaicing Menon2007"]
        rows = {
            k: {
                "cpsnr_db": float(np.mean(psnr[k])),
                "wall_s_per_mp": wall[k] / mp,
                "cpu_s_per_mp": cpu[k] / mp,
                "speed_vs_menon_wall": ref_w / wall[k],
                "speed_vs_menon_cpu": ref_c / cpu[k],
            }
            for k in methods
        }
        load1 = os.getloadavg()
        out["by_threads"][str(nt)] = {"rows": rows, "load_average_start": load0, "load_average_end": load1}
        print(f"\nthreads={nt}, {len(files)} Kodak images, load average {load0[0]:.1f} -> {load1[0]:.1f}")
        print("| method | CPSNR dB | wall s/MP | CPU s/MP | speed vs Menon (wall) | speed vs Menon (CPU) |")
        print("|---|---:|---:|---:|---:|---:|")
        for k, r in rows.items():
            print(
                f"| {k} | {r['cpsnr_db']:.2f} | {r['wall_s_per_mp']:.3f} | {r['cpu_s_per_mp']:.3f} |"
                f" {r['speed_vs_menon_wall']:.2f}x | {r['speed_vs_menon_cpu']:.2f}x |"
            )
        out["metadata"] = run_metadata()
        print(f"\nwrote {save_json(args.name, out)}", flush=True)  # after every thread count
    return out


if __name__ == "__main__":
    main()
