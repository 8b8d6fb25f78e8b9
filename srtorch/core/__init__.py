"""Shared building blocks: input checks, errors, registries, CFA patterns, dtype helpers.

Every stage of srtorch may import from :mod:`srtorch.core`; ``core`` imports no other stage.
"""

from srtorch.core.checks import (
    BurstError,
    ShapeError,
    SrtorchError,
    check_choice,
    check_finite,
    check_shape,
    check_tensor,
)
from srtorch.core.registry import Registry

__all__ = [
    "BurstError",
    "Registry",
    "ShapeError",
    "SrtorchError",
    "check_choice",
    "check_finite",
    "check_shape",
    "check_tensor",
]
