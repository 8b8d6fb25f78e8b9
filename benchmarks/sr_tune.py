"""Hyper-parameter sweep of the SR solvers on held-out, non-Kodak images.

The defaults of :mod:`srtorch.solvers` were chosen from this sweep (never on the
Kodak benchmark images). Same burst generator as ``benchmarks/sr_kodak.py``
(OpenCV warp + blur + decimation, 8 frames, σ_PSF = 1 LR px, noise 0.01, 8-bit),
true homographies, 256 px crops: two of Oxford ``graf`` img1 (``--images graf``,
the default) and two of the HDR+ burst's ``frame-000.jpg`` (a natural scene: tree,
mountains; ``--images hdrplus``). ``--noise`` changes the noise level (for the
noise-aware ``lam`` of ``map_tv``). The ``*_conv`` entries are convergence checks
(the same method run longer, no early stop).

Run:  python -m benchmarks.sr_tune [--scales 2 4] [--methods map_tv] [--images graf hdrplus]
      python -m benchmarks.sr_tune --methods map_tv map_lctv map_tgv --images graf hdrplus  (session 3)
      python -m benchmarks.sr_tune --methods map_tgv --defaults --images graf hdrplus \
          --interpolation bilinear bicubic --name sr_tune_interp   (session 3: the warp's kernel)
      (add --gen-warp lanczos4 --name sr_tune_interp_lanczos: bursts warped with Lanczos-4 instead
       of OpenCV's bicubic, so the bicubic model is not the generator's own kernel)
      python -m benchmarks.sr_tune --methods map_tgv map_nltgv --defaults --images graf hdrplus \
          --name sr_tune_nl_defaults   (session 4: the non-local prior's defaults vs map_tgv)
      python -m benchmarks.sr_tune --methods map_nltgv --images graf hdrplus --name sr_tune_nl
          (session 4: the non-local sweep, ~20 min on one core)
      python -m benchmarks.sr_tune --operator-timing   (CPU time of one burst operator A / A^T,
          bilinear vs bicubic warp, same process, 1 thread; results/sr_warp_timing.json)
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time

import cv2
import numpy as np
import torch

from benchmarks.common import data_root, save_json
from benchmarks.sr_kodak import THREADS, _metrics, make_burst_cv2

#: held-out images (never Kodak): path under the data root, top-left corners of 320 px windows
HELD_OUT = {
    "graf": ("oxford_graf/img1.png", [(100, 150), (300, 350)]),
    "hdrplus": ("burst_hdrplus_static/frame-000.jpg", [(300, 200), (700, 900)]),
}

GRID = {
    "cg": [{"max_iter": k} for k in (4, 8, 12, 20)],
    "sd": [{"max_iter": k} for k in (5, 10, 20)],
    "ibp": [{"max_iter": k} for k in (10, 20, 40)],
    "map_tikhonov": [{"lam": v, "max_iter": 20} for v in (3e-4, 1e-3, 3e-3, 1e-2)],
    "map_gmrf": [{"lam": v, "max_iter": 20} for v in (1e-3, 3e-3, 1e-2, 3e-2)],
    "map_huber": [{"lam": v, "T": t} for v, t in itertools.product((3e-3, 1e-2, 3e-2), (0.005, 0.02))],
    "btv": [{"lam": v, "beta": b} for v, b in itertools.product((0.01, 0.03), (0.005, 0.01))],
    "pocs": [{"t_factor": t} for t in (0.5, 1.0, 2.0)],
    "map_tv": [
        {"lam": v, "eps": e} for v, e in itertools.product((2e-4, 5e-4, 1e-3, 2e-3), (0.002, 0.005, 0.01))
    ],
    "map_lctv": [
        {"lam": v, "chroma_weight": c} for v, c in itertools.product((2e-4, 3e-4, 5e-4), (1.0, 2.0, 3.0))
    ],
    "map_tgv": [
        {"alpha0": a, "chroma_tgv": c, "lam": v}
        for a, c, v in ((1.0, False, 3e-4), (2.0, False, 3e-4), (4.0, False, 3e-4), (2.0, False, 4e-4))
    ]
    + [{"chroma_tgv": True, "lam": v} for v in (2.5e-4, 3e-4)],
    # session 4: TGV² + non-local prior (srtorch/solvers/peyre2008.py); lam is the TGV² weight
    "map_nltgv": [
        {"lam": 3e-4, "nl_weight": v, "nl_radius": 3, "nl_neighbours": 0, "nl_refresh": 1}
        for v in (1e-4, 3e-4, 1e-3)
    ]
    + [
        {"lam": 3e-4, "nl_weight": 3e-4, "nl_radius": 3, "nl_neighbours": 0, "nl_refresh": 1, **o}
        for o in ({"nl_h": 0.02}, {"nl_h": 0.08}, {"nl_patch": 3}, {"nl_patch": 7}, {"nl_channels": "all"})
    ]
    + [
        {"lam": 3e-4, "nl_weight": v, "nl_radius": 3, "nl_neighbours": 0, "nl_refresh": 1, "nl_phi": "tv"}
        for v in (1e-5, 3e-5)
    ]
    + [
        {"lam": lam, "nl_weight": v, "nl_radius": r, "nl_neighbours": m, "nl_refresh": f}
        for lam, v, r, m, f in (
            (2e-4, 3e-4, 3, 0, 1),
            (2e-4, 6e-4, 3, 8, 1),
            (2e-4, 8e-4, 3, 8, 1),
            (2e-4, 6e-4, 4, 8, 3),
            (2e-4, 6e-4, 5, 10, 1),
            (2e-4, 6e-4, 5, 10, 3),
            (2e-4, 6e-4, 6, 12, 3),
            (2.5e-4, 6e-4, 5, 10, 3),
        )
    ],
    "map_huber_conv": [{"max_iter": k, "tol": 0.0} for k in (6, 12, 20)],
    "map_tikhonov_conv": [{"max_iter": k, "tol": 0.0} for k in (20, 60)],
    "map_tv_conv": [{"max_iter": k, "tol": 0.0} for k in (8, 15, 30)],
    "map_lctv_conv": [{"max_iter": k, "tol": 0.0} for k in (15, 30)],
}


def operator_timing(reps: int = 7) -> dict:
    """CPU time (min of ``reps``) of ``A`` and ``A^T`` of one x2 burst operator, per warp kernel."""
    from srtorch.operators import burst_operator, gaussian_psf

    g = torch.Generator().manual_seed(0)
    N, hr = 8, 256
    H = torch.eye(3).repeat(N, 1, 1)
    H[1:, :2, 2] = torch.rand(N - 1, 2, generator=g) * 3 - 1.5
    ops = {
        m: burst_operator(H, 2, gaussian_psf(2.0), (hr, hr), interpolation=m) for m in ("bilinear", "bicubic")
    }
    x = torch.rand(1, 3, hr, hr, generator=g)
    y = ops["bilinear"].A(x)
    t_ = {m: {"A": [], "A_adjoint": []} for m in ops}
    for _ in range(reps):  # interleaved, so load changes hit both kernels alike
        for m, op in ops.items():
            t = time.process_time()
            op.A(x)
            t_[m]["A"].append(time.process_time() - t)
            t = time.process_time()
            op.A_adjoint(y)
            t_[m]["A_adjoint"].append(time.process_time() - t)
    res = {m: {k: min(v) for k, v in d.items()} for m, d in t_.items()}
    res["ratio_bicubic"] = {k: res["bicubic"][k] / res["bilinear"][k] for k in ("A", "A_adjoint")}
    res["setup"] = {"frames": N, "hr": hr, "channels": 3, "scale": 2, "threads": torch.get_num_threads()}
    return res


def main(argv=None) -> int:
    from srtorch.solvers import super_resolve

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", type=int, nargs="*", default=[2])
    ap.add_argument("--methods", nargs="*", default=None)
    ap.add_argument("--crop", type=int, default=256)
    ap.add_argument("--images", nargs="*", default=["graf"], choices=sorted(HELD_OUT))
    ap.add_argument("--noise", type=float, default=None, help="noise sigma of the bursts (default 0.01)")
    ap.add_argument("--name", default="sr_tune", help="results/<name>.json")
    ap.add_argument(
        "--interpolation",
        nargs="*",
        default=["bilinear"],
        choices=["bilinear", "bicubic"],
        help="warp kernel(s) of the observation model, each run in turn (default bilinear)",
    )
    ap.add_argument("--defaults", action="store_true", help="only the methods' default options")
    ap.add_argument(
        "--gen-warp",
        default="cubic",
        choices=["cubic", "lanczos4", "linear"],
        help="OpenCV interpolation of the burst generator's warp (default cubic, as sr_kodak)",
    )
    ap.add_argument("--operator-timing", action="store_true", help="time A / A^T per warp kernel, then stop")
    a = ap.parse_args(argv)
    torch.set_num_threads(THREADS)
    if a.operator_timing:
        res = operator_timing()
        print(json.dumps(res, indent=1))
        print(save_json("sr_warp_timing", res))
        return 0
    import benchmarks.sr_kodak as sk

    if a.noise is not None:
        sk.NOISE = a.noise
    sk.GEN_WARP = {"cubic": cv2.INTER_CUBIC, "lanczos4": cv2.INTER_LANCZOS4, "linear": cv2.INTER_LINEAR}[
        a.gen_warp
    ]
    crops = []
    for key in a.images:
        rel, boxes = HELD_OUT[key]
        p = data_root() / rel
        im = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if im is None:
            sys.exit(f"cannot read {p}")
        im = im[:, :, ::-1].copy()
        crops += [im[r0 : r0 + 320, c0 : c0 + 320] for r0, c0 in boxes]
    out = []
    for F in a.scales:
        g = torch.Generator().manual_seed(99)
        cases = [make_burst_cv2(c, F, 8, a.crop, g) for c in crops]
        for m, interp in itertools.product(a.methods or GRID, a.interpolation):
            for opts in [{}] if a.defaults else GRID[m]:
                ps, ts, cs = [], [], []
                kw = {} if interp == "bilinear" else {"interpolation": interp}
                for y, H, x in cases:
                    t, tc = time.perf_counter(), time.process_time()
                    r = super_resolve(y, H, F, method=m.removesuffix("_conv"), **kw, **opts)
                    ts.append(time.perf_counter() - t)
                    cs.append(time.process_time() - tc)
                    ps.append(_metrics(r.x, x, 4 * F)["psnr"] - _metrics(_bic(y, F), x, 4 * F)["psnr"])
                row = {
                    "scale": F,
                    "method": m,
                    "options": opts,
                    "interpolation": interp,
                    "gain_db": float(np.mean(ps)),
                    "per_crop_db": [round(v, 3) for v in ps],
                    "time_s": [round(v, 3) for v in ts],
                    "cpu_s": [round(v, 3) for v in cs],
                }
                out.append(row)
                print(json.dumps(row), flush=True)
    payload = {
        "images": a.images,
        "noise": a.noise,
        "interpolation": a.interpolation,
        "gen_warp": a.gen_warp,
        "rows": out,
    }
    print(save_json(a.name, payload))
    return 0


def _bic(y, F):
    from srtorch.operators import upsample_to_hr

    return upsample_to_hr(y[:, 0], F, "bicubic")


if __name__ == "__main__":
    sys.exit(main())
