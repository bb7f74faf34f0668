"""FRF estimation (labrig.modal.frf) and the modal-result type (labrig.modal.result).

References: the exact frequency response of the simulated system (python-control), scipy's Welch
estimators (``scipy.signal.csd``, ``welch``, ``coherence``), and an analytic 2-DOF chain whose
natural frequencies, damping ratios and mode shapes have closed forms. Files are real HDF5 run
files written by ``labrig.store.RunWriter`` and read back with ``labrig.open_run``.
"""

from __future__ import annotations

import doctest

import control
import numpy as np
import pytest
import scipy.signal

import labrig.modal.frf as frf_module
import labrig.modal.result as result_module
from labrig.errors import LabrigError
from labrig.ident import modal_statespace
from labrig.modal import (
    FrequencyResponse,
    ModalResult,
    frf_periodic,
    frf_random,
    modal_from_statespace,
    orthogonal_multisine,
    read_frf,
    read_modal_result,
)
from labrig.store import RunWriter, open_run


def two_dof_chain(k: float = 4.0e4, m: float = 1.0, alpha: float = 0.5, beta: float = 2e-5):
    """Fixed - k - m - k - m chain, Rayleigh damping C = alpha M + beta K; force on both masses,
    displacements out. Analytic: w^2 = (k/m)(3 -+ sqrt 5)/2, zeta = alpha/(2w) + beta w/2,
    shapes (1, (1+sqrt5)/2) and (1, (1-sqrt5)/2)."""
    M = np.eye(2) * m
    K = np.array([[2 * k, -k], [-k, k]])
    C = alpha * M + beta * K
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    B = np.vstack([np.zeros((2, 2)), np.linalg.inv(M)])
    Cm = np.hstack([np.eye(2), np.zeros((2, 2))])
    sys = control.ss(A, B, Cm, 0, inputs=["f1", "f2"], outputs=["x1", "x2"])
    w = np.sqrt(k / m * (3 - np.array([1, -1]) * np.sqrt(5)) / 2)
    zeta = alpha / (2 * w) + beta * w / 2
    golden = (1 + np.sqrt(5)) / 2
    shapes = np.array([[1.0, 1.0], [golden, 1 - golden]])
    return sys, w / (2 * np.pi), zeta, shapes


def test_docstrings():
    for module in (frf_module, result_module):
        result = doctest.testmod(module, optionflags=doctest.ELLIPSIS)
        assert result.failed == 0, f"{module.__name__}: {result.failed} doctest(s) failed"


# --- the modal-result type ------------------------------------------------------------------


def test_modes_of_a_state_space_match_the_analytic_two_dof_chain():
    sys, f_hz, zeta, shapes = two_dof_chain()
    m = modal_from_statespace(sys)
    assert m.sensors == ("x1", "x2") and m.actuators == ("f1", "f2")
    np.testing.assert_allclose(m.frequencies_hz, f_hz, rtol=1e-10)
    np.testing.assert_allclose(m.damping_ratios, zeta, rtol=1e-8)
    for r in range(2):
        ref = shapes[:, r] / shapes[np.argmax(np.abs(shapes[:, r])), r]
        np.testing.assert_allclose(m.shapes[:, r], ref, atol=1e-10)
    # the pole-residue model is the system's response (no residual terms: strictly proper)
    f = np.linspace(1.0, 80.0, 50)
    g = control.frequency_response(sys, 2 * np.pi * f).complex
    np.testing.assert_allclose(m.frequency_response(f), g, rtol=1e-8, atol=1e-14)


def test_modes_of_a_discrete_model_map_back_to_the_continuous_poles():
    sys, f_hz, zeta, _ = two_dof_chain()
    m = modal_from_statespace(control.c2d(sys, 1e-3))
    np.testing.assert_allclose(m.frequencies_hz, f_hz, rtol=1e-9)
    np.testing.assert_allclose(m.damping_ratios, zeta, rtol=1e-7)
    assert modal_from_statespace(sys, band_hz=(30.0, 100.0)).n_modes == 1


