"""Bayer demosaicking: one front door :func:`demosaic` over the :data:`DEMOSAIC_METHODS` registry.

Methods (``method=``):

* ``"bilinear"`` - per-channel bilinear interpolation.
* ``"malvar2004"`` - gradient-corrected linear filters of Malvar, He and Cutler (2004).
* ``"hamilton_adams"`` - edge-directed green (Hamilton and Adams 1997), colour-difference R/B.
* ``"menon2007"`` - directional filtering with a-posteriori decision (Menon et al. 2007).
* ``"gunturk2002"`` - alternating projections onto the detail and observation sets.
* ``"zhang2005"`` - directional LMMSE green (Zhang and Wu 2005), colour-difference R/B
  (default: the best and fastest single-frame method on Kodak-24).
* ``"gevrekci2009"`` - POCS with the colour-consistency set of the dissertation.
* ``"kiku2013"`` - residual interpolation (RI, Kiku et al. 2013): guided-filter residuals.
* ``"kiku2014"`` - minimised-Laplacian residual interpolation (MLRI, Kiku et al. 2014).
* ``"monno2015"`` - adaptive residual interpolation (ARI, Monno et al. 2015): iterative RI and
  MLRI chains, adaptively selected and combined per pixel (slow: ~50x zhang2005).

Multi-frame POCS demosaicking of a Bayer burst: :func:`demosaic_multiframe` (by default
``settings="auto"``: the burst's noise sigma is estimated, :func:`estimate_burst_noise_sigma`, and
:func:`noise_adapted_settings` of it used from ``AUTO_MIN_SIGMA`` up, the dissertation's
parameters below; ``settings="dissertation"`` gives those back).

Convention:
    Mosaic ``(B, 1, H, W)`` -> image ``(B, 3, H, W)`` (R, G, B), values in [0, 1] (outputs
    are not clipped); CFA named by its top-left 2x2 block (``"RGGB"`` = kornia ``CFA.BG`` =
    OpenCV ``COLOR_BayerBG2BGR`` = colour-demosaicing ``"RGGB"``). Device and dtype follow
    the input; every method is made of differentiable torch operations.
"""

from __future__ import annotations

import inspect

import torch
from torch import nn

from srtorch.core.cfa import check_cfa
from srtorch.core.registry import Registry
from srtorch.demosaic._common import DEFAULT_METHOD, check_mosaic, mosaic
from srtorch.demosaic.bilinear import demosaic_bilinear
from srtorch.demosaic.gevrekci2009 import consistency_projection, demosaic_Gevrekci2009
from srtorch.demosaic.gunturk2002 import demosaic_Gunturk2002, detail_projection
from srtorch.demosaic.hamilton_adams import demosaic_Hamilton_Adams
from srtorch.demosaic.kiku2013 import demosaic_Kiku2013
from srtorch.demosaic.kiku2014 import demosaic_Kiku2014
from srtorch.demosaic.malvar2004 import demosaic_Malvar2004
from srtorch.demosaic.menon2007 import demosaic_Menon2007
from srtorch.demosaic.monno2015 import demosaic_Monno2015
from srtorch.demosaic.multiframe import (
    demosaic_multiframe,
    estimate_burst_noise_sigma,
    multiframe_settings,
    noise_adapted_settings,
)
from srtorch.demosaic.zhang2005 import demosaic_Zhang2005

__all__ = [
    "DEFAULT_METHOD",
    "DEMOSAIC_METHODS",
    "Demosaic",
    "MultiFrameDemosaic",
    "consistency_projection",
    "demosaic",
    "demosaic_Gevrekci2009",
    "demosaic_Gunturk2002",
    "demosaic_Hamilton_Adams",
    "demosaic_Kiku2013",
    "demosaic_Kiku2014",
    "demosaic_Malvar2004",
    "demosaic_Menon2007",
    "demosaic_Monno2015",
    "demosaic_bilinear",
    "demosaic_multiframe",
    "estimate_burst_noise_sigma",
    "multiframe_settings",
    "demosaic_Zhang2005",
    "detail_projection",
    "mosaic",
    "noise_adapted_settings",
]

