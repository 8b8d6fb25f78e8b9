"""Common benchmark runner: timing (warm-up, median and IQR, device sync), metadata, JSON.

Every ``benchmarks/*.py`` script uses these so results are comparable:

* :func:`time_call` runs a callable ``warmup`` times, then ``repeats`` times with
  a device synchronisation inside the timed region, and returns median and IQR.
* :func:`run_metadata` records the machine, library versions, threads and git commit.
* :func:`save_json` writes ``benchmarks/results/<name>.json`` atomically.
* :func:`data_root` finds the shared data (``SRTORCH_DATA`` or ``../shared/data``).

Peers (OpenCV, colour-demosaicing, kornia) are run in the same process by the
scripts, and results are reported as ratios as well as absolute figures.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"

__all__ = ["RESULTS", "ROOT", "data_root", "run_metadata", "save_json", "sync", "time_call"]


def data_root() -> Path:
    """The shared data folder, or exit with a clear message."""
    env = os.environ.get("SRTORCH_DATA")
    for c in ([Path(env)] if env else []) + [ROOT.parent / "shared" / "data"]:
        if c.is_dir():
            return c.resolve()
    sys.exit("benchmark needs the shared data: set SRTORCH_DATA or place it at ../shared/data")


def sync(device: torch.device | str | None = None) -> None:
    """Wait for queued work on ``device`` (no-op on the CPU)."""
    if device is not None and torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


def time_call(
    fn: Callable[[], Any],
    *,
    repeats: int = 5,
    warmup: int = 1,
    device: torch.device | str | None = None,
) -> dict[str, float]:
    """Median and inter-quartile range (seconds) of ``fn()`` over ``repeats`` runs."""
    for _ in range(warmup):
        fn()
        sync(device)
    times = []
    for _ in range(repeats):
        sync(device)
        t0 = time.perf_counter()
        fn()
        sync(device)
        times.append(time.perf_counter() - t0)
    times.sort()
    q = statistics.quantiles(times, n=4) if len(times) >= 2 else [times[0]] * 3
    return {"median_s": statistics.median(times), "iqr_s": q[2] - q[0], "repeats": repeats}


def _git_commit() -> str:
    try:
        return subprocess.check_output(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, stderr=subprocess.DEVNULL, text=True
        ).strip()
    except Exception:
        return "unknown"


def run_metadata() -> dict[str, Any]:
    """Machine and library metadata recorded with every result."""
    meta: dict[str, Any] = {
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
        "commit": _git_commit(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None,
    }
    for mod in ("kornia", "numpy", "cv2", "colour_demosaicing"):
        try:
            meta[mod] = __import__(mod).__version__
        except Exception:
            pass
    return meta


def save_json(name: str, payload: dict[str, Any]) -> Path:
    """Write ``payload`` plus metadata to ``benchmarks/results/<name>.json`` (atomic)."""
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = RESULTS / f"{name}.json"
    tmp = out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"meta": run_metadata(), **payload}, indent=2, default=float) + "\n")
    os.replace(tmp, out)
    return out


def split_path_variant(path: str) -> tuple[str, dict[str, Any]]:
    """``"map_local@fallback=0.3,fallback_shift=0.1"`` -> ``("map_local", {"fallback": 0.3, ...})``.

    The part after ``@`` overrides :data:`srtorch.pipelines.choose.MAP_LOCAL_OPTIONS` for one run (values
    JSON: numbers, ``null``), so that variants of the ``map_local`` path run side by side in one process.

    Example:
        >>> split_path_variant("map_local@fallback=0.3,fallback_shift=null")
        ('map_local', {'fallback': 0.3, 'fallback_shift': None})
    """
    name, _, spec = path.partition("@")
    opts: dict[str, Any] = {}
    for kv in filter(None, spec.split(",")):
        k, _, v = kv.partition("=")
        opts[k.strip()] = json.loads(v)
    return name, opts


class map_local_options:  # noqa: N801 (a context manager used like a function)
    """Temporarily update :data:`srtorch.pipelines.choose.MAP_LOCAL_OPTIONS` (restored on exit)."""

    def __init__(self, overrides: dict[str, Any]):
        self.overrides = dict(overrides)

    def __enter__(self):
        from srtorch.pipelines import choose

        bad = sorted(set(self.overrides) - set(choose.MAP_LOCAL_OPTIONS))
        if bad:
            raise ValueError(
                f"unknown MAP_LOCAL_OPTIONS key(s) {bad}; valid: {sorted(choose.MAP_LOCAL_OPTIONS)}"
            )
        self.saved = dict(choose.MAP_LOCAL_OPTIONS)
        choose.MAP_LOCAL_OPTIONS.update(self.overrides)
        return self

    def __exit__(self, *exc):
        from srtorch.pipelines import choose

        choose.MAP_LOCAL_OPTIONS.clear()
        choose.MAP_LOCAL_OPTIONS.update(self.saved)
        return False
