import pytest
import torch

from srtorch.core.checks import BurstError, ShapeError
from srtorch.photometric import (
    CRF_METHODS,
    CameraResponse,
    crf_Mann2000,
    crf_Mitsunaga1999,
    crf_rmse_levels,
    estimate_crf,
    load_emor,
    mann_response,
    sample_emor_crfs,
    simulate_exposures,
)

from ._synth import TIMES, bracket


def _emor_or_skip():
    try:
        return load_emor()
    except FileNotFoundError as e:
        pytest.skip(str(e))


@pytest.fixture(scope="module")
def gamma_bracket():
    g = torch.Generator().manual_seed(5)
    return bracket(g, CameraResponse.gamma(2.2, channels=3), noise=0.5 / 255)


class TestEstimators:
    @pytest.mark.parametrize("method", ["debevec", "mitsunaga", "mann", "emor"])
    def test_recovers_gamma(self, method, gamma_bracket):
        if method == "emor":
            _emor_or_skip()
        _, z = gamma_bracket
        crf = estimate_crf(
            z,
            TIMES,
            method=method,
            **({} if method == "mann" else {"generator": torch.Generator().manual_seed(0)}),
        )
        assert crf.inverse_lut.shape == (3, 256)
        assert bool((crf.inverse_lut.diff() >= 0).all())
        tol = {"debevec": 1.0, "mitsunaga": 1.0, "mann": 2.0, "emor": 1.5}[method]
        assert crf_rmse_levels(crf, CameraResponse.gamma(2.2, channels=3)) < tol

    @pytest.mark.parametrize("method", ["debevec", "mitsunaga", "emor"])
    def test_recovers_emor_member(self, method):
        model = _emor_or_skip()
        g = torch.Generator().manual_seed(11)
        true = sample_emor_crfs(1, channels=3, model=model, generator=g)[0]
        _, z = bracket(g, true, noise=0.5 / 255)
        crf = estimate_crf(z, TIMES, method=method, generator=torch.Generator().manual_seed(0))
        assert crf_rmse_levels(crf, true) < {"debevec": 1.0, "mitsunaga": 2.5, "emor": 2.5}[method]

    def test_mann_recovers_its_parameters(self):
        g = torch.Generator().manual_seed(3)
        E = torch.linspace(0, 200, 8192)
        true = CameraResponse.from_response(E, mann_response(E, 1.4, 0.5)[None])
        _, z = bracket(g, true, levels=None)
        crf = crf_Mann2000(z, TIMES)
        # the comparagram bins the (here continuous) values into 256 levels: a few % bias
        assert crf.params[0].tolist() == pytest.approx([1.4, 0.5], rel=0.1)

    def test_mitsunaga_refines_rough_ratios(self):
        g = torch.Generator().manual_seed(0)
        q = torch.exp(torch.rand(1, 3, 48, 48, generator=g) * 6 - 4)
        t = torch.tensor([0.25, 1.0, 4.0, 16.0])
        z = simulate_exposures(q, t, CameraResponse.gamma(2.2), noise_std=0.5 / 255, generator=g)
        rough = t * torch.tensor([1.0, 1.2, 0.8, 1.0])  # nominal times 20% off
        crf = crf_Mitsunaga1999(z, rough, refine_ratios=True, generator=g)
        r_est = crf.exposure_times / crf.exposure_times[0]
        assert float((r_est / (t / t[0]) - 1).abs().max()) < 0.05
        fixed = crf_Mitsunaga1999(z, rough, refine_ratios=False, generator=g)
        true = CameraResponse.gamma(2.2)
        assert crf_rmse_levels(crf, true) < crf_rmse_levels(fixed, true)

    def test_without_exposure_times(self, gamma_bracket):
        _, z = gamma_bracket
        crf = estimate_crf(z, None, method="debevec", generator=torch.Generator().manual_seed(0))
        t = crf.exposure_times
        assert float((t / t[0] / (torch.tensor(TIMES) / TIMES[0]) - 1).abs().max()) < 0.1

    def test_order_does_not_matter(self, gamma_bracket):
        _, z = gamma_bracket
        perm = torch.tensor([3, 0, 4, 1, 2])
        a = estimate_crf(z, TIMES, method="mitsunaga", generator=torch.Generator().manual_seed(0))
        b = estimate_crf(
            z[:, perm],
            torch.tensor(TIMES)[perm],
            method="mitsunaga",
            generator=torch.Generator().manual_seed(0),
        )
        assert crf_rmse_levels(a, b) < 0.3

    def test_exceptions(self, gamma_bracket):
        _, z = gamma_bracket
        with pytest.raises(BurstError, match="at least 2"):
            estimate_crf(z[:, :1], TIMES[:1])
        with pytest.raises(ValueError, match="> 0"):
            estimate_crf(z, [1, 2, 0, 4, 5])
        with pytest.raises(ShapeError, match="exposure_times"):
            estimate_crf(z, [1, 2, 3])
        bad = z.clone()
        bad[0, 0, 0, 0, 0] = float("nan")
        with pytest.raises(ValueError, match="NaN"):
            estimate_crf(bad, TIMES)
        with pytest.raises(ValueError, match="choose one of"):
            estimate_crf(z, TIMES, method="robertson")
        with pytest.raises(TypeError):
            estimate_crf(z, TIMES, method="debevec", bogus=1)
        assert sorted(CRF_METHODS) == ["debevec", "emor", "mann", "mitsunaga"]

    @pytest.mark.cuda
    @pytest.mark.parametrize("method", ["debevec", "mitsunaga", "mann", "emor"])
    def test_cuda(self, method, gamma_bracket):
        if method == "emor":
            _emor_or_skip()
        _, z = gamma_bracket
        crf = estimate_crf(z.cuda(), TIMES, method=method)
        assert crf.inverse_lut.device.type == "cuda"
        assert crf_rmse_levels(crf, CameraResponse.gamma(2.2, channels=3)) < 2.0


class TestResponse:
    def test_json_round_trip(self):
        crf = CameraResponse.gamma(2.2, channels=3)
        crf.exposure_times = torch.tensor([0.5, 1.0])
        d = crf.to_dict()
        back = CameraResponse.from_dict(d)
        assert torch.allclose(back.inverse_lut, crf.inverse_lut) and len(d["inverse_response"]) == 3
        assert len(d["inverse_response"][0]) == 256

    def test_forward_inverse(self, rng):
        crf = CameraResponse.gamma(2.2, channels=3)
        z = torch.rand(2, 3, 5, 5, generator=rng)
        assert torch.allclose(crf(crf.inverse(z)), z, atol=1e-4)

    def test_emor_samples_monotone(self):
        model = _emor_or_skip()
        crfs = sample_emor_crfs(5, model=model, generator=torch.Generator().manual_seed(0))
        for c in crfs:
            assert bool((c.inverse_lut.diff() >= 0).all()) and float(c.inverse_lut[0, -1]) == pytest.approx(
                1.0, abs=1e-3
            )

    def test_emor_parser(self, tmp_path, data_dir):
        from srtorch.photometric import parse_emor_file

        d = parse_emor_file(data_dir / "crf_emor" / "emor.txt")
        assert len(d) == 27 and d["E"].numel() == 1024 and bool((d["f0"].diff() >= 0).all())
        p = tmp_path / "bad.txt"
        p.write_text("E = \n1 2\nf0 = \n1\n")
        with pytest.raises(ValueError, match="lengths"):
            parse_emor_file(p)
