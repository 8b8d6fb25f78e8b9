"""Hashes of the default outputs of the Python stage / front-door functions, to check a refactoring.

Small synthetic bursts; ``enhance_burst`` (defaults, given and estimated homographies, ``sd``,
exposure-diverse, ``hdr=True``, ``exposure_path="auto"``, one frame, ``handheld``), ``super_resolve``
(its default and several solvers), ``intensity_domain_sr``, ``irradiance_domain_sr`` and
``merge_exposure_bracket`` (``auto`` and ``debevec``). Prints ``{case: sha256[:16]}`` of the output
pixels (float64 bytes) as JSON::

    OMP_NUM_THREADS=1 .venv/bin/python scripts/stage_hashes.py /tmp/before.json
    ... change the code ...
    OMP_NUM_THREADS=1 .venv/bin/python scripts/stage_hashes.py /tmp/after.json --compare /tmp/before.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import torch


def _sha(t: torch.Tensor) -> str:
    return hashlib.sha256(t.detach().double().cpu().contiguous().numpy().tobytes()).hexdigest()[:16]


def _report_sha(result) -> str:
    """The hash of a result's JSON report, timings left out (they differ run to run)."""

    def strip(v):
        if isinstance(v, dict):
            return {k: strip(x) for k, x in v.items() if "time" not in k and "timing" not in k}
        if isinstance(v, (list, tuple)):
            return [strip(x) for x in v]
        return v

    text = json.dumps(strip(result.to_dict()), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def run_all() -> dict[str, str]:
    from srtorch.pipelines.burst_hdr import irradiance_domain_sr, merge_exposure_bracket
    from srtorch.pipelines.burst_sr import enhance_burst, intensity_domain_sr
    from srtorch.pipelines.synthetic import synthetic_photometric_burst, textured_scene
    from srtorch.solvers import super_resolve

    torch.set_num_threads(1)
    out: dict[str, str] = {}
    g = torch.Generator().manual_seed(3)
    q = textured_scene(g, 3, 64)
    same = synthetic_photometric_burst(
        q, 2, [1.0] * 4, noise_std=0.01, generator=torch.Generator().manual_seed(1)
    )
    diverse = synthetic_photometric_burst(
        q, 2, [0.5, 1.0, 2.0, 1.0], noise_std=0.005, generator=torch.Generator().manual_seed(2)
    )
    f, H = same.frames, same.H_ref_src
    fd, Hd = diverse.frames, diverse.H_ref_src

    def gen() -> torch.Generator:
        return torch.Generator().manual_seed(0)

    out["enhance_given_H"] = _sha(enhance_burst(f, 2, homographies=H).image)
    out["enhance_registered"] = _sha(enhance_burst(f, 2, generator=gen()).image)
    out["enhance_sd"] = _sha(enhance_burst(f, 2, homographies=H, method="sd").image)
    out["enhance_nonrobust_psf1"] = _sha(enhance_burst(f, 2, homographies=H, robust=False, psf=1.0).image)
    out["enhance_diverse"] = _sha(
        enhance_burst(fd, 2, homographies=Hd, exposure_s=[0.5, 1.0, 2.0, 1.0]).image
    )
    out["enhance_diverse_imf_sd"] = _sha(
        enhance_burst(fd, 2, homographies=Hd, photometric="imf", method="sd", psf=1.0).image
    )
    r = enhance_burst(fd, 2, homographies=Hd, hdr=True, exposure_s=[0.5, 1.0, 2.0, 1.0])
    out["enhance_hdr"] = _sha(r.image)
    out["enhance_hdr_radiance"] = _sha(r.radiance)
    for ep in ("auto", "loo", "irradiance"):
        r = enhance_burst(fd, 2, homographies=Hd, exposure_s=[0.5, 1.0, 2.0, 1.0], exposure_path=ep)
        out[f"enhance_exposure_path_{ep}"] = _sha(r.image)
        out[f"enhance_exposure_path_{ep}_report"] = _report_sha(r)
    out["enhance_given_H_report"] = _report_sha(enhance_burst(f, 2, homographies=H))
    big = synthetic_photometric_burst(  # LR 64 x 64: psf="auto" calibrates (both paths)
        textured_scene(torch.Generator().manual_seed(4), 3, 128), 2, [0.5, 1.0, 2.0, 1.0], noise_std=0.005,
        generator=torch.Generator().manual_seed(6),
    )  # fmt: skip
    for ep in ("auto", "loo"):
        r = enhance_burst(
            big.frames, 2, homographies=big.H_ref_src, exposure_s=[0.5, 1.0, 2.0, 1.0], exposure_path=ep
        )
        out[f"enhance_big_exposure_path_{ep}"] = _sha(r.image)
        out[f"enhance_big_exposure_path_{ep}_report"] = _report_sha(r)
    out["enhance_hdr_report"] = _report_sha(
        enhance_burst(fd, 2, homographies=Hd, hdr=True, exposure_s=[0.5, 1.0, 2.0, 1.0])
    )
    out["enhance_single"] = _sha(enhance_burst(f[:1], 2).image)
    out["enhance_handheld"] = _sha(enhance_burst(f, 2, homographies=H, method="handheld").image)
    for m in ("default", "sd", "cg", "map_gmrf", "map_huber", "map_tgv"):
        kw = {} if m == "default" else {"method": m}
        out[f"super_resolve_{m}"] = _sha(super_resolve(f[None], H, 2, **kw).x)
    out["super_resolve_tiled"] = _sha(super_resolve(f[None], H, 2, tile=24, halo=8).x)
    out["super_resolve_tiled_cg"] = _sha(super_resolve(f[None], H, 2, method="cg", tile=16, halo=4).x)
    fm = torch.tensor([True, False, True, True])
    w = torch.rand(1, 4, 1, 32, 32, generator=torch.Generator().manual_seed(5))
    out["super_resolve_mask_weights"] = _sha(
        super_resolve(f[None], H, 2, method="cg", frame_mask=fm, weights=w, reference=2).x
    )
    x0 = f[None, 0].repeat_interleave(2, -1).repeat_interleave(2, -2)
    out["super_resolve_bicubic_x0"] = _sha(
        super_resolve(f[None], H, 2, method="sd", interpolation="bicubic", x0=x0, max_iter=4).x
    )
    mosaic = f[None, :, :1]
    out["super_resolve_osr"] = _sha(super_resolve(mosaic, H, 2, method="cg", cfa="RGGB").x)
    res, ex = intensity_domain_sr(fd, Hd, 2, photometric="imf", max_iter=3)
    out["intensity_domain_sr"] = _sha(res.x)
    out["intensity_domain_sr_weights"] = _sha(ex["weights"])
    irr = irradiance_domain_sr(fd, Hd, 2, [0.5, 1.0, 2.0, 1.0], crf=diverse.crf, max_iter=3)
    out["irradiance_domain_sr"] = _sha(irr["radiance"])
    from srtorch.registration import align_local, register_burst
    from srtorch.solvers.wronski2019 import merge_Wronski2019

    al = align_local(f, 0, H.float())
    out["align_local"] = _sha(al.flow_src_ref)
    out["align_local_inverse"] = _sha(al.flow_ref_src())
    out["merge_wronski_flow"] = _sha(merge_Wronski2019(f, 2, flow=al.flow_src_ref).image)
    out["merge_wronski_H"] = _sha(merge_Wronski2019(f, 2, H_ref_src=H.float()).image)
    out["register_burst"] = _sha(register_burst(f, generator=gen()).H_ref_src)
    b = merge_exposure_bracket(fd, [0.5, 1.0, 2.0, 1.0])
    out["bracket_auto"] = _sha(b.radiance)
    out["bracket_debevec"] = _sha(merge_exposure_bracket(fd, [0.5, 1.0, 2.0, 1.0], method="debevec").radiance)
    return out


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("output")
    ap.add_argument("--compare", default=None)
    a = ap.parse_args()
    r = run_all()
    with open(a.output, "w") as fh:
        json.dump(r, fh, indent=1)
    print(json.dumps(r, indent=1))
    if a.compare:
        with open(a.compare) as fh:
            before = json.load(fh)
        diff = {k: (before.get(k), v) for k, v in r.items() if before.get(k) != v}
        print("identical" if not diff else f"DIFFERENT: {diff}")
        return 1 if diff else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
