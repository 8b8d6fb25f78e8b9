"""Cost of CIFT-Harris (m contrast centres in one batched pass) vs one Harris pass on a 1 MP image.

The dissertation: CIFT costs about m x Harris. Target here: <= 0.5 m x through batching.
Also reports the reduced settings the dissertation proposes as future work (fewer centres).

Run: ``python -m benchmarks.features_cost [--size 1024] [--device cpu|cuda]``.
"""

from __future__ import annotations

import argparse

import torch

from benchmarks.common import save_json, time_call
from srtorch.features import cift_response, contrast_stretch, harris_response, normalize_intensity


def cift_loop(x: torch.Tensor, m: int, gamma: float) -> torch.Tensor:
    """The unbatched way: one Harris call per centre (what 'm x Harris' means)."""
    xn = normalize_intensity(x)
    c = torch.linspace(0, 1, m, device=x.device, dtype=x.dtype)
    return torch.cat([harris_response(contrast_stretch(xn, c[j : j + 1], gamma)) for j in range(m)], dim=1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=1024)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    dev = torch.device(args.device)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 1, args.size, args.size, generator=g).to(dev)
    res = {"size": [args.size, args.size], "device": str(dev)}
    with torch.inference_mode():
        th = time_call(lambda: harris_response(x), repeats=args.repeats, device=dev)
        res["harris"] = th
        for m, gamma in ((21, 50.0), (11, 25.0), (6, 12.0)):
            tc = time_call(
                lambda m=m, gamma=gamma: cift_response(x, m, gamma), repeats=args.repeats, device=dev
            )
            ratio = tc["median_s"] / th["median_s"]
            res[f"cift_m{m}"] = {**tc, "gamma": gamma, "ratio_to_harris": ratio, "ratio_over_m": ratio / m}
            print(f"m={m}: {tc['median_s']:.3f} s, {ratio:.1f} x Harris = {ratio / m:.2f} m", flush=True)
        tl = time_call(lambda: cift_loop(x, 21, 50.0), repeats=max(2, args.repeats // 2), device=dev)
        res["cift_m21_loop_over_centres"] = {**tl, "ratio_to_harris": tl["median_s"] / th["median_s"]}
        res["cift_m21_loop_over_centres"]["ratio_over_m"] = (
            res["cift_m21_loop_over_centres"]["ratio_to_harris"] / 21
        )
        print(f"m=21 loop: {tl['median_s']:.3f} s = {tl['median_s'] / th['median_s'] / 21:.2f} m", flush=True)
        th2 = time_call(lambda: harris_response(x), repeats=args.repeats, device=dev)
        res["harris_again_after"] = th2
        print(f"harris again: {th2['median_s']:.4f} s (load drift check)", flush=True)
    print(f"harris: {th['median_s']:.4f} s")
    print(save_json(f"features_cost_{dev.type}", res))


if __name__ == "__main__":
    main()
