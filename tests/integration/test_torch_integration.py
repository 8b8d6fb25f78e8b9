"""The stages inside a larger torch program: autograd, nn.Module composition, compile, dtypes, CUDA.

Tiny float64 problems: gradients of registration-free SR w.r.t. the PSF width and
the input frames, and of demosaicking w.r.t. the mosaic, are checked against
central finite differences (``torch.autograd.gradcheck``).
"""

from __future__ import annotations

import pytest
import torch
from torch import nn

from srtorch.demosaic import Demosaic, demosaic
from srtorch.operators import burst_operator, gaussian_psf
from srtorch.solvers import SOLVERS, super_resolve

F = 2


def _H(n: int, dtype=torch.float64) -> torch.Tensor:
    """Sub-pixel translations in LR pixels (frame 0 = reference)."""
    H = torch.eye(3, dtype=dtype).repeat(n, 1, 1)
    shifts = torch.tensor([[0.0, 0.0], [0.5, 0.0], [0.0, 0.5], [0.5, 0.5]], dtype=dtype)[:n]
    H[:, :2, 2] = shifts
    return H


def _sr(burst, H, sigma, method="sd", iters=3):
    """Registration-free SR with a Gaussian PSF of width ``sigma`` (LR px) built differentiably."""
    psf = gaussian_psf(sigma * F, size=5)
    return super_resolve(burst, H, F, psf=psf, method=method, max_iter=iters, tol=0.0, differentiable=True).x


class SRNet(nn.Module):
    """A larger torch pipeline: learnable PSF width -> SR stage -> a 1x1 conv head."""

    def __init__(self) -> None:
        super().__init__()
        self.log_sigma = nn.Parameter(torch.tensor(0.0, dtype=torch.float64))
        self.head = nn.Conv2d(1, 1, 1).double()

    def forward(self, burst: torch.Tensor, H: torch.Tensor) -> torch.Tensor:
        return self.head(_sr(burst, H, self.log_sigma.exp()))


@pytest.fixture
def tiny(rng):
    burst = torch.rand(1, 3, 1, 6, 6, generator=rng, dtype=torch.float64)
    return burst, _H(3)


