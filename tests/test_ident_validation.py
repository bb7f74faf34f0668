"""compare, residual tests and the Welch frequency check against independent references."""

import control
import numpy as np
import pytest

from labrig.ident import IdData
from labrig.ident.validation import (
    compare,
    fit_percent,
    frequency_check,
    frequency_response,
    predict,
    residual_test,
)


def _sys():
    return control.ss([[0.9, 0.2], [-0.2, 0.9]], [[1.0, 0.0], [0.5, 1.0]], [[1.0, 0.0]],
                      [[0.1, 0.0]], 0.01, inputs=["a", "b"], outputs=["y"])


def test_compare_simulates_like_python_control_and_estimates_x0():
    sys = _sys()
    rng = np.random.default_rng(0)
    u = rng.normal(size=(300, 2))
    x0 = np.array([3.0, -2.0])
    y = control.forced_response(sys, U=u.T, X0=x0).outputs.reshape(-1, 1)
    data = IdData(u, y, 0.01, ["a", "b"], ["y"])
    res = compare(sys, data)
    np.testing.assert_allclose(res.x0, x0, atol=1e-9)
    np.testing.assert_allclose(res.y_hat, y, atol=1e-9)
    assert res.as_dict()["y"] == pytest.approx(100.0)
    zero = compare(sys, data, x0="zero")
    expected = control.forced_response(sys, U=u.T).outputs.reshape(-1, 1)
    np.testing.assert_allclose(zero.y_hat, expected, atol=1e-10)
    assert zero.fit_percent[0] == pytest.approx(fit_percent(y, expected)[0])
    # channels are matched by name: the same record with its inputs swapped gives the same fit
    swapped = IdData(u[:, ::-1], y, 0.01, ["b", "a"], ["y"])
    assert compare(sys, swapped).fit_percent[0] == pytest.approx(100.0)


def test_fit_percent_definition():
    y = np.array([[1.0], [3.0], [2.0], [6.0]])
    y_hat = np.array([[1.5], [2.5], [2.0], [5.0]])
    expected = 100 * (1 - np.sqrt(0.25 + 0.25 + 0 + 1) / np.sqrt(4 + 0 + 1 + 9))  # mean 3
    assert fit_percent(y, y_hat)[0] == pytest.approx(expected)


def test_one_step_prediction_matches_the_kalman_predictor_loop():
    sys = _sys()
    K = np.array([[0.5], [0.1]])
    rng = np.random.default_rng(1)
    u, y = rng.normal(size=(200, 2)), rng.normal(size=(200, 1))
    data = IdData(u, y, 0.01, ["a", "b"], ["y"])
    A, B, C, D = (np.asarray(m) for m in (sys.A, sys.B, sys.C, sys.D))
    x = np.zeros(2)
    expected = np.empty(200)
    for k in range(200):
        expected[k] = (C @ x + D @ u[k])[0]
        x = A @ x + B @ u[k] + K[:, 0] * (y[k, 0] - expected[k])
    got = predict(sys, data, K=K, x0="zero")
    np.testing.assert_allclose(got[:, 0], expected, atol=1e-10)


def test_residual_test_level_on_white_residuals():
    sys = _sys()
    passed = []
    for seed in range(40):
        rng = np.random.default_rng(seed)
        u = rng.normal(size=(2000, 2))
        u[:, 1] = np.convolve(u[:, 1], np.ones(5) / 5, mode="same")  # a coloured input
        y = control.forced_response(sys, U=u.T).outputs.reshape(-1, 1)
        y = y + 0.1 * rng.normal(size=y.shape)
        rt = residual_test(sys, IdData(u, y, 0.01, ["a", "b"], ["y"]), K=np.zeros((2, 1)))
        passed.append(rt.passed)
    # three tests at the 99 % level each: about 97 % of white records pass
    assert np.mean(passed) >= 0.9
    assert rt.band == pytest.approx(2.5758 / np.sqrt(2000), rel=1e-4)
    assert rt.autocorrelation[0, 0] == pytest.approx(1.0)


def test_residual_test_detects_a_wrong_model():
    sys = _sys()
    rng = np.random.default_rng(3)
    u = rng.normal(size=(2000, 2))
    y = control.forced_response(sys, U=u.T).outputs.reshape(-1, 1)
    y = y + 0.1 * rng.normal(size=(2000, 1))
    wrong = control.ss(sys.A * 0.95, sys.B, sys.C, sys.D, 0.01, inputs=["a", "b"], outputs=["y"])
    rt = residual_test(wrong, IdData(u, y, 0.01, ["a", "b"], ["y"]), K=np.zeros((2, 1)))
    assert not rt.passed
    assert not np.all(rt.independent)


def test_frequency_response_and_welch_estimate():
    sys = _sys()
    f = np.array([0.0, 3.0, 20.0])
    ref = np.stack([sys(np.exp(2j * np.pi * fi * 0.01)) for fi in f], axis=-1)
    np.testing.assert_allclose(frequency_response(sys, f), ref.reshape(1, 2, 3), rtol=1e-12)
    rng = np.random.default_rng(4)
    u = rng.normal(size=(20000, 2))
    y = control.forced_response(sys, U=u.T).outputs.reshape(-1, 1)
    y = y + 0.05 * rng.normal(size=(20000, 1))
    fc = frequency_check(sys, IdData(u, y, 0.01, ["a", "b"], ["y"]), nperseg=256)
    assert fc.estimate.shape == (1, 2, 129) and np.all(fc.coherence > 0.9)
    assert np.all(fc.relative_error() < 0.05)


def test_bad_arguments_are_named():
    sys = _sys()
    data = IdData(np.zeros((100, 2)), np.zeros(100), 0.02, ["a", "b"], ["y"])
    with pytest.raises(ValueError, match="dt"):
        compare(sys, data)
    data = IdData(np.zeros((100, 1)), np.zeros(100), 0.01)
    with pytest.raises(ValueError, match="inputs"):
        compare(sys, data)
    data = IdData(np.zeros((100, 2)), np.zeros(100), 0.01, ["a", "b"], ["y"])
    with pytest.raises(ValueError, match="x0"):
        compare(sys, data, x0="guess")
    with pytest.raises(ValueError, match="needs an innovations gain"):
        compare(sys, data, prediction=True)
    with pytest.raises(ValueError, match="max_lag"):
        residual_test(sys, data, max_lag=0)
    with pytest.raises(ValueError, match="discrete"):
        compare(control.ss([[-1.0]], [[1.0, 0.0]], [[1.0]], [[0.0, 0.0]]), data)
