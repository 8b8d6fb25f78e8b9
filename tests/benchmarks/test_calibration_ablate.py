"""The one-change ablations of ``benchmarks/calibration.py --ablate`` change exactly what they say."""

from __future__ import annotations

import pytest
import torch

from benchmarks.calibration import ABLATIONS, CAL_VARIANTS, _ablation_kwargs
from srtorch.pipelines.burst_sr import CALIBRATION_KEYS

H_TRUE, H_EST = torch.eye(3).repeat(2, 1, 1), torch.eye(3).repeat(2, 1, 1) * 1.01
ARGS = dict(sigma_hat=0.4, sigma_true=0.6, lam=2e-3, H_true=H_TRUE, H_est=H_EST, gains=[1.0, 0.5])


def test_every_ablation_is_one_change_from_the_default():
    base = {"homographies": H_EST, "psf": 0.4}
    assert _ablation_kwargs("true_sigma", **ARGS) == {**base, "psf": 0.6}
    assert _ablation_kwargs("true_H", **ARGS) == {"homographies": H_TRUE, "psf": 0.6}
    assert _ablation_kwargs("lam_x0.25", **ARGS) == {**base, "lam": pytest.approx(5e-4)}
    assert _ablation_kwargs("iter6", **ARGS) == {**base, "max_iter": 6}
    assert _ablation_kwargs("sigma_x0.9", **ARGS) == {**base, "psf": pytest.approx(0.36)}
    assert _ablation_kwargs("no_robust", **ARGS) == {**base, "robust": False}
    assert _ablation_kwargs("map_tgv_true_sigma", **ARGS) == {**base, "method": "map_tgv", "psf": 0.6}
    irr = _ablation_kwargs("irr_true_all", **ARGS)
    assert irr == {"homographies": H_TRUE, "exposure_path": "auto", "exposure_s": [1.0, 0.5], "psf": 0.6}
    assert "psf" not in _ablation_kwargs("irr", **ARGS)  # the irradiance path calibrates its own σ
    for name in ABLATIONS:
        if name == "irr_true_crf":  # not an enhance_burst call
            continue
        kw = _ablation_kwargs(name, **ARGS)
        assert kw["homographies"] is (H_TRUE if name in ("true_H", "irr_true_all") else H_EST)
    for v in CAL_VARIANTS.values():
        assert set(v) <= set(CALIBRATION_KEYS)
    with pytest.raises(ValueError, match="unknown ablation"):
        _ablation_kwargs("nope", **ARGS)


def test_edge_prior_ablations_parse():
    base = {"homographies": H_EST, "psf": 0.4}
    assert _ablation_kwargs("quad", **ARGS) == {**base, "edge": None, "reweight": 0}
    assert _ablation_kwargs("edge2_rw1", **ARGS) == {**base, "edge": 2.0, "lam": 2e-3, "reweight": 1}
    kw = _ablation_kwargs("edge1.5_lamx2_lo0.005_it4", **ARGS)
    assert kw == {**base, "edge": 1.5, "lam": pytest.approx(5e-3), "max_iter": 4}
    with pytest.raises(ValueError, match="unknown edge ablation part"):
        _ablation_kwargs("edge2_zz", **ARGS)


def test_noise_weight_ablations_set_and_restore_the_default():
    from benchmarks.calibration import _noise_weights
    from benchmarks.real_bursts import method_label, noise_weights
    from srtorch.pipelines import stages

    default = stages.MAPPED_NOISE_WEIGHTS
    with _noise_weights("noisew_off"):
        assert stages.MAPPED_NOISE_WEIGHTS is None
    with _noise_weights("noisew_cap1"):
        assert stages.MAPPED_NOISE_WEIGHTS == {**default, "max_weight": 1.0}
    with _noise_weights("noisew_floor0.25"):
        assert stages.MAPPED_NOISE_WEIGHTS == {**default, "floor": 0.25}
    with noise_weights("off"):
        assert stages.MAPPED_NOISE_WEIGHTS is None
    with noise_weights(None):
        assert stages.MAPPED_NOISE_WEIGHTS is default
    assert stages.MAPPED_NOISE_WEIGHTS is default
    assert method_label("noisew:off") == "srtorch_noisew_off"
    with pytest.raises(ValueError, match="unknown ablation"), _noise_weights("noisew_x"):
        pass
    assert stages.MAPPED_NOISE_WEIGHTS is default


def test_calibration_option_ablations_parse():
    from benchmarks.calibration import _cal_options

    assert _ablation_kwargs("cal_nocap_lsn0.01_sf0.95", **ARGS) == {
        "homographies": H_EST,
        "calibration_options": {"lam_cap": False, "lam_noise_ref": 0.01, "sigma_factor": 0.95},
    }
    assert _cal_options("ls0.2") == {"lam_scale": 0.2}
    assert _cal_options("joint4") is CAL_VARIANTS["joint4"]
    assert set(_cal_options("nocap_lsn0.01_sf1_ls0.05")) <= set(CALIBRATION_KEYS)
    with pytest.raises(ValueError, match="unknown calibration ablation part"):
        _cal_options("ls0.1_zz")
