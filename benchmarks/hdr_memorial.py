"""Leave-one-exposure-out prediction on the real Memorial Church bracket (Debevec & Malik 1997).

For each held-out frame j (default: the middle frames memorial0065..0072, j = 4..11 of
16): estimate the CRF and the radiance from the other 15 frames, predict frame j as
``z = f(radiance * t_j)`` and report the RMSE (0..255) over the pixels of the real
frame j with 5 < z < 250, excluding the pure-blue (0, 0, 255) registration borders
(masked out of calibration and merge too). Only the PNG frames and the exposure times of
image_list.txt are used (not memorial.hdr).

Protocol: every srtorch setting is fixed a priori (below) or chosen by internal
cross-validation on the 15 training frames (never on frame j):

* ``srtorch_debevec_noise`` (headline, a priori): Debevec-Malik with 16384 samples
  stratified over the stack's brightness in the flattest half of the pixels, one
  noise-model reweighting, lambda 50 (the old default); merge weight ``noise`` = inverse
  of the per-level log-exposure variance measured from the fit's own leave-one-frame-out
  residuals.
* ``srtorch_debevec_cv`` (nested cross-validation): the CRF settings (old or new) and the
  merge weight (CV_WEIGHTS) chosen per held-out frame by the leave-one-exposure-out RMSE
  of the other 7 middle frames (``--cv-frames`` minus j, each predicted from the other 14
  training frames; every 8th row/column; the CRF fitted once on the 15 training frames).
* ``srtorch_debevec_cv_prox`` (session 3): the same nested CV choosing also the width (stops)
  of the exposure-proximity frame weights (CV_PROXIMITY, ``inf`` = none;
  :func:`srtorch.photometric.exposure_proximity`): the merge that predicts frame j favours the
  training frames exposed like j. The width is a function of the known exposure time t_j only.
* ``srtorch_debevec_cv_refit`` (``--cv-refit``, fully nested): as ``_cv_prox``, but each inner
  score comes from CRFs refitted without that inner frame (the inner CV then scores the CRF
  settings honestly too; ~7x the fitting cost).
* ``srtorch_debevec_old``: the previous defaults (4096 samples stratified on the median
  frame, merge ``debevec_crf``; that weight was picked on these test frames in the old run);
  ``srtorch_debevec_old_noise``: the same CRF merged with ``noise``.
* ``srtorch_<mitsunaga|emor|mann>_<weight>``: the other estimators (``--other-weights``,
  default ``debevec_crf``).

Peers, side by side in the same process: OpenCV CalibrateDebevec + MergeDebevec and
CalibrateRobertson + MergeRobertson (defaults), predicted with their own response curve.

Run: ``python -m benchmarks.hdr_memorial [--frames 4,5,...] [--methods debevec,...] [--no-robertson]
[--cv-refit]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from benchmarks.common import data_root, run_metadata, save_json
from srtorch.photometric import (
    estimate_crf,
    exposure_proximity,
    hdr_merge,
    leave_one_exposure_out,
    predict_frame,
)

#: a-priori Debevec settings of the headline configuration
DEBEVEC_NEW = {"samples": 16384, "stratify_by": "stack", "smooth_fraction": 0.5, "reweight": 1}
#: merge weights the internal cross-validation chooses from
CV_WEIGHTS = ("hat", "debevec", "crf", "crf2", "debevec_crf", "noise")
#: widths (stops) of the exposure-proximity frame weights the internal CV chooses from (inf: none)
CV_PROXIMITY = (float("inf"), 4.0, 2.0, 1.0, 0.5)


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


def _predict(burst, t_used, crf, w, valid, tj, prox: float = float("inf")) -> np.ndarray:
    fw = None if not np.isfinite(prox) else exposure_proximity(t_used, tj, prox)
    rad = hdr_merge(burst, t_used, crf, weight=w, valid=valid, frame_weights=fw)
    return predict_frame(rad, tj, crf)[0].permute(1, 2, 0).numpy() * 255


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", default="4,5,6,7,8,9,10,11", help="held-out frame indices (0..15)")
    ap.add_argument("--methods", default="debevec,mitsunaga,mann,emor")
    ap.add_argument("--cv-stride", type=int, default=8, help="pixel stride of the internal cross-validation")
    ap.add_argument(
        "--cv-frames",
        default="4,5,6,7,8,9,10,11",
        help="frames the internal cross-validation predicts (those of them in the training set)",
    )
    ap.add_argument(
        "--other-weights",
        default="debevec_crf",
        help="merge weights for mitsunaga / mann / emor (comma list)",
    )
    ap.add_argument(
        "--cv-proximity",
        default=",".join(f"{p:g}" for p in CV_PROXIMITY),
        help="exposure-proximity widths (stops; inf = none) the internal CV chooses from",
    )
    ap.add_argument(
        "--cv-refit",
        action="store_true",
        help="also the fully nested CV: the CRFs refitted without each inner held-out frame (~7x cost)",
    )
    ap.add_argument("--no-cv", action="store_true", help="skip the internal cross-validation variant")
    ap.add_argument("--no-robertson", action="store_true")
    ap.add_argument("--tag", default="", help="suffix of the JSON name (to run frame subsets in parallel)")
    args = ap.parse_args()
    names, times, bgr, rgb, blue = load_memorial()
    N = len(names)
    burst = torch.from_numpy(rgb).permute(0, 3, 1, 2).float() / 255
    valid = torch.from_numpy(~blue)[:, None]
    frames = [int(x) for x in args.frames.split(",")]
    cv_range = [int(x) for x in args.cv_frames.split(",")]
    methods = args.methods.split(",")
    weights = args.other_weights.split(",")
    proxs = [float(x) for x in args.cv_proximity.split(",")]
    rows: dict[str, list[float]] = {}
    secs: dict[str, list[float]] = {}
    nans: dict[str, int] = {}
    cv_choice: dict[str, dict[str, float]] = {}

    def record(key: str, pred: np.ndarray, j: int, dt: float) -> None:
        bad = not np.isfinite(pred).all()
        rows.setdefault(key, []).append(rmse_255(pred, rgb[j], blue[j]) if not bad else float("nan"))
        secs.setdefault(key, []).append(dt)
        nans[key] = nans.get(key, 0) + int(bad)

    for j in frames:
        keep = [i for i in range(N) if i != j]
        bk, vk, tk = burst[keep], valid[keep], torch.tensor(times[keep])
        for kind in ["debevec"] + ([] if args.no_robertson else ["robertson"]):
            t0 = time.perf_counter()
            pred, nan = opencv_predict(bgr, times, keep, j, kind)
            record(f"opencv_{kind}", np.full_like(pred, np.nan) if nan else pred, j, time.perf_counter() - t0)
        for m in methods:
            gen = {} if m == "mann" else {"generator": torch.Generator().manual_seed(0)}
            if m == "debevec":
                tj = float(times[j])
                t0 = time.perf_counter()
                crfs = {"old": estimate_crf(bk, tk, method="debevec", valid=vk, **gen)}
                t_old = time.perf_counter() - t0
                record(
                    "srtorch_debevec_old",
                    _predict(bk, tk, crfs["old"], "debevec_crf", vk, tj),
                    j,
                    time.perf_counter() - t0,
                )
                t1 = time.perf_counter()
                record(
                    "srtorch_debevec_old_noise",
                    _predict(bk, tk, crfs["old"], "noise", vk, tj),
                    j,
                    t_old + time.perf_counter() - t1,
                )
                t0 = time.perf_counter()
                crfs["new"] = estimate_crf(bk, tk, method="debevec", valid=vk, **gen, **DEBEVEC_NEW)
                t_new = time.perf_counter() - t0
                t1 = time.perf_counter()
                record(
                    "srtorch_debevec_noise",
                    _predict(bk, tk, crfs["new"], "noise", vk, tj),
                    j,
                    t_new + time.perf_counter() - t1,
                )
                if not args.no_cv:
                    # inner held-out frames: the training frames of the evaluated (middle) range
                    inner = [keep.index(i) for i in cv_range if i != j]
                    # nested: (CRF settings, merge weight) by leave-one-exposure-out on the 15 training frames
                    t1 = time.perf_counter()
                    scores = {
                        f"{c}/{w}/{p:g}": float(
                            leave_one_exposure_out(
                                bk,
                                tk,
                                crfs[c],
                                weight=w,
                                valid=vk,
                                stride=args.cv_stride,
                                frames=inner,
                                proximity=None if not np.isfinite(p) else p,
                            ).nanmean()
                        )
                        for c in crfs
                        for w in CV_WEIGHTS
                        for p in proxs
                    }
                    t_cv = time.perf_counter() - t1
                    # session-2 row: (CRF, weight) only; session-3 row: (CRF, weight, proximity)
                    plain = {k: v for k, v in scores.items() if k.endswith("/inf")}
                    cv_choice[names[j]] = {
                        "chosen": min(plain, key=plain.get),
                        "chosen_prox": min(scores, key=scores.get),
                        **scores,
                    }
                    for key, pool in (("srtorch_debevec_cv", plain), ("srtorch_debevec_cv_prox", scores)):
                        c_best, w_best, p_best = min(pool, key=pool.get).split("/")
                        t1 = time.perf_counter()
                        record(
                            key,
                            _predict(bk, tk, crfs[c_best], w_best, vk, tj, float(p_best)),
                            j,
                            t_old + t_new + t_cv + time.perf_counter() - t1,
                        )
                if args.cv_refit and not args.no_cv:
                    # fully nested: for each inner frame i, both CRFs refitted on the 14 other
                    # training frames, then (CRF settings, weight, proximity) scored on frame i
                    t1 = time.perf_counter()
                    acc: dict[str, list[float]] = {}
                    for i in inner:
                        ki = [a for a in range(N - 1) if a != i]
                        for c, kw in (("old", {}), ("new", DEBEVEC_NEW)):
                            ci = estimate_crf(bk[ki], tk[ki], method="debevec", valid=vk[ki], **gen, **kw)
                            for w in CV_WEIGHTS:
                                for p in proxs:
                                    r = leave_one_exposure_out(
                                        bk,
                                        tk,
                                        ci,
                                        weight=w,
                                        valid=vk,
                                        stride=args.cv_stride,
                                        frames=[i],
                                        proximity=None if not np.isfinite(p) else p,
                                    )
                                    acc.setdefault(f"{c}/{w}/{p:g}", []).append(float(r[0]))
                    rscores = {k: float(np.nanmean(v)) for k, v in acc.items()}
                    t_cv = time.perf_counter() - t1
                    cv_choice[names[j]]["chosen_refit"] = min(rscores, key=rscores.get)
                    cv_choice[names[j]]["refit_scores"] = rscores
                    c_best, w_best, p_best = min(rscores, key=rscores.get).split("/")
                    t1 = time.perf_counter()
                    record(
                        "srtorch_debevec_cv_refit",
                        _predict(bk, tk, crfs[c_best], w_best, vk, tj, float(p_best)),
                        j,
                        t_old + t_new + t_cv + time.perf_counter() - t1,
                    )
                continue
            t0 = time.perf_counter()
            crf = estimate_crf(bk, tk, method=m, valid=vk, **gen)
            t_used = crf.exposure_times if crf.exposure_times is not None else tk
            # frame j's time in the CRF's units (Mitsunaga may refine the times: rescale from a neighbour)
            tj = float(times[j])
            if m == "mitsunaga":
                ref = int(np.argmin(np.abs(np.log(times[keep] / times[j]))))
                tj = float(t_used[ref]) * float(times[j] / times[keep][ref])
            t_cal = time.perf_counter() - t0
            for w in weights:
                t1 = time.perf_counter()
                record(
                    f"srtorch_{m}_{w}",
                    _predict(bk, t_used, crf, w, vk, tj),
                    j,
                    t_cal + time.perf_counter() - t1,
                )
        print(
            j,
            names[j],
            {k: round(v[-1], 3) for k, v in rows.items()},
            cv_choice.get(names[j], ""),
            flush=True,
        )
    ref = float(np.mean(rows["opencv_debevec"]))
    summary = {
        k: {
            "per_frame": dict(zip([names[j] for j in frames], v)),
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
            "protocol": "settings a priori (DEBEVEC_NEW, weight noise) or internal CV on the training frames",
            "debevec_new": DEBEVEC_NEW,
            "cv_weights": list(CV_WEIGHTS),
            "cv_choice": cv_choice,
            "results": summary,
            "meta_run": run_metadata(),
        },
    )


if __name__ == "__main__":
    main()
