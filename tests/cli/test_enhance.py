"""``srtorch enhance``: end to end on a tiny synthetic burst, reports, and bad input."""

from __future__ import annotations

import json
import math

import pytest
import torch

from srtorch.cli import main
from srtorch.io import read_image, write_image
from srtorch.solvers import make_operator


@pytest.fixture
def burst_files(tmp_path):
    g = torch.Generator().manual_seed(7)
    x = torch.rand(1, 3, 10, 12, generator=g)
    x = torch.nn.functional.interpolate(x, size=(40, 48), mode="bicubic", align_corners=True).clamp(0, 1)
    H = torch.eye(3).repeat(4, 1, 1)
    H[1:, 0, 2] = torch.tensor([0.5, 0.0, 0.5])
    H[1:, 1, 2] = torch.tensor([0.0, 0.5, 0.5])
    y = make_operator(H, 2, 1.0, (40, 48), dtype=x.dtype, device=x.device).A(x)[0]
    paths = []
    for i in range(4):
        p = tmp_path / f"f{i}.png"
        write_image(p, y[i].clamp(0, 1))
        paths.append(str(p))
    hj = tmp_path / "H.json"
    hj.write_text(json.dumps(H.tolist()))
    return paths, hj, x


def test_enhance_with_homographies(burst_files, tmp_path):
    paths, hj, x = burst_files
    out, rep = tmp_path / "out.png", tmp_path / "rep.json"
    rc = main(
        [
            "enhance",
            *paths,
            "--scale",
            "2",
            "-o",
            str(out),
            "--method",
            "cg",
            "--homographies",
            str(hj),
            "--json",
            str(rep),
            "--quiet",
        ]
    )
    assert rc == 0
    img = read_image(out)
    assert img.shape == (3, 20 * 2, 24 * 2)
    r = json.loads(rep.read_text())
    assert r["method"] == "cg" and r["scale"] == 2 and len(r["frames"]) == 4
    assert r["solver"]["iterations"] >= 1 and len(r["solver"]["history"]["cost"]) == r["solver"]["iterations"]
    assert set(r["timing_s"]) == {"load", "register", "solve", "write"}
    assert all(f["used"] for f in r["frames"])
    b = 6
    err = float(((img[None] - x)[..., b:-b, b:-b] ** 2).mean())
    assert 10 * math.log10(1 / err) > 30


def test_enhance_refuses_to_overwrite(burst_files, tmp_path):
    paths, hj, _ = burst_files
    rc = main(["enhance", *paths, "--scale", "2", "-o", paths[0], "--homographies", str(hj), "--quiet"])
    assert rc == 2
    assert read_image(paths[0]).shape == (3, 20, 24)  # input untouched


@pytest.mark.parametrize(
    ("extra", "msg"),
    [
        (["--method", "nope"], "choose one of"),
        (["--reference", "9"], "--reference 9"),
        (["--scale", "0"], "--scale"),
    ],
)
def test_enhance_bad_input(burst_files, tmp_path, capsys, extra, msg):
    paths, hj, _ = burst_files
    args = ["enhance", *paths, "--scale", "2", "-o", str(tmp_path / "o.png"), "--homographies", str(hj), "-q"]
    rc = main(args + extra)
    assert rc == 2
    assert msg in capsys.readouterr().err


def test_enhance_homography_count_mismatch(burst_files, tmp_path, capsys):
    paths, hj, _ = burst_files
    rc = main(
        [
            "enhance",
            *paths[:3],
            "--scale",
            "2",
            "-o",
            str(tmp_path / "o.png"),
            "--homographies",
            str(hj),
            "-q",
        ]
    )
    assert rc == 2
    assert "4 homographies for 3 frames" in capsys.readouterr().err


def test_enhance_bad_homography_file(burst_files, tmp_path, capsys):
    paths, _, _ = burst_files
    bad = tmp_path / "bad.json"
    bad.write_text("[[1, 2], [3, 4]]")
    rc = main(
        ["enhance", *paths, "--scale", "2", "-o", str(tmp_path / "o.png"), "--homographies", str(bad), "-q"]
    )
    assert rc == 2
    assert "3x3" in capsys.readouterr().err


def test_enhance_registers_without_homographies(tmp_path):
    """Without --homographies the frames are registered (srtorch.registration)."""
    pytest.importorskip("srtorch.registration")
    g = torch.Generator().manual_seed(3)
    x = torch.rand(1, 3, 24, 24, generator=g)
    x = torch.nn.functional.interpolate(x, size=(160, 160), mode="bicubic", align_corners=True).clamp(0, 1)
    H = torch.eye(3).repeat(3, 1, 1)
    H[1, 0, 2], H[2, 1, 2] = 1.5, -1.25
    y = make_operator(H, 2, 1.0, (160, 160), dtype=x.dtype, device=x.device).A(x)[0]
    paths = []
    for i in range(3):
        p = tmp_path / f"r{i}.png"
        write_image(p, y[i].clamp(0, 1))
        paths.append(str(p))
    out, rep = tmp_path / "o.png", tmp_path / "r.json"
    rc = main(
        [
            "enhance",
            *paths,
            "--scale",
            "2",
            "-o",
            str(out),
            "--method",
            "sd",
            "--iterations",
            "2",
            "--json",
            str(rep),
            "-q",
        ]
    )
    assert rc == 0
    r = json.loads(rep.read_text())
    assert [f["status"] for f in r["frames"]] == ["reference", "ok", "ok"]
    assert abs(r["frames"][1]["H_ref_src"][0][2] - 1.5) < 0.2
    assert read_image(out).shape == (3, 160, 160)


def test_method_names_in_sync():
    from srtorch.cli import enhance
    from srtorch.pipelines.burst_sr import DEFAULT_SOLVER
    from srtorch.solvers import SOLVERS

    assert tuple(sorted(SOLVERS)) == enhance.METHODS
    assert enhance.DEFAULT_METHOD == DEFAULT_SOLVER  # the pipeline's (more in test_enhance_default.py)
