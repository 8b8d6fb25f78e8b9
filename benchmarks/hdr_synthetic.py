"""Synthetic HDR benchmarks with ground truth: CRF recovery, and affine vs IMF conversion (Fig. 19).

Scenes: Kodak photos (kodim03, 07, 15, 23 by default) linearised with the inverse sRGB
curve, times a horizontal illumination ramp spanning 2^6, so the radiance has a
wider range than one photo; downsampled by 4 (192 x 128) for speed. Cameras: random
monotone curves drawn from the EMoR model (:func:`srtorch.photometric.sample_emor_crfs`,
seeded). Frames: ``z = Q8(f(q t) + n)``, Gaussian ``n`` with std 1/255, 8-bit quantised.

A. CRF recovery: brackets of 3 frames with ratio r between consecutive exposures,
   r in {2, 4, 8, 16, 32, 50}; scale-invariant CRF error in gray levels
   (:func:`srtorch.photometric.crf_rmse_levels`, levels 5..250) for each srtorch method
   and for OpenCV CalibrateDebevec (side by side).
B. Fig. 19 of the dissertation: two frames with exposure ratio r; the darker is
   converted to the brighter with (i) the least-squares affine model, (ii) the IMF from
   the comparagram, (iii) the IMF from histogram specification; RMSE (0..255) over
   pixels with 5 < z < 250 in both frames. Fitted on the even rows and evaluated on the
   odd rows (held out), and also in-sample (fit and evaluate on all, as in the dissertation);
   a third variant evaluates every pixel the darker frame resolves (5 < z_src < 250),
   where the brighter one may saturate (affine output clipped to [0, 1]).

   ``debevec_new`` = Debevec with the Memorial headline settings (16384 samples stratified
   over the stack, flattest half, one noise reweighting); ``mitsunaga_paper`` = the paper's
   ``g(1) = 1`` normalisation without the ``min_rise`` pair filter.

Run: ``python -m benchmarks.hdr_synthetic [--images 03,07,15,23] [--cameras 3] [--methods ...]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from benchmarks.common import data_root, save_json
from srtorch.photometric import (
    CameraResponse,
    affine_photometric_apply,
    affine_photometric_fit,
    apply_imf,
    crf_rmse_levels,
    estimate_crf,
    imf_from_comparagram,
    imf_from_histograms,
    sample_emor_crfs,
    simulate_exposures,
)

RATIOS = [2, 4, 8, 16, 32, 50]
#: method variants: name -> (estimator, options)
VARIANTS = {
    "debevec_new": (
        "debevec",
        {"samples": 16384, "stratify_by": "stack", "smooth_fraction": 0.5, "reweight": 1},
    ),
    "mitsunaga_paper": ("mitsunaga", {"pin": 1.0, "min_rise": 0.0}),
}
DISSERTATION_FIG19 = {
    "affine": [14.8, 21.1, 27.8, 34.3, 38.7, None],
    "nonlinear": [11.2, 11.6, 11.4, 13.5, 15.9, None],
}


def srgb_to_linear(x: torch.Tensor) -> torch.Tensor:
    return torch.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)


def scenes(ids: list[str]) -> list[torch.Tensor]:
    from srtorch.io import read_image

    out = []
    for i in ids:
        img = read_image(data_root() / "kodak24" / f"kodim{i}.png")[None]
        img = torch.nn.functional.avg_pool2d(img, 4)
        lin = srgb_to_linear(img).clamp_min(1e-4)
        w = lin.shape[-1]
        ramp = 2.0 ** (6 * torch.linspace(0, 1, w) - 3).view(1, 1, 1, w)
        out.append(lin * ramp)
    return out


def opencv_debevec(z: torch.Tensor, t: list[float]) -> CameraResponse:
    import cv2

    ims = [
        np.ascontiguousarray((z[0, j].permute(1, 2, 0).numpy()[:, :, ::-1] * 255).round().astype(np.uint8))
        for j in range(z.shape[1])
    ]
    resp = cv2.createCalibrateDebevec().process(ims, np.array(t, dtype=np.float32))
    lut = torch.from_numpy(resp[:, 0, ::-1].T.copy()).double()
    return CameraResponse(torch.nan_to_num(lut, nan=0.0).float(), method="opencv")


def rmse(a: torch.Tensor, b: torch.Tensor, m: torch.Tensor) -> float:
    return float(((a - b)[m] * 255).pow(2).mean().sqrt())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", default="03,07,15,23")
    ap.add_argument("--cameras", type=int, default=3)
    ap.add_argument(
        "--methods",
        default="debevec,debevec_new,mitsunaga,mitsunaga_paper,mann,emor",
        help="CRF methods and variants (debevec_new: the Memorial headline settings; "
        "mitsunaga_paper: g(1) = 1 normalisation, no min_rise)",
    )
    args = ap.parse_args()
    g = torch.Generator().manual_seed(2009)
    qs = scenes(args.images.split(","))
    cams = sample_emor_crfs(args.cameras, channels=3, generator=g)
    methods = args.methods.split(",")
    crf_err: dict[str, dict[int, list[float]]] = {
        m: {r: [] for r in RATIOS} for m in [*methods, "opencv_debevec"]
    }
    secs: dict[str, list[float]] = {m: [] for m in crf_err}
    fig19 = {k: {r: [] for r in RATIOS} for k in ("affine", "imf_comparagram", "imf_histogram")}
    fig19_in = {k: {r: [] for r in RATIOS} for k in ("affine", "imf_comparagram")}
    fig19_src = {k: {r: [] for r in RATIOS} for k in ("affine", "imf_comparagram")}
    for ci, cam in enumerate(cams):
        for q in qs:
            # exposure: the middle frame puts the scene's median radiance near mid-grey
            t_mid = 0.18 / float(q.median())
            for r in RATIOS:
                t = [t_mid / r, t_mid, t_mid * r]
                z = simulate_exposures(q, t, cam, noise_std=1 / 255, generator=g)
                for m in methods:
                    t0 = time.perf_counter()
                    opts = {} if m == "mann" else {"generator": torch.Generator().manual_seed(0)}
                    base, extra = VARIANTS.get(m, (m, {}))
                    est = estimate_crf(z, t, method=base, **opts, **extra)
                    secs[m].append(time.perf_counter() - t0)
                    crf_err[m][r].append(crf_rmse_levels(est, cam))
                t0 = time.perf_counter()
                crf_err["opencv_debevec"][r].append(crf_rmse_levels(opencv_debevec(z, t), cam))
                secs["opencv_debevec"].append(time.perf_counter() - t0)
                # Fig. 19: convert the darker (t) to the brighter (r t) of a pair
                pair = simulate_exposures(
                    q, [t_mid / np.sqrt(r), t_mid * np.sqrt(r)], cam, noise_std=1 / 255, generator=g
                )
                src, dst = pair[:, 0], pair[:, 1]
                both = (src > 5 / 255) & (src < 250 / 255) & (dst > 5 / 255) & (dst < 250 / 255)
                even = torch.zeros_like(both)
                even[..., 0::2, :] = True
                fit_m, test_m = both & even, both & ~even
                a, b = affine_photometric_fit(src, dst, mask=fit_m)
                fig19["affine"][r].append(rmse(affine_photometric_apply(src, a, b), dst, test_m))
                lut = imf_from_comparagram(src, dst, mask=even)
                fig19["imf_comparagram"][r].append(rmse(apply_imf(src, lut), dst, test_m))
                lut_h = imf_from_histograms(src, dst, mask=even)
                fig19["imf_histogram"][r].append(rmse(apply_imf(src, lut_h), dst, test_m))
                a, b = affine_photometric_fit(src, dst, mask=both)
                fig19_in["affine"][r].append(rmse(affine_photometric_apply(src, a, b), dst, both))
                fig19_in["imf_comparagram"][r].append(
                    rmse(apply_imf(src, imf_from_comparagram(src, dst)), dst, both)
                )
                # conversion domain = every pixel the source frame resolves (destination may saturate)
                sv = (src > 5 / 255) & (src < 250 / 255)
                a, b = affine_photometric_fit(src, dst, mask=sv & even)
                conv = affine_photometric_apply(src, a, b).clamp(0, 1)
                fig19_src["affine"][r].append(rmse(conv, dst, sv & ~even))
                fig19_src["imf_comparagram"][r].append(rmse(apply_imf(src, lut), dst, sv & ~even))
        print(f"camera {ci + 1}/{len(cams)} done", flush=True)

    def mean(d):
        return {str(r): float(np.mean(v)) for r, v in d.items()}

    res_crf = {m: mean(v) for m, v in crf_err.items()}
    res_f19 = {k: mean(v) for k, v in fig19.items()}
    res_f19_in = {k: mean(v) for k, v in fig19_in.items()}
    res_f19_src = {k: mean(v) for k, v in fig19_src.items()}
    print("A. CRF error (gray levels) by exposure ratio", RATIOS)
    for m, v in res_crf.items():
        print(
            f"  {m:16s}", " ".join(f"{v[str(r)]:6.2f}" for r in RATIOS), f"  median {np.median(secs[m]):.2f}s"
        )
    print("B. Fig. 19 conversion RMSE (0..255), held-out rows")
    for k, v in res_f19.items():
        print(f"  {k:16s}", " ".join(f"{v[str(r)]:6.2f}" for r in RATIOS))
    print("   held-out rows, all pixels resolved by the source (affine output clipped to [0, 1])")
    for k, v in res_f19_src.items():
        print(f"  {k:16s}", " ".join(f"{v[str(r)]:6.2f}" for r in RATIOS))
    print("   in-sample")
    for k, v in res_f19_in.items():
        print(f"  {k:16s}", " ".join(f"{v[str(r)]:6.2f}" for r in RATIOS))
    save_json(
        "hdr_synthetic",
        {
            "images": args.images.split(","),
            "cameras": [c.coeffs.tolist() for c in cams],
            "ratios": RATIOS,
            "crf_rmse_levels": res_crf,
            "crf_median_s": {m: float(np.median(v)) for m, v in secs.items()},
            "fig19_heldout": res_f19,
            "fig19_insample": res_f19_in,
            "fig19_heldout_source_valid": res_f19_src,
            "fig19_dissertation": DISSERTATION_FIG19,
        },
    )


if __name__ == "__main__":
    main()
