"""Quality metrics against ground truth, on images built by construction."""
import numpy as np
import pytest

from vibroelasto.evaluation import (best_scale, cnr, elastogram_quality, find_regions,
                                          region_errors, snr_e)


def _three_layer(n_lines=8):
    depth = np.arange(0, 0.04, 0.25e-3)
    truth = np.ones((depth.size, n_lines))
    truth[(depth >= 0.013) & (depth < 0.027)] = 3.0
    return truth, depth


def test_regions_of_a_three_layer_phantom():
    truth, td = _three_layer()
    el = np.arange(0.5e-3, 0.04, 1e-3)               # 1 mm elements
    reg = find_regions(truth, td, el)
    # construction: three layers, shallowest first, values 1, 3, 1
    assert reg.values.tolist() == [1.0, 3.0, 1.0]
    # the element centred at 13.5 mm spans 13-14 mm: inside the layer (boundary at 13 mm)
    assert reg.labels[13, 0] == 1 and reg.labels[12, 0] == 0
    assert reg.target == 1


def test_boundary_elements_belong_to_no_region():
    truth, td = _three_layer()
    el = np.arange(0.0, 0.04, 1e-3)                   # element centred at 13 mm straddles it
    reg = find_regions(truth, td, el)
    assert (reg.labels[13] == -1).all()


def test_errors_are_scale_free_and_exact_for_a_scaled_truth():
    truth, td = _three_layer()
    el = np.arange(0.5e-3, 0.04, 1e-3)
    reg = find_regions(truth, td, el)
    est = 7.0 * reg.values[reg.labels]                 # any scale: the truth times 7
    assert best_scale(est, reg) == pytest.approx(1 / 7)
    errs = region_errors(est, reg)
    assert [e["relative_error"] for e in errs] == pytest.approx([0, 0, 0], abs=1e-12)
    est2 = est.copy()
    est2[reg.labels == 1] *= 1.1                       # middle layer 10 % too stiff
    # median of log ratios over all elements: two thirds of them are exact, so the scale
    # stays 1/7 and the middle layer's error is the imposed +10 %
    assert region_errors(est2, reg)[1]["relative_error"] == pytest.approx(0.10, rel=1e-9)


def test_cnr_and_snre_closed_forms():
    t = np.array([2.0, 4.0])     # mean 3, var 2
    b = np.array([0.0, 2.0])     # mean 1, var 2
    assert cnr(t, b) == pytest.approx(np.sqrt(2 * 4 / 4))
    s = np.array([0.01, 0.03])   # mean 0.02, std (ddof=1) sqrt(2)*0.01
    assert snr_e(s) == pytest.approx(0.02 / (np.sqrt(2) * 0.01))
    assert snr_e(-s) == pytest.approx(snr_e(s))


def test_quality_summary():
    truth, td = _three_layer(4)
    el = np.arange(0.5e-3, 0.04, 1e-3)
    rng = np.random.default_rng(0)
    reg = find_regions(truth, td, el)
    est = reg.values[reg.labels] * np.exp(0.05 * rng.standard_normal(reg.labels.shape))
    q = elastogram_quality(est, el, np.full((20, 4), 0.01) + 0.001 * rng.standard_normal((20, 4)),
                           np.linspace(1e-3, 39e-3, 20), truth, td)
    assert len(q["regions"]) == 3 and q["cnr"] > 5 and q["snr_e"] > 5
