"""`srtorch batch` over the real bursts of the shared data, with a deliberately broken burst.

Small regions of interest keep this fast; the statuses are what matters: the phone burst,
Memorial (joint SR + HDR with its exposure table) and an MDSP sequence succeed, the broken
burst fails with a message naming the file, locally and on Ray.
"""

import json
import shutil

import pytest

from srtorch.cli import main


def _manifest(tmp_path, data_dir):
    broken = tmp_path / "broken"
    broken.mkdir()
    src = data_dir / "mdsp" / "disk"
    shutil.copy(src / "frame_000.png", broken / "frame_000.png")
    (broken / "frame_001.png").write_bytes((src / "frame_001.png").read_bytes()[:300])  # truncated
    m = tmp_path / "bursts.yaml"
    m.write_text(
        f"""defaults: {{task: enhance, scale: 2, max_iter: 4}}
bursts:
  - name: phone
    frames: {data_dir / "burst_hdrplus_static"}
    settings: {{roi: [600, 500, 64, 64], max_frames: 4}}
  - name: memorial
    frames: {data_dir / "hdr_memorial"}/memorial006[6-9].png
    settings: {{hdr: true, exposure_table: image_list.txt, roi: [200, 300, 64, 64]}}
  - name: eia
    frames: {data_dir / "mdsp" / "eia_lr"}
    settings: {{max_frames: 5}}
  - name: broken
    frames: broken/
"""
    )
    return m


def _check(out):
    batch = json.loads((out / "batch.json").read_text())
    status = {b["name"]: b["status"] for b in batch["bursts"]}
    assert status == {"broken": "failed", "eia": "ok", "memorial": "ok", "phone": "ok"}
    broken = json.loads((out / "broken" / "report.json").read_text())
    assert "frame_001.png" in broken["error"] and "truncated" in broken["error"]
    mem = json.loads((out / "memorial" / "report.json").read_text())
    assert mem["photometric"] == "irradiance" and (out / "memorial" / "radiance.exr").is_file()
    assert mem["exposure_times"] == sorted(mem["exposure_times"], reverse=True)
    phone = json.loads((out / "phone" / "report.json").read_text())
    assert phone["output_size_hw"] == [128, 128] and phone["frames_used"] >= 3
    assert not list(out.rglob("*.tmp"))  # no partial files


@pytest.mark.data
def test_batch_local(tmp_path, data_dir):
    m = _manifest(tmp_path, data_dir)
    out = tmp_path / "out"
    assert main(["batch", str(m), "-o", str(out), "-q"]) == 1  # one burst failed
    _check(out)
    # resumable: the second run skips the three done bursts
    assert main(["batch", str(m), "-o", str(out), "-q"]) == 1
    batch = json.loads((out / "batch.json").read_text())
    assert batch["counts"] == {"skipped": 3, "failed": 1}


@pytest.mark.data
@pytest.mark.slow
def test_batch_ray(tmp_path, data_dir):
    pytest.importorskip("ray")
    m = _manifest(tmp_path, data_dir)
    out = tmp_path / "out"
    assert main(["batch", str(m), "-o", str(out), "--engine", "ray", "-q"]) == 1
    _check(out)
