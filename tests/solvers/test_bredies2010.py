"""Tests of the TGV² SR solver (Bredies et al. 2010; luminance / chrominance split, block IRLS)."""

from __future__ import annotations

import pytest
import torch

from srtorch.operators import upsample_to_hr
from srtorch.solvers import SOLVERS, make_operator, super_resolve
from srtorch.solvers.bredies2010 import TGVSR, jacobian_fwd, jacobian_fwd_adjoint, sr_tgv_Bredies2010
from srtorch.solvers.farsiu2006 import sr_lumchrom_Farsiu2006
from tests.solvers.conftest import shifts_H


def _psnr(a: torch.Tensor, b: torch.Tensor, border: int) -> float:
    d = (a - b)[..., border:-border, border:-border]
    return float(-10 * torch.log10(d.pow(2).mean()))


def _shaded_scene() -> torch.Tensor:
    """Colour regions with linear shading (where TV staircases), 40x40."""
    yy, xx = torch.meshgrid(torch.linspace(0, 1, 40), torch.linspace(0, 1, 40), indexing="ij")
    x = torch.stack([0.2 + 0.5 * xx, 0.3 + 0.3 * yy, 0.6 - 0.3 * xx], 0)[None].clone()
    x[:, :, 12:30, 10:28] = torch.tensor([0.8, 0.6, 0.2]).view(1, 3, 1, 1) - 0.3 * yy[12:30, 10:28]
    return x


class TestJacobian:
    def test_adjoint_exact_float64(self, rng):
        for h, w in ((5, 7), (4, 4)):
            v = torch.randn(2, 3, 2, h, w, generator=rng, dtype=torch.float64)
            z = torch.randn(2, 3, 4, h - 1, w - 1, generator=rng, dtype=torch.float64)
            lhs, rhs = (jacobian_fwd(v) * z).sum(), (v * jacobian_fwd_adjoint(z)).sum()
            assert abs(float(lhs - rhs)) < 1e-12 * float(jacobian_fwd(v).norm() * z.norm())

    def test_constant_field_has_zero_jacobian(self):
        v = torch.ones(1, 1, 2, 5, 5) * torch.tensor([0.3, -0.2]).view(1, 1, 2, 1, 1)
        assert float(jacobian_fwd(v).abs().max()) == 0.0


class TestSolver:
    def test_registered(self):
        assert "map_tgv" in SOLVERS

    def test_objective_decreases_every_outer_iteration(self, rng):
        x = _shaded_scene()
        H = shifts_H(6, rng)
        op = make_operator(H, 2, 1.0, (40, 40), dtype=x.dtype, device=x.device)
        y = op.A(x) + 0.01 * torch.randn(op.A(x).shape, generator=rng)
        x0 = upsample_to_hr(y[:, 0], 2)
        for chroma_tgv in (False, True):
            res = sr_tgv_Bredies2010(op, y, x0, lam=0.002, max_iter=8, tol=0.0, chroma_tgv=chroma_tgv)
            c = res.history["cost"] + [res.final_cost]
            assert all(b <= a * (1 + 1e-5) for a, b in zip(c, c[1:])), c
            assert c[-1] < 0.5 * c[0]

    def test_ramp_denoising_beats_lumchrom_tv(self):
        """An affine colour ramp (F = 1, identity operator): TGV² has no staircases, TV has."""
        from srtorch.operators.base import LinearOperator

        class Id(LinearOperator):
            def A(self, x):  # noqa: N802
                return x.unsqueeze(1)

            def A_adjoint(self, y):  # noqa: N802
                return y.sum(1)

        g = torch.Generator().manual_seed(0)
        yy, xx = torch.meshgrid(torch.linspace(0, 1, 32), torch.linspace(0, 1, 32), indexing="ij")
        ramp = torch.stack([0.2 + 0.6 * xx, 0.3 + 0.4 * yy, 0.5 + 0.2 * (xx - yy)])[None]
        y = (ramp + 0.05 * torch.randn(1, 3, 32, 32, generator=g)).unsqueeze(1)
        for lam in (0.05, 0.1):
            a = sr_tgv_Bredies2010(Id(), y, y[:, 0], lam=lam, max_iter=30).x
            b = sr_lumchrom_Farsiu2006(Id(), y, y[:, 0], lam=lam, max_iter=30).x
            e_tgv, e_tv = float((a - ramp).pow(2).mean()), float((b - ramp).pow(2).mean())
            assert e_tgv < 0.9 * e_tv, (lam, e_tgv, e_tv)

    def test_beats_bicubic_and_tv_on_shading(self, rng):
        """Shaded colour regions: TGV² gains over bicubic and colour TV, and is not below map_lctv."""
        x = _shaded_scene()
        H = shifts_H(8, rng)
        op = make_operator(H, 2, 1.0, (40, 40), dtype=x.dtype, device=x.device)
        y = op.A(x) + 0.02 * torch.randn(op.A(x).shape, generator=rng)
        tgv = super_resolve(y, H, 2, method="map_tgv").x
        tv = super_resolve(y, H, 2, method="map_tv").x
        lc = super_resolve(y, H, 2, method="map_lctv").x
        p0, p_tgv, p_tv, p_lc = (_psnr(v, x, 6) for v in (upsample_to_hr(y[:, 0], 2), tgv, tv, lc))
        assert p_tgv > p0 + 1.5, (p0, p_tgv)
        assert p_tgv > p_tv + 0.2, (p_tv, p_tgv)
        assert p_tgv > p_lc - 0.1, (p_lc, p_tgv)

    def test_module_shell_and_bad_options(self, clean_burst):
        x, y, H, F = clean_burst
        op = make_operator(H, F, 1.0, tuple(x.shape[-2:]), dtype=x.dtype, device=x.device)
        x0 = upsample_to_hr(y[:, 0], F)
        a = TGVSR(max_iter=2, lam=0.01).forward(op, y, x0).x
        assert torch.equal(a, sr_tgv_Bredies2010(op, y, x0, max_iter=2, lam=0.01).x)
        for kw, msg in (
            ({"eps": 0.0}, "eps must be > 0"),
            ({"alpha0": 0.0}, "alpha0 must be > 0"),
            ({"chroma_weight": -1.0}, "chroma_weight must be > 0"),
            ({"lam": -1.0}, "lam must be >= 0"),
            ({"inner_iter": 0}, "inner_iter"),
            ({"v_iter": 0}, "v_iter"),
        ):
            with pytest.raises(ValueError, match=msg):
                sr_tgv_Bredies2010(op, y, x0, **kw)
        with pytest.raises(TypeError, match="unknown option"):
            sr_tgv_Bredies2010(op, y, x0, T=0.1)

    @pytest.mark.cuda
    def test_cuda(self, rng):
        x = _shaded_scene()
        H = shifts_H(4, rng)
        op = make_operator(H, 2, 1.0, (40, 40), dtype=x.dtype, device=x.device)
        y = op.A(x)
        res = super_resolve(y.cuda(), H.cuda(), 2, method="map_tgv", max_iter=2)
        assert res.x.is_cuda and res.x.dtype == y.dtype
        cpu = super_resolve(y, H, 2, method="map_tgv", max_iter=2).x
        torch.testing.assert_close(res.x.cpu(), cpu, atol=1e-4, rtol=1e-4)
