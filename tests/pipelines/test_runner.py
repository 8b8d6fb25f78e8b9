"""One job description, one runner: every front door runs :func:`run_burst_job` with the same defaults."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import pytest
import torch

from srtorch.cli import main
from srtorch.io import read_image, write_image
from srtorch.pipelines.runner import JobOutputs, JobResult, load_job_burst, run_burst_job
from srtorch.pipelines.settings import (
    DEFAULT_BITS,
    FALLBACK_PSF_SIGMA,
    SINGLE_FRAME_WARNING,
    JobSettings,
    SettingsError,
)
from srtorch.solvers import make_operator

SRC = Path(__file__).resolve().parents[2] / "srtorch"


def _file(job: JobResult, path: Path) -> torch.Tensor:
    """The runner's image as the front doors write it (16-bit PNG), read back."""
    from srtorch.pipelines.runner import write_job_outputs

    write_job_outputs(job, JobOutputs(image=path))
    return read_image(path)


@pytest.fixture
def burst(tmp_path):
    """4 RGB frames 24x24 of a smooth scene at known sub-pixel shifts, as PNGs, with their H.json."""
    g = torch.Generator().manual_seed(11)
    x = torch.rand(1, 3, 8, 8, generator=g)
    x = torch.nn.functional.interpolate(x, size=(48, 48), mode="bicubic", align_corners=True).clamp(0, 1)
    H = torch.eye(3).repeat(4, 1, 1)
    H[1:, 0, 2] = torch.tensor([0.5, 0.0, 0.5])
    H[1:, 1, 2] = torch.tensor([0.0, 0.5, 0.5])
    y = make_operator(H, 2, 1.0, (48, 48), dtype=x.dtype, device=x.device).A(x)[0]
    folder = tmp_path / "burst"
    folder.mkdir()
    paths = []
    for i in range(4):
        p = folder / f"f{i}.png"
        write_image(p, y[i].clamp(0, 1), bits=16)
        paths.append(str(p))
    hj = tmp_path / "H.json"
    hj.write_text(json.dumps(H.tolist()))
    return paths, hj, H.double()


class TestJobSettings:
    def test_defaults_are_the_pipelines(self):
        from srtorch.cli import enhance
        from srtorch.pipelines import burst_sr

        s = JobSettings()
        assert s.solver() == burst_sr.DEFAULT_SOLVER == enhance.DEFAULT_METHOD == "cg"
        assert JobSettings(hdr=True).solver() == burst_sr.HDR_SOLVER == "sd"
        assert s.solver(raw=True) == enhance.RAW_DEFAULT_METHOD
        assert burst_sr.FALLBACK_PSF_SIGMA == enhance.FALLBACK_PSF_SIGMA == FALLBACK_PSF_SIGMA
        assert s.psf() == "auto"
        assert JobSettings(psf_sigma=0).psf() is None and s.bits == DEFAULT_BITS == 16

    def test_unknown_key_is_actionable(self):
        with pytest.raises(
            SettingsError, match=r"unknown setting 'scael' \(did you mean 'scale'\?\); valid: scale"
        ):
            JobSettings.from_dict({"scael": 2})
        assert JobSettings.from_dict({"task": "enhance", "scale": 3}, ignore=("task",)).scale == 3

    @pytest.mark.parametrize(
        ("data", "match"),
        [
            ({"scale": 0}, "scale must be an integer >= 1"),
            ({"photometric": "gamma"}, "unknown photometric 'gamma'.*choose one of: auto, none"),
            ({"psf_sigma": -1}, "psf_sigma must be 'auto' or a number >= 0"),
            ({"bits": 12}, "bits must be 8 or 16"),
            ({"method": "handheld", "max_iter": 3}, "max_iter does not apply to method handheld"),
            ({"roi": [1, 2, 3]}, "roi must be"),
        ],
    )
    def test_bad_values(self, data, match):
        with pytest.raises(ValueError, match=match):
            JobSettings.from_dict(data)

    def test_round_trip(self):
        s = JobSettings.from_dict({"exposures": [0.5, 1], "roi": [0, 0, 4, 4], "psf_sigma": "AUTO"})
        assert s.exposures == (0.5, 1) and s.psf_sigma == "auto"
        assert JobSettings.from_dict(s.to_dict()) == s


def test_no_pipeline_module_imports_the_cli():
    for path in sorted((SRC / "pipelines").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""] if node.level == 0 else []
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            assert not any(n == "srtorch.cli" or n.startswith("srtorch.cli.") for n in names), path.name


