"""Multi-frame POCS demosaicking (placeholder, filled in below)."""

from __future__ import annotations

__all__ = ["demosaic_multiframe"]


def demosaic_multiframe(*args, **kwargs):
    """Not implemented yet."""
    raise NotImplementedError
