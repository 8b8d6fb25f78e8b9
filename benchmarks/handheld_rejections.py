"""Where the kernel-regression merge's robustness rejects samples of real bursts (diagnosis, issue 15).

For every burst (the ``real_bursts`` frames: first 9, HDR+ centre crop 400x300), ``enhance_burst(method=
"handheld", **variant)`` on all frames, then per non-reference frame: the mean robustness ``R`` (after the
5x5 minimum filter), the share of reference pixels with ``R < 0.5`` overall and inside three classes of the
reference's structure tensor (window σ 1 px; ``√λ₁ < d_tr / 2`` of :data:`DEFAULT_KERNEL`: *flat*; else
``(λ₁ − λ₂)/(λ₁ + λ₂) > 0.5``: *edge*; else *texture*), and the noise-floor calibration ``c`` of the frame.
A static burst should lose few samples; the classes say whether what is lost is noise (flat) or aliasing /
misregistration (edges, texture).

Example::

    python -m benchmarks.handheld_rejections --bursts mdsp/disk burst_hdrplus_static \\
        --variants '{"s8": {"robustness": {"calibrate": 0}}, "default": {}}' --name handheld_rejections
"""

from __future__ import annotations

import argparse
import json

import torch

from benchmarks.common import data_root, run_metadata, save_json


def classes(ref: torch.Tensor) -> dict[str, torch.Tensor]:
    """Masks ``(h, w)`` of the reference ``(C, h, w)``: flat / edge / texture (see the module docstring)."""
    from srtorch.features.structure_tensor import structure_tensor
    from srtorch.solvers.wronski2019 import DEFAULT_KERNEL

    axx, axy, ayy = structure_tensor(ref.mean(0, keepdim=True)[None], sigma=1.0, window=5)
    half, disc = 0.5 * (axx + ayy), torch.sqrt((0.5 * (axx - ayy)) ** 2 + axy**2 + 1e-20)
    l1, l2 = half + disc, (half - disc).clamp_min(0)
    flat = (l1.sqrt() < DEFAULT_KERNEL["d_tr"] / 2)[0, 0]
    aniso = ((l1 - l2) / (l1 + l2 + 1e-12))[0, 0] > 0.5
    return {"flat": flat, "edge": ~flat & aniso, "texture": ~flat & ~aniso}


def burst_rows(name: str, variants: dict) -> dict:
    from benchmarks import real_bursts as rb
    from srtorch.pipelines.burst_sr import enhance_burst

    crop = rb.HDRPLUS_CROP_QUICK if "hdrplus" in name else None
    frames, _ = rb.load_frames(data_root() / name, 9, crop)
    x = rb.to_tensor(frames)
    cls = classes(x[0].float())
    out = {"class_share": {k: round(float(m.float().mean()), 3) for k, m in cls.items()}}
    for vname, opts in variants.items():
        res = enhance_burst(x, 2, method="handheld", generator=torch.Generator().manual_seed(0), **opts)
        R = res.robust_weights[:, 0]
        rows = []
        for i, k in enumerate(res.frames_used):
            if k == 0:
                continue  # the reference (R = 1)
            rej = R[i] < 0.5
            rows.append({
                "frame": int(k),
                "mean_R": round(float(R[i].mean()), 3),
                "rejected": round(float(rej.float().mean()), 3),
                **{f"rejected_{c}": round(float(rej[m].float().mean()), 3) if m.any() else None
                   for c, m in cls.items()},
                "calibration": res.sr_info["noise_calibration"][i],
            })  # fmt: skip
        out[vname] = {
            "frames": rows,
            "mean_R": round(sum(r["mean_R"] for r in rows) / len(rows), 3),
            "rejected": round(sum(r["rejected"] for r in rows) / len(rows), 3),
        }
        per_frame = "; ".join(
            f"{r['mean_R']:.2f} {r['rejected_flat']}/{r['rejected_edge']}/{r['rejected_texture']} "
            f"c {r['calibration']:.2f}"
            for r in rows
        )
        summary = json.dumps({k: out[vname][k] for k in ("mean_R", "rejected")})
        print(name, vname, summary, "per frame (R, rejected flat/edge/texture, c):", per_frame, flush=True)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bursts", nargs="+", default=["mdsp/disk", "burst_hdrplus_static"])
    ap.add_argument("--variants", default='{"default": {}}', help="JSON: name -> enhance_burst options")
    ap.add_argument("--name", default=None)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    variants = json.loads(a.variants)
    res = {
        "bursts": {b: burst_rows(b, variants) for b in a.bursts},
        "variants": variants,
        "meta": run_metadata(),
    }
    if a.name:
        save_json(a.name, res)


if __name__ == "__main__":
    main()
