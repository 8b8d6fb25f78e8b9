"""``srtorch enhance`` solves every burst through the pipeline with the pipeline's defaults.

Without ``--method``: ``enhance_burst``'s default solver and options (robust, preconditioned
``cg``) whether or not the exposures differ; ``--method NAME`` runs in the same pipeline;
``--no-robust --weights unit`` is one plain solve; ``--interpolation`` reaches the warp.
"""

from __future__ import annotations

import json

import pytest
import torch

from srtorch.cli import main
from srtorch.io import read_image, write_image
from srtorch.pipelines.burst_sr import (
    DEFAULT_ROBUST_OPTIONS,
    DEFAULT_SOLVER,
    DEFAULT_SOLVER_OPTIONS,
    enhance_burst,
    resolve_lam,
)
from srtorch.pipelines.choose import PATHS
from srtorch.solvers import make_operator, super_resolve

Q = 0.5 / 65535 + 1e-7  # 16-bit PNG rounding


@pytest.fixture
def burst(tmp_path):
    """4 equal-exposure frames 24x20 of a smooth colour scene, sub-pixel shifts, and their H.json."""
    g = torch.Generator().manual_seed(11)
    x = torch.rand(1, 3, 10, 12, generator=g)
    x = torch.nn.functional.interpolate(x, size=(40, 48), mode="bicubic", align_corners=True).clamp(0, 1)
    H = torch.eye(3).repeat(4, 1, 1)
    H[1:, 0, 2] = torch.tensor([0.3, 0.0, 0.65])  # LR pixels; not whole HR pixels, so the
    H[1:, 1, 2] = torch.tensor([0.0, 0.45, 0.8])  # bilinear and bicubic warps differ
    y = make_operator(H, 2, 1.0, (40, 48), dtype=x.dtype, device=x.device).A(x)[0].clamp(0, 1)
    y = (y * 65535).round() / 65535  # what the 16-bit files hold
    paths = []
    for i in range(4):
        p = tmp_path / f"f{i}.png"
        write_image(p, y[i], bits=16)
        paths.append(str(p))
    hj = tmp_path / "H.json"
    hj.write_text(json.dumps(H.tolist()))
    return paths, hj, y, H


def _run(paths, hj, out, rep, *extra):
    rc = main(["enhance", *paths, "--scale", "2", "-o", str(out), "--homographies", str(hj),
               "--json", str(rep), "--bits", "16", "-q", *map(str, extra)])  # fmt: skip
    assert rc == 0
    return read_image(out), json.loads(rep.read_text())


def test_default_is_the_pipelines(burst, tmp_path):
    paths, hj, y, H = burst
    img, r = _run(paths, hj, tmp_path / "o.png", tmp_path / "r.json")
    assert r["method"] == DEFAULT_SOLVER == "cg" and r["pipeline"].startswith("pipeline")
    # the path choice (which path and why) reaches the JSON report under "path"
    assert isinstance(r["path"], dict) and r["path"]["path"] in PATHS
    assert set(r["path"]) & {"reason", "skipped", "note"}  # and why
    assert r["solver_options"] == {**DEFAULT_SOLVER_OPTIONS, "interpolation": "bilinear"}
    assert r["robust"] is True and r["robust_options"] == DEFAULT_ROBUST_OPTIONS
    assert r["photometric"] == "none" and r["detection"]["photometric"] is False
    assert set(r["timing_s"]) == {"load", "register", "solve", "write"}
    assert [f["status"] for f in r["frames"]] == ["reference", "given", "given", "given"]
    want = enhance_burst(y, 2, homographies=H).image  # the Python API's default, the same numbers
    assert float((img - want).abs().max()) <= Q


def test_named_method_runs_in_the_pipeline_and_plain_without_weights(burst, tmp_path):
    paths, hj, y, H = burst
    img, r = _run(paths, hj, tmp_path / "o.png", tmp_path / "r.json", "--method", "map_gmrf",
                  "--iterations", "4")  # fmt: skip
    assert r["method"] == "map_gmrf" and r["robust"] is True and r["robust_options"] == {}
    assert r["solver_options"] == {"interpolation": "bilinear", "max_iter": 4}
    want = enhance_burst(y, 2, homographies=H, method="map_gmrf", max_iter=4).image
    assert float((img - want).abs().max()) <= Q
    # --no-robust --weights unit: one plain solve, as enhance ran equal exposures before
    img, r = _run(paths, hj, tmp_path / "p.png", tmp_path / "p.json", "--method", "map_gmrf",
                  "--iterations", "4", "--no-robust", "--weights", "unit")  # fmt: skip
    assert r["robust"] is False and r["robust_options"] is None
    plain = super_resolve(y[None], H, 2, method="map_gmrf", max_iter=4).x[0].clamp(0, 1)
    assert float((img - plain).abs().max()) <= Q


def test_interpolation_reaches_the_warp(burst, tmp_path):
    paths, hj, y, H = burst
    bil, _ = _run(paths, hj, tmp_path / "a.png", tmp_path / "a.json")
    bic, r = _run(paths, hj, tmp_path / "b.png", tmp_path / "b.json", "--interpolation", "bicubic")
    assert r["solver_options"]["interpolation"] == "bicubic"
    want = enhance_burst(y, 2, homographies=H, interpolation="bicubic").image
    assert float((bic - want).abs().max()) <= Q
    assert float((bic - bil).abs().max()) > 1e-3


def test_interpolation_bad_name(burst, tmp_path, capsys):
    paths, hj, _, _ = burst
    with pytest.raises(SystemExit) as e:
        main(["enhance", *paths, "--scale", "2", "-o", str(tmp_path / "o.png"), "--interpolation", "lanczos"])
    assert e.value.code == 2
    assert "--interpolation" in capsys.readouterr().err


