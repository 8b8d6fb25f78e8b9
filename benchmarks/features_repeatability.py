"""Repeatability of Harris vs CIFT-Harris (R_area, R_max) with OpenCV peers, dissertation protocol and top-N.

Data:
* ``illum_uw``: the UW photometric-stereo sets that have an object mask (buddha, cat, gray,
  horse): 12 images of a static object from a fixed camera under 12 light directions (true
  homography = identity); reference = image 0 vs the other 11; points and counts inside the mask.
* synthetic exposure changes of Kodak photos: each photo re-exposed x1/8 ... x8 through the
  mean EMoR camera response (linearise, scale, re-encode, clip, 8-bit); reference = the photo.
* synthetic *non-uniform* illumination changes of Kodak photos (the dissertation's condition:
  "non-uniform illumination changes and severe saturation"): six smooth gain fields (peak x2, x4,
  x8) through the same response (``features_common.nonuniform_exposures``); reference = the photo.
  Held-out split used for the 2026-12-13 figures: variants chosen on kodim13-16, reported on
  kodim01-06 (``--kodak-range 1-6``).

Protocols: (a) the dissertation's - NMS threshold 2 % of the maximum, 3x3 local maxima,
rate = N / min(N1, N2), repeated = a point within the 3x3 neighbourhood (srtorch.metrics.repeatability);
(b) equal top-N (the N strongest local maxima of every detector).

Peers (same process): kornia Harris (= srtorch Harris, tested identical), OpenCV cornerHarris
(blockSize 7, Sobel 3, k 0.04, same NMS), OpenCV goodFeaturesToTrack (Shi-Tomasi, quality 0.02,
min distance 1; top-N = maxCorners), OpenCV SIFT keypoints (default parameters; top-N by response).

Besides the rate N / min(N1, N2) with N counted in the reference (srtorch.metrics), the JSON
holds the symmetric count (N = min of the repeated points counted on either side) as a check of
the protocol's ambiguity ("min_side_rate").

Run: ``python -m benchmarks.features_repeatability [--kodak-range 1-6] [--skip-kodak] [--skip-nonuniform]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from benchmarks.common import data_root, save_json
from benchmarks.features_common import EmorResponse, load_rgb, luma, nonuniform_exposures
from srtorch.features import cift_response, harris_response, nms
from srtorch.metrics import repeatability


def _cv_u8(g: torch.Tensor) -> np.ndarray:
    return (g[0, 0].clamp(0, 1).numpy() * 255).round().astype(np.uint8)


def det_ours(kind: str, **opts):
    """Response computed once per image; returns ``points(thr, top)``."""

    def f(g, mask):
        if kind == "harris":
            r = harris_response(g)
        else:
            out = cift_response(g, mask=mask, **opts)
            r = out.r_area if kind == "area" else out.r_max
        return lambda thr, top: nms(r, threshold_rel=None if top else thr, top_n=top, mask=mask)[0].points

    return f


def det_cv_harris(g, mask):
    import cv2

    r = torch.from_numpy(cv2.cornerHarris(g[0, 0].numpy().astype(np.float32), 7, 3, 0.04))[None, None]
    return lambda thr, top: nms(r, threshold_rel=None if top else thr, top_n=top, mask=mask)[0].points


def det_cv_gftt(g, mask):
    import cv2

    m = None if mask is None else mask.numpy().astype(np.uint8) * 255

    def pts(thr, top):
        p = cv2.goodFeaturesToTrack(_cv_u8(g), maxCorners=top or 0, qualityLevel=0.02, minDistance=1, mask=m)
        return torch.zeros(0, 2) if p is None else torch.from_numpy(p.reshape(-1, 2).astype(np.float64))

    return pts


def det_cv_sift(g, mask):
    import cv2

    m = None if mask is None else mask.numpy().astype(np.uint8) * 255
    kps = sorted(cv2.SIFT_create().detect(_cv_u8(g), m), key=lambda k: -k.response)

    def pts(thr, top):
        sel = kps[:top] if top else kps
        return torch.tensor([k.pt for k in sel], dtype=torch.float64).reshape(-1, 2)

    return pts


DETECTORS = {
    "harris (kornia/srtorch)": det_ours("harris"),
    "cift R_area (dissertation: gamma 50, 21 centres)": det_ours("area"),
    "cift R_max (dissertation)": det_ours("max"),
    "cift R_area gamma 10": det_ours("area", gamma=10.0),
    "cift R_area on I/255 (normalization none)": det_ours("area", normalization="none"),
    "cift R_area per-centre normalised": det_ours("area", signature_norm="per_centre"),
    "opencv cornerHarris": det_cv_harris,
    "opencv GFTT (Shi-Tomasi)": det_cv_gftt,
    "opencv SIFT": det_cv_sift,
}


def _min_side_rate(pa: torch.Tensor, pb: torch.Tensor) -> float:
    """N / min(N1, N2) with N = min(repeated points of a, repeated points of b) (masks already applied)."""
    if len(pa) == 0 or len(pb) == 0:
        return 0.0
    d = (pa[:, None, :].double() - pb[None, :, :].double()).abs().amax(-1) <= 1.0
    return min(int(d.any(1).sum()), int(d.any(0).sum())) / min(len(pa), len(pb))


def evaluate(sets, protocols) -> dict:
    """sets: list of (name, [grey images (1,1,H,W)], mask or None); image 0 is the reference."""
    out = {}
    for dname, det in DETECTORS.items():
        t0 = time.perf_counter()
        res = {}
        cache = [
            (sname, [det(g, mask) for g in imgs], mask, tuple(imgs[0].shape[-2:]))
            for sname, imgs, mask in sets
        ]
        for pname, (thr, top) in protocols.items():
            rates, reps, n1, sym = [], [], [], []
            per_set = {}
            for sname, dets, mask, size in cache:
                pts = [d(thr, top) for d in dets]
                rr = [
                    repeatability(pts[0], p, size_a=size, size_b=size, mask_a=mask, mask_b=mask)
                    for p in pts[1:]
                ]
                per_set[sname] = float(np.mean([r["rate"] for r in rr]))
                sym += [_min_side_rate(pts[0], p) for p in pts[1:]]
                rates += [r["rate"] for r in rr]
                reps += [r["n_repeated"] for r in rr]
                n1 += [min(r["n_a"], r["n_b"]) for r in rr]
            res[pname] = {
                "rate": float(np.mean(rates)),
                "n_repeated": float(np.mean(reps)),
                "min_n1_n2": float(np.mean(n1)),
                "min_side_rate": float(np.mean(sym)),
                "per_set": per_set,
            }
        res["seconds"] = time.perf_counter() - t0
        out[dname] = res
        print(dname, {k: (v["rate"], v["n_repeated"]) for k, v in res.items() if k != "seconds"}, flush=True)
    base = out["harris (kornia/srtorch)"]
    for d in out.values():
        for p in protocols:
            d[p]["rate_over_harris"] = d[p]["rate"] / max(base[p]["rate"], 1e-12)
            d[p]["repeated_over_harris"] = d[p]["n_repeated"] / max(base[p]["n_repeated"], 1e-12)
    return out


def illum_uw_sets(root):
    d = root / "illum_uw"
    sets = []
    for obj in sorted(p.name for p in d.iterdir() if p.is_dir()):
        mp = d / obj / f"{obj}.mask.png"
        if not mp.exists():
            continue
        imgs = [luma(load_rgb(d / obj / f"{obj}.{i}.png"))[None] for i in range(12)]
        mask = load_rgb(mp)[0] > 0.5
        sets.append((obj, imgs, mask))
    return sets


def kodak_sets(root, names):
    crf = EmorResponse(root)
    ratios = [1 / 8, 1 / 4, 1 / 2, 2, 4, 8]
    sets = []
    for n in names:
        g = luma(load_rgb(root / "kodak24" / n))[None]
        sets.append((n, [g] + [crf.expose(g, r) for r in ratios], None))
    return sets


def nonuniform_sets(root, names):
    crf = EmorResponse(root)
    gen = torch.Generator().manual_seed(1234)
    sets = []
    for n in names:
        g = luma(load_rgb(root / "kodak24" / n))[None]
        sets.append((n, [g, *nonuniform_exposures(crf, g, gen)], None))
    return sets


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--kodak-range", default="1-6", help="Kodak photos a-b (kodimAA..kodimBB)")
    ap.add_argument("--skip-kodak", action="store_true")
    ap.add_argument("--skip-nonuniform", action="store_true")
    ap.add_argument("--skip-illum", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    root = data_root()
    protocols = {"dissertation (2% threshold)": (0.02, None), "top-100": (None, 100), "top-200": (None, 200)}
    payload = {"protocols": {k: {"threshold_rel": v[0], "top_n": v[1]} for k, v in protocols.items()}}
    a, b = (int(v) for v in args.kodak_range.split("-"))
    names = [f"kodim{i:02d}.png" for i in range(a, b + 1)]
    payload["kodak_images"] = names
    if not args.skip_illum:
        print("== illum_uw")
        payload["illum_uw"] = evaluate(illum_uw_sets(root), protocols)
    if not args.skip_kodak:
        payload["kodak_exposure_ratios"] = [1 / 8, 1 / 4, 1 / 2, 2, 4, 8]
        print("== kodak exposures")
        payload["kodak_exposure"] = evaluate(kodak_sets(root, names), protocols)
    if not args.skip_nonuniform:
        print("== kodak non-uniform illumination")
        payload["kodak_nonuniform"] = evaluate(nonuniform_sets(root, names), protocols)
    print(save_json("features_repeatability", payload))


if __name__ == "__main__":
    main()
