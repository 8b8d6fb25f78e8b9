"""``import srtorch`` stays light: no torch, kornia or OpenCV at import."""

import subprocess
import sys


def test_import_is_light():
    code = (
        "import sys, time; t = time.perf_counter(); import srtorch; dt = time.perf_counter() - t; "
        "heavy = [m for m in ('torch', 'kornia', 'cv2', 'OpenImageIO', 'rawpy') if m in sys.modules]; "
        "print(dt, heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    dt, heavy = out.split(" ", 1)
    assert heavy.strip() == "[]"
    assert float(dt) < 0.5


def test_stages_load_lazily():
    import srtorch

    assert srtorch.core.check_shape is not None
    assert srtorch.metrics.psnr is not None


def test_cli_help_lists_commands(capsys):
    import pytest

    from srtorch.cli import main

    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    assert "COMMAND" in capsys.readouterr().out
