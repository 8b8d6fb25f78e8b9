"""Robust weights against a moving object: ghosts with plain weighted LS, none with IRLS (beyond SPEC).

A synthetic exposure-diverse burst (6 frames, exposures x1, x1/2, x2, x1, x0.7, x1.4;
knee camera response; Gaussian PSF 0.65 LR px; x2) of a textured scene in which a
red square moves diagonally across the frames. The reference (frame 0) sees it at
the top left. Compared: :func:`srtorch.pipelines.burst_sr.enhance_burst` with
``robust=False`` and ``robust=True`` (IMF + hat, ``sd``, 15 iterations, true
homographies): RMSE in the region the object covers in any frame, and in the rest.

Run:  python -m benchmarks.photometric_sr_robust
Writes benchmarks/results/photometric_sr_robust.json and docs/img/photometric_sr_robust.png.
"""

from __future__ import annotations

import time

import torch

from benchmarks.common import run_metadata, save_json
from benchmarks.photometric_sr_kodak import IMG, save_row


def main() -> None:
    from srtorch.pipelines.burst_sr import enhance_burst
    from srtorch.pipelines.synthetic import knee_response, synthetic_photometric_burst, textured_scene

    g = torch.Generator().manual_seed(5)
    crf = knee_response(3)
    q = crf.inverse(textured_scene(g, 3, 128)) * 0.9
    obj = {"size": 20, "value": [0.9, 0.05, 0.05], "path": [(12, 14), (90, 84)]}
    t = [1.0, 0.5, 2.0, 1.0, 0.7, 1.4]
    sb = synthetic_photometric_burst(q, 2, t, crf, psf_sigma=0.65, moving_object=obj, generator=g)
    m = sb.moving_mask.float()
    inner = torch.zeros_like(m)
    inner[:, 8:-8, 8:-8] = 1
    out = {"meta": run_metadata(), "setup": {"exposures": t, "object": obj, "hr": 128, "scale": 2}}
    ims = {}
    for robust in (False, True):
        t0 = time.perf_counter()
        r = enhance_burst(sb.frames, 2, homographies=sb.H_ref_src, psf=0.65, robust=robust, max_iter=15)
        d = (r.image - sb.truth) ** 2
        key = "robust" if robust else "plain"
        out[key] = {
            "rmse_moving_region": float((d * m * inner).sum() / (3 * (m * inner).sum())) ** 0.5,
            "rmse_static_region": float((d * (1 - m) * inner).sum() / (3 * ((1 - m) * inner).sum())) ** 0.5,
            "time_s": time.perf_counter() - t0,
            "frames_dropped": r.frames_dropped,
        }
        ims[key] = r.image
    out["moving_rmse_ratio_robust_over_plain"] = (
        out["robust"]["rmse_moving_region"] / out["plain"]["rmse_moving_region"]
    )
    save_row(
        IMG / "photometric_sr_robust.png",
        [
            (sb.truth, "ground truth (reference)"),
            (ims["plain"], "plain weighted LS"),
            (ims["robust"], "robust (IRLS)"),
        ],
        zoom=2,
    )
    save_json("photometric_sr_robust", out)
    print({k: v for k, v in out.items() if k != "meta"})


if __name__ == "__main__":
    main()
