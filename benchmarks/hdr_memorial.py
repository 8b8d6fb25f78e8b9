"""Leave-one-exposure-out prediction on the real Memorial Church bracket (Debevec & Malik 1997).

For each held-out frame j (default: the middle frames memorial0065..0072, j = 4..11 of
16): estimate the CRF and the radiance from the other 15 frames, predict frame j as
``z = f(radiance * t_j)`` and report the RMSE (0..255) over the pixels of the real
frame j with 5 < z < 250, excluding the pure-blue (0, 0, 255) registration borders
(masked out of calibration and merge too). Exposure times come from image_list.txt.

Peers, side by side in the same process: OpenCV CalibrateDebevec + MergeDebevec and
CalibrateRobertson + MergeRobertson (defaults), predicted with their own response
curve. srtorch is run with each CRF method (merge weight debevec_crf; the Debevec CRF
also with Debevec's hat and the dissertation's hat).

Run: ``python -m benchmarks.hdr_memorial [--frames 4,5,...] [--methods debevec,...]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from benchmarks.common import data_root, run_metadata, save_json
from srtorch.photometric import CameraResponse, estimate_crf, hdr_merge, predict_frame

WEIGHTS = ("debevec", "debevec_crf", "hat")


def load_memorial():
    import cv2

    root = data_root() / "hdr_memorial"
    rows = [
        ln.split()
        for ln in (root / "image_list.txt").read_text().splitlines()
        if ln.strip() and not ln.startswith("#")
    ]
    names = [r[0] for r in rows]
    times = np.array([float(r[1]) for r in rows])
    bgr = [cv2.imread(str(root / n), cv2.IMREAD_COLOR) for n in names]
    rgb = np.stack([b[:, :, ::-1] for b in bgr])  # (N, H, W, 3) uint8
    blue = (rgb[..., 0] == 0) & (rgb[..., 1] == 0) & (rgb[..., 2] == 255)
    return names, times, bgr, rgb, blue


def rmse_255(pred: np.ndarray, real: np.ndarray, blue: np.ndarray) -> float:
    m = (real > 5) & (real < 250) & (~blue)[..., None]
    d = pred.astype(np.float64) - real.astype(np.float64)
    return float(np.sqrt((d[m] ** 2).mean()))


def opencv_predict(bgr, times, keep, j, kind: str) -> tuple[np.ndarray, bool]:
    import cv2

    ims = [bgr[i] for i in keep]
    tt = times[keep].astype(np.float32)
    if kind == "debevec":
        resp = cv2.createCalibrateDebevec().process(ims, tt)
        hdr = cv2.createMergeDebevec().process(ims, tt, resp)
    else:
        resp = cv2.createCalibrateRobertson().process(ims, tt)
        hdr = cv2.createMergeRobertson().process(ims, tt, resp)
    nan = bool(np.isnan(hdr).any() or np.isnan(resp).any())
    E = hdr.astype(np.float64) * times[j]
    R = resp[:, 0, :].astype(np.float64)  # (256, 3) BGR, radiance * t = R[z]
    R = np.maximum.accumulate(np.nan_to_num(R, nan=0.0), axis=0)
    pred = np.stack([np.interp(E[..., c], R[:, c], np.arange(256.0)) for c in range(3)], -1)
    return pred[..., ::-1], nan  # RGB


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default="4,5,6,7,8,9,10,11", help="held-out frame indices (0..15)")
    ap.add_argument("--methods", default="debevec,mitsunaga,mann,emor")
    ap.add_argument("--weights", default=",".join(WEIGHTS), help="merge weights tried with debevec")
    ap.add_argument("--no-robertson", action="store_true")
    ap.add_argument("--tag", default="", help="suffix of the JSON name (to run frame subsets in parallel)")
    args = ap.parse_args()
    names, times, bgr, rgb, blue = load_memorial()
    N = len(names)
    burst = torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255
    valid = torch.from_numpy(~blue)[:, None]
    frames = [int(x) for x in args.frames.split(",")]
    methods = args.methods.split(",")
    weights = args.weights.split(",")
    rows: dict[str, list[float]] = {}
    secs: dict[str, list[float]] = {}
    nans: dict[str, int] = {}
    for j in frames:
        keep = [i for i in range(N) if i != j]
        for kind in ["debevec"] + ([] if args.no_robertson else ["robertson"]):
            t0 = time.perf_counter()
            pred, nan = opencv_predict(bgr, times, keep, j, kind)
            key = f"opencv_{kind}"
            rows.setdefault(key, []).append(rmse_255(pred, rgb[j], blue[j]) if not nan else float("nan"))
            secs.setdefault(key, []).append(time.perf_counter() - t0)
            nans[key] = nans.get(key, 0) + int(nan)
        for m in methods:
            t0 = time.perf_counter()
            opts = {} if m == "mann" else {"generator": torch.Generator().manual_seed(0)}
            crf: CameraResponse = estimate_crf(burst[keep], times[keep], method=m, valid=valid[keep], **opts)
            t_used = crf.exposure_times if crf.exposure_times is not None else torch.tensor(times[keep])
            t_cal = time.perf_counter() - t0
            for w in weights if m == "debevec" else ("debevec_crf",):
                t1 = time.perf_counter()
                rad = hdr_merge(burst[keep], t_used, crf, weight=w, valid=valid[keep])
                # frame j's time in the CRF's units (Mitsunaga refines the times: rescale from a neighbour)
                tj = float(times[j])
                if m == "mitsunaga":
                    ref = int(np.argmin(np.abs(np.log(times[keep] / times[j]))))
                    tj = float(t_used[ref]) * float(times[j] / times[keep][ref])
                pred = predict_frame(rad, tj, crf)[0].permute(1, 2, 0).numpy() * 255
                key = f"srtorch_{m}_{w}"
                bad = not np.isfinite(pred).all()
                rows.setdefault(key, []).append(rmse_255(pred, rgb[j], blue[j]) if not bad else float("nan"))
                secs.setdefault(key, []).append(t_cal + time.perf_counter() - t1)
                nans[key] = nans.get(key, 0) + int(bad)
        print(j, names[j], {k: round(v[-1], 3) for k, v in rows.items()}, flush=True)
    ref = float(np.mean(rows["opencv_debevec"]))
    summary = {
        k: {
            "per_frame": v,
            "mean_rmse": float(np.mean(v)),
            "ratio_to_opencv_debevec": float(np.mean(v)) / ref,
            "nan_frames": nans[k],
            "median_s": float(np.median(secs[k])),
        }
        for k, v in rows.items()
    }
    for k, s in sorted(
        summary.items(), key=lambda kv: kv[1]["mean_rmse"] if np.isfinite(kv[1]["mean_rmse"]) else 1e9
    ):
        print(
            f"{k:34s} mean RMSE {s['mean_rmse']:7.3f}  x{s['ratio_to_opencv_debevec']:.3f}  "
            f"nan {s['nan_frames']}  {s['median_s']:.1f}s"
        )
    save_json(
        "hdr_memorial" + (f"_{args.tag}" if args.tag else ""),
        {
            "held_out": [names[j] for j in frames],
            "metric": "RMSE 0..255 over real frame pixels 5<z<250, blue borders excluded",
            "results": summary,
            "meta_run": run_metadata(),
        },
    )


if __name__ == "__main__":
    main()
