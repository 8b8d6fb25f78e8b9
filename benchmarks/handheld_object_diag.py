"""Where the moving-object bursts lose (issue 15, session 9): every path, object / ring / background.

For each burst of ``benchmarks/handheld.py --moving`` (same generator, same draws, so the same bursts) this
runs, side by side in one process, every forced ``enhance_burst`` path and the default (``path="auto"``),
and reports PSNR against the ground truth on the whole image, inside the object (the disc as the
reference sees it), on the *ring* around it (HR pixels within ``2·3F + 2`` of the disc: uncovered or
occluded in some frame) and on the *background* (the rest). The same burst *without the object* (the same
hand-shake, the same noise draws, the object pasted nowhere: the static twin) is run too, so the loss the
object causes on the background shows up as twin − moving. Also: the registration's error against the
true homographies (mean displacement over the background, LR px), the calibrated PSF σ, the mean robust
weight on the background and in the object, and what the choice saw (crops, per-candidate held-out PSNR,
motion of the yardstick).

Run:  python -m benchmarks.handheld_object_diag --images 101085 103070 108005 [--paths map map_local ...]
      [--true-h] [--no-twin] [--name NAME]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import cv2
import numpy as np
import torch

from benchmarks.common import data_root, run_metadata, save_json
from benchmarks.handheld import make_burst, psnr

THREADS = int(os.environ.get("SRTORCH_BENCH_THREADS", "1"))
ALL_PATHS = ("map", "handheld", "map_blend", "handheld_local", "map_blend_local", "map_local", "map_edge")


def make_pair(img: np.ndarray, F: int, n: int, rng: np.random.Generator, *, psf: float = 0.5,
              noise: float = 0.01):  # fmt: skip
    """``benchmarks.handheld.make_burst(moving=True)``'s draws, twice rendered: with the object and without.

    Returns ``(gt, frames_moving, frames_static, H_ref_src list, disc mask (H, W))``: ``make_burst`` with
    ``static_twin=True``.
    """
    x, mov, Hs, obj_mask, sta = make_burst(img, F, n, rng, psf=psf, noise=noise, moving=True,
                                           static_twin=True)  # fmt: skip
    return x, mov, sta, Hs, obj_mask


def h_error(H_est: np.ndarray, H_true: list[np.ndarray], bg_lr: np.ndarray) -> list[float]:
    """Mean displacement (LR px) between estimated and true ``H_ref_src`` over the background pixels."""
    ys, xs = np.nonzero(bg_lr)
    p = np.stack([xs, ys, np.ones_like(xs)]).astype(np.float64)
    out = []
    for He, Ht in zip(H_est, H_true):
        a, b = He @ p, Ht @ p
        a, b = a[:2] / a[2], b[:2] / b[2]
        out.append(float(np.sqrt(((a - b) ** 2).sum(0)).mean()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default="cbsd68")
    ap.add_argument("--limit", type=int, default=8, help="bursts generated (the rng sequence of handheld.py)")
    ap.add_argument("--images", nargs="*", default=[], help="run only these (stems); the others are drawn")
    ap.add_argument("--paths", nargs="*", default=list(ALL_PATHS))
    ap.add_argument("--true-h", action="store_true", help="also map / map_local / default with the true H")
    ap.add_argument("--no-twin", action="store_true", help="skip the static twin")
    ap.add_argument("--path-options", default="", help="JSON path_options of an extra 'auto_opts' peer")
    ap.add_argument("--scale", type=int, default=2)
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--name", default="handheld_object_diag")
    a = ap.parse_args()
    torch.set_num_threads(THREADS)
    from srtorch.pipelines import enhance_burst
    from srtorch.registration import register_burst

    files = sorted(p for p in (data_root() / a.set).iterdir() if p.suffix.lower() in (".png", ".jpg", ".tif"))
    rng = np.random.default_rng(a.seed)
    F = a.scale
    rows = []
    for p in files[: a.limit]:
        img = cv2.cvtColor(cv2.imread(str(p), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        gt, mov, sta, Hs, disc = make_pair(img, F, a.frames, rng)
        if a.images and p.stem not in a.images:
            continue
        B = 4 * F
        r = int(2 * 3 * F + 2)
        ker = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1,) * 2)
        dil = cv2.dilate(disc.astype(np.uint8), ker)
        masks = {"all": None, "object": disc, "ring": dil.astype(np.float64) - disc, "bg": 1.0 - dil}
        hl, wl = mov[0].shape[:2]
        bg_lr = cv2.resize(masks["bg"], (wl, hl), interpolation=cv2.INTER_AREA) > 0.999
        row: dict = {"image": p.stem}

        def score(name, out, row=row, masks=masks, gt=gt, B=B):
            for mk, m in masks.items():
                row[f"{name}_{mk}"] = psnr(out, gt, B, m)

        score("bicubic", cv2.resize(mov[0], (wl * F, hl * F), interpolation=cv2.INTER_CUBIC))
        t_true = torch.tensor(np.stack(Hs), dtype=torch.float32)
        bursts = {"moving": mov} if a.no_twin else {"moving": mov, "static": sta}
        for kind, frames in bursts.items():
            tag = "" if kind == "moving" else "static:"
            ft = torch.tensor(np.stack(frames), dtype=torch.float32).permute(0, 3, 1, 2).contiguous()
            reg = register_burst(ft, reference=0, generator=torch.Generator().manual_seed(0))
            H_est = reg.H_ref_src.to(torch.float32)
            row[f"{tag}H_err_bg_lrpx"] = [round(e, 4) for e in h_error(H_est.double().numpy(), Hs, bg_lr)]
            forced = a.paths if kind == "moving" else []
            runs = [("default", "auto", H_est)] + [(q, q, H_est) for q in forced]
            if kind == "static":
                runs += [("map", "map", H_est)]
            if a.true_h and kind == "moving":
                runs += [(f"{q}@trueH", q, t_true) for q in ("auto", "map", "map_local")]
            if a.path_options and kind == "moving":
                runs += [("auto_opts", "auto", H_est)]
            for name, path, Hm in runs:
                t0 = time.process_time()
                kw = {"path_options": json.loads(a.path_options)} if name == "auto_opts" else {}
                res = enhance_burst(ft, F, homographies=Hm, path=path, **kw)
                row[f"cpu_{tag}{name}"] = round(time.process_time() - t0, 2)
                score(f"{tag}{name}", res.image.permute(1, 2, 0).numpy())
                row[f"{tag}{name}_psf"] = res.psf_sigma
                pc = res.path_choice or {}
                row[f"{tag}{name}_taken"] = pc.get("path", path)
                if res.robust_weights is not None:
                    rw = res.robust_weights[1:, 0].numpy()  # (N-1, h, w), reference LR grid
                    d_lr = cv2.resize(disc, (wl, hl), interpolation=cv2.INTER_AREA) > 0.5
                    row[f"{tag}{name}_rw_bg"] = round(float(rw[:, bg_lr].mean()), 3)
                    row[f"{tag}{name}_rw_obj"] = round(float(rw[:, d_lr].mean()), 3)
                if path == "auto" and "psnr_db" in pc:
                    row[f"{tag}{name}_choice"] = {
                        "psnr": {k: round(v, 2) for k, v in pc["psnr_db"].items()},
                        "motion": pc.get("motion"), "crops_yx": pc.get("crops_yx"), "crop": pc.get("crop"),
                        "reason": pc.get("reason"),
                    }  # fmt: skip
        rows.append(row)
        short = {k: (round(v, 2) if isinstance(v, float) else v) for k, v in row.items()}
        print(json.dumps(short), flush=True)
    save_json(a.name, {"rows": rows, "args": vars(a), "meta": run_metadata(), "load_avg": os.getloadavg()})
    print("saved", f"benchmarks/results/{a.name}.json")


if __name__ == "__main__":
    main()
