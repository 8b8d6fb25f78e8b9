"""Smoke tests of ``srtorch detect``."""

from __future__ import annotations

import json

import torch
from kornia.filters import gaussian_blur2d

from srtorch.cli import main
from srtorch.io import write_image


def _image(tmp_path, rng):
    x = gaussian_blur2d(torch.rand(1, 3, 48, 64, generator=rng), (7, 7), (1.5, 1.5))[0]
    x = (x - x.min()) / (x.max() - x.min())
    p = tmp_path / "img.png"
    write_image(p, x, bits=8)
    return p


def test_detect_cift_top(tmp_path, rng):
    p = _image(tmp_path, rng)
    out = tmp_path / "kp.json"
    assert main(["detect", str(p), "--method", "cift", "--top", "10", "--json", str(out), "-q"]) == 0
    d = json.loads(out.read_text())
    assert d["n_points"] == 10 and len(d["points"]) == 10 and len(d["responses"]) == 10
    assert all(len(q) == 2 for q in d["points"])
    assert d["responses"] == sorted(d["responses"], reverse=True)


def test_detect_harris_mask(tmp_path, rng):
    p = _image(tmp_path, rng)
    m = torch.zeros(1, 48, 64)
    m[:, :, :32] = 1.0
    mp = tmp_path / "mask.png"
    write_image(mp, m, bits=8)
    out = tmp_path / "kp.json"
    assert main(["detect", str(p), "--method", "harris", "--mask", str(mp), "--json", str(out), "-q"]) == 0
    d = json.loads(out.read_text())
    assert d["n_points"] > 0 and all(x < 32 for x, _ in d["points"])


def test_detect_bad_input(tmp_path, capsys):
    out = tmp_path / "kp.json"
    assert main(["detect", str(tmp_path / "missing.png"), "--json", str(out)]) == 2
    assert "error" in capsys.readouterr().err
    assert not out.exists()