def test_cli_enhance_equals_the_python_runner(burst, tmp_path):
    paths, hj, H = burst
    out, rep = tmp_path / "o.png", tmp_path / "r.json"
    assert main(["enhance", *paths, "--scale", "2", "-o", str(out), "--homographies", str(hj),
                 "--json", str(rep), "-q"]) == 0  # fmt: skip
    job = run_burst_job(paths, JobSettings(), homographies=H)
    assert isinstance(job, JobResult) and job.kind == "enhance" and job.result.method == "cg"
    assert torch.equal(read_image(out), _file(job, tmp_path / "py.png"))
    r, py = json.loads(rep.read_text()), job.report()
    for key in (
        "method",
        "lam",
        "psf_sigma",
        "photometric",
        "frames_used",
        "registration_status",
    ):
        assert r[key] == py[key], key
    assert r["settings"] == {**py["settings"], "device": "cpu"}  # the CLI names its --device
    assert set(r["timing_s"]) == {"load", "register", "solve", "write"}


def test_batch_and_enhance_and_python_agree_when_registering(burst, tmp_path):
    paths, _, _ = burst
    out = tmp_path / "e.png"
    assert main(["enhance", *paths, "--scale", "2", "-o", str(out), "-q"]) == 0
    assert main(["batch", str(Path(paths[0]).parent), "-o", str(tmp_path / "b"), "-q"]) == 0
    batch_img = read_image(tmp_path / "b" / "burst" / "result.png")
    assert torch.equal(read_image(out), batch_img)
    job = run_burst_job(Path(paths[0]).parent, {"scale": 2})  # a folder, as batch discovers it
    assert torch.equal(batch_img, _file(job, tmp_path / "py.png"))
    rep = json.loads((tmp_path / "b" / "burst" / "report.json").read_text())
    assert rep["status"] == "ok" and rep["frames_used"] == 4 and rep["method"] == "cg"


def test_single_frame_is_the_same_everywhere(burst, tmp_path):
    paths, _, _ = burst
    one = tmp_path / "one"
    one.mkdir()
    (one / "f0.png").write_bytes(Path(paths[0]).read_bytes())
    out, rep = tmp_path / "s.png", tmp_path / "s.json"
    assert (
        main(["enhance", str(one / "f0.png"), "--scale", "2", "-o", str(out), "--json", str(rep), "-q"]) == 0
    )
    assert main(["batch", str(one), "-o", str(tmp_path / "b"), "-q"]) == 0
    job = run_burst_job([one / "f0.png"], JobSettings())
    assert job.warnings == [SINGLE_FRAME_WARNING] and job.result.psf_sigma == FALLBACK_PSF_SIGMA
    assert job.result.robust_weights is None and job.result.weights is None
    img = read_image(out)
    assert torch.equal(img, read_image(tmp_path / "b" / "one" / "result.png"))
    assert torch.equal(img, _file(job, tmp_path / "py.png"))
    for r in (json.loads(rep.read_text()), json.loads((tmp_path / "b" / "one" / "report.json").read_text())):
        assert r["warnings"] == [SINGLE_FRAME_WARNING] and r["pipeline"].startswith("single frame")
    # HDR and the handheld merge need a burst: refused the same way everywhere
    with pytest.raises(ValueError, match="at least 2 frames"):
        run_burst_job([one / "f0.png"], {"hdr": True, "exposures": [1.0]})
    code = main(["enhance", str(one / "f0.png"), "--scale", "2", "-o", str(tmp_path / "h.png"), "--method",
                 "handheld", "-q"])  # fmt: skip
    assert code == 2


def test_hdr_reference_default_is_the_middle_exposure(tmp_path):
    g = torch.Generator().manual_seed(2)
    q = torch.nn.functional.interpolate(torch.rand(1, 3, 6, 6, generator=g), size=(24, 24), mode="bicubic",
                                        align_corners=True).clamp(0.05, 1)[0]  # fmt: skip
    times = [2.0, 0.5, 1.0]  # the middle exposure is frame 2
    paths = []
    for i, t in enumerate(times):
        p = tmp_path / f"h{i}.png"
        write_image(p, (q * t * 0.6).clamp(0, 1) ** (1 / 2.2))
        paths.append(str(p))
    hj = tmp_path / "H.json"
    hj.write_text(json.dumps(torch.eye(3).repeat(3, 1, 1).tolist()))
    rep = tmp_path / "r.json"
    args = ["enhance", *paths, "--scale", "2", "-o", str(tmp_path / "o.exr"), "--hdr", "--exposures",
            "2,0.5,1", "--homographies", str(hj), "--iterations", "2", "--json", str(rep), "-q"]  # fmt: skip
    assert main(args) == 0
    assert json.loads(rep.read_text())["reference"] == 2
    job = run_burst_job(paths, {"hdr": True, "exposures": times, "max_iter": 2},
                        homographies=torch.eye(3).repeat(3, 1, 1))  # fmt: skip
    assert job.result.reference == 2