def test_modal_result_round_trips_through_a_run_file(tmp_path):
    sys, *_ = two_dof_chain()
    m = modal_from_statespace(sys, sensors=["sen01", "sen02"], actuators=["act01", "act02"])
    shapes_only = ModalResult(m.frequencies_hz, m.damping_ratios, m.shapes, m.sensors,
                              method="by hand")
    with RunWriter(tmp_path / "run.h5", {"experiment": "test"}) as w:
        m.save(w, "modal", band_hz=[1.0, 100.0])
        shapes_only.save(w, "bare")
    with open_run(tmp_path / "run.h5") as run:
        back = read_modal_result(run)
        assert run.results.array_attrs["modal_modes"]["band_hz"] == "[1.0, 100.0]"
    np.testing.assert_array_equal(back.frequencies_hz, m.frequencies_hz)
    np.testing.assert_array_equal(back.shapes, m.shapes)
    np.testing.assert_array_equal(back.participation, m.participation)
    assert back.sensors == m.sensors and back.actuators == m.actuators
    assert back.method == "state space"
    bare = read_modal_result(tmp_path / "run.h5", "bare")
    assert bare.participation is None and bare.actuators == () and bare.method == "by hand"
    with pytest.raises(LabrigError, match=r"no modal result 'other'.*\['bare', 'modal'\]"):
        read_modal_result(tmp_path / "run.h5", "other")


def test_modal_result_rejects_bad_input():
    with pytest.raises(ValueError, match="shapes must be"):
        ModalResult([1.0, 2.0], [0.01, 0.01], np.ones((3, 1)), ["a", "b", "c"])
    with pytest.raises(ValueError, match="sensors must name 3"):
        ModalResult([1.0], [0.01], np.ones((3, 1)), ["a", "b"])
    with pytest.raises(ValueError, match="frequencies_hz must be positive"):
        ModalResult([-1.0], [0.01], np.ones((1, 1)), ["a"])
    with pytest.raises(ValueError, match="no participation"):
        ModalResult([1.0], [0.01], np.ones((1, 1)), ["a"]).residues()


# --- orthogonal multisines and periodic FRFs -------------------------------------------------


@pytest.mark.parametrize("matrix, n_blocks", [("dft", 5), ("hadamard", 8)])
def test_orthogonal_design_is_perfectly_conditioned(matrix, n_blocks):
    x = orthogonal_multisine(5, 256, 256.0, (3.0, 60.0), amplitude_v=10.0, n_periods=2,
                             matrix=matrix, seed=4)
    assert x.n_experiments == n_blocks
    np.testing.assert_allclose(x.matrix @ x.matrix.conj().T, n_blocks * np.eye(5), atol=1e-9)
    values = x.values()
    assert values.shape == (n_blocks * 2 * 256, 5)
    assert np.max(np.abs(values)) == pytest.approx(10.0)
    # per excited line the input matrix (inputs x blocks) has condition number 1
    spectra = np.stack([np.fft.rfft(x.period(e), axis=0)[x.lines] for e in range(n_blocks)], 2)
    assert np.max(np.linalg.cond(spectra)) < 1 + 1e-9
    assert np.all(x.crest_factors() < 2.5)


def test_orthogonal_design_checks_limits_and_arguments():
    with pytest.raises(ValueError, match="amplitude_v: channel"):
        orthogonal_multisine(2, 128, 128.0, (2.0, 30.0), amplitude_v=60.0, seed=1,
                             limits_v=(-50.0, 150.0))
    with pytest.raises(ValueError, match="n_periods must be an integer >= n_transient"):
        orthogonal_multisine(2, 128, 128.0, (2.0, 30.0), amplitude_v=1.0, n_periods=1)
    with pytest.raises(ValueError, match="matrix must be"):
        orthogonal_multisine(2, 128, 128.0, (2.0, 30.0), amplitude_v=1.0, matrix="random")


