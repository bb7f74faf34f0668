"""A simulated beam-like structure: 7 lightly damped modes (8-440 Hz) at 5 kHz, two inputs, one
output, 1 % sensor noise. Identified at order 14 and validated on a second record."""

import control
import numpy as np
import pytest

from labrig.ident import IdData, modal_statespace, multisine, pem, prbs
from labrig.ident.validation import compare, frequency_check, residual_test

FS = 5000.0
FREQS_HZ = np.array([8.2, 47.5, 95.0, 131.0, 212.0, 268.0, 440.0])
DAMPING = np.array([0.012, 0.008, 0.010, 0.006, 0.009, 0.007, 0.010])
BAND_HZ = (2.0, 600.0)


def beam_like() -> control.StateSpace:
    """Discrete (ZOH, 5 kHz) 14th-order model; both actuators excite every mode."""
    w = 2 * np.pi * FREQS_HZ
    act1 = np.array([1.0, -0.8, 0.6, 0.5, -0.7, 0.4, 0.5])
    act2 = np.array([0.7, 0.9, -0.5, 0.8, 0.6, -0.6, 0.4])
    csys = modal_statespace(FREQS_HZ, DAMPING, np.stack([act1, act2], axis=1) * w[:, None],
                            0.02 * w[None, :], feedthrough=[[0.05, 0.02]],
                            inputs=["act1", "act2"], outputs=["sensor"])
    return control.c2d(csys, 1 / FS)


def record(sys, seed: int, n: int) -> IdData:
    x = multisine(5000, FS, BAND_HZ, amplitude_v=1.0, n_channels=2, seed=seed,
                  n_periods=int(np.ceil(n / 5000)))
    u = x.values[:n]
    y = control.forced_response(sys, U=u.T).outputs.reshape(n, 1)
    y = y + 0.01 * y.std() * np.random.default_rng(seed + 100).normal(size=y.shape)
    return IdData(u, y, 1 / FS, ["act1", "act2"], ["sensor"])


@pytest.fixture(scope="module")
def identified():
    sys = beam_like()
    est, val = record(sys, 1, 20000), record(sys, 2, 10000)
    return sys, est, val, pem(est, 14, focus="simulation")


def test_validation_fit_on_a_new_realisation(identified):
    sys, _, val, res = identified
    fit = compare(res, val).fit_percent[0]
    assert fit >= 95.0
    # 1 % white sensor noise caps the achievable fit near 99 %: the true model's own fit
    assert fit >= compare(sys, val).fit_percent[0] - 0.05


def test_modal_frequencies_within_half_a_percent(identified):
    _, _, _, res = identified
    modes = res.modal_table()
    assert len(modes) == 7
    f = np.array([m.frequency_hz for m in modes])
    zeta = np.array([m.damping_ratio for m in modes])
    assert np.max(np.abs(f / FREQS_HZ - 1)) < 0.005
    np.testing.assert_allclose(zeta, DAMPING, rtol=0.1)


def test_residuals_are_white_and_independent_of_the_inputs(identified):
    _, _, val, res = identified
    rt = residual_test(res, val)
    assert rt.passed, (rt.whiteness_statistic, rt.independence_statistic)


def test_pem_is_not_worse_than_its_subspace_start(identified):
    _, est, val, res = identified
    assert compare(res, val).fit_percent[0] >= compare(res.initial, val).fit_percent[0]
    assert compare(res, est).fit_percent[0] >= compare(res.initial, est).fit_percent[0]


def test_frequency_response_matches_welch_estimate(identified):
    # Welch's H1 needs inputs whose cross-spectral matrix is regular in every segment, which one
    # realisation of a periodic two-channel multisine does not give: use a long PRBS record
    sys, _, _, res = identified
    x = prbs(15, FS, amplitude_v=1.0, clock_divider=3, n_channels=2, seed=9)
    u = x.values[:20000]
    y = control.forced_response(sys, U=u.T).outputs.reshape(-1, 1)
    y = y + 0.01 * y.std() * np.random.default_rng(9).normal(size=y.shape)
    data = IdData(u, y, 1 / FS, ["act1", "act2"], ["sensor"])
    fc = frequency_check(res, data, nperseg=4096)
    err = fc.relative_error(BAND_HZ, min_coherence=0.95)
    assert np.all(err < 0.05), err
    truth = frequency_check(sys, data, nperseg=4096).relative_error(BAND_HZ, min_coherence=0.95)
    assert np.all(err < 1.5 * truth + 0.005)
