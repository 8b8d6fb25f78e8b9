"""``srtorch bench``: the quality gate and the operator count in its report."""

from __future__ import annotations

import json

from srtorch.cli import main


def test_bench_reports_quality_and_operator_pairs(tmp_path):
    out = tmp_path / "b.json"
    rc = main(["bench", "-q", "--frames", "3", "--size", "40x40", "--no-register", "--json", str(out)])
    assert rc == 0
    r = json.loads(out.read_text())
    q = r["quality"]
    assert q["border_hr_px"] == 8 and 0 < q["ssim"] <= 1 and q["psnr_db"] > q["bicubic_psnr_db"]
    assert r["method"] == "cg" and r["solver_options"]["precondition"] == "fourier"
    assert r["operator_calls"] == {"A": 6, "A_adjoint": 8} and r["operator_pairs"] == 7.0


def test_bench_named_method_and_no_robust(tmp_path):
    out = tmp_path / "b.json"
    rc = main(
        ["bench", "-q", "--frames", "2", "--size", "32x32", "--no-register", "--no-robust", "--method", "sd",
         "--iterations", "2", "--json", str(out)]
    )  # fmt: skip
    assert rc == 0
    r = json.loads(out.read_text())
    assert r["method"] == "sd" and r["iterations"] == 2
    assert r["operator_calls"] == {"A": 3, "A_adjoint": 2}
