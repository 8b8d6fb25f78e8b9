"""``REGISTRY``: factories of every operator for the contract suite (and user tests).

A factory is called as ``factory(hr_size, channels=3, batch=2, dtype=..., device=..., generator=...)``
and returns ``(op, x_shape)``: an operator with random but fixed parameters and the
shape of its input. ``tests/operators/test_contracts.py`` runs every entry through
:func:`srtorch.testing.check_adjoint` and :func:`srtorch.testing.check_linearity`.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

import srtorch.operators.priors as priors
from srtorch.core.geometry import homography_flow
from srtorch.core.registry import Registry
from srtorch.operators.base import Compose, LinearOperator
from srtorch.operators.blur import Blur
from srtorch.operators.compose import burst_operator
from srtorch.operators.downsample import Downsample
from srtorch.operators.flow_warp import FlowWarp
from srtorch.operators.functional.blur import BORDER_MODES, gaussian_psf
from srtorch.operators.mosaic import CFASample
from srtorch.operators.warp import Warp
from srtorch.operators.weight import PixelWeight

__all__ = ["REGISTRY", "OperatorFactory", "random_test_flows", "random_test_homographies"]

OperatorFactory = Callable[..., tuple[LinearOperator, tuple[int, ...]]]
REGISTRY: Registry[OperatorFactory] = Registry("operator")


def random_test_homographies(
    n: int,
    size: tuple[int, int],
    *,
    batch: int = 1,
    shift: float = 1.5,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
    identity_first: bool = True,
) -> torch.Tensor:
    """``(batch, n, 3, 3)`` random homographies with shifts up to ``shift`` px, a small
    rotation/scale and perspective, first frame the identity unless ``identity_first=False``
    (frames partly leave the image). Gradient checks need ``identity_first=False``: bilinear
    interpolation has kinks at integer coordinates.

    Example:
        >>> H = random_test_homographies(3, (8, 6), generator=torch.Generator().manual_seed(0))
        >>> H.shape, bool((H[0, 0] == torch.eye(3, dtype=H.dtype)).all())
        (torch.Size([1, 3, 3, 3]), True)
    """
    h, w = size
    r = torch.rand(batch, n, 8, generator=generator, dtype=dtype) * 2 - 1
    H = torch.eye(3, dtype=dtype).repeat(batch, n, 1, 1)
    H[..., 0, 2] = shift * r[..., 0]
    H[..., 1, 2] = shift * r[..., 1]
    H[..., :2, :2] += 0.05 * r[..., 2:6].reshape(batch, n, 2, 2)
    H[..., 2, 0] = 0.02 * r[..., 6] / w
    H[..., 2, 1] = 0.02 * r[..., 7] / h
    if identity_first:
        H[:, 0] = torch.eye(3, dtype=dtype)
    return H.to(device)


def random_test_flows(
    n: int,
    size: tuple[int, int],
    *,
    batch: int = 1,
    shift: float = 1.5,
    wobble: float = 0.7,
    dtype: torch.dtype = torch.float64,
    device: torch.device | str | None = None,
    generator: torch.Generator | None = None,
    still_first: bool = True,
) -> torch.Tensor:
    """``(batch, n, 2, h, w)`` random motion fields: a :func:`random_test_homographies` field
    ``H q - q`` plus a smooth non-rigid part (a random 3x3 field, bilinearly upsampled, up to
    ``wobble`` px); frame 0 is exactly still unless ``still_first=False``.

    Example:
        >>> f = random_test_flows(3, (8, 6), generator=torch.Generator().manual_seed(0))
        >>> f.shape, bool((f[0, 0] == 0).all())
        (torch.Size([1, 3, 2, 8, 6]), True)
    """
    h, w = size
    H = random_test_homographies(
        n, size, batch=batch, shift=shift, dtype=dtype, generator=generator, identity_first=False
    )
    fl = homography_flow(H, size)
    coarse = (torch.rand(batch * n, 2, 3, 3, generator=generator, dtype=dtype) * 2 - 1) * wobble
    smooth = torch.nn.functional.interpolate(coarse, size=(h, w), mode="bilinear", align_corners=True)
    fl = fl + smooth.reshape(batch, n, 2, h, w)
    if still_first:
        fl[:, 0] = 0
    return fl.to(device)


def _rand_kernel(shape, dtype, device, generator) -> torch.Tensor:
    k = torch.rand(*shape, generator=generator, dtype=dtype)
    return (k / k.sum(dim=(-1, -2), keepdim=True)).to(device)


@REGISTRY.register("warp")
def _warp(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
    H = random_test_homographies(3, hr_size, batch=batch, dtype=dtype, device=device, generator=generator)
    return Warp(H, hr_size), (batch, channels, *hr_size)


@REGISTRY.register("warp_shared_resize")
def _warp_shared(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
    H = random_test_homographies(2, hr_size, batch=1, dtype=dtype, device=device, generator=generator)[0]
    out = (hr_size[0] + 1, max(hr_size[1] - 1, 1))
    return Warp(H, hr_size, out_size=out), (batch, channels, *hr_size)


@REGISTRY.register("flow_warp")
def _flow_warp(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
    fl = random_test_flows(3, hr_size, batch=batch, dtype=dtype, device=device, generator=generator)
    return FlowWarp(fl, hr_size), (batch, channels, *hr_size)


@REGISTRY.register("flow_warp_shared_resize_bicubic")
def _flow_warp_shared(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
    out = (hr_size[0] + 1, max(hr_size[1] - 1, 2))
    fl = random_test_flows(2, out, batch=1, dtype=dtype, device=device, generator=generator)[0]
    return FlowWarp(fl, hr_size, interpolation="bicubic"), (batch, channels, *hr_size)


def _blur_factory(border: str, ksize: tuple[int, int]):
    def make(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
        k = _rand_kernel((channels, *ksize), dtype, device, generator)
        return Blur(k, border), (batch, channels, *hr_size)

    return make


for _mode in BORDER_MODES:
    REGISTRY.add(f"blur_{_mode}", _blur_factory(_mode, (5, 5)))
    REGISTRY.add(f"blur_{_mode}_even", _blur_factory(_mode, (4, 3)))


def _down_factory(F: int):
    def make(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
        return Downsample(F, hr_size), (batch, channels, *hr_size)

    return make


for _F in (1, 2, 3):
    REGISTRY.add(f"downsample_{_F}", _down_factory(_F))


@REGISTRY.register("cfa")
def _cfa(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
    return CFASample("GRBG"), (batch, 2, 3, *hr_size)


@REGISTRY.register("pixel_weight")
def _weight(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
    w = torch.rand(batch, channels, *hr_size, generator=generator, dtype=dtype).to(device)
    return PixelWeight(w), (batch, channels, *hr_size)


@REGISTRY.register("compose_unfused")
def _compose(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
    H = random_test_homographies(3, hr_size, batch=batch, dtype=dtype, device=device, generator=generator)
    k = gaussian_psf(0.8, 5, dtype=dtype, device=device)
    op = Compose(Downsample(2, hr_size), Blur(k, "reflect"), Warp(H, hr_size))
    return op, (batch, channels, *hr_size)


def _burst_factory(F: int, cfa: str | None, border: str, sigma: float | None):
    def make(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
        lr = (-(-hr_size[0] // F), -(-hr_size[1] // F))
        H = random_test_homographies(4, lr, batch=batch, dtype=dtype, device=device, generator=generator)
        psf = None if sigma is None else gaussian_psf(sigma, 5, dtype=dtype, device=device)
        op = burst_operator(H, F, psf, hr_size, cfa, border=border)
        return op, (batch, 3 if cfa else channels, *hr_size)

    return make


REGISTRY.add("burst_f2", _burst_factory(2, None, "zero", 1.0))
REGISTRY.add("burst_f1", _burst_factory(1, None, "zero", 0.7))
REGISTRY.add("burst_f3_replicate", _burst_factory(3, None, "replicate", 1.2))
REGISTRY.add("burst_f2_noblur", _burst_factory(2, None, "zero", None))
REGISTRY.add("burst_f2_cfa", _burst_factory(2, "RGGB", "reflect", 1.0))


def _burst_flow_factory(F: int, cfa: str | None, sigma: float | None):
    def make(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
        lr = (-(-hr_size[0] // F), -(-hr_size[1] // F))
        fl = random_test_flows(4, lr, batch=batch, dtype=dtype, device=device, generator=generator)
        psf = None if sigma is None else gaussian_psf(sigma, 5, dtype=dtype, device=device)
        op = burst_operator(None, F, psf, hr_size, cfa, flow_ref_src=fl)
        return op, (batch, 3 if cfa else channels, *hr_size)

    return make


REGISTRY.add("burst_f2_flow", _burst_flow_factory(2, None, 1.0))
REGISTRY.add("burst_f3_flow_noblur", _burst_flow_factory(3, None, None))
REGISTRY.add("burst_f2_flow_cfa", _burst_flow_factory(2, "RGGB", 1.0))


# ----------------------------------------------------------------------------- prior operators
# (srtorch.operators.priors: the linear part of every prior of srtorch.objectives)


def _prior_factory(make_op, x_shape=None):
    def make(hr_size, channels=3, batch=2, dtype=torch.float64, device=None, generator=None):
        op = make_op(hr_size, channels, batch, dtype, device, generator)
        shape = (batch, channels, *hr_size) if x_shape is None else x_shape(hr_size, channels, batch)
        return op, shape

    return make


def _nonlocal_sparse(hr_size, channels, batch, dtype, device, generator):
    offsets = priors.nonlocal_offsets(2)
    idx = torch.randint(0, len(offsets), (batch, 1, 3, *hr_size), generator=generator).to(device)
    fi = priors.flat_index(idx, offsets, 2)
    return priors.NonlocalDifferences(offsets, "luma", index=fi, radius=2, in_channels=channels)


_PRIORS = {
    "prior_identity": lambda s, c, b: priors.Identity(),
    "prior_gradient": lambda s, c, b: priors.Gradient(),
    "prior_gmrf": lambda s, c, b: priors.PairDifferences(),
    "prior_laplacian": lambda s, c, b: priors.Cliques(priors.laplacian_clique()),
    "prior_schultz_stevenson": lambda s, c, b: priors.Cliques(priors.schultz_stevenson_cliques()),
    "prior_btv": lambda s, c, b: priors.Cliques(priors.btv_cliques(1, 0.7)),
    "prior_nonlocal_luma": lambda s, c, b: priors.NonlocalDifferences(
        priors.nonlocal_offsets(2), "luma", in_channels=c
    ),
    "prior_nonlocal_all": lambda s, c, b: priors.NonlocalDifferences(priors.nonlocal_offsets(1), "all"),
}
for _name, _make in _PRIORS.items():
    REGISTRY.add(_name, _prior_factory(lambda s, c, b, d, dev, g, _m=_make: _m(s, c, b)))
REGISTRY.add("prior_jacobian", _prior_factory(lambda *a: priors.Jacobian(), lambda s, c, b: (b, c, 2, *s)))
REGISTRY.add("prior_opponent", _prior_factory(lambda *a: priors.Opponent(), lambda s, c, b: (b, 3, *s)))
REGISTRY.add(
    "prior_opponent_gradient",
    _prior_factory(lambda *a: priors.OpponentGradient(), lambda s, c, b: (b, 3, *s)),
)
REGISTRY.add("prior_nonlocal_sparse", _prior_factory(_nonlocal_sparse))
