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
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys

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
    "map_huber_conv": [{"max_iter": k, "tol": 0.0} for k in (6, 12, 20)],
    "map_tikhonov_conv": [{"max_iter": k, "tol": 0.0} for k in (20, 60)],
    "map_tv_conv": [{"max_iter": k, "tol": 0.0} for k in (8, 15, 30)],
    "map_lctv_conv": [{"max_iter": k, "tol": 0.0} for k in (15, 30)],
}


def main(argv=None) -> int:
    from srtorch.solvers import super_resolve

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", type=int, nargs="*", default=[2])
    ap.add_argument("--methods", nargs="*", default=None)
    ap.add_argument("--crop", type=int, default=256)
    ap.add_argument("--images", nargs="*", default=["graf"], choices=sorted(HELD_OUT))
    ap.add_argument("--noise", type=float, default=None, help="noise sigma of the bursts (default 0.01)")
    ap.add_argument("--name", default="sr_tune", help="results/<name>.json")
    a = ap.parse_args(argv)
    torch.set_num_threads(THREADS)
    if a.noise is not None:
        import benchmarks.sr_kodak as sk

        sk.NOISE = a.noise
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
        for m in a.methods or GRID:
            for opts in GRID[m]:
                ps = []
                for y, H, x in cases:
                    r = super_resolve(y, H, F, method=m.removesuffix("_conv"), **opts)
                    ps.append(_metrics(r.x, x, 4 * F)["psnr"] - _metrics(_bic(y, F), x, 4 * F)["psnr"])
                row = {
                    "scale": F,
                    "method": m,
                    "options": opts,
                    "gain_db": float(np.mean(ps)),
                    "per_crop_db": [round(v, 3) for v in ps],
                }
                out.append(row)
                print(json.dumps(row), flush=True)
    print(save_json(a.name, {"images": a.images, "noise": a.noise, "rows": out}))
    return 0


def _bic(y, F):
    from srtorch.operators import upsample_to_hr

    return upsample_to_hr(y[:, 0], F, "bicubic")


if __name__ == "__main__":
    sys.exit(main())
