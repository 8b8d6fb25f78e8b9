"""Why the path choice's crop criterion and the real-bursts benchmark rank ``map`` / ``map_edge`` apart.

Scratch diagnosis (session 8, helper crit). For every benchmark held-out frame ``j`` of a burst (as
``benchmarks.real_bursts``: ``linspace(1, n-1, 3)``, the pipeline gets the other 8 frames) it measures the
``map_edge − map`` PSNR difference (dB) under one measurement after another, each switching one factor:

crop criterion (the crop solves :func:`srtorch.pipelines.choose.choose_path` runs in the pipeline, captured):
- ``a``        the choice's own report (pooled MSE over crops × nested held-out frames, σ_p ∈ {0, σ/2, σ});
- ``a_re``     the same recomputed here (checks the capture);
- ``a_db``     mean over (crop, nested frame) items of the per-item PSNR instead of the pooled MSE;
- ``a_fine``   pooled MSE, σ_p on a fine grid (0 … 1.5 σ, step σ/8);
- ``a_db_fine``  both;
- ``a_bicubic``  pooled, the prediction warped with bicubic instead of bilinear interpolation;
- ``a_inner4`` / ``a_inner8``  pooled, crop grid, pixels within 4 / 8 px of the crop's edges left out;
- ``a_it10``   the crop solves with ``max_iter`` 10 instead of 3 (pooled, crop grid);
nested, full frame (``--nested``): the pipeline forced to ``P`` (PSF σ, λ fixed to the choice's) on the 7
frames without each nested frame ``k``:
- ``d_srt``    scored on ``k`` by srtorch's model (σ_p crop grid, coverage ∩ benchmark mask);
- ``d_bench``  scored on ``k`` by the benchmark's independent model (its σ grid, refold, clip);
benchmark (the pipeline forced to ``P`` on the 8 frames, frame ``j``):
- ``b_srt``    srtorch's model (crop σ_p grid) on frame ``j``;
- ``b_fine``   the benchmark's model with σ on a fine grid (0 … 1, step 0.05), best per frame;
- ``b``        the benchmark's model, its grid (0, 0.25 … 1), best per frame (the per-burst figure takes one
               σ per method over the held-out frames; in the summary).

Run: ``python -m benchmarks.criterion_diag --bursts mdsp/text mdsp/alpaca [--nested] [--out NAME]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from benchmarks import independent as ind
from benchmarks.common import data_root, save_json
from benchmarks.real_bursts import from_tensor, heldout_indices, load_frames, register_all, to_tensor

PATHS2 = ("map", "map_edge")
CANDS = ["map", "handheld", "map_blend", "handheld_local", "map_blend_local", "map_edge"]
FINE = tuple(round(0.05 * i, 2) for i in range(21))


def psnr(mse: float) -> float:
    return float(10 * np.log10(1.0 / max(mse, 1e-12)))


def srt_mse(
    x: torch.Tensor, H: np.ndarray, F: int, y: torch.Tensor, sigmas, mask=None, interpolation="bilinear"
):
    """MSE (on [0, 1]) of ``y`` (C, h, w) predicted by srtorch's ``D C(σ) W(H) x`` (``x`` (C, H, W)) on the
    coverage mask (∩ ``mask`` (h, w)), for every σ (LR px): ``{σ: mse}``."""
    from srtorch.operators import burst_operator
    from srtorch.solvers.frontdoor import _psf_kernel, _psf_margin, coverage_mask

    dt = torch.float64
    x, y = x.to(dt)[None], y.to(dt)
    Hj = torch.as_tensor(H, dtype=dt)[None, None]
    hr, (h, w) = tuple(x.shape[-2:]), y.shape[-2:]
    kmax = _psf_kernel(max(sigmas) or None, F, dt, x.device)
    m = coverage_mask(Hj, (h, w), hr, F, _psf_margin(kmax)).to(dt)[0, 0]
    if mask is not None:
        m = m * torch.as_tensor(mask, dtype=dt)
    out = {}
    for s in sigmas:
        op = burst_operator(Hj, F, _psf_kernel(s or None, F, dt, x.device), hr, interpolation=interpolation)
        r = op.A(x)[0, 0] - y
        out[float(s)] = float((m * r.square()).sum() / m.expand_as(r).sum())
    return out


def bench_psnr(
    hr255: np.ndarray, H: np.ndarray, F: int, real: np.ndarray, mask: np.ndarray, sigmas=ind.SIGMAS
):
    return ind.score_prediction(hr255, H, F, real.astype(np.float64), mask, sigmas)[0]


def enhance(frames: list[np.ndarray], F: int, **kw):
    from srtorch.pipelines.burst_sr import enhance_burst

    return enhance_burst(to_tensor(frames), F, generator=torch.Generator().manual_seed(0), **kw)


class Capture:
    """Records the batched robust MAP solves of the crops (``choose_path``'s ``solve_map``)."""

    def __init__(self):
        import srtorch.pipelines.robust as rb

        self.rb, self.orig, self.calls = rb, rb.robust_super_resolve, []

    def __enter__(self):
        def wrapped(frames, H, scale, **kw):
            res = self.orig(frames, H, scale, **kw)
            if frames.dim() == 5 and kw.get("tile") == 0:
                self.calls.append({"frames": frames, "H": H, "scale": scale, "kw": dict(kw), "res": res[0]})
            return res

        self.rb.robust_super_resolve = wrapped
        return self

    def __exit__(self, *a):
        self.rb.robust_super_resolve = self.orig


def item_sse(X, yb, Hb, jj, base_j, F, sig_p, interpolation="bilinear", border=0):
    """Per (crop, nested held-out) item and σ_p: (masked SSE, masked count), as ``choose_path`` scores."""
    from srtorch.operators import burst_operator
    from srtorch.solvers.frontdoor import _psf_kernel, _psf_margin, coverage_mask

    dt = yb.dtype
    B, N, C, c, _ = yb.shape
    bb = torch.arange(B)
    hr = (F * c, F * c)
    Hj = Hb[bb, jj][:, None]
    kmax = _psf_kernel(max(sig_p) or None, F, dt, yb.device)
    mask = coverage_mask(Hj, (c, c), hr, F, _psf_margin(kmax)).to(dt)[:, 0] * base_j
    if border:
        inner = torch.zeros_like(mask)
        inner[..., border:-border, border:-border] = 1
        mask = mask * inner
    y_out = yb[bb, jj]
    cnt = mask.flatten(1).sum(1) * (C if mask.shape[1] == 1 else 1)
    sse = {}
    for s in sig_p:
        op = burst_operator(Hj, F, _psf_kernel(s or None, F, dt, yb.device), hr, interpolation=interpolation)
        r = op.A(X.to(dt))[:, 0] - y_out
        sse[s] = (mask * r.square()).flatten(1).sum(1).double()
    return sse, cnt.double()


def aggregate(sse, cnt, how: str) -> float:
    """PSNR of the criterion: ``pooled`` (Σ SSE / Σ count, min over σ), ``db`` (mean per-item PSNR, max over
    σ), ``pooled_item`` / ``db_item`` (the same, every item at its own best σ)."""
    if how == "pooled":
        return psnr(min(float(v.sum() / cnt.sum()) for v in sse.values()))
    if how == "db":
        return max(float((10 * torch.log10(cnt / v.clamp(min=1e-12))).mean()) for v in sse.values())
    best = torch.stack(list(sse.values())).amin(0)  # every item at its own best σ
    if how == "pooled_item":
        return psnr(float(best.sum() / cnt.sum()))
    return float((10 * torch.log10(cnt / best.clamp(min=1e-12))).mean())  # db_item


def crop_measures(cap: Capture, pc: dict, F: int, sigma: float) -> dict[str, dict[str, float]]:
    from srtorch.pipelines.robust import robust_super_resolve

    c = pc["crop"]
    solves = [k for k in cap.calls if k["res"].x.shape[-1] == F * c]
    by = {("map_edge" if "edge" in k["kw"] else "map"): k for k in solves}
    yb, Hb, Wb = by["map"]["frames"], by["map"]["H"], by["map"]["kw"]["weights"]
    B, J = yb.shape[0], len(pc["heldout"])
    jj = torch.as_tensor(pc["heldout"] * (B // J))
    # the held-out frame's certainty: Wb zeroes it in its own item; the same crop's other items keep it
    bb = torch.arange(B)
    alt = torch.as_tensor([(b // J) * J + ((b % J) + 1) % J for b in range(B)])
    base_j = Wb[alt, jj]
    crop_grid = sorted({0.0, round(sigma / 2, 4), round(sigma, 4)})
    fine = sorted({round(sigma * i / 8, 4) for i in range(13)})
    absf = [round(0.05 * i, 2) for i in range(21)]
    out: dict[str, dict[str, float]] = {}
    for p in PATHS2:
        X = by[p]["res"].x
        s_c, n_c = item_sse(X, yb, Hb, jj, base_j, F, crop_grid)
        s_f, n_f = item_sse(X, yb, Hb, jj, base_j, F, fine)
        s_a, n_a = item_sse(X, yb, Hb, jj, base_j, F, absf)
        s_ab, n_ab = item_sse(X, yb, Hb, jj, base_j, F, absf, "bicubic")
        s_b, n_b = item_sse(X, yb, Hb, jj, base_j, F, crop_grid, "bicubic")
        s_i, n_i = item_sse(X, yb, Hb, jj, base_j, F, crop_grid, border=4)
        s_i8, n_i8 = item_sse(X, yb, Hb, jj, base_j, F, crop_grid, border=8)
        kw = {**by[p]["kw"], "max_iter": 10}
        X10 = robust_super_resolve(by[p]["frames"], by[p]["H"], F, **kw)[0].x
        s_10, n_10 = item_sse(X10, yb, Hb, jj, base_j, F, crop_grid)
        out[p] = {
            "a_re": aggregate(s_c, n_c, "pooled"),
            "a_db": aggregate(s_c, n_c, "db"),
            "a_fine": aggregate(s_f, n_f, "pooled"),
            "a_item": aggregate(s_c, n_c, "pooled_item"),
            "a_db_item": aggregate(s_c, n_c, "db_item"),
            "a_abs": aggregate(s_a, n_a, "pooled"),
            "a_abs_db": aggregate(s_a, n_a, "db"),
            "a_abs_item": aggregate(s_a, n_a, "pooled_item"),
            "a_abs_db_item": aggregate(s_a, n_a, "db_item"),
            "a_abs_bic": aggregate(s_ab, n_ab, "pooled"),
            "a_abs_bic_db_item": aggregate(s_ab, n_ab, "db_item"),
            "a_db_fine": aggregate(s_f, n_f, "db"),
            "a_bicubic": aggregate(s_b, n_b, "pooled"),
            "a_inner4": aggregate(s_i, n_i, "pooled"),
            "a_inner8": aggregate(s_i8, n_i8, "pooled"),
            "a_it10": aggregate(s_10, n_10, "pooled"),
            "per_item_db": [
                round(max(psnr(float(s_c[s][b] / n_c[b])) for s in crop_grid), 3) for b in bb.tolist()
            ],
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bursts", nargs="+", default=["mdsp/text"])
    ap.add_argument(
        "--heldout", type=int, nargs="*", default=None, help="benchmark held-out frames (default 1 4 8)"
    )
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--max-frames", type=int, default=9)
    ap.add_argument("--nested", action="store_true", help="also the full-frame solves on the nested frames")
    ap.add_argument("--out", default="criterion_diag")
    a = ap.parse_args()
    torch.set_num_threads(1)
    F = a.scale
    result = {"scale": F, "bursts": {}}
    for burst in a.bursts:
        frames, _ = load_frames(data_root() / burst, a.max_frames)
        n = len(frames)
        Hs = register_all(frames)
        shape = frames[0].shape[:2]
        held = a.heldout or heldout_indices(n, 3)
        rows = []
        for j in held:
            t0 = time.perf_counter()
            oi = [i for i in range(n) if i != j]
            others = [frames[i] for i in oi]
            with Capture() as cap:
                r_auto = enhance(others, F, path_options={"candidates": CANDS})
            pc = r_auto.path_choice
            sigma, lam = float(r_auto.psf_sigma), float(r_auto.lam)
            nested = [oi[k] for k in pc["heldout"]]
            row: dict = {
                "motion": pc["motion"],
                "j": j,
                "sigma": sigma,
                "lam": lam,
                "nested": nested,
                "crops": pc["crops_yx"],
                "crop": pc["crop"],
                "picked": pc["path"],
                "psnr_db": pc["psnr_db"],
            }
            m = {p: {"a": pc["psnr_db"][p]} for p in PATHS2}
            cm = crop_measures(cap, pc, F, sigma)
            for p in PATHS2:
                m[p].update(cm[p])
            sig_p = sorted({0.0, round(sigma / 2, 4), round(sigma, 4)})
            if a.nested:
                for p in PATHS2:
                    m[p]["d_srt_k"], m[p]["d_bench_k"] = [], []
                for k in nested:
                    seven = [frames[i] for i in oi if i != k]
                    mk = ind.valid_mask(Hs[k], frames[k].shape[:2], shape)
                    yk = to_tensor([frames[k]])[0]
                    for p in PATHS2:
                        r = enhance(seven, F, path=p, psf=sigma, lam=lam)
                        m[p]["d_srt_k"].append(
                            psnr(min(srt_mse(r.image, Hs[k], F, yk, sig_p, mask=mk).values()))
                        )
                        m[p]["d_bench_k"].append(
                            max(bench_psnr(from_tensor(r.image), Hs[k], F, frames[k], mk))
                        )
                for p in PATHS2:
                    m[p]["d_srt"] = float(np.mean(m[p]["d_srt_k"]))
                    m[p]["d_bench"] = float(np.mean(m[p]["d_bench_k"]))
            real = frames[j]
            mj = ind.valid_mask(Hs[j], real.shape[:2], shape)
            yj = to_tensor([real])[0]
            for p in PATHS2:
                r = enhance(others, F, path=p)
                hr = from_tensor(r.image)
                m[p]["b_srt"] = psnr(min(srt_mse(r.image, Hs[j], F, yj, sig_p, mask=mj).values()))
                m[p]["b_by_sigma_fine"] = [round(v, 3) for v in bench_psnr(hr, Hs[j], F, real, mj, FINE)]
                m[p]["b_by_sigma"] = [m[p]["b_by_sigma_fine"][FINE.index(s)] for s in ind.SIGMAS]
                m[p]["b_fine"], m[p]["b"] = max(m[p]["b_by_sigma_fine"]), max(m[p]["b_by_sigma"])
            row["measures"] = m
            row["seconds"] = round(time.perf_counter() - t0, 1)
            rows.append(row)
            keys = [k for k in m["map"] if isinstance(m["map"][k], float)]
            print(
                f"{burst} j={j} motion={pc['motion']} nested={nested} σ={sigma:.3f} λ={lam:.2e} "
                f"picked={row['picked']} ({row['seconds']} s)"
                "\n   edge−map: "
                + "  ".join(f"{k} {m['map_edge'][k] - m['map'][k]:+.2f}" for k in keys)
                + "\n   per item (crop grid, dB): "
                + " ".join(
                    f"{e - q:+.2f}" for e, q in zip(m["map_edge"]["per_item_db"], m["map"]["per_item_db"])
                ),
                flush=True,
            )
        # the benchmark's per-burst figure: one σ per method (mean over held-out frames), both grids
        summ = {}
        for p in PATHS2:
            for key, grid in (("b", ind.SIGMAS), ("b_fine", FINE)):
                arr = np.array(
                    [r["measures"][p][key + "_by_sigma" if key == "b" else "b_by_sigma_fine"] for r in rows]
                )
                summ.setdefault(p, {})[key + "_burst"] = float(arr.mean(0).max())
                summ[p][key + "_burst_sigma"] = float(grid[int(arr.mean(0).argmax())])
        print(
            f"{burst} per-burst benchmark (one σ per method): grid 0.25: map {summ['map']['b_burst']:.2f} "
            f"edge {summ['map_edge']['b_burst']:.2f}; grid 0.05: map {summ['map']['b_fine_burst']:.2f} "
            f"@{summ['map']['b_fine_burst_sigma']} edge {summ['map_edge']['b_fine_burst']:.2f} "
            f"@{summ['map_edge']['b_fine_burst_sigma']}",
            flush=True,
        )
        result["bursts"][burst] = {"rows": rows, "summary": summ}
        save_json(a.out, result)


if __name__ == "__main__":
    main()
