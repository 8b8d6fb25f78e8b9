"""Fixtures of the solver tests: a dense-matrix burst operator and small synthetic bursts."""

from __future__ import annotations

import math

import pytest
import torch

from srtorch.operators.base import LinearOperator


class DenseBurstOp(LinearOperator):
    """Test double: ``y = M x`` for a dense ``M`` of shape ``(N C h w, C H W)``, batched over B."""

    def __init__(self, M: torch.Tensor, x_shape: tuple[int, int, int], y_shape: tuple[int, int, int, int]):
        super().__init__()
        self.M = M
        self.x_shape = x_shape
        self.y_shape = y_shape

    def A(self, x):  # noqa: N802
        B = x.shape[0]
        return (x.reshape(B, -1) @ self.M.T).reshape(B, *self.y_shape)

    def A_adjoint(self, y):  # noqa: N802
        B = y.shape[0]
        return (y.reshape(B, -1) @ self.M).reshape(B, *self.x_shape)


@pytest.fixture
def dense_problem(rng):
    """A full-column-rank dense problem: N=2 frames, C=1, 3x4 LR frames, 4x5 HR image (float64)."""
    x_shape, y_shape = (1, 4, 5), (2, 1, 3, 4)
    n_x, n_y = math.prod(x_shape), math.prod(y_shape)
    M = torch.rand(n_y, n_x, generator=rng, dtype=torch.float64) / n_x * 4
    op = DenseBurstOp(M, x_shape, y_shape)
    x_true = torch.rand(1, *x_shape, generator=rng, dtype=torch.float64)
    y = op.A(x_true) + 0.01 * torch.randn(1, *y_shape, generator=rng, dtype=torch.float64)
    return op, M, x_true, y


def smooth_image(rng: torch.Generator, C: int, H: int, W: int, dtype=torch.float32) -> torch.Tensor:
    """A band-limited random image in [0.1, 0.9] with edges (a few blurred rectangles + noise texture)."""
    x = torch.rand(1, C, H // 4, W // 4, generator=rng, dtype=dtype)
    x = torch.nn.functional.interpolate(x, size=(H, W), mode="bicubic", align_corners=True)
    yy, xx = torch.meshgrid(torch.arange(H), torch.arange(W), indexing="ij")
    x = x + 0.3 * ((yy > H // 3) & (xx > W // 2)).to(dtype)
    x = x - x.amin(dim=(2, 3), keepdim=True)
    return 0.1 + 0.8 * x / x.amax(dim=(2, 3), keepdim=True)


def shifts_H(N: int, rng: torch.Generator, amp: float = 1.0) -> torch.Tensor:
    """Sub-pixel translations (plus a tiny rotation) in LR pixels; frame 0 is the identity."""
    H = torch.eye(3).repeat(N, 1, 1)
    for i in range(1, N):
        a = 0.01 * (2 * float(torch.rand(1, generator=rng)) - 1)
        H[i, :2, :2] = torch.tensor([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        H[i, :2, 2] = amp * (2 * torch.rand(2, generator=rng) - 1)
    return H


@pytest.fixture
def clean_burst(rng):
    """Noise-free burst from the real operators: x (1,3,32,40), y (1,6,3,16,20), H (6,3,3), F=2, σ=1 LR px."""
    from srtorch.solvers import make_operator

    F = 2
    x = smooth_image(rng, 3, 32, 40)
    H = shifts_H(6, rng)
    op = make_operator(H, F, 1.0, (32, 40), dtype=x.dtype, device=x.device)
    y = op.A(x)
    return x, y, H, F
