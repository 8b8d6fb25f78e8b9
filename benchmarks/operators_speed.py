"""Speed of the burst operator ``A = D C W_k`` and its exact adjoint on the CPU (or GPU).

Default: an 8-frame burst on a 1000 x 1000 HR grid (1 MP), RGB, ×2, Gaussian PSF
σ = 1 LR px (13 x 13 on the HR grid) and σ = 0.5 LR px (7 x 7). Timed: ``A`` and
``A_adjoint`` with the cached sampling grid (what a solver iteration costs), the
first call (grid built), and three peers in the same process:

* the one-pass layout used before 2026-12 (all frames in one ``grid_sample`` batch
  item, which ``grid_sample`` runs on one thread);

* forward: kornia ``warp_perspective`` per frame + ``filter2d`` + slicing (same map);
* adjoint: the generic autograd adjoint (``torch.func.vjp`` of our ``A``), the
  approach of deepinv's ``adjoint_function``.

Run: ``python -m benchmarks.operators_speed [--size 1000] [--frames 8] [--repeats 5] [--threads N]``.

Pair mode (session 3): ``python -m benchmarks.operators_speed --pair-sizes 2000,512 [--pair-threads 1,2]``
times one solver iteration's operator pair ``A x`` + ``A_adjoint y`` (8 frames, RGB, x2, Gaussian PSF
σ = 2 HR px, 13 x 13, float32) with the blur as banded 1-D products (``blur_method="auto"``, the
default since 2026-12-13) against the depthwise convolution (``blur_method="conv"``, before), the two
interleaved in the same process, for each torch thread count; wall and process CPU time, medians.
JSON: ``benchmarks/results/operators_pair_speed.json``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from benchmarks.common import save_json, time_call


def cpu_time(fn, repeats: int) -> float:
    """Median process CPU seconds of ``fn()`` (robust to other processes sharing the cores;
    with T threads it counts up to T x the wall time of an idle machine)."""
    fn()
    ts = []
    for _ in range(repeats):
        t0 = time.process_time()
        fn()
        ts.append(time.process_time() - t0)
    return statistics.median(ts)


def bench_one(sigma_lr: float, H, x, F: int, repeats: int, dev) -> dict:
    import kornia

    from srtorch.operators import burst_operator, gaussian_psf
    from srtorch.operators import warp as warp_mod
    from srtorch.operators.functional.blur import blur_decimate, blur_decimate_adjoint
    from srtorch.operators.functional.warp import warp_adjoint_with_grid, warp_with_grid

    n, S = H.shape[0], x.shape[-1]
    psf = gaussian_psf(sigma_lr * F, device=dev)
    op = burst_operator(H, F, psf, (S, S))
    with torch.no_grad():
        y = op.A(x)

        def first_call():
            warp_mod._GRIDS.clear()  # operators for the same H share a grid: force a build
            return burst_operator(H, F, psf, (S, S)).A(x)

        t_first = time_call(first_call, repeats=1, warmup=0, device=dev)
        t_a = time_call(lambda: op.A(x), repeats=repeats, device=dev)
        t_at = time_call(lambda: op.A_adjoint(y), repeats=repeats, device=dev)
        cpu_a = cpu_time(lambda: op.A(x), repeats) if dev.type == "cpu" else None
        cpu_at = cpu_time(lambda: op.A_adjoint(y), repeats) if dev.type == "cpu" else None
        # the one-pass layout used before 2026-12 (all frames in one grid_sample batch item,
        # so one thread; the adjoint copies the frames to zero the identity frame)
        grid, ident = op.warp.grid(x.dtype, x.device)

        def one_pass_A():
            z = warp_with_grid(x, grid, n, ident, channel_major=True)
            return blur_decimate(z, psf, F).transpose(1, 2).contiguous()

        def one_pass_At():
            return warp_adjoint_with_grid(blur_decimate_adjoint(y, psf, F, (S, S)), grid, (S, S), ident)

        assert torch.allclose(one_pass_A(), y, atol=1e-5)
        t_a1 = time_call(one_pass_A, repeats=repeats, device=dev)
        t_at1 = time_call(one_pass_At, repeats=repeats, device=dev)
        cpu_a1 = cpu_time(one_pass_A, repeats) if dev.type == "cpu" else None
        cpu_at1 = cpu_time(one_pass_At, repeats) if dev.type == "cpu" else None
        Hinv = torch.linalg.inv(op.warp.H_ref_src[0])

        def kornia_fwd():
            out = []
            for k in range(n):
                w = kornia.geometry.transform.warp_perspective(x, Hinv[k : k + 1], (S, S), align_corners=True)
                out.append(kornia.filters.filter2d(w, psf[None], border_type="constant")[..., ::F, ::F])
            return torch.stack(out, 1)

        t_k = time_call(kornia_fwd, repeats=max(2, repeats // 2), device=dev)
    x0 = torch.zeros_like(x)

    def vjp_adjoint():
        _, f = torch.func.vjp(op.A, x0)
        return f(y)[0]

    t_vjp = time_call(vjp_adjoint, repeats=max(2, repeats // 2), device=dev)
    return {
        "sigma_lr": sigma_lr,
        "psf": list(psf.shape),
        "A_s": t_a,
        "A_adjoint_s": t_at,
        "A_first_call_s": t_first,
        "A_cpu_s": cpu_a,
        "A_adjoint_cpu_s": cpu_at,
        "one_pass_A_s": t_a1,
        "one_pass_A_adjoint_s": t_at1,
        "one_pass_A_cpu_s": cpu_a1,
        "one_pass_A_adjoint_cpu_s": cpu_at1,
        "one_pass_over_A": t_a1["median_s"] / t_a["median_s"],
        "one_pass_over_A_adjoint": t_at1["median_s"] / t_at["median_s"],
        "kornia_forward_s": t_k,
        "vjp_adjoint_s": t_vjp,
        "kornia_over_A": t_k["median_s"] / t_a["median_s"],
        "vjp_over_A_adjoint": t_vjp["median_s"] / t_at["median_s"],
    }


def bench_pair(S: int, n: int, F: int, threads: int, repeats: int) -> dict:
    """Median wall / CPU seconds of ``A x`` + ``A_adjoint y``, conv vs banded blur, interleaved."""
    from srtorch.operators import burst_operator, gaussian_psf
    from srtorch.synth import random_homographies

    torch.set_num_threads(threads)
    g = torch.Generator().manual_seed(0)
    H = random_homographies(n, (S // F, S // F), generator=g, dtype=torch.float32)[0]
    x = torch.rand(1, 3, S, S, generator=g)
    psf = gaussian_psf(2.0)
    ops = {m: burst_operator(H, F, psf, (S, S), blur_method=m) for m in ("conv", "auto")}
    times: dict[str, list[tuple[float, float]]] = {m: [] for m in ops}
    out = {}
    with torch.no_grad():
        y = ops["conv"].A(x)
        for m, op in ops.items():  # warm-up (grids, banded matrices)
            out[m] = (op.A(x), op.A_adjoint(y))
        for _ in range(repeats):
            for m, op in ops.items():
                w0, c0 = time.perf_counter(), time.process_time()
                op.A(x)
                op.A_adjoint(y)
                times[m].append((time.perf_counter() - w0, time.process_time() - c0))
    a0, b0 = out["conv"]
    a1, b1 = out["auto"]
    row = {"hr_size": S, "frames": n, "threads": threads, "repeats": repeats}
    for m, v in times.items():
        row[f"{m}_wall_s"] = statistics.median(w for w, _ in v)
        row[f"{m}_cpu_s"] = statistics.median(c for _, c in v)
    row["wall_ratio_conv_over_auto"] = row["conv_wall_s"] / row["auto_wall_s"]
    row["cpu_ratio_conv_over_auto"] = row["conv_cpu_s"] / row["auto_cpu_s"]
    row["rel_diff_A"] = float((a1 - a0).norm() / a0.norm())
    row["rel_diff_A_adjoint"] = float((b1 - b0).norm() / b0.norm())
    return row


def main_pair(args) -> int:
    import os

    rows = []
    for S in (int(v) for v in args.pair_sizes.split(",")):
        for th in (int(v) for v in args.pair_threads.split(",")):
            load0 = os.getloadavg()[0]
            r = bench_pair(S, args.frames, args.scale, th, args.repeats)
            r["load_1min_before_after"] = [load0, os.getloadavg()[0]]
            rows.append(r)
            print(
                f"HR {S}x{S} x{args.frames} frames, {th} thread(s): pair conv {r['conv_wall_s']:.3f}s wall "
                f"/ {r['conv_cpu_s']:.3f}s CPU, banded {r['auto_wall_s']:.3f}s / {r['auto_cpu_s']:.3f}s; "
                f"conv/banded wall {r['wall_ratio_conv_over_auto']:.2f}x, "
                f"CPU {r['cpu_ratio_conv_over_auto']:.2f}x; "
                f"rel. diff A {r['rel_diff_A']:.1e}, A^T {r['rel_diff_A_adjoint']:.1e}; "
                f"load {r['load_1min_before_after'][0]:.1f}->{r['load_1min_before_after'][1]:.1f}",
                flush=True,
            )
    out = save_json(
        "operators_pair_speed", {"config": {"scale": args.scale, "psf_sigma_hr": 2.0}, "rows": rows}
    )
    print(f"wrote {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=1000, help="HR size (square)")
    p.add_argument("--frames", type=int, default=8)
    p.add_argument("--scale", type=int, default=2)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--device", default="cpu")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: leave the default)")
    p.add_argument(
        "--pair-sizes", default="", help="pair mode: HR sizes, e.g. 2000,512 (conv vs banded blur)"
    )
    p.add_argument("--pair-threads", default="1,2", help="pair mode: torch thread counts")
    args = p.parse_args(argv)
    if args.pair_sizes:
        return main_pair(args)
    if args.threads > 0:
        torch.set_num_threads(args.threads)

    from srtorch.synth import random_homographies

    dev = torch.device(args.device)
    F, n, S = args.scale, args.frames, args.size
    g = torch.Generator().manual_seed(0)
    H = random_homographies(n, (S // F, S // F), generator=g, dtype=torch.float32)[0].to(dev)
    x = torch.rand(1, 3, S, S, generator=g).to(dev)
    rows = []
    for sigma_lr in (1.0, 0.5):
        r = bench_one(sigma_lr, H, x, F, args.repeats, dev)
        rows.append(r)
        print(
            f"psf {tuple(r['psf'])}: A {r['A_s']['median_s']:.3f}s (IQR {r['A_s']['iqr_s']:.3f}), "
            f"A^T {r['A_adjoint_s']['median_s']:.3f}s (IQR {r['A_adjoint_s']['iqr_s']:.3f}), "
            f"first A {r['A_first_call_s']['median_s']:.3f}s; CPU time A {r['A_cpu_s']}s, "
            f"A^T {r['A_adjoint_cpu_s']}s; "
            f"one-pass (before) A {r['one_pass_over_A']:.2f}x, A^T {r['one_pass_over_A_adjoint']:.2f}x; "
            f"kornia fwd {r['kornia_forward_s']['median_s']:.3f}s ({r['kornia_over_A']:.2f}x), "
            f"vjp adjoint {r['vjp_adjoint_s']['median_s']:.3f}s ({r['vjp_over_A_adjoint']:.2f}x)"
        )
    config = {"hr_size": [S, S], "frames": n, "scale": F, "channels": 3, "device": str(dev)}
    out = save_json("operators_speed", {"config": config, "rows": rows})
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