def test_single_frame_uses_the_pipelines_solver(burst, tmp_path):
    paths, _, y, _ = burst
    rep = tmp_path / "r.json"
    args = ["enhance", paths[1], "--scale", "2", "-o", str(tmp_path / "o.png"), "--json", str(rep)]
    assert main([*args, "--bits", "16", "-q"]) == 0
    r = json.loads(rep.read_text())
    assert r["method"] == "cg" and r["robust"] is False and r["pipeline"].startswith("single")
    assert r["solver_options"] == {**DEFAULT_SOLVER_OPTIONS, "interpolation": "bilinear"}
    assert r["lam"] == resolve_lam("auto", y[1])[0] and r["noise_sigma"] == resolve_lam("auto", y[1])[1]
    opts = {**DEFAULT_SOLVER_OPTIONS, "lam": r["lam"]}
    want = super_resolve(y[1:2][None], torch.eye(3)[None], 2, method="cg", **opts).x[0]
    assert float((read_image(tmp_path / "o.png") - want.clamp(0, 1)).abs().max()) <= Q


def test_single_frame_named_method_reports_its_own_lam(burst, tmp_path):
    """As the pipeline path: a named method without a lam option reports the solver's default."""
    paths, _, _, _ = burst
    rep = tmp_path / "r.json"
    args = ["enhance", paths[1], "--scale", "2", "-o", str(tmp_path / "o.png"), "--json", str(rep)]
    assert main([*args, "--method", "map_tgv", "--iterations", "1", "-q"]) == 0
    r = json.loads(rep.read_text())
    assert r["method"] == "map_tgv" and r["pipeline"].startswith("single")
    assert r["lam"] == 3e-4 and r["noise_sigma"] is None


def test_help_names_the_default(capsys):
    with pytest.raises(SystemExit):
        main(["enhance", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "default: the pipeline's, cg" in text and "--interpolation" in text


def test_names_in_sync():
    from srtorch.cli import enhance
    from srtorch.operators.functional.warp import INTERPOLATIONS
    from srtorch.solvers import DEFAULT_METHOD, SOLVERS

    assert tuple(sorted(SOLVERS)) == enhance.METHODS
    assert enhance.DEFAULT_METHOD == DEFAULT_SOLVER
    assert enhance.RAW_DEFAULT_METHOD == DEFAULT_METHOD  # process_raw_burst's solver
    assert tuple(enhance.INTERPOLATIONS) == tuple(INTERPOLATIONS)
    o = DEFAULT_SOLVER_OPTIONS
    assert (o["prior"], o["precondition"]) == ("gmrf", "fourier")
    for part in (f"{o['prior'].upper()} prior (lam {o['lam']})", f"{o['max_iter']} iterations", "robust"):
        assert part in enhance.DEFAULT_SUMMARY


def test_psf_sigma_auto_is_the_default(burst, tmp_path):
    """``--psf-sigma auto`` (default) calibrates; the report gives the σ used and the curve; a number
    still works, ``0`` is no optical blur, a bad value exits 2, a burst too small falls back."""
    from srtorch.cli import enhance
    from srtorch.pipelines.burst_sr import FALLBACK_PSF_SIGMA
    from srtorch.pipelines.synthetic import textured_scene
    from srtorch.synth import synthesize_burst

    assert enhance.FALLBACK_PSF_SIGMA == FALLBACK_PSF_SIGMA
    g = torch.Generator().manual_seed(2)
    sb = synthesize_burst(textured_scene(g, 3, 112), 4, 2, psf=0.6, noise_sigma=0.002, bits=16, generator=g)
    y, H = sb.frames[0], sb.H_ref_src[0]
    paths = []
    for i in range(4):
        p = tmp_path / f"c{i}.png"
        write_image(p, y[i], bits=16)
        paths.append(str(p))
    hj = tmp_path / "Hc.json"
    hj.write_text(json.dumps(H.tolist()))
    img, r = _run(paths, hj, tmp_path / "a.png", tmp_path / "a.json")
    assert r["psf_sigma_requested"] == "auto"
    cal = r["calibration"]
    assert r["psf_sigma_lr"] == cal["psf_sigma"]
    assert len(cal["sigma_curve"]["mse"]) == len(cal["sigma_curve"]["sigma"]) > 2
    ref = enhance_burst(torch.stack([read_image(q) for q in paths]), 2, homographies=H)
    assert ref.psf_sigma == r["psf_sigma_lr"]
    _, r2 = _run(paths, hj, tmp_path / "b.png", tmp_path / "b.json", "--psf-sigma", "0.5")
    assert r2["psf_sigma_lr"] == 0.5 and r2["calibration"] is None
    _, r3 = _run(paths, hj, tmp_path / "c.png", tmp_path / "c.json", "--psf-sigma", "0")
    assert r3["psf_sigma_lr"] == 0.0
    with pytest.raises(SystemExit) as e:
        main(["enhance", *paths, "--scale", "2", "-o", str(tmp_path / "d.png"), "--psf-sigma", "wide", "-q"])
    assert e.value.code == 2
    small, hs, _, _ = burst  # 24x20 frames: smaller than a calibration crop
    _, r4 = _run(small, hs, tmp_path / "s.png", tmp_path / "s.json")
    assert r4["psf_sigma_lr"] == FALLBACK_PSF_SIGMA and "skipped" in r4["calibration"]
    rc = main(["enhance", paths[0], "--scale", "2", "-o", str(tmp_path / "e.png"), "--json",
               str(tmp_path / "e.json"), "-q"])  # fmt: skip
    assert rc == 0
    r5 = json.loads((tmp_path / "e.json").read_text())
    assert r5["psf_sigma_lr"] == FALLBACK_PSF_SIGMA and r5["psf_sigma_requested"] == "auto"
