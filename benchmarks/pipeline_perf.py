"""Whole-pipeline performance: time per stage, throughput, peak memory, scaling (issue 8, item 5).

Every case runs ``python -m srtorch bench ... --json`` in its own process, so
that the peak RSS (``ru_maxrss``, a process high-water mark) belongs to that
case alone. The pipeline is :func:`srtorch.pipelines.burst_sr.enhance_burst`
with its defaults (feature registration, photometric detection, hat certainty,
IRLS robust weights, steepest descent ``sd``) on a synthetic burst made from a
mirror-tiled Kodak image (sub-pixel homographies, PSF sigma 1 LR px, noise
0.005, 8-bit).

Cases:

* default: frame scaling (2, 4, 8 frames at 256x256) and pixel scaling
  (8 frames at 256x256, 512x512) at x2, plus the 1 MP target case
  (8 x 1000x1000, target < 30 s on 2 cores).
* ``--quick``: only the small cases (no 1 MP target).
* ``--target``: only the 1 MP target case (own JSON, ``pipeline_perf_target``).
* ``--full``: also the 12 MP x 8-frame case (4000x3000, tiled; target: completes
  within 24 GiB peak RSS). Long on 2 cores.
* ``--baseline``: every case also with ``--method sd`` (the dissertation's steepest
  descent, the pipeline default before 2026-12-13 session 3), right after the default
  run, for a same-machine before/after (time ratio, PSNR difference).

Every row also gives the quality gate (PSNR against the synthetic ground truth, and
bicubic's) and the operator pairs (``A`` + ``A_adjoint`` calls / 2).

Usage::

    python -m benchmarks.pipeline_perf [--quick | --full | --target] [--baseline] [--timeout S]
                                       [--device cuda]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.common import ROOT, save_json

SMALL = [(2, 256, 256), (4, 256, 256), (8, 256, 256), (8, 512, 512)]
TARGET = [(8, 1000, 1000)]
FULL = [(8, 4000, 3000)]


def run_case(
    frames: int, w: int, h: int, scale: int, *, timeout: float, device: str, extra: list[str]
) -> dict:
    """One ``srtorch bench`` process; returns its JSON (or the failure)."""
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "r.json"
        cmd = [
            sys.executable,
            "-m",
            "srtorch",
            "bench",
            "-q",
            "--frames",
            str(frames),
            "--size",
            f"{w}x{h}",
            "--scale",
            str(scale),
            "--device",
            device,
            "--json",
            str(out),
            *extra,
        ]
        t0 = time.perf_counter()
        try:
            p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return {
                "frames": frames,
                "lr_size_hw": [h, w],
                "status": f"timeout after {timeout:.0f} s",
                "command": " ".join(cmd[1:]),
            }
        wall = time.perf_counter() - t0
        if p.returncode != 0 or not out.exists():
            return {
                "frames": frames,
                "lr_size_hw": [h, w],
                "status": f"failed (rc {p.returncode})",
                "stderr": p.stderr[-2000:],
                "command": " ".join(cmd[1:]),
            }
        r = json.loads(out.read_text())
        r["status"] = "ok"
        r["process_wall_s"] = round(wall, 2)
        r["command"] = "python " + " ".join(cmd[1:-2])
        return r


HEADER = (
    "| frames | LR size | method | registration s | SR s | total wall s | cpu s | input MP/s | peak RSS GiB "
    "| operator pairs | PSNR dB (bicubic) | status |\n|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def _row(r: dict) -> str:
    h, w = r["lr_size_hw"]
    if r.get("status") != "ok":
        dash = " - |" * 8
        return f"| {r['frames']} | {w}x{h} | {r.get('method', '-')} |{dash} {r['status']} |"
    st = r["stages_s"]
    reg, sr = st.get("registration", 0), st.get("sr", st.get("sr_hdr", 0))
    rss = r["peak_rss_bytes"] / 2**30
    q = r.get("quality") or {}
    qs = f"{q['psnr_db']:.2f} ({q['bicubic_psnr_db']:.2f})" if q else "-"
    return (
        f"| {r['frames']} | {w}x{h} | {r.get('method')} | {reg:.1f} | {sr:.1f} | "
        f"{r['total_s']:.1f} | {r['cpu_s']:.1f} | {r['input_mp_per_s']:.3f} | {rss:.2f} | "
        f"{r.get('operator_pairs', '-')} | {qs} | ok (tiles: {r.get('tiles') or 0}) |"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="small cases only")
    g.add_argument("--full", action="store_true", help="also the 12 MP x 8 case")
    g.add_argument(
        "--target",
        action="store_true",
        help="only the 1 MP target case (JSON: results/pipeline_perf_target.json)",
    )
    ap.add_argument(
        "--baseline", action="store_true", help="also run every case with --method sd (before/after)"
    )
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--timeout", type=float, default=1800.0, help="seconds per case (default 1800)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="more `srtorch bench` options")
    a = ap.parse_args(argv)
    cases = TARGET if a.target else SMALL + ([] if a.quick else TARGET) + (FULL if a.full else [])
    results = []
    baseline = []
    print(HEADER, flush=True)
    for n, w, h in cases:
        r = run_case(n, w, h, a.scale, timeout=a.timeout, device=a.device, extra=a.extra)
        results.append(r)
        print(_row(r), flush=True)
        if a.baseline:
            b = run_case(
                n, w, h, a.scale, timeout=a.timeout, device=a.device, extra=[*a.extra, "--method", "sd"]
            )
            b["method"] = b.get("method", "sd")
            baseline.append(b)
            print(_row(b), flush=True)
            if r.get("status") == "ok" and b.get("status") == "ok":
                sr_r, sr_b = r["stages_s"].get("sr", 0), b["stages_s"].get("sr", 0)
                d = r["quality"]["psnr_db"] - b["quality"]["psnr_db"] if "quality" in r else float("nan")
                print(
                    f"  -> sd / default: SR stage {sr_b / max(sr_r, 1e-9):.2f}x, "
                    f"total {b['total_s'] / r['total_s']:.2f}x, "
                    f"cpu {b['cpu_s'] / r['cpu_s']:.2f}x, PSNR {d:+.2f} dB",
                    flush=True,
                )
    payload = {
        "load_average": os.getloadavg(),
        "note": "machine shared with other jobs: wall times are contended; cpu_s is the process CPU time",
        "cases": results,
    }
    if a.baseline:
        payload["baseline_sd"] = baseline
    path = save_json("pipeline_perf_target" if a.target else "pipeline_perf", payload)
    print(f"saved {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