#: name -> function ``(mosaic (B,1,H,W), pattern, **options) -> (B,3,H,W)``.
DEMOSAIC_METHODS: Registry = Registry("demosaic method")
DEMOSAIC_METHODS.add("bilinear", demosaic_bilinear)
DEMOSAIC_METHODS.add("malvar2004", demosaic_Malvar2004)
DEMOSAIC_METHODS.add("hamilton_adams", demosaic_Hamilton_Adams)
DEMOSAIC_METHODS.add("menon2007", demosaic_Menon2007)
DEMOSAIC_METHODS.add("gunturk2002", demosaic_Gunturk2002)
DEMOSAIC_METHODS.add("gevrekci2009", demosaic_Gevrekci2009)
DEMOSAIC_METHODS.add("zhang2005", demosaic_Zhang2005)
DEMOSAIC_METHODS.add("kiku2013", demosaic_Kiku2013)
DEMOSAIC_METHODS.add("kiku2014", demosaic_Kiku2014)
DEMOSAIC_METHODS.add("monno2015", demosaic_Monno2015)


def _check_options(fn, method: str, options: dict) -> None:
    params = inspect.signature(fn).parameters
    allowed = [n for n, p in params.items() if p.kind == p.KEYWORD_ONLY or n not in ("mosaic", "pattern")]
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(
            f"demosaic method {method!r} takes no option(s) {', '.join(unknown)}; "
            f"its options are: {', '.join(allowed) or 'none'}"
        )


def demosaic(
    mosaic: torch.Tensor, pattern: str = "RGGB", method: str = DEFAULT_METHOD, **options
) -> torch.Tensor:
    """Demosaic a batch of Bayer mosaics with a registered method.

    Convention:
        ``(B, 1, H, W)`` mosaic -> ``(B, 3, H, W)`` RGB; pattern named by its top-left 2x2
        block; device and dtype follow the input; thresholds on the 0..1 scale (``T / 255``).

    Args:
        mosaic: ``(B, 1, H, W)`` float mosaic, ``H, W >= 5`` (odd sizes allowed).
        pattern: ``"RGGB"``, ``"BGGR"``, ``"GRBG"`` or ``"GBRG"``.
        method: a key of :data:`DEMOSAIC_METHODS`.
        **options: options of that method (e.g. ``n_iter=4`` for the POCS methods).

    Returns:
        ``(B, 3, H, W)`` image (not clipped).

    Raises:
        ShapeError: ``mosaic`` is not ``(B, 1, H, W)`` or is smaller than 5x5.
        ValueError: unknown pattern, method or option; NaN or infinite values.

    Example:
        >>> rgb = torch.tensor([0.2, 0.5, 0.8]).view(1, 3, 1, 1).expand(1, 3, 6, 8)
        >>> out = demosaic(mosaic(rgb, "BGGR"), "BGGR", method="malvar2004")
        >>> torch.allclose(out, rgb)
        True
        >>> sorted(DEMOSAIC_METHODS)[:3]
        ['bilinear', 'gevrekci2009', 'gunturk2002']
    """
    fn = DEMOSAIC_METHODS[method]
    pattern = check_cfa(pattern)
    check_mosaic(mosaic)
    _check_options(fn, method, options)
    return fn(mosaic, pattern, **options)


class Demosaic(nn.Module):
    """Module shell of :func:`demosaic`: holds the pattern, method and options.

    Example:
        >>> m = Demosaic("GRBG", method="bilinear")
        >>> m(torch.full((1, 1, 5, 5), 0.5)).shape
        torch.Size([1, 3, 5, 5])
    """

    def __init__(self, pattern: str = "RGGB", method: str = DEFAULT_METHOD, **options) -> None:
        super().__init__()
        self.pattern = check_cfa(pattern)
        _check_options(DEMOSAIC_METHODS[method], method, options)
        self.method = method
        self.options = options

    def forward(self, mosaic: torch.Tensor) -> torch.Tensor:
        return demosaic(mosaic, self.pattern, self.method, **self.options)

    def extra_repr(self) -> str:
        return f"pattern={self.pattern!r}, method={self.method!r}, options={self.options}"


class MultiFrameDemosaic(nn.Module):
    """Module shell of :func:`demosaic_multiframe`: holds the pattern and options.

    Example:
        >>> m = MultiFrameDemosaic("RGGB", n_iter=1)
        >>> H = torch.eye(3).expand(1, 2, 3, 3).clone(); H[0, 1, 0, 2] = 0.5
        >>> m(torch.full((1, 2, 1, 6, 6), 0.5), H).shape
        torch.Size([1, 3, 6, 6])
    """

    def __init__(self, pattern: str = "RGGB", **options) -> None:
        super().__init__()
        self.pattern = check_cfa(pattern)
        _check_options(demosaic_multiframe, "multiframe", options)
        self.options = options

    def forward(self, burst: torch.Tensor, H_ref_src: torch.Tensor) -> torch.Tensor:
        return demosaic_multiframe(burst, H_ref_src, self.pattern, **self.options)

    def extra_repr(self) -> str:
        return f"pattern={self.pattern!r}, options={self.options}"
