import json

import pytest
import torch

from srtorch.cli import main
from srtorch.io import read_image, write_image
from srtorch.photometric import CameraResponse, simulate_exposures

from ._synth import radiance_map

TIMES = [1 / 32, 1 / 8, 1 / 2, 2.0]


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    d = tmp_path_factory.mktemp("bracket")
    g = torch.Generator().manual_seed(7)
    q = radiance_map(g, (40, 48), 3, span=8.0)
    z = simulate_exposures(q, TIMES, CameraResponse.gamma(2.2), noise_std=0.5 / 255, generator=g)
    paths = []
    for j in [2, 0, 3, 1]:  # any order
        p = d / f"f{j}.png"
        write_image(p, z[0, j], bits=8)
        paths.append((p, TIMES[j]))
    return d, paths


@pytest.mark.parametrize("method", ["debevec", "mitsunaga"])
def test_round_trip_crf_json_consistency(frames, tmp_path, method):
    d, paths = frames
    out = tmp_path / "out.exr"
    js = tmp_path / "crf.json"
    tm = tmp_path / "tm.png"
    args = [
        "hdr",
        "-q",
        *[str(p) for p, _ in paths],
        "-o",
        str(out),
        "--crf-json",
        str(js),
        "--tonemap",
        str(tm),
    ]
    args += ["--exposures", ",".join(str(t) for _, t in paths), "--method", method]
    assert main(args) == 0
    rad = read_image(out)
    meta = json.loads(js.read_text())
    g = torch.tensor(meta["inverse_response"])
    assert g.shape == (3, 256) and bool((g.diff() >= 0).all())
    assert len(meta["exposure_times"]) == len(paths)
    crf = CameraResponse(g)
    # radiance * t = g(z): predict each frame as g^-1(radiance * t) and compare
    for (p, _), t in zip(paths, meta["exposure_times"]):
        z = read_image(p)
        pred = crf(rad[None] * t)[0]
        ok = (z > 5 / 255) & (z < 250 / 255)
        rmse = float(((pred - z)[ok] * 255).pow(2).mean().sqrt())
        assert rmse < 3.0, (p, rmse)
        # a unit mismatch (here a factor 1.5 in exposure) would show clearly
        wrong = crf(rad[None] * t * 1.5)[0]
        assert float(((wrong - z)[ok] * 255).pow(2).mean().sqrt()) > 3 * rmse
    tmi = read_image(tm)
    assert tmi.shape == rad.shape


def test_estimated_exposures_and_plot(frames, tmp_path):
    _, paths = frames
    out = tmp_path / "o.exr"
    js = tmp_path / "c.json"
    plot = tmp_path / "crf.png"
    args = [
        "hdr",
        "-q",
        *[str(p) for p, _ in paths],
        "-o",
        str(out),
        "--crf-json",
        str(js),
        "--plot",
        str(plot),
    ]
    assert main(args) == 0
    meta = json.loads(js.read_text())
    t = torch.tensor(meta["exposure_times"])
    true = torch.tensor([tt for _, tt in paths])
    assert float((t / t[1] / (true / true[1]) - 1).abs().max()) < 0.15
    assert plot.stat().st_size > 1000


def test_bad_input(frames, tmp_path, capsys):
    _, paths = frames
    p = [str(x) for x, _ in paths]
    assert main(["hdr", "-q", *p, "-o", str(tmp_path / "x.exr"), "--exposures", "1,2"]) == 2
    assert "4 frames" in capsys.readouterr().err
    assert main(["hdr", "-q", p[0], "-o", str(tmp_path / "x.exr")]) == 2
    assert main(["hdr", "-q", *p, "-o", str(tmp_path / "x.png")]) == 2
    assert main(["hdr", "-q", *p, "-o", str(tmp_path / "x.exr"), "--exposures", "1,2,0,4"]) == 2


@pytest.mark.parametrize("weight", ["noise", "crf2"])
def test_merge_weight_choices_predict_frames(frames, tmp_path, weight):
    _, paths = frames
    out, js = tmp_path / "o.exr", tmp_path / "crf.json"
    args = ["hdr", "-q", *[str(p) for p, _ in paths], "-o", str(out), "--crf-json", str(js)]
    args += ["--exposures", ",".join(str(t) for _, t in paths), "--weight", weight]
    assert main(args) == 0
    rad = read_image(out)
    assert bool(torch.isfinite(rad).all()) and bool((rad > 0).all())
    meta = json.loads(js.read_text())
    crf = CameraResponse(torch.tensor(meta["inverse_response"]))
    for (p, _), t in zip(paths, meta["exposure_times"]):
        z = read_image(p)
        ok = (z > 5 / 255) & (z < 250 / 255)
        assert float(((crf(rad[None] * t)[0] - z)[ok] * 255).pow(2).mean().sqrt()) < 3.0
