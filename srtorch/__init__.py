"""srtorch: multi-frame super-resolution, HDR and demosaicking of image bursts.

The stages, in data-flow order: :mod:`srtorch.io` → :mod:`srtorch.features` →
:mod:`srtorch.registration` → :mod:`srtorch.photometric` → :mod:`srtorch.operators`
→ :mod:`srtorch.solvers` → :mod:`srtorch.pipelines` → :mod:`srtorch.cli`.
Conventions (shapes, ranges, homography direction, CFA names) are in
``docs/conventions.md``.

``import srtorch`` is light: stages are imported when first used.
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_STAGES = (
    "core",
    "io",
    "synth",
    "metrics",
    "demosaic",
    "features",
    "registration",
    "photometric",
    "operators",
    "solvers",
    "pipelines",
    "cli",
    "testing",
)

__all__ = ["__version__", *_STAGES]


def __getattr__(name: str):
    if name in _STAGES:
        return importlib.import_module(f"srtorch.{name}")
    raise AttributeError(f"module 'srtorch' has no attribute {name!r}")
