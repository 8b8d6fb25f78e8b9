"""``srtorch info``: raw levels and CFA, bursts, JSON output, exit code 2 on bad input."""

from __future__ import annotations

import json

import pytest
import torch

from srtorch.cli import main
from srtorch.io import write_image


@pytest.mark.data
def test_info_dngs(data_dir, capsys):
    dngs = sorted(str(p) for p in (data_dir / "raw_dng").glob("*.dng"))
    assert main(["info", *dngs]) == 0
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 2
    bm, canon = out
    assert "CFA RGGB" in bm and "black 512," in bm and "white 65535," in bm
    assert "CFA RGGB" in canon and "black 2056," in canon and "white 15000," in canon


@pytest.mark.data
def test_info_burst_folder_json(data_dir, tmp_path, capsys):
    out_json = tmp_path / "info.json"
    assert main(["info", str(data_dir / "burst_hdrplus_static"), "--json", str(out_json)]) == 0
    out = capsys.readouterr().out
    assert "7 frames, 1600x1200, 3 channels" in out
    rep = json.loads(out_json.read_text())
    assert rep["items"][0]["n_frames"] == 7 and rep["errors"] == []


def test_info_exposure_table_and_burst_flag(tmp_path, capsys):
    for n in ("a.png", "b.png"):
        write_image(tmp_path / n, torch.zeros(3, 4, 6), bits=16)
    (tmp_path / "t.txt").write_text("a.png 0.5\nb.png 0.004\n")
    files = [str(tmp_path / "a.png"), str(tmp_path / "b.png")]
    assert main(["info", "--burst", *files, "--exposures", str(tmp_path / "t.txt")]) == 0
    out = capsys.readouterr().out
    assert "2 frames, 6x4" in out and "1/2 s" in out and "1/250 s" in out and "16-bit integer" in out


def test_info_bad_file_exit_2(tmp_path, capsys):
    good = write_image(tmp_path / "ok.png", torch.zeros(3, 4, 6))
    bad = tmp_path / "bad.png"
    bad.write_text("not an image")
    out_json = tmp_path / "r.json"
    assert main(["info", str(good), str(bad), "--json", str(out_json)]) == 2
    cap = capsys.readouterr()
    assert "ok.png: image 6x4" in cap.out
    err = cap.err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and err[0].startswith("srtorch info: error:")
    assert len(json.loads(out_json.read_text())["errors"]) == 1


def test_info_mismatched_burst_exit_2(tmp_path, capsys):
    write_image(tmp_path / "a.png", torch.zeros(3, 4, 6))
    write_image(tmp_path / "b.png", torch.zeros(3, 5, 6))
    assert main(["info", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "b.png" in err[0] and "size 6x5 differs" in err[0]