def _mimo_plant(dt: float) -> control.StateSpace:
    """3 inputs, 2 outputs, three lightly damped modes, ZOH-discretised at ``dt``."""
    b = np.array([[1.0, 0.5, -0.3], [0.4, -1.0, 0.8], [0.6, 0.2, 1.0]])
    c = np.array([[1.0, 0.7, -0.5], [-0.3, 1.0, 0.9]])
    sys = modal_statespace([12.0, 31.0, 47.0], [0.02, 0.015, 0.01], b * 1e4, c)
    return control.c2d(sys, dt)


def test_periodic_mimo_frf_matches_the_exact_response():
    rate = 256.0
    g = _mimo_plant(1 / rate)
    x = orthogonal_multisine(["a1", "a2", "a3"], 512, rate, (4.0, 80.0), amplitude_v=1.0,
                             n_periods=6, n_transient=3, seed=2)
    u = x.values()
    y = control.forced_response(g, U=u.T).outputs.T
    h = frf_periodic(u, y, x, output_names=["s1", "s2"])
    assert h.inputs == ("a1", "a2", "a3") and h.outputs == ("s1", "s2")
    np.testing.assert_allclose(h.frequencies_hz, x.excited_hz)
    exact = control.frequency_response(g, 2 * np.pi * h.frequencies_hz).complex
    # what is left is the transient of the slowest mode after 3 periods: exp(-6 s / 0.66 s)
    assert np.max(np.abs(h.values - exact)) < 3e-5 * np.max(np.abs(exact))
    # noise-free: the periods differ only by that transient's decay
    assert np.max(h.variance) < (3e-5 * np.max(np.abs(exact))) ** 2


def test_periodic_frf_variance_predicts_the_error_under_noise():
    rate = 256.0
    g = _mimo_plant(1 / rate)
    x = orthogonal_multisine(3, 256, rate, (4.0, 100.0), amplitude_v=1.0, n_periods=8,
                             n_transient=3, seed=5)
    u = x.values()
    y0 = control.forced_response(g, U=u.T).outputs.T
    rng = np.random.default_rng(11)
    sigma = 0.02 * np.std(y0)
    h = frf_periodic(u, y0 + sigma * rng.standard_normal(y0.shape), x)
    exact = control.frequency_response(g, 2 * np.pi * h.frequencies_hz).complex
    ratio = np.abs(h.values - exact) ** 2 / h.variance
    # E|G_hat - G|^2 = variance: the mean of 2 x 3 x 97 ratios is 1 within its spread
    # (each ratio ~ exponential for complex Gaussian errors; the variance itself from 5 periods)
    assert 0.7 < float(np.mean(ratio)) < 1.4


def test_periodic_frf_rejects_bad_layouts():
    u = np.zeros((100, 2))
    with pytest.raises(ValueError, match="2 inputs need at least 2 blocks"):
        frf_periodic(u, u, period_samples=10, sample_rate_hz=10.0)
    with pytest.raises(ValueError, match="not 2 blocks of whole periods"):
        frf_periodic(u[:90], u[:90], period_samples=20, sample_rate_hz=10.0, n_experiments=2)
    with pytest.raises(ValueError, match="excite no spectral line"):
        frf_periodic(u, u, period_samples=10, sample_rate_hz=10.0, n_experiments=2)
    same = np.tile(np.sin(2 * np.pi * np.arange(10) / 10), 10)[:, None] * [1.0, 1.0]
    with pytest.raises(ValueError, match="singular"):
        frf_periodic(same, same, period_samples=10, sample_rate_hz=10.0, n_experiments=2)


# --- random excitation -----------------------------------------------------------------------


