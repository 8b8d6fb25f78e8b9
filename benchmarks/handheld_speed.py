"""Speed and memory of the hand-held path (issue 15): global registration + local alignment + merge.

One command, JSON on stdout (and ``benchmarks/results/<name>.json``): every case runs in a fresh
subprocess (its peak RSS is its own, ``resource.getrusage(RUSAGE_SELF).ru_maxrss`` at the end),
at each thread count asked for. A case is ``N`` frames of ``MP`` megapixels (square, RGB
float32), ×2, through the stages of ``method="handheld"`` with local alignment:

  * ``registration``: :func:`srtorch.registration.register_burst` (global homographies; skipped
    with ``--given-h``, which passes the generator's own);
  * ``align``: :func:`srtorch.registration.align_local` on top of them;
  * ``merge``: :func:`srtorch.solvers.wronski2019.merge_Wronski2019` with ``flow=``.

Frames: a smooth random RGB image (bicubic upsampling of uniform noise, features at 8 px)
cropped at integer offsets ``(k mod 3, k div 3)`` plus a sub-pixel shift (bilinear,
``k * (0.13, -0.07)`` px), noise σ 0.01. Process CPU time and wall time per stage.

The physical floor: one pass over the burst reads the ``N × 3 × h × w`` float32 frames and writes
the ``3 × F h × F w`` result; at the bandwidth of a large ``torch`` copy on this machine
(``bandwidth_gbs``, measured at each thread count in this process) that is the time below
which no implementation that touches every sample once can go.

Run:  python -m benchmarks.handheld_speed                          (grid + 12 MP x 8, 1 and 2 threads)
      python -m benchmarks.handheld_speed --cases 8x1 --threads 2  (one case)
      python -m benchmarks.handheld_speed --cases 8x12 --given-h   (12 MP x 8 memory)
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time

import torch

from benchmarks.common import run_metadata, save_json

GRID = ["2x0.25", "4x0.25", "8x0.25", "2x1", "4x1", "8x1", "8x0.5", "8x2"]


def make_frames(n: int, mp: float, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """``(N, 3, s, s)`` frames and their true ``H_ref_src`` ``(N, 3, 3)`` (translations)."""
    g = torch.Generator().manual_seed(seed)
    side = int(round((mp * 1e6) ** 0.5))
    base = torch.rand(1, 3, side // 8 + 2, side // 8 + 2, generator=g)
    img = torch.nn.functional.interpolate(
        base, size=(side + 8, side + 8), mode="bicubic", align_corners=False
    )
    frames = torch.empty(n, 3, side, side)
    H = torch.eye(3).repeat(n, 1, 1)
    for k in range(n):
        ox, oy = k % 3, k // 3
        sx, sy = 0.13 * k, -0.07 * k + (0.5 if k else 0.0)  # sub-pixel part, bilinear
        sx, sy = sx - math.floor(sx), sy - math.floor(sy)
        crop = img[:, :, oy : oy + side + 1, ox : ox + side + 1]
        fr = (1 - sx) * (1 - sy) * crop[..., :-1, :-1] + sx * (1 - sy) * crop[..., :-1, 1:]
        fr = fr + (1 - sx) * sy * crop[..., 1:, :-1] + sx * sy * crop[..., 1:, 1:]
        frames[k] = fr[0]
        # frame k pixel p shows image point p + (ox + sx, oy + sy); the reference (k = 0) shows p + (0, 0.0)
        H[k, 0, 2] = ox + sx
        H[k, 1, 2] = oy + sy
    frames.add_(0.01 * torch.randn(frames.shape, generator=g)).clamp_(0, 1)
    return frames, H


def run_case(n: int, mp: float, threads: int, given_h: bool, tile_pixels: int | None) -> dict:
    from srtorch.registration import align_local, register_burst
    from srtorch.solvers.wronski2019 import merge_Wronski2019

    torch.set_num_threads(threads)
    frames, H_true = make_frames(n, mp)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    row: dict = {"frames": n, "mp": frames.shape[-1] * frames.shape[-2] / 1e6, "threads": threads,
                 "given_h": given_h}  # fmt: skip
    t0, c0 = time.perf_counter(), time.process_time()
    if given_h:
        H = H_true
    else:
        reg = register_burst(frames, reference=0, generator=torch.Generator().manual_seed(0))
        H = reg.H_ref_src.float()
        row["registered"] = int(reg.valid.sum())  # of N, the reference included
        row["registration_max_err_px"] = float((H[:, :2, 2] - H_true[:, :2, 2]).abs().max())
    t1, c1 = time.perf_counter(), time.process_time()
    al = align_local(frames, 0, H_ref_src=H)
    flow = al.flow_src_ref
    del al
    t2, c2 = time.perf_counter(), time.process_time()
    out = merge_Wronski2019(frames, 2, flow=flow, tile_pixels=tile_pixels)
    t3, c3 = time.perf_counter(), time.process_time()
    row.update({
        "cpu_registration": c1 - c0, "cpu_align": c2 - c1, "cpu_merge": c3 - c2, "cpu_total": c3 - c0,
        "wall_registration": t1 - t0, "wall_align": t2 - t1, "wall_merge": t3 - t2, "wall_total": t3 - t0,
        "out_finite": bool(torch.isfinite(out.image).all()),
        "rss_after_frames_gib": rss0,
        "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "load_avg": os.getloadavg(),
    })  # fmt: skip
    return row


def bandwidth_gbs(threads: int) -> float:
    """Best of 5 ``torch.add`` over 256 MiB arrays (2 reads + 1 write), GB/s."""
    torch.set_num_threads(threads)
    x = torch.ones(64 * 2**20)
    y = torch.ones_like(x)
    z = torch.empty_like(x)
    best = 1e9
    for _ in range(5):
        t0 = time.perf_counter()
        torch.add(x, y, out=z)
        best = min(best, time.perf_counter() - t0)
    return 3 * x.numel() * 4 / best / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--cases", nargs="*", default=[*GRID, "8x12"], help="NxMP, e.g. 8x1 (default: grid + 8x12)"
    )
    ap.add_argument("--threads", nargs="*", type=int, default=[1, 2])
    ap.add_argument(
        "--given-h", action="store_true", help="skip register_burst: the generator's homographies"
    )
    ap.add_argument("--tile-pixels", type=int, default=None,
                    help="merge band size (output pixels; default: the merge's own)")  # fmt: skip
    ap.add_argument("--one", default="", help=argparse.SUPPRESS)
    ap.add_argument("--name", default="handheld_speed_s6")
    a = ap.parse_args()
    if a.one:  # child: n, mp, threads
        n, mp, th = a.one.split(",")
        print(json.dumps(run_case(int(n), float(mp), int(th), a.given_h, a.tile_pixels)))
        return
    rows = []
    for th in a.threads:
        for case in a.cases:
            n, mp = case.split("x")
            cmd = [sys.executable, "-m", "benchmarks.handheld_speed", "--one", f"{n},{mp},{th}"]
            cmd += (["--given-h"] if a.given_h else []) + ([] if a.tile_pixels is None else
                                                           ["--tile-pixels", str(a.tile_pixels)])  # fmt: skip
            env = {**os.environ, "OMP_NUM_THREADS": str(th)}
            r = subprocess.run(cmd, capture_output=True, text=True, env=env)
            if r.returncode != 0:
                row = {"case": case, "threads": th, "error": (r.stderr.strip().splitlines() or ["?"])[-1]}
            else:
                row = json.loads(r.stdout.strip().splitlines()[-1])
            rows.append(row)
            print(
                json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in row.items()}),
                flush=True,
            )
    bw = {th: bandwidth_gbs(th) for th in a.threads}
    floor = {}
    for row in rows:
        if "error" in row:
            continue
        px = row["mp"] * 1e6
        nbytes = 4 * (row["frames"] * 3 * px + 3 * 4 * px)
        secs = {f"s_at_{t}_threads": nbytes / (bw[t] * 1e9) for t in bw}
        floor[f"{row['frames']}x{row['mp']:.2f}"] = {"bytes_per_pass": nbytes, **secs}
    out = {"rows": rows, "bandwidth_gbs": bw, "floor": floor, "args": vars(a), "meta": run_metadata(),
           "load_avg_end": os.getloadavg()}  # fmt: skip
    save_json(a.name, out)
    print(json.dumps({"bandwidth_gbs": bw, "floor": floor}))


if __name__ == "__main__":
    main()