class TestAutogradSR:
    @pytest.mark.parametrize(
        "method",
        [
            "sd",
            "cg",
            "map_tikhonov",
            "ibp",
            "pocs",
        ],
    )
    def test_gradient_wrt_psf_sigma_matches_finite_differences(self, tiny, method):
        burst, H = tiny
        w = torch.linspace(-1, 1, 144, dtype=torch.float64).view(1, 1, 12, 12)
        sigma = torch.tensor(0.8, dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(
            lambda s: (_sr(burst, H, s, method, iters=1) * w).sum(), (sigma,), eps=1e-6, atol=1e-6
        )

    def test_gradient_wrt_input_frames(self, tiny):
        burst, H = tiny
        b = burst.clone().requires_grad_(True)
        w = torch.randn(1, 1, 12, 12, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
        # fast_mode: a random directional derivative against finite differences (one jvp, not 108)
        assert torch.autograd.gradcheck(
            lambda x: (_sr(x, H, 0.8, iters=2) * w).sum(), (b,), eps=1e-6, atol=1e-6, fast_mode=True
        )

    def test_module_in_larger_pipeline_trains(self, tiny):
        burst, H = tiny
        net = SRNet()
        target = _sr(burst, H, torch.tensor(0.6, dtype=torch.float64)).detach()
        opt = torch.optim.SGD(net.parameters(), lr=0.5)
        losses = []
        for _ in range(4):
            opt.zero_grad()
            loss = ((net(burst, H) - target) ** 2).mean()
            loss.backward()
            assert net.log_sigma.grad is not None and torch.isfinite(net.log_sigma.grad)
            opt.step()
            losses.append(float(loss.detach()))
        assert losses[-1] < losses[0]

    def test_batched_burst_shapes(self, rng):
        burst = torch.rand(2, 3, 3, 6, 7, generator=rng, dtype=torch.float64, requires_grad=True)
        x = super_resolve(burst, _H(3), F, method="sd", max_iter=2, differentiable=True).x
        assert x.shape == (2, 3, 12, 14)
        x.sum().backward()
        assert burst.grad.shape == burst.shape and torch.isfinite(burst.grad).all()

    def test_no_graph_by_default(self, tiny):
        burst, H = tiny
        b = burst.clone().requires_grad_(True)
        assert not super_resolve(b, H, F, method="sd", max_iter=1).x.requires_grad


class TestAutogradDemosaic:
    @pytest.mark.parametrize("method", ["bilinear", "malvar2004", "gevrekci2009"])
    def test_gradcheck_mosaic(self, method, rng):
        m = torch.rand(1, 1, 6, 6, generator=rng, dtype=torch.float64, requires_grad=True)
        opts = {"iterations": 2} if method == "gevrekci2009" else {}
        try:
            demosaic(m.detach(), "RGGB", method, **opts)
        except ValueError:
            opts = {}
        assert torch.autograd.gradcheck(
            lambda x: demosaic(x, "RGGB", method, **opts), (m,), eps=1e-6, atol=1e-5
        )

    def test_module_on_burst_tensors(self, rng):
        """Demosaic each frame of a (B, N, 1, H, W) Bayer burst, then SR: one graph end to end."""
        mos = torch.rand(1, 3, 1, 8, 8, generator=rng, dtype=torch.float64, requires_grad=True)
        dm = Demosaic("RGGB", method="bilinear")
        rgb = dm(mos.flatten(0, 1)).unflatten(0, (1, 3))
        assert rgb.shape == (1, 3, 3, 8, 8)
        x = super_resolve(rgb, _H(3), F, method="sd", max_iter=2, differentiable=True).x
        x.mean().backward()
        assert mos.grad is not None and torch.isfinite(mos.grad).all() and mos.grad.abs().sum() > 0


class TestHalfPrecision:
    """bfloat16 / float16 forward of the operators: dtype follows the input, error bounded.

    Tolerance (documented in docs/precision.md): bfloat16 has an 8-bit mantissa,
    relative step 2^-8 = 0.0039; a blur-warp-decimate of values on [0, 1] accumulates
    a few roundings, so max-abs error <= 0.03 against float64; float16: <= 0.005.
    """

    @pytest.mark.parametrize(("dtype", "tol"), [(torch.bfloat16, 0.03), (torch.float16, 0.005)])
    def test_operator_forward_and_adjoint(self, dtype, tol, rng):
        H = _H(4, torch.float32)
        op64 = burst_operator(H.double(), F, gaussian_psf(2.0, dtype=torch.float64), (16, 20))
        op = burst_operator(H.to(dtype), F, gaussian_psf(2.0, dtype=dtype), (16, 20))
        x = torch.rand(1, 3, 16, 20, generator=rng, dtype=torch.float64)
        y = op.A(x.to(dtype))
        assert y.dtype == dtype
        assert float((y.double() - op64.A(x)).abs().max()) <= tol
        yt = op64.A(x)
        xt = op.A_adjoint(yt.to(dtype))
        assert xt.dtype == dtype
        ref = op64.A_adjoint(yt)
        assert float((xt.double() - ref).abs().max()) <= 2 * tol * max(1.0, float(ref.abs().max()))

    def test_bf16_sr_ibp_close(self, rng):
        x = torch.rand(1, 1, 16, 16, generator=rng, dtype=torch.float64)
        H = _H(4)
        y = burst_operator(H, F, gaussian_psf(2.0, dtype=torch.float64), (16, 16)).A(x)
        ref = super_resolve(y, H, F, method="ibp", max_iter=3).x
        out = super_resolve(y.bfloat16(), H.bfloat16(), F, method="ibp", max_iter=3).x
        assert out.dtype == torch.bfloat16
        assert float((out.double() - ref).abs().max()) < 0.05


def _inductor_or_skip():
    """Skip cleanly when torch.compile's inductor backend cannot build here (no compiler, ...)."""
    import torch._dynamo

    try:
        fn = torch.compile(lambda t: t * 2 + 1, backend="inductor", fullgraph=True)
        ok = bool(torch.equal(fn(torch.ones(3)), torch.full((3,), 3.0)))
    except Exception as e:  # any toolchain failure -> skip, never a flaky failure
        pytest.skip(f"torch.compile/inductor unavailable here: {type(e).__name__}: {str(e)[:120]}")
    if not ok:
        pytest.skip("torch.compile/inductor produced a wrong trivial result")
    torch._dynamo.reset()


@pytest.mark.slow
@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # inductor internals (torch.jit.script_method)
@pytest.mark.filterwarnings("ignore::FutureWarning")
class TestCompile:
    def test_compile_operator_solver_step_and_demosaic(self, rng):
        _inductor_or_skip()
        H = _H(3, torch.float32)
        op = burst_operator(H, F, gaussian_psf(2.0), (12, 12))
        x = torch.rand(1, 1, 12, 12, generator=rng)
        y = op.A(x)
        A = torch.compile(op.A, backend="inductor")
        At = torch.compile(op.A_adjoint, backend="inductor")
        torch.testing.assert_close(A(x), y, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(At(y), op.A_adjoint(y), atol=1e-5, rtol=1e-5)

        def sd_step(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:  # one steepest-descent iteration
            g = op.A_adjoint(op.A(x) - y)
            Ag = op.A(g)
            t = (g * g).sum() / (Ag * Ag).sum().clamp_min(1e-12)
            return x - t * g

        x0 = torch.zeros_like(x)
        torch.testing.assert_close(
            torch.compile(sd_step, backend="inductor")(x0, y), sd_step(x0, y), atol=1e-5, rtol=1e-4
        )
        m = torch.rand(1, 1, 8, 8, generator=rng)
        dm = torch.compile(lambda t: demosaic(t, "RGGB", "bilinear"), backend="inductor")
        torch.testing.assert_close(dm(m), demosaic(m, "RGGB", "bilinear"), atol=1e-5, rtol=1e-5)


@pytest.mark.cuda
class TestCUDA:
    def test_sr_and_demosaic_on_cuda_match_cpu(self, rng):
        dev = torch.device("cuda")
        x = torch.rand(1, 3, 16, 16, generator=rng, dtype=torch.float64)
        H = _H(4)
        y = burst_operator(H, F, gaussian_psf(2.0, dtype=torch.float64), (16, 16)).A(x)
        for method in SOLVERS:
            cpu = super_resolve(y, H, F, method=method, max_iter=3).x
            gpu = super_resolve(y.to(dev), H.to(dev), F, method=method, max_iter=3).x
            assert gpu.device.type == "cuda" and gpu.dtype == torch.float64
            torch.testing.assert_close(gpu.cpu(), cpu, atol=1e-6, rtol=1e-6)
        m = torch.rand(1, 1, 8, 8, generator=rng)
        torch.testing.assert_close(
            demosaic(m.to(dev), "RGGB", "malvar2004").cpu(), demosaic(m, "RGGB", "malvar2004")
        )
        b = y.to(dev).requires_grad_(True)
        super_resolve(b, H.to(dev), F, method="sd", max_iter=2, differentiable=True).x.sum().backward()
        assert b.grad.device.type == "cuda"