def test_h1_h2_and_coherence_match_scipy_welch():
    rng = np.random.default_rng(3)
    rate = 500.0
    g = control.c2d(modal_statespace([40.0], [0.03], [[1.0e4]], [[1.0]]), 1 / rate)
    u = rng.standard_normal(40_000)
    y = control.forced_response(g, U=u).outputs + 0.05 * rng.standard_normal(u.size)
    kw = {"nperseg": 1024, "noverlap": 512, "window": "hann"}
    h1 = frf_random(u, y, rate, **kw)
    h2 = frf_random(u, y, rate, estimator="H2", **kw)
    f, pxy = scipy.signal.csd(u, y, rate, **kw)         # conj(U) Y
    _, pxx = scipy.signal.welch(u, rate, **kw)
    _, pyy = scipy.signal.welch(y, rate, **kw)
    _, coh = scipy.signal.coherence(u, y, rate, **kw)
    sl = slice(1, 513)
    np.testing.assert_allclose(h1.frequencies_hz, f[sl])
    np.testing.assert_allclose(h1.values[0, 0], (pxy / pxx)[sl], rtol=1e-9)
    np.testing.assert_allclose(h2.values[0, 0], (pyy / np.conj(pxy))[sl], rtol=1e-9)
    np.testing.assert_allclose(h1.coherence[0], coh[sl], rtol=1e-9, atol=1e-12)
    assert h1.n_averages == 77 and h1.variance is not None and h2.variance is None


def test_h1_separates_two_independent_random_inputs():
    rng = np.random.default_rng(8)
    rate = 256.0
    g = _mimo_plant(1 / rate)
    u = rng.standard_normal((30_000, 3))
    y0 = control.forced_response(g, U=u.T).outputs.T
    sigma = 0.01 * np.std(y0)
    h = frf_random(u, y0 + sigma * rng.standard_normal(y0.shape), rate, nperseg=1024)
    exact = control.frequency_response(g, 2 * np.pi * h.frequencies_hz).complex
    band = (h.frequencies_hz > 5) & (h.frequencies_hz < 100)
    rel = np.abs(h.values - exact)[:, :, band] / np.max(np.abs(exact))
    assert float(np.median(rel)) < 5e-3          # the Hann window's leakage bias, not noise
    # white unit inputs, white output noise: coherence = sum_i |G_oi|^2 / (sum_i |G_oi|^2 +
    # sigma^2) (the spectra share the scaling of unit-variance white signals)
    signal = np.sum(np.abs(exact) ** 2, axis=1)
    expected = signal / (signal + sigma**2)
    assert float(np.median(np.abs(h.coherence - expected)[:, band])) < 0.01


def test_frf_random_rejects_bad_input():
    u = np.zeros((1000, 2))
    with pytest.raises(ValueError, match="H2 needs as many outputs as inputs"):
        frf_random(u, u[:, :1], 1.0, nperseg=64, estimator="H2")
    with pytest.raises(ValueError, match="segments for 2 inputs"):
        frf_random(u, u, 1.0, nperseg=1000)
    with pytest.raises(ValueError, match="nperseg must be"):
        frf_random(u, u, 1.0, nperseg=2)


def test_frf_round_trips_through_a_run_file(tmp_path):
    rng = np.random.default_rng(0)
    values = rng.standard_normal((2, 3, 5)) + 1j * rng.standard_normal((2, 3, 5))
    h = FrequencyResponse(np.arange(1.0, 6.0), values, ["a", "b", "c"], ["s1", "s2"],
                          variance=np.abs(values) * 1e-3, method="periodic", n_averages=4,
                          sample_rate_hz=500.0)
    with RunWriter(tmp_path / "run.h5", {"experiment": "test"}) as w:
        h.save(w, "frf")
    back = read_frf(tmp_path / "run.h5")
    np.testing.assert_array_equal(back.values, h.values)
    np.testing.assert_array_equal(back.variance, h.variance)
    assert back.inputs == h.inputs and back.outputs == h.outputs
    assert (back.method, back.n_averages, back.sample_rate_hz) == ("periodic", 4, 500.0)
    sub = back.select(inputs=["c"], outputs=["s2"]).band(2.0, 4.0)
    np.testing.assert_array_equal(sub.values[0, 0], values[1, 2, 1:4])
    with pytest.raises(LabrigError, match="no FRF 'other'"):
        read_frf(tmp_path / "run.h5", "other")
