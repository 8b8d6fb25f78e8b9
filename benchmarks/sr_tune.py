"""Hyper-parameter sweep of the SR solvers on a held-out, non-Kodak image (Oxford ``graf`` img1).

The defaults of :mod:`srtorch.solvers` were chosen from this sweep (never on the
Kodak benchmark images). Same burst generator as ``benchmarks/sr_kodak.py``
(OpenCV warp + blur + decimation, 8 frames, σ_PSF = 1 LR px, noise 0.01, 8-bit),
true homographies, two 256 px crops of the image.

Run:  python -m benchmarks.sr_tune [--scales 2 4] [--quick]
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

GRID = {
    "cg": [{"max_iter": k} for k in (4, 8, 12, 20)],
    "sd": [{"max_iter": k} for k in (5, 10, 20)],
    "ibp": [{"max_iter": k} for k in (10, 20, 40)],
    "map_tikhonov": [{"lam": v, "max_iter": 20} for v in (3e-4, 1e-3, 3e-3, 1e-2)],
    "map_gmrf": [{"lam": v, "max_iter": 20} for v in (1e-3, 3e-3, 1e-2, 3e-2)],
    "map_huber": [{"lam": v, "T": t} for v, t in itertools.product((3e-3, 1e-2, 3e-2), (0.005, 0.02))],
    "btv": [{"lam": v, "beta": b} for v, b in itertools.product((0.01, 0.03), (0.005, 0.01))],
    "pocs": [{"t_factor": t} for t in (0.5, 1.0, 2.0)],
}


def main(argv=None) -> int:
    from srtorch.solvers import super_resolve

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", type=int, nargs="*", default=[2])
    ap.add_argument("--methods", nargs="*", default=None)
    ap.add_argument("--crop", type=int, default=256)
    a = ap.parse_args(argv)
    torch.set_num_threads(THREADS)
    p = data_root() / "oxford_graf" / "img1.png"
    im = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if im is None:
        sys.exit(f"cannot read {p}")
    im = im[:, :, ::-1].copy()
    crops = [im[100:420, 150:470], im[300:620, 350:670]]
    out = []
    for F in a.scales:
        g = torch.Generator().manual_seed(99)
        cases = [make_burst_cv2(c, F, 8, a.crop, g) for c in crops]
        for m in a.methods or GRID:
            for opts in GRID[m]:
                ps = []
                for y, H, x in cases:
                    r = super_resolve(y, H, F, method=m, **opts)
                    ps.append(_metrics(r.x, x, 4 * F)["psnr"] - _metrics(_bic(y, F), x, 4 * F)["psnr"])
                row = {"scale": F, "method": m, "options": opts, "gain_db": float(np.mean(ps))}
                out.append(row)
                print(json.dumps(row), flush=True)
    print(save_json("sr_tune", {"rows": out}))
    return 0


def _bic(y, F):
    from srtorch.operators import upsample_to_hr

    return upsample_to_hr(y[:, 0], F, "bicubic")


if __name__ == "__main__":
    sys.exit(main())
