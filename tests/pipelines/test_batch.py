"""Batch runner: discovery, statuses, resumability, local pool and Ray engines."""

import json

import pytest
import torch

from srtorch.cli import main
from srtorch.core import SrtorchError
from srtorch.io import write_image
from srtorch.pipelines.batch import BurstJob, discover_jobs, run_batch
from srtorch.pipelines.jobs import run_job


def _make_bursts(root, rng):
    for name, n in (("alpha", 3), ("beta", 2)):
        d = root / name
        d.mkdir(parents=True)
        for i in range(n):
            write_image(d / f"f{i}.png", torch.rand(3, 16, 20, generator=rng))
    bad = root / "broken"
    bad.mkdir()
    write_image(bad / "f0.png", torch.rand(3, 16, 20, generator=rng))
    (bad / "f1.png").write_text("this is not a PNG")
    return root


class TestDiscover:
    def test_folders(self, tmp_path, rng):
        jobs = discover_jobs(_make_bursts(tmp_path / "in", rng), {"task": "info"})
        assert [j.name for j in jobs] == ["alpha", "beta", "broken"]
        assert [len(j.frames) for j in jobs] == [3, 2, 2]
        assert all(j.settings == {"task": "info"} for j in jobs)

    def test_manifest_yaml_and_json(self, tmp_path, rng):
        _make_bursts(tmp_path, rng)
        (tmp_path / "m.yaml").write_text(
            "defaults: {task: info}\nbursts:\n  - name: a\n    frames: alpha/\n"
            "  - name: b\n    frames: [beta/f1.png, beta/f0.png]\n    settings: {task: info}\n"
            "  - name: g\n    frames: 'alpha/f[01].png'\n"
        )
        jobs = {j.name: j for j in discover_jobs(tmp_path / "m.yaml")}
        assert len(jobs["a"].frames) == 3 and len(jobs["g"].frames) == 2
        assert jobs["b"].frames[0].endswith("beta/f1.png")  # list order kept
        (tmp_path / "m.json").write_text(json.dumps([{"frames": "alpha"}]))
        assert discover_jobs(tmp_path / "m.json")[0].name == "burst000"

    def test_exception(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="no such folder or manifest"):
            discover_jobs(tmp_path / "nope")
        (tmp_path / "empty").mkdir()
        with pytest.raises(SrtorchError, match="no bursts found"):
            discover_jobs(tmp_path / "empty")
        (tmp_path / "bad.yaml").write_text("bursts: [ {frames: x}, {frames: y, name: ../up} ]")
        with pytest.raises(SrtorchError, match="not a safe folder name"):
            discover_jobs(tmp_path / "bad.yaml")
        (tmp_path / "dup.json").write_text(
            json.dumps([{"name": "a", "frames": "x"}, {"name": "a", "frames": "y"}])
        )
        with pytest.raises(SrtorchError, match="repeated: a"):
            discover_jobs(tmp_path / "dup.json")
        (tmp_path / "broken.json").write_text("{not json")
        with pytest.raises(SrtorchError, match="not a valid JSON manifest"):
            discover_jobs(tmp_path / "broken.json")


def _statuses(summary):
    return {r["name"]: r["status"] for r in summary.reports}


class TestRunBatch:
    def test_statuses_and_resume(self, tmp_path, rng):
        jobs = discover_jobs(_make_bursts(tmp_path / "in", rng), {"task": "info"})
        out = tmp_path / "out"
        s = run_batch(jobs, out, run_job, quiet=True)
        assert _statuses(s) == {"alpha": "ok", "beta": "ok", "broken": "failed"}
        assert not s.ok
        broken = json.loads((out / "broken" / "report.json").read_text())
        assert "f1.png" in broken["error"]
        alpha = json.loads((out / "alpha" / "report.json").read_text())
        assert alpha["frames_used"] == 3 and alpha["size_hw"] == [16, 20]
        assert json.loads((out / "batch.json").read_text())["counts"] == {"ok": 2, "failed": 1}
        # re-run: done bursts are skipped, the failed one is tried again
        s2 = run_batch(jobs, out, run_job, quiet=True)
        assert _statuses(s2) == {"alpha": "skipped", "beta": "skipped", "broken": "failed"}
        # changed settings make a burst due again
        changed = [BurstJob(j.name, j.frames, {**j.settings, "note": 1}) for j in jobs[:1]]
        s3 = run_batch(changed, out, lambda job, d: {"status": "ok"}, quiet=True)
        assert _statuses(s3) == {"alpha": "ok"}

    def test_process_pool(self, tmp_path, rng):
        jobs = discover_jobs(_make_bursts(tmp_path / "in", rng), {"task": "info"})
        s = run_batch(jobs, tmp_path / "out", run_job, workers=2, quiet=True)
        assert _statuses(s) == {"alpha": "ok", "beta": "ok", "broken": "failed"}

    def test_exception(self, tmp_path):
        with pytest.raises(ValueError, match="unknown engine 'spark'; choose one of: local, ray"):
            run_batch([], tmp_path, run_job, engine="spark")
        with pytest.raises(ValueError, match="workers must be >= 1"):
            run_batch([], tmp_path, run_job, workers=0)

    @pytest.mark.slow
    def test_ray_engine(self, tmp_path, rng):
        pytest.importorskip("ray")
        jobs = discover_jobs(_make_bursts(tmp_path / "in", rng), {"task": "info"})
        s = run_batch(jobs, tmp_path / "out", run_job, engine="ray", quiet=True)
        assert _statuses(s) == {"alpha": "ok", "beta": "ok", "broken": "failed"}


def test_cli_batch(tmp_path, rng, capsys):
    _make_bursts(tmp_path / "in", rng)
    code = main(["batch", str(tmp_path / "in"), "-o", str(tmp_path / "out"), "--task", "info", "-q"])
    assert code == 1  # one burst failed
    assert (tmp_path / "out" / "alpha" / "report.json").is_file()
    code = main(["batch", str(tmp_path / "in"), "-o", str(tmp_path / "out"), "--task", "nope"])
    assert code == 2
    assert "unknown task 'nope'" in capsys.readouterr().err
