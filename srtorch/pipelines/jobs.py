"""What one batch job does to one burst: module-level functions, so workers can import them.

Each takes ``(job, outdir)`` and returns a dict merged into the job's report. They
raise on failure (the batch runner records the error and goes on).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from srtorch.core.checks import SrtorchError

__all__ = ["JOB_TASKS", "run_job", "task_info"]

_KNOWN_SETTINGS = {
    "info": set(),
}


def _check_settings(task: str, settings: dict[str, Any]) -> None:
    unknown = sorted(set(settings) - _KNOWN_SETTINGS[task] - {"task"})
    if unknown:
        raise SrtorchError(
            f"task {task!r} does not take setting(s) {', '.join(unknown)}; "
            f"valid: {', '.join(sorted(_KNOWN_SETTINGS[task])) or 'none'}"
        )


def task_info(job, outdir: Path) -> dict[str, Any]:
    """Load the burst and report what it is (sizes, channels, CFA, exposures); writes nothing else."""
    from srtorch.io import load_burst

    _check_settings("info", job.settings)
    burst = load_burst(list(job.frames))
    n, c, h, w = burst.frames.shape
    return {
        "status": "ok",
        "frames_used": n,
        "size_hw": [h, w],
        "channels": c,
        "cfa": burst.cfa,
        "exposure_s": list(burst.exposure_s) if burst.exposure_s is not None else None,
        "outputs": [],
    }


JOB_TASKS = {"info": task_info}


def run_job(job, outdir: Path) -> dict[str, Any]:
    """Dispatch a job to the function of its ``task`` setting."""
    task = job.settings.get("task", "info")
    if task not in JOB_TASKS:
        raise SrtorchError(f"unknown task {task!r}; choose one of: {', '.join(sorted(JOB_TASKS))}")
    return JOB_TASKS[task](job, outdir)
