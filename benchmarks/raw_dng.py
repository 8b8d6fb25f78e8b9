"""The raw path on the two real DNGs of ``../shared/data/raw_dng`` (issue 7, item 4).

For each DNG:

1. **single frame**, whole visible area: :func:`srtorch.pipelines.raw_burst.process_raw_burst`
   (levels, camera white balance, colour matrix, sRGB) with bilinear demosaicking, checked
   against LibRaw's own development (``rawpy.postprocess``: linear demosaic, camera WB,
   sRGB primaries, linear gamma, no auto-brightness) - PSNR of the linear sRGB images
   (16 px border excluded) - and with the default method (``zhang2005``), timed.
2. **burst built from the one DNG**: ``--frames`` crops of ``--crop`` px shifted by *even*
   offsets (the CFA phase stays), so the true ``H_ref_src`` is a known translation in mosaic
   pixels; registered on the green channel, then multi-frame demosaicking (scale 1) and
   DSR (scale 2). Reported: the registration error in mosaic pixels, timings.

A centre crop of each display image is written to ``docs/img/raw_<name>.jpg`` (``--write-img``).

3. **synthetic raw bursts with ground truth** (``--synthetic K``): K Kodak centre crops through
   :func:`srtorch.synth.synthesize_burst` (8 frames, RGGB, shifts up to 2 px, rotations up to
   0.5 deg, noise 0.01, 8-bit; scale 1 without blur for demosaicking, scale 2 with a Gaussian
   PSF of 1 LR px for DSR/OSR), run through ``process_raw_burst`` with *estimated* motion
   (green registration) and with the true motion; CPSNR (8-bit, 10 px border at scale 1,
   16 HR px at scale 2) against the noise-free reference / HR image. White balance and colour
   matrix are off (the synthetic "camera" is sRGB).

Run: ``python -m benchmarks.raw_dng [--crop 256] [--frames 5] [--write-img] [--synthetic 6]``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from benchmarks.common import data_root, run_metadata, save_json

_OFFSETS = [(0, 0), (2, 0), (0, 2), (4, 2), (2, 6), (6, 4), (8, 0), (0, 8)]


def _psnr(a: torch.Tensor, b: torch.Tensor, border: int = 16) -> float:
    d = (a.double().clamp(0, 1) - b.double().clamp(0, 1))[..., border:-border, border:-border]
    return float(-10 * torch.log10((d**2).mean()))


def _cpsnr8(x: torch.Tensor, ref: torch.Tensor, border: int) -> float:
    o = (x.clamp(0, 1) * 255).round().double()
    r = (ref.clamp(0, 1) * 255).round().double()
    d = (o - r)[..., border:-border, border:-border]
    return float(10 * torch.log10(255.0**2 / (d**2).mean()))


def _grid_error(Ha: torch.Tensor, Hb: torch.Tensor, size_hw) -> float:
    """Mean distance (px) between where ``Ha`` and ``Hb`` map a grid of points (every 8 px)."""
    ys, xs = torch.meshgrid(
        torch.arange(0, size_hw[0], 8.0, dtype=torch.float64),
        torch.arange(0, size_hw[1], 8.0, dtype=torch.float64),
        indexing="ij",
    )
    p = torch.stack([xs, ys, torch.ones_like(xs)], -1).reshape(-1, 3)
    qa, qb = torch.einsum("nij,pj->npi", Ha, p), torch.einsum("nij,pj->npi", Hb, p)
    return float((qa[..., :2] / qa[..., 2:3] - qb[..., :2] / qb[..., 2:3]).norm(dim=-1).mean())


def _synthetic(k: int) -> dict:
    import cv2

    from srtorch.pipelines.raw_burst import process_raw_burst
    from srtorch.synth import synthesize_burst

    files = sorted((data_root() / "kodak24").glob("kodim*.png"))[:k]
    none = {"white_balance": "none", "color_matrix": "none", "adjust_maximum": 0.0}
    rows: dict[str, list[float]] = {}
    secs: dict[str, float] = {}
    reg_err: list[float] = []

    def add(name: str, value: float, dt: float) -> None:
        rows.setdefault(name, []).append(value)
        secs[name] = secs.get(name, 0.0) + dt

    for i, f in enumerate(files):
        im = cv2.imread(str(f))[:, :, ::-1]
        h, w = im.shape[:2]
        for F, size, border in ((1, 256, 10), (2, 192, 16)):
            c = size + 16
            y0, x0 = (h - c) // 2, (w - c) // 2
            x = torch.from_numpy(np.ascontiguousarray(im[y0 : y0 + c, x0 : x0 + c]) / 255.0).permute(2, 0, 1)
            sb = synthesize_burst(
                x.float(), 8, F, psf=None if F == 1 else 1.0, cfa="RGGB", noise_sigma=0.01,
                max_shift=2.0, max_rotation_deg=0.5, max_scale=0.0, max_perspective=0.0, margin=8 // F,
                generator=torch.Generator().manual_seed(3000 + 10 * i + F),
            )  # fmt: skip
            z, Ht, gt = sb.frames[0], sb.H_ref_src[0], sb.hr[0]
            modes = ("single", "multiframe") if F == 1 else ("single", "dsr", "osr")
            for mode in modes:
                for motion in ("true", "registered") if mode != "single" else ("-",):
                    kw = dict(cfa="RGGB", mode=mode, generator=torch.Generator().manual_seed(0), **none)
                    kw["homographies"] = Ht if motion == "true" else None
                    if F > 1:
                        kw.update(method="ibp", max_iter=20, tol=0.0)
                    t0 = time.perf_counter()
                    r = process_raw_burst(z, F, **kw)
                    dt = time.perf_counter() - t0
                    label = f"x{F} {mode}" + ("" if motion == "-" else f" ({motion} motion)")
                    add(label, _cpsnr8(r.camera_rgb, gt, border), dt)
                    if motion == "registered":
                        ok = r.frames_used
                        reg_err.append(_grid_error(r.H_ref_src[ok], Ht[ok].double(), z.shape[-2:]))
                        add(f"x{F} {mode} frames registered (of 8)", float(len(ok)), 0.0)
        print(f"[{i + 1}/{len(files)}] {f.name}: " + ", ".join(f"{k} {v[-1]:.2f}" for k, v in rows.items()),
              flush=True)  # fmt: skip
    res = {k: {"mean": float(np.mean(v)), "per_image": v, "seconds": secs[k]} for k, v in rows.items()}
    res["mean_registration_error_px"] = float(np.mean(reg_err)) if reg_err else None
    print("| synthetic raw burst (8 frames) | CPSNR dB | s |\n|---|---:|---:|")
    for kk, v in res.items():
        if isinstance(v, dict):
            print(f"| {kk} | {v['mean']:.2f} | {v['seconds']:.1f} |")
    print(f"mean registration error (mosaic px, over a grid): {res['mean_registration_error_px']}")
    return res


def main(argv=None) -> dict:
    import rawpy

    from srtorch.io import Burst, load_burst, write_image
    from srtorch.pipelines.raw_burst import process_raw_burst

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--crop", type=int, default=256)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--write-img", action="store_true")
    ap.add_argument("--synthetic", type=int, default=6, help="Kodak crops for part 3 (0: skip)")
    ap.add_argument("--skip-dng", action="store_true")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    out: dict = {"setup": vars(args), "files": {}}
    dngs = [] if args.skip_dng else sorted((data_root() / "raw_dng").glob("*.dng"))
    for path in dngs:
        name = path.stem
        rec: dict = {}
        # 1. single frame vs LibRaw
        t0 = time.perf_counter()
        r_bil = process_raw_burst([path], 1, mode="single", demosaic_method="bilinear")
        rec["single_bilinear_s"] = time.perf_counter() - t0
        with rawpy.imread(str(path)) as raw:
            lib = raw.postprocess(
                demosaic_algorithm=rawpy.DemosaicAlgorithm.LINEAR, use_camera_wb=True, no_auto_bright=True,
                output_bps=16, gamma=(1, 1), user_flip=0, output_color=rawpy.ColorSpace.sRGB,
            )  # fmt: skip
        lib_t = torch.from_numpy(lib.astype(np.float64) / 65535).permute(2, 0, 1)
        if tuple(lib_t.shape) == tuple(r_bil.linear.shape):
            rec["psnr_linear_vs_libraw_db"] = _psnr(r_bil.linear, lib_t)
            rec["mean_ratio_libraw_over_ours"] = (
                lib_t.mean((1, 2)) / r_bil.linear.double().clamp(0, 1).mean((1, 2))
            ).tolist()
        else:
            rec["psnr_linear_vs_libraw_db"] = None
        t0 = time.perf_counter()
        r = process_raw_burst([path], 1, mode="single")
        rec["single_default_s"] = time.perf_counter() - t0
        h, w = r.image.shape[-2:]
        rec["size_hw"] = [h, w]
        rec["single_default_s_per_mp"] = rec["single_default_s"] / (h * w / 1e6)
        rec["white_balance"], rec["wb_source"] = r.white_balance, r.white_balance_source
        rec["color_matrix_source"] = r.color_matrix_source
        rec["white_level_gain"] = r.metadata.get("white_level_gain")
        # 2. burst of shifted crops of the one DNG
        full = load_burst([path])
        c = args.crop
        y0, x0 = (h // 2 - c // 2) // 2 * 2, (w // 2 - c // 2) // 2 * 2
        offs = _OFFSETS[: args.frames]
        z = full.frames[0, :, :, :]
        frames = torch.stack([z[:, y0 + dy : y0 + dy + c, x0 + dx : x0 + dx + c] for dx, dy in offs])
        bb = Burst(
            frames, cfa=full.cfa, metadata=[full.metadata[0]] * len(offs), paths=[str(path)] * len(offs)
        )
        truth = torch.tensor(offs, dtype=torch.float64)
        for mode, F in (("multiframe", 1), ("dsr", 2)):
            t0 = time.perf_counter()
            rb = process_raw_burst(bb, F, mode=mode, generator=torch.Generator().manual_seed(0))
            dt = time.perf_counter() - t0
            ok = [i for i in rb.frames_used]
            err = (rb.H_ref_src[ok, :2, 2] - truth[ok]).abs().max().item() if ok else float("nan")
            lin_err = (rb.H_ref_src[ok, :2, :2] - torch.eye(2, dtype=torch.float64)).abs().max().item()
            rec[f"burst_{mode}"] = {
                "scale": F,
                "frames": len(offs),
                "crop": c,
                "status": rb.status,
                "max_translation_error_px": err,
                "max_linear_part_error": lin_err,
                "seconds": dt,
                "timings": {k: round(v, 3) for k, v in rb.timings.items()},
            }
            if args.write_img and mode == "multiframe":
                img = Path(__file__).resolve().parents[1] / "docs" / "img" / f"raw_{name}.jpg"
                img.parent.mkdir(parents=True, exist_ok=True)
                write_image(img, rb.image)
                rec["image"] = str(img.relative_to(img.parents[2]))
        # the same crop, single-frame, for the visual comparison
        out["files"][name] = rec
        print(name, {k: v for k, v in rec.items() if not k.startswith("burst")}, flush=True)
        for k in ("burst_multiframe", "burst_dsr"):
            print("  ", k, rec[k], flush=True)
    if args.synthetic:
        out["synthetic"] = _synthetic(args.synthetic)
    print(f"wrote {save_json('raw_dng', out)}")
    return out


if __name__ == "__main__":
    print(run_metadata())
    main()
