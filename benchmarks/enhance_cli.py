"""``srtorch enhance``'s default path before / after, in one process (issues 6/8, product default).

*before*: the CLI module of ``--old-rev`` (default ``9eccb4c``: equal-exposure bursts went
through ``super_resolve(method="map_gmrf")``, plain) run on the current library; *after*:
the working tree's CLI (every burst through the pipeline's default: robust,
Fourier-preconditioned ``cg`` with ``lam="auto"``, the GMRF weight from the reference's
estimated noise), plus the same with the session-3 fixed ``lam 0.01`` (the pipeline's
``DEFAULT_SOLVER_OPTIONS`` patched in-process), ``--method map_gmrf`` in the pipeline and
``--interpolation bicubic``. Each row: wall and process CPU seconds (best of ``--reps``),
PSNR / SSIM against the ground truth (border 8 HR px), and the ``lam`` / ``noise_sigma``
the JSON report gives.

Bursts: synthetic ones with ground truth (``srtorch.synth.synthesize_burst``: 8 x 256x256
LR, x2, PSF sigma 1 LR px, 8-bit) from the held-out Oxford graf img1 (noise 0.005,
registered by the CLI and with the true homographies; noise 0.02, true H) and from the
mirror-tiled kodim08 scene of ``srtorch bench`` (noise 0.005, registered); and the shipped
demo burst (7 x 256x192, no ground truth: PSNR of each result against *before*).

Run (about 3-4 min on 2 loaded cores)::

    python -m benchmarks.enhance_cli [--threads 1] [--reps 1] [--old-rev 9eccb4c] [--quick]

``--quick``: only the graf bursts. Writes ``benchmarks/results/enhance_cli.json``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import tempfile
import time
from pathlib import Path

import torch

from benchmarks.common import ROOT, data_root, save_json


def old_module(rev: str):
    """The CLI module ``srtorch/cli/enhance.py`` as it was at ``rev`` (imported from a temp file)."""
    src = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{rev}:srtorch/cli/enhance.py"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    d = Path(tempfile.mkdtemp())
    (d / "old_enhance.py").write_text(src)
    spec = importlib.util.spec_from_file_location("old_enhance", d / "old_enhance.py")
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def run_old(mod, argv: list[str]) -> int:
    p = argparse.ArgumentParser()
    p.add_argument("-q", "--quiet", action="store_true")
    mod.add_arguments(p)
    return mod.run(p.parse_args(argv))


def run_new(argv: list[str], lam=None) -> int:
    """The working tree's CLI; ``lam``: patch the pipeline default's ``lam`` for this call."""
    import srtorch.pipelines.burst_sr as bs
    from srtorch.cli import main

    old = bs.DEFAULT_SOLVER_OPTIONS["lam"]
    if lam is not None:
        bs.DEFAULT_SOLVER_OPTIONS["lam"] = lam
    try:
        return main(["enhance", *argv])
    finally:
        bs.DEFAULT_SOLVER_OPTIONS["lam"] = old


def _write_burst(folder: Path, frames: torch.Tensor) -> list[str]:
    from srtorch.io import write_image

    folder.mkdir(parents=True)
    for i, f in enumerate(frames):
        write_image(folder / f"f{i}.png", f, bits=8)
    return sorted(str(p) for p in folder.glob("*.png"))


def main(argv: list[str] | None = None) -> None:
    from srtorch.cli.bench import synthetic_scene
    from srtorch.io import read_image
    from srtorch.metrics import psnr, ssim
    from srtorch.operators import upsample_to_hr
    from srtorch.synth import synthesize_burst

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old-rev", default="9eccb4c")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=1)
    ap.add_argument("--quick", action="store_true", help="only the graf bursts")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    old = old_module(a.old_rev)
    work = Path(tempfile.mkdtemp())
    graf = read_image(data_root() / "oxford_graf" / "img1.png")[:, 60:572, 140:652]
    synth = {}
    for key, scene, noise in (
        ("graf", graf, 0.005),
        ("graf_n02", graf, 0.02),
        ("kodim08", None if a.quick else synthetic_scene((512, 512)), 0.005),
    ):
        if scene is None:
            continue
        g = torch.Generator().manual_seed(0)
        sb = synthesize_burst(scene, 8, 2, psf=1.0, noise_sigma=noise, bits=8, generator=g)
        paths = _write_burst(work / key, sb.frames[0])
        hj = work / f"{key}_H.json"
        hj.write_text(json.dumps(sb.H_ref_src[0].tolist()))
        synth[key] = (paths, hj, sb.hr[0], sb.frames[0][:1])
    bursts = [
        ("synthetic graf x2, noise 0.005 (registered)", "graf", []),
        ("synthetic graf x2, noise 0.005 (true H)", "graf", ["--homographies", str(synth["graf"][1])]),
        ("synthetic graf x2, noise 0.02 (true H)", "graf_n02", ["--homographies", str(synth["graf_n02"][1])]),
    ]
    if not a.quick:
        demo = sorted(str(p) for p in (ROOT / "srtorch" / "data" / "demo_burst").glob("frame-*.png"))
        bursts += [
            ("synthetic kodim08-tiled x2, noise 0.005 (registered)", "kodim08", []),
            ("demo burst x2 (--psf-sigma 0.5, as srtorch demo)", demo, ["--psf-sigma", "0.5"]),
            ("demo burst x2 (--psf-sigma 1, the CLI default)", demo, []),
        ]
    cases = [
        ("before: map_gmrf, plain (old default)", "old", [], None),
        ("after: pipeline default (robust cg, lam auto)", "new", [], None),
        ("after: pipeline default with lam 0.01 (session 3)", "new", [], 0.01),
        ("after: --method map_gmrf (pipeline, robust)", "new", ["--method", "map_gmrf"], None),
        ("after: default --interpolation bicubic", "new", ["--interpolation", "bicubic"], None),
    ]
    rows = []
    for bname, src, extra_in in bursts:
        frames = synth[src][0] if isinstance(src, str) else src
        truth = synth[src][2] if isinstance(src, str) else None
        before = None
        for name, which, extra, lam in cases:
            if truth is None and "bicubic" in name:
                continue
            best = None
            for rep in range(a.reps):
                out = work / f"o_{len(rows)}_{rep}.png"
                rep_json = work / f"o_{len(rows)}_{rep}.json"
                argv_ = [
                    *frames,
                    "--scale",
                    "2",
                    "-o",
                    str(out),
                    "--bits",
                    "16",
                    "--force",
                    "-q",
                    *extra_in,
                    *extra,
                ]
                if which == "new":
                    argv_ += ["--json", str(rep_json)]
                t, c = time.perf_counter(), time.process_time()
                rc = run_old(old, argv_) if which == "old" else run_new(argv_, lam)
                w, cpu = time.perf_counter() - t, time.process_time() - c
                if rc != 0:
                    raise RuntimeError(f"{bname} / {name}: exit {rc}")
                if best is None or w < best[0]:
                    best = (w, cpu, out, rep_json)
            x = read_image(best[2])
            row = {"burst": bname, "case": name, "wall_s": round(best[0], 2), "cpu_s": round(best[1], 2)}
            if which == "new":
                r = json.loads(best[3].read_text())
                row["lam"] = r.get("lam")
                row["noise_sigma"] = None if r.get("noise_sigma") is None else round(r["noise_sigma"], 5)
            if truth is not None:
                row["psnr_db"] = round(float(psnr(x[None], truth[None], border=8)[0]), 3)
                row["ssim"] = round(float(ssim(x[None], truth[None], border=8)[0]), 4)
            elif before is None:
                before = x
            else:
                row["psnr_vs_before_db"] = round(float(psnr(x[None], before[None], border=8)[0]), 2)
            rows.append(row)
            print(json.dumps(row), flush=True)
        if truth is not None:
            bic = upsample_to_hr(synth[src][3], 2).clamp(0, 1)
            row = {
                "burst": bname,
                "case": "bicubic of the reference",
                "psnr_db": round(float(psnr(bic, truth[None], border=8)[0]), 3),
                "ssim": round(float(ssim(bic, truth[None], border=8)[0]), 4),
            }
            rows.append(row)
            print(json.dumps(row), flush=True)
    path = save_json(
        "enhance_cli",
        {"threads": a.threads, "reps": a.reps, "old_rev": a.old_rev, "quick": a.quick, "rows": rows},
    )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