def test_cli_hdr_goes_through_the_bracket_pipeline(tmp_path):
    from srtorch.pipelines.burst_hdr import merge_exposure_bracket

    g = torch.Generator().manual_seed(4)
    q = torch.rand(3, 20, 20, generator=g)
    t = torch.tensor([0.25, 1.0, 4.0])
    paths = []
    for i in range(3):
        p = tmp_path / f"b{i}.png"
        write_image(p, (q * t[i] * 0.5).clamp(0, 1) ** (1 / 2.2), bits=8)
        paths.append(str(p))
    out = tmp_path / "o.exr"
    assert main(["hdr", *paths, "-o", str(out), "--exposures", "0.25,1,4", "--method", "debevec", "-q"]) == 0
    frames = torch.stack([read_image(p) for p in paths])
    want = merge_exposure_bracket(frames, t, method="debevec")
    assert want.exposure_source == "given" and want.reference is None
    assert torch.equal(read_image(out), want.radiance.float())


def test_load_job_burst_settings(burst):
    paths, _, _ = burst
    b = load_job_burst(paths, JobSettings(max_frames=3, roi=(2, 4, 10, 8), exposures=(1.0, 2.0, 4.0)))
    assert tuple(b.frames.shape) == (3, 3, 8, 10) and b.exposure_s == [1.0, 2.0, 4.0]
    with pytest.raises(ValueError, match="exposures needs 4 positive times"):
        load_job_burst(paths, JobSettings(exposures=(1.0, 2.0)))
    with pytest.raises(ValueError, match="does not fit"):
        load_job_burst(paths, JobSettings(roi=(20, 0, 10, 10)))


def test_outputs_written_atomically_and_inputs_protected(burst, tmp_path):
    paths, _, H = burst
    out = JobOutputs(image=tmp_path / "r.png", bicubic=tmp_path / "b.png", json=tmp_path / "r.json")
    job = run_burst_job(
        paths, {"max_iter": 1, "psf_sigma": 1.0, "robust": False}, outputs=out, homographies=H
    )
    assert [p.name for p in job.outputs] == ["r.png", "b.png"] and (tmp_path / "r.json").exists()
    assert not list(tmp_path.glob(".*tmp*"))
    with pytest.raises(Exception, match="input"):
        run_burst_job(paths, {"max_iter": 1}, outputs=JobOutputs(image=paths[0]), homographies=H)


def test_demo_is_enhance_of_the_demo_burst_with_the_defaults(tmp_path):
    from srtorch.cli.demo import demo_burst_folder

    src = demo_burst_folder()
    names = sorted(p.name for p in src.iterdir() if p.name.endswith(".png"))[:2]
    for nm in names:
        (tmp_path / nm).write_bytes(src.joinpath(nm).read_bytes())
    frames = [str(tmp_path / nm) for nm in names]
    assert main(["demo", "--frames", "2", "-o", str(tmp_path / "demo"), "-q"]) == 0
    assert main(["enhance", *frames, "--scale", "2", "-o", str(tmp_path / "e.png"), "-q"]) == 0
    demo = read_image(tmp_path / "demo" / "result.png")
    assert torch.equal(demo, read_image(tmp_path / "e.png"))
    assert torch.equal(demo, _file(run_burst_job(frames), tmp_path / "py.png"))


@pytest.mark.cuda
def test_runner_on_cuda_matches_cpu(burst):
    if not torch.cuda.is_available():
        pytest.skip("needs a CUDA device; none is present")
    paths, _, H = burst
    st = JobSettings(max_iter=2, psf_sigma=1.0)
    cpu = run_burst_job(paths, st, homographies=H)
    gpu = run_burst_job(paths, st.replace(device="cuda"), homographies=H)
    assert gpu.image.is_cuda and gpu.image.dtype == cpu.image.dtype
    assert float((gpu.image.cpu() - cpu.image).abs().max()) < 1e-3


def test_unusable_reference_is_a_failed_job(burst, tmp_path):
    from srtorch.pipelines.runner import JobFailed

    paths, _, H = burst
    H = H.clone()
    H[0] = float("nan")  # the reference "did not register"
    with pytest.raises(JobFailed, match="reference frame 0 is not usable"):
        run_burst_job(paths, {"max_iter": 1}, homographies=H)
    hj = tmp_path / "bad.json"
    hj.write_text(json.dumps([[[1, 0, 0], [0, 1, 0], [0, 0, 1]]] * 4))
    bad = json.loads(hj.read_text())
    bad[1][0][2] = 0.5
    hj.write_text(json.dumps(bad))
    assert main(["enhance", *paths, "--scale", "2", "-o", str(tmp_path / "o.png"), "--homographies", str(hj),
                 "--reference", "9", "-q"]) == 2  # fmt: skip
