"""The README's two commands are the ones CI and users run."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _readme_commands():
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```bash\n(.*?)```", text, re.S)
    assert block, "README must start with a bash block holding the two commands"
    return [line for line in block.group(1).splitlines() if line.strip()]


def test_two_commands_first():
    cmds = _readme_commands()
    assert len(cmds) == 2
    assert "srtorch demo" in cmds[0]
    assert "pytest" in cmds[1]


def test_ci_runs_readme_test_command():
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert _readme_commands()[1] in ci


def test_demo_data_carries_licence():
    demo = ROOT / "srtorch" / "data" / "demo_burst"
    assert (demo / "LICENSE.md").is_file() and (demo / "SOURCE_README.md").is_file()
    assert "CC BY-SA 4.0" in (demo / "LICENSE.md").read_text()
    assert len(sorted(demo.glob("frame-*.png"))) >= 4
