"""Demosaicking benchmark on Kodak-24: CPSNR and time per megapixel, peers side by side.

Protocol (reproduces the issue's peer figures: bilinear 30.24, OpenCV VNG 35.24,
Malvar 35.78, Menon 39.27 dB): RGGB mosaic of each 8-bit image (as floats in [0, 1]);
every output clipped to [0, 1] and rounded to 8 bits; CPSNR = 10 log10(255^2 / MSE) with
the MSE over the three channels jointly, 10-pixel border excluded; the table gives the mean
over images of the per-image CPSNR. OpenCV gets the 8-bit mosaic (it needs integers).
Time: wall time (and process CPU time) of each call (single image, no batching) summed over
the images divided by the megapixels; one warm-up call first. (``benchmarks.demosaic_speed``
times the POCS methods against Menon alone, at 1 and 2 threads.)

Multi-frame part: for each Kodak image, a centre crop (``--mf-crop``) is turned into an
8-frame Bayer burst with :func:`srtorch.synth.synthesize_burst` (scale 1, no blur, random
sub-pixel shifts up to 2 px and rotations up to 0.5 degrees, noise sigma 0.01, 8-bit
quantisation, seeded per image, true homographies given to the method); CPSNR against the
noise-free reference frame, same protocol, over all images, without ``TUNING_IMAGES``
(kodim01-04, on which ``TUNED_MF`` was chosen) and on the two ``SPLITS`` (kodim01-12, where
``noise_adapted_settings`` was chosen, and kodim13-24, where it was confirmed).

Run: ``python -m benchmarks.demosaic_kodak`` (all 24 images; ``--images 6`` for a subset,
``--no-mf`` to skip the multi-frame part, ``--threads`` to change the torch/OpenCV threads).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from benchmarks.common import data_root, run_metadata, save_json, sync

BORDER = 10
#: Kodak images the multi-frame options were tuned on (held out from the reported figure).
TUNING_IMAGES = ("kodim01.png", "kodim02.png", "kodim03.png", "kodim04.png")
#: multi-frame options chosen on TUNING_IMAGES (noise-level green shrinkage, 2 iterations, T_d = 0).
TUNED_MF = {"settings": "dissertation", "n_iter": 2, "t_d": 0.0, "t_g": 0.001}
#: the two splits of session 6: srtorch.demosaic.noise_adapted_settings was chosen on the first
#: (kodim01-12) and confirmed on the second (kodim13-24).
SPLITS = {"kodim01-12": tuple(f"kodim{i:02d}.png" for i in range(1, 13)),
          "kodim13-24": tuple(f"kodim{i:02d}.png" for i in range(13, 25))}  # fmt: skip


def cpsnr8(out_hwc: np.ndarray, ref_u8: np.ndarray, border: int = BORDER) -> float:
    """CPSNR of a float [0, 1] output (clipped, rounded to 8 bits) against an 8-bit reference."""
    o = np.round(np.clip(out_hwc, 0, 1) * 255.0)
    r = ref_u8.astype(np.float64)
    d = (o - r)[border:-border, border:-border]
    return float(10 * np.log10(255.0**2 / np.mean(d**2)))


_CPU = {"s": 0.0}  # process CPU time of the last _timed call


def _timed(fn, *args, device=None, **kwargs):
    sync(device)
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn(*args, **kwargs)
    sync(device)
    _CPU["s"] = time.process_time() - c0
    return out, time.perf_counter() - t0


def main(argv=None) -> dict:
    import cv2

    from srtorch.demosaic import demosaic, mosaic

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--images", type=int, default=None, help="number of images (default all)")
    ap.add_argument(
        "--set", default="kodak24", help="image folder under the data root (kodak24, cbsd68; *.png)"
    )
    ap.add_argument("--threads", type=int, default=1, help="torch and OpenCV threads (default 1)")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--no-mf", action="store_true", help="skip the multi-frame part")
    ap.add_argument("--mf-crop", type=int, default=256, help="crop size of the multi-frame bursts")
    ap.add_argument("--mf-images", type=int, default=24)
    ap.add_argument(
        "--mf-select",
        nargs="+",
        default=None,
        help="run only the multi-frame rows whose name contains one of these",
    )
    ap.add_argument("--no-sf", action="store_true", help="skip the single-frame part")
    ap.add_argument(
        "--skip", nargs="+", default=(), help="leave out the srtorch rows whose name contains one of these"
    )
    ap.add_argument(
        "--name", default="demosaic_kodak", help="results file name (benchmarks/results/NAME.json)"
    )
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    torch.set_grad_enabled(False)
    dev = torch.device(args.device)

    import colour_demosaicing as cd

    files = sorted((data_root() / args.set).glob("*.png"))[: args.images]
    ours = {
        "srtorch bilinear": ("bilinear", {}),
        "srtorch malvar2004": ("malvar2004", {}),
        "srtorch hamilton_adams": ("hamilton_adams", {}),
        "srtorch menon2007": ("menon2007", {}),
        "srtorch zhang2005 (DLMMSE green, colour-difference R/B)": ("zhang2005", {}),
        "srtorch gunturk2002 (paper setting: bilinear init, green update)": (
            "gunturk2002",
            {"init": "bilinear", "green_update": True},
        ),
        "srtorch gevrekci2009 (paper setting: bilinear init, green update)": (
            "gevrekci2009",
            {"init": "bilinear", "green_update": True},
        ),
        "srtorch gunturk2002 (menon2007 init)": ("gunturk2002", {"init": "menon2007"}),
        "srtorch gevrekci2009 (menon2007 init)": ("gevrekci2009", {"init": "menon2007"}),
        "srtorch gunturk2002 (zhang2005 init)": ("gunturk2002", {"init": "zhang2005"}),
        "srtorch gevrekci2009 (zhang2005 init)": ("gevrekci2009", {"init": "zhang2005"}),
        "srtorch kiku2013 (RI)": ("kiku2013", {}),
        "srtorch kiku2014 (MLRI)": ("kiku2014", {}),
        "srtorch monno2015 (ARI)": ("monno2015", {}),
        "srtorch gevrekci2009 (kiku2014 init)": ("gevrekci2009", {"init": "kiku2014"}),
        "srtorch gevrekci2009 (monno2015 init)": ("gevrekci2009", {"init": "monno2015"}),
    }
    ours = {k: v for k, v in ours.items() if not any(s in k for s in args.skip)}
    peers_f = {
        "colour-demosaicing bilinear": cd.demosaicing_CFA_Bayer_bilinear,
        "colour-demosaicing Malvar2004": cd.demosaicing_CFA_Bayer_Malvar2004,
        "colour-demosaicing Menon2007": cd.demosaicing_CFA_Bayer_Menon2007,
    }
    peers_cv = {
        "OpenCV bilinear": cv2.COLOR_BayerBG2BGR,  # srtorch RGGB = OpenCV BayerBG
        "OpenCV VNG": cv2.COLOR_BayerBG2BGR_VNG,
        "OpenCV EA": cv2.COLOR_BayerBG2BGR_EA,
    }
    names = list(ours) + list(peers_f) + list(peers_cv)
    psnr = {k: [] for k in names}
    secs = {k: 0.0 for k in names}
    cpus = {k: 0.0 for k in names}
    mp = 0.0
    # warm-up (torch kernels, first-call overheads)
    load0 = os.getloadavg()
    zw = torch.rand(1, 1, 64, 64, device=dev)
    for m, o in ours.values():
        demosaic(zw, "RGGB", method=m, **o)
    for i, f in enumerate([] if args.no_sf else files):
        rgb8 = cv2.imread(str(f))[:, :, ::-1].copy()
        h, w = rgb8.shape[:2]
        mp += h * w / 1e6
        x = torch.from_numpy(rgb8 / 255.0).permute(2, 0, 1)[None].float().to(dev)
        z = mosaic(x, "RGGB")
        for k, (m, o) in ours.items():
            out, t = _timed(demosaic, z, "RGGB", method=m, device=dev, **o)
            psnr[k].append(cpsnr8(out[0].permute(1, 2, 0).double().cpu().numpy(), rgb8))
            secs[k] += t
            cpus[k] += _CPU["s"]
        cfa = z[0, 0].double().cpu().numpy()
        for k, fn in peers_f.items():
            out, t = _timed(fn, cfa, "RGGB")
            psnr[k].append(cpsnr8(out, rgb8))
            secs[k] += t
            cpus[k] += _CPU["s"]
        cfa8 = np.round(cfa * 255).astype(np.uint8)
        for k, code in peers_cv.items():
            out, t = _timed(cv2.cvtColor, cfa8, code)
            psnr[k].append(cpsnr8(out[:, :, ::-1] / 255.0, rgb8))
            secs[k] += t
            cpus[k] += _CPU["s"]
        print(f"[{i + 1}/{len(files)}] {f.name}", flush=True)
    mp = mp or float("nan")
    menon_s = secs["colour-demosaicing Menon2007"] / mp
    single = {
        k: {
            "cpsnr_db": float(np.mean(psnr[k])),
            "s_per_mp": secs[k] / mp,
            "speed_vs_colour_menon": menon_s / (secs[k] / mp),
            "cpu_s_per_mp": cpus[k] / mp,
            "cpu_speed_vs_colour_menon": cpus["colour-demosaicing Menon2007"] / max(cpus[k], 1e-9),
            "per_image": psnr[k],
        }
        for k in names
        if psnr[k]
    }
    print(
        f"\nSingle-frame, {args.set} ({len(files)} images) RGGB, CPSNR (8-bit, {BORDER}-px border),"
        f" threads={args.threads}"
    )
    print(f"load average before / after: {load0} / {os.getloadavg()}")
    print(
        "| method | CPSNR dB | s/MP (wall) | speed vs colour Menon2007 (wall) | CPU s/MP | speed (CPU) |"
        "\n|---|---:|---:|---:|---:|---:|"
    )
    for k in single:
        r = single[k]
        print(
            f"| {k} | {r['cpsnr_db']:.2f} | {r['s_per_mp']:.3f} | {r['speed_vs_colour_menon']:.2f}x"
            f" | {r['cpu_s_per_mp']:.3f} | {r['cpu_speed_vs_colour_menon']:.2f}x |"
        )

    multi = {}
    if not args.no_mf:
        multi = _multiframe(files[: args.mf_images], args.mf_crop, dev, args.mf_select)
    payload = {
        "protocol": {
            "pattern": "RGGB",
            "border": BORDER,
            "rounding": "clip to [0,1], round to 8 bit",
            "mse": "3 channels jointly",
            "mean": "per-image CPSNR averaged",
            "threads": args.threads,
            "device": str(dev),
            "load_average_start": load0,
            "load_average_end": os.getloadavg(),
        },
        "set": args.set,
        "images": [f.name for f in files],
        "single_frame": single,
        "multi_frame": multi,
    }
    path = save_json(args.name, payload)
    print(f"\nwrote {path}")
    return payload


def _multiframe(files, crop: int, dev, select=None) -> dict:
    import cv2

    from srtorch.demosaic import demosaic, demosaic_multiframe, noise_adapted_settings
    from srtorch.synth import synthesize_burst

    NOISY = noise_adapted_settings(0.01)

    cfgs = {
        "single-frame menon2007 (reference frame)": None,
        "single-frame gevrekci2009 (reference frame)": None,
        "multi-frame POCS, no consistency set": {"settings": "dissertation", "consistency": False},
        "multi-frame POCS + multi-frame consistency (dissertation parameters)": {"settings": "dissertation"},
        "multi-frame POCS + consistency, n_iter=5, T_d=0 (session-1 setting)": {
            "settings": "dissertation",
            "n_iter": 5,
            "t_d": 0.0,
        },
        "multi-frame POCS + consistency, n_iter=2, T_d=0, T_g=0.001 (tuned on kodim01-04)": TUNED_MF,
        "same, tuned, init=kiku2014 (MLRI start)": {**TUNED_MF, "init": "kiku2014"},
        "same, tuned, init=monno2015 (ARI start)": {**TUNED_MF, "init": "monno2015"},
        "multi-frame POCS, noise_adapted_settings(0.01) (chosen on kodim01-12)": NOISY,
        "multi-frame POCS (default): settings='auto', sigma estimated from the burst": {},
        "same, noise-adapted, init=kiku2014 (MLRI start)": {**NOISY, "init": "kiku2014"},
        "same, noise-adapted, init=monno2015 (ARI start)": {**NOISY, "init": "monno2015"},
    }
    if select:
        cfgs = {k: v for k, v in cfgs.items() if any(s in k for s in select)}
    res = {k: [] for k in cfgs}
    secs = {k: 0.0 for k in cfgs}
    mp = 0.0
    for i, f in enumerate(files):
        rgb8 = cv2.imread(str(f))[:, :, ::-1].copy()
        h, w = rgb8.shape[:2]
        y0, x0 = (h - crop) // 2, (w - crop) // 2
        x = torch.from_numpy(rgb8[y0 : y0 + crop + 16, x0 : x0 + crop + 16] / 255.0).permute(2, 0, 1).float()
        sb = synthesize_burst(
            x,
            8,
            1,
            psf=None,
            cfa="RGGB",
            noise_sigma=0.01,
            max_shift=2.0,
            max_rotation_deg=0.5,
            max_scale=0.0,
            max_perspective=0.0,
            margin=8,
            generator=torch.Generator().manual_seed(1000 + i),
        )
        gt = sb.hr[0].permute(1, 2, 0).double().numpy()
        gt8 = np.round(gt * 255).astype(np.uint8)
        z, H = sb.frames.to(dev), sb.H_ref_src.to(dev)
        mp += z.shape[-1] * z.shape[-2] / 1e6
        for k, c in cfgs.items():
            if c is None:
                m = "menon2007" if "menon" in k else "gevrekci2009"
                out, t = _timed(demosaic, z[:, sb.reference], "RGGB", method=m, device=dev)
            else:
                out, t = _timed(demosaic_multiframe, z, H, "RGGB", device=dev, **c)
            res[k].append(cpsnr8(out[0].permute(1, 2, 0).double().cpu().numpy(), gt8))
            secs[k] += t
        print(f"[mf {i + 1}/{len(files)}] {f.name}", flush=True)
    names = [f.name for f in files]
    held = [j for j, nm in enumerate(names) if nm not in TUNING_IMAGES]
    out = {
        k: {
            "cpsnr_db": float(np.mean(v)),
            "cpsnr_db_held_out": float(np.mean([v[j] for j in held])) if held else None,
            **{
                f"cpsnr_db_{s}": float(np.mean([v[j] for j, nm in enumerate(names) if nm in split]))
                for s, split in SPLITS.items()
                if any(nm in split for nm in names)
            },
            "s_per_mp_burst": secs[k] / mp,
            "per_image": v,
        }
        for k, v in res.items()
    }
    print(
        f"\nMulti-frame, 8-frame synthetic Bayer bursts, {len(files)} Kodak crops ({crop}x{crop}), sigma 0.01"
    )
    print(
        f"| method | CPSNR dB, all {len(files)} | without kodim01-04 | kodim01-12 | kodim13-24 |"
        " s/MP (reference frame size) |\n|---|---:|---:|---:|---:|---:|"
    )

    def fmt(v):
        return "n/a" if v is None else f"{v:.2f}"

    for k, r in out.items():
        print(
            f"| {k} | {r['cpsnr_db']:.2f} | {fmt(r['cpsnr_db_held_out'])}"
            f" | {fmt(r.get('cpsnr_db_kodim01-12'))} | {fmt(r.get('cpsnr_db_kodim13-24'))}"
            f" | {r['s_per_mp_burst']:.3f} |"
        )
    out["setup"] = {
        "frames": 8,
        "crop": crop,
        "noise_sigma": 0.01,
        "bits": 8,
        "max_shift_px": 2.0,
        "max_rotation_deg": 0.5,
        "tuning_images": list(TUNING_IMAGES),
        "splits": {k: list(v) for k, v in SPLITS.items()},
        "generator": "srtorch.synth.synthesize_burst(scale=1, psf=None, cfa='RGGB', margin=8)",
    }
    return out


if __name__ == "__main__":
    print(run_metadata())
    main()
