"""PEM: analytic Jacobian, measured robot-arm data, prediction focus, stability, modal views."""

import warnings
from pathlib import Path

import control
import numpy as np
import pytest
from test_ident_subspace import innovations_record, innovations_system

from labrig.ident import IdData, d2c, modal_statespace, modal_table, n4sid, pem
from labrig.ident import prediction_error as pem_module
from labrig.ident.validation import compare, residual_test

ROBOT_ARM = Path(__file__).parent / "data" / "robot_arm.dat"


def _capture_problem(monkeypatch):
    """Run pem while keeping the residual/Jacobian callables and the start point it used."""
    seen = {}
    original = pem_module.optimize.least_squares

    def spy(fun, x0, jac, **kw):
        seen.update(fun=fun, jac=jac, x0=np.array(x0))
        return original(fun, x0, jac=jac, **kw)

    monkeypatch.setattr(pem_module.optimize, "least_squares", spy)
    return seen


@pytest.mark.parametrize("focus, min_damping", [
    ("simulation", pem_module.MIN_DAMPING), ("prediction", pem_module.MIN_DAMPING),
    ("simulation", 0.05),  # a damping floor that matters: its term of the Jacobian
])
def test_analytic_jacobian_matches_finite_differences(monkeypatch, focus, min_damping):
    sys, K = innovations_system()
    data, _ = innovations_record(sys, K, 400, 0.3, 3)
    seen = _capture_problem(monkeypatch)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # modes may end at a 5 % floor
        pem(data, 6, focus=focus, max_evaluations=2, min_damping=min_damping)
    x0 = seen["x0"]
    jac = seen["jac"](x0)
    num = np.empty_like(jac)
    for i in range(x0.size):
        h = 1e-6 * max(1.0, abs(x0[i]))
        xp, xm = x0.copy(), x0.copy()
        xp[i] += h
        xm[i] -= h
        num[:, i] = (seen["fun"](xp) - seen["fun"](xm)) / (2 * h)
    assert np.max(np.abs(jac - num)) < 1e-6 * np.max(np.abs(jac))


def test_robot_arm_order_4_validation_fit_at_least_96_percent():
    raw = np.loadtxt(ROBOT_ARM)
    data = IdData(raw[:, 0], raw[:, 1], 0.01, ["torque"], ["acceleration"])
    est, val = data.split(0.5)
    res = pem(est, 4, focus="simulation")
    fit = compare(res, val).fit_percent[0]
    assert fit >= 96.0  # reference (PO-MOESP + output error, x0 estimated): about 96.4 %
    assert res.loss_history[-1] < res.loss_history[0]
    assert all(b <= a * (1 + 1e-12) for a, b in zip(res.loss_history[:-1], res.loss_history[1:],
                                                      strict=True))
    modes = res.modal_table()
    assert len(modes) == 2 and all(0 < m.damping_ratio < 0.02 for m in modes)
    # with x0 = 0 the lightly damped transient spoils the fit, as the DaISy notes say
    assert compare(res, val, x0="zero").fit_percent[0] < fit - 5.0


def test_prediction_focus_recovers_the_noise_model():
    sys, K = innovations_system()
    est, e_est = innovations_record(sys, K, 5000, 0.3, 11)
    val, e_val = innovations_record(sys, K, 3000, 0.3, 12)
    res = pem(est, 6, focus="prediction")
    true_poles = np.sort_complex(np.linalg.eigvals(np.asarray(sys.A)))
    est_poles = np.sort_complex(np.linalg.eigvals(np.asarray(res.sys.A)))
    np.testing.assert_allclose(est_poles, true_poles, atol=0.01)
    np.testing.assert_allclose(res.noise_covariance, np.cov(e_est.T), rtol=0.1, atol=0.01)
    assert residual_test(res, val).passed
    # the same structure fitted as output error leaves coloured residuals
    oe = pem(est, 6, focus="simulation")
    assert not residual_test(oe, val, K=np.zeros((6, 2))).passed
    pred = compare(res, val, prediction=True).fit_percent
    assert np.all(pred > compare(oe, val, prediction=True, K=np.zeros((6, 2))).fit_percent)


def test_unstable_start_gives_a_stable_model():
    dsys = control.c2d(modal_statespace([3.0, 11.0], [0.002, 0.004], [[60.0], [300.0]],
                                        [[0.3, -0.2]]), 0.01)
    rng = np.random.default_rng(4)
    u = rng.normal(size=(1500, 1))
    y = control.forced_response(dsys, U=u.T).outputs.reshape(-1, 1)
    y = y + 0.02 * y.std() * rng.normal(size=y.shape)
    data = IdData(u, y, 0.01)
    init = n4sid(data, 4)
    A = np.asarray(init.sys.A)
    lam, V = np.linalg.eig(A)
    unstable = np.real(V @ np.diag(lam * 1.01 / np.abs(lam)) @ np.linalg.inv(V))
    bad = type(init)(control.ss(unstable, init.sys.B, init.sys.C, init.sys.D, 0.01), init.K,
                     init.x0, init.singular_values, 4, init.horizon, init.weighting)
    res = pem(data, 4, focus="simulation", init=bad)
    assert np.max(np.abs(np.linalg.eigvals(np.asarray(res.sys.A)))) < 1.0
    freqs = [m.frequency_hz for m in res.modal_table()]
    np.testing.assert_allclose(freqs, [3.0, 11.0], rtol=2e-3)


def test_continuous_model_and_modal_table_round_trip():
    csys = modal_statespace([5.0, 42.0], [0.01, 0.03], [[1.0, 0.5], [2.0, -1.0]],
                            [[1.0, 1.0]], feedthrough=[[0.1, 0.0]])
    dsys = control.c2d(csys, 1e-3)
    back = d2c(dsys)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(back.A)),
                               np.sort_complex(np.linalg.eigvals(csys.A)), rtol=1e-9)
    w = 2 * np.pi * np.array([1.0, 5.0, 40.0])
    np.testing.assert_allclose(back(1j * w), csys(1j * w), rtol=1e-7)
    table = modal_table(dsys)
    assert [round(m.frequency_hz, 9) for m in table] == [5.0, 42.0]
    assert [round(m.damping_ratio, 9) for m in table] == [0.01, 0.03]


def test_arguments_are_checked():
    data = IdData(np.zeros((200, 1)), np.zeros(200), 1.0)
    with pytest.raises(ValueError, match="focus"):
        pem(data, 2, focus="both")
    with pytest.raises(ValueError, match="nx"):
        pem(data, 0)
    with pytest.raises(ValueError, match="method"):
        pem(data, 2, method="bfgs")
    with pytest.raises(TypeError, match="IdData"):
        pem(np.zeros((200, 2)), 2)


def test_an_unstable_initial_predictor_gain_is_shrunk_until_the_predictor_is_stable():
    """The prediction refinement needs a stable predictor A - K C to start from."""
    A = np.array([[0.9, 0.3], [-0.3, 0.9]])  # stable, |lambda| = 0.95
    C = np.array([[1.0, 0.0]])
    K = np.array([[4.0], [0.0]])  # A - K C has an eigenvalue near -3: unstable
    assert np.max(np.abs(np.linalg.eigvals(A - K @ C))) > 1
    K_stable = pem_module._stable_predictor_gain(A, C, K)
    assert np.max(np.abs(np.linalg.eigvals(A - K_stable @ C))) < 1
    scale = K_stable[0, 0] / K[0, 0]
    assert scale in 0.5 ** np.arange(8)
    # the largest such scale: twice as much would not be stable
    assert np.max(np.abs(np.linalg.eigvals(A - 2 * scale * K @ C))) >= 1
    good = np.array([[0.2], [0.1]])
    np.testing.assert_array_equal(pem_module._stable_predictor_gain(A, C, good), good)


def _banded_record(seed: int, n: int):
    """Three modes inside 5-200 Hz and two above it (260, 400 Hz), sampled at 2 kHz; the
    multisine excites 5-200 Hz only; 1 % white output noise."""
    from labrig.ident import multisine

    f_hz = np.array([20.0, 60.0, 150.0, 260.0, 400.0])
    w = 2 * np.pi * f_hz
    csys = modal_statespace(f_hz, 0.01, (np.array([[1.0, 0.6, -0.8, 1.0, 0.9]]).T * w[:, None]),
                            0.05 * w[None, :], inputs=["act1"], outputs=["sensor"])
    sys = control.c2d(csys, 1 / 2000.0)
    x = multisine(2000, 2000.0, (5.0, 200.0), amplitude_v=1.0, seed=seed,
                  n_periods=int(np.ceil(n / 2000)))
    u = x.values[:n]
    y = control.forced_response(sys, U=u.T).outputs.reshape(n, 1)
    y = y + 0.01 * y.std() * np.random.default_rng(seed + 50).normal(size=y.shape)
    return sys, IdData(u, y, 1 / 2000.0, ["act1"], ["sensor"])


def test_band_keeps_the_in_band_modes_and_holds_the_residual_modes_apart():
    sys, est = _banded_record(1, 8000)
    _, val = _banded_record(2, 6000)
    res = pem(est, 10, focus="prediction", band_hz=(5.0, 200.0))
    modes = res.modal_table()
    assert [round(m.frequency_hz) for m in modes] == [20, 60, 150]
    for m, f in zip(modes, (20.0, 60.0, 150.0), strict=True):
        assert abs(m.frequency_hz / f - 1) < 0.005
    residual = res.residual_modes()
    assert len(residual) == 2 and res.residual_states.size == 4
    assert all(m.frequency_hz > 200.0 for m in residual)
    # the residual modes' damping stays at its start: the data have no resonance to fix it
    start = [m.damping_ratio for m in modal_table(res.initial.sys) if m.frequency_hz > 200.0]
    np.testing.assert_allclose([m.damping_ratio for m in residual], start, rtol=1e-6)
    fit = compare(res, val).fit_percent[0]
    assert fit >= compare(sys, val).fit_percent[0] - 0.05
    assert residual_test(res, val).passed
    # the in-band modes alone (order 6) cannot explain the band: the tails of the modes above it
    six = pem(est, 6, focus="simulation", band_hz=(5.0, 200.0))
    assert not residual_test(six, val).passed
    with pytest.raises(ValueError, match="band_hz"):
        pem(est, 10, band_hz=(5.0, 1500.0))


def test_white_output_noise_keeps_the_output_error_predictor():
    # y = G u + white noise: the optimal predictor has K = 0, and a K fitted to the estimation
    # record's noise does not lower Akaike's final prediction error
    sys = control.ss([[0.9, 0.3], [-0.3, 0.9]], [[1.0], [0.0]], [[1.0, 0.0]], 0, 1.0)
    rng = np.random.default_rng(5)
    u = rng.normal(size=(4000, 1))
    y = control.forced_response(sys, U=u.T).outputs + 0.05 * rng.normal(size=4000)
    res = pem(IdData(u, y, 1.0), 2, focus="prediction")
    assert res.focus == "prediction" and np.all(res.K == 0)
    assert pem_module._fpe(1.0, 10, 1000) == pytest.approx(1.01 / 0.99)


def test_modal_filter_matches_python_control_simulations():
    # states, per-state responses, forced responses and free responses of the modal filter
    # (one real recursion per pair) against python-control's simulation of the same equations
    from labrig.ident._filter import ModalFilter

    F = np.array([[0.97, 0.2, 0.0], [-0.2, 0.97, 0.1], [0.0, 0.0, -0.5]])
    C = np.array([[1.0, -0.5, 2.0]])
    rng = np.random.default_rng(8)
    n = 300
    s = rng.normal(size=n)
    forcing = rng.normal(size=(n, 3))
    x0 = np.array([0.3, -1.0, 0.5])
    mf = ModalFilter(F, C)
    ref = control.ss(F, np.eye(3), np.eye(3), 0, 1.0)
    states = control.forced_response(ref, U=forcing.T, X0=x0).states.T
    np.testing.assert_allclose(mf.states(forcing, x0), states, atol=1e-12)
    R = mf.responses(s)
    V = rng.normal(size=(3, 2))
    Rv = mf.forced_responses(mf.filtered(s), V)
    free = mf.initial_responses(n)
    for m in range(3):
        sm = control.ss(F, np.eye(3)[:, [m]], C, 0, 1.0)
        np.testing.assert_allclose(R[0, :, m], control.forced_response(sm, U=s).outputs,
                                   atol=1e-12)
        x_free = control.initial_response(control.ss(F, np.zeros((3, 1)), C, 0, 1.0),
                                          T=np.arange(n), X0=np.eye(3)[m]).outputs
        np.testing.assert_allclose(free[0, :, m], x_free, atol=1e-12)
    for i in range(2):
        sv = control.ss(F, V[:, [i]], C, 0, 1.0)
        np.testing.assert_allclose(Rv[0, :, i], control.forced_response(sv, U=s).outputs,
                                   atol=1e-12)


def _free_oscillation_record(zeta_free: float, n: int = 4000, seed: int = 7):
    """A driven mode (6 Hz, 2 % damping) plus a 17.9 Hz mode that only its initial state sets
    ringing, with damping ``zeta_free``: data that push the second mode's decay towards zero."""
    dsys = control.c2d(modal_statespace([6.0, 17.9], [0.02, zeta_free], [[50.0], [0.0]],
                                        [[1.0, 1.0]]), 0.005)
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 1))
    x0 = np.zeros(dsys.nstates)
    x0[2:] = [0.05, 0.0]  # the free mode's states (q, q')
    y = control.forced_response(dsys, U=u.T, X0=x0).outputs.reshape(-1, 1)
    y = y + 0.01 * y.std() * rng.normal(size=y.shape)
    return IdData(u, y, 0.005)


def test_a_mode_the_data_do_not_damp_ends_at_the_floor_and_is_reported():
    data = _free_oscillation_record(0.0)
    with pytest.warns(UserWarning, match=r"17\.9 Hz"):
        res = pem(data, 4, focus="simulation")
    (mode,) = res.modes_at_bound()
    assert mode.frequency_hz == pytest.approx(17.9, rel=1e-3)
    assert mode.damping_ratio == pytest.approx(pem_module.MIN_DAMPING, rel=1e-2)
    driven = [m for m in res.modal_table() if abs(m.frequency_hz - 6.0) < 0.1]
    assert len(driven) == 1 and driven[0].damping_ratio == pytest.approx(0.02, rel=0.05)
    assert res.bound_states.size == 2


@pytest.mark.parametrize("zeta_true", [1e-3, 5e-3])
def test_the_floor_does_not_bias_a_lightly_damped_mode_above_it(zeta_true):
    data = _free_oscillation_record(zeta_true)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = pem(data, 4, focus="simulation")
    free = [m for m in res.modal_table() if abs(m.frequency_hz - 17.9) < 0.1]
    assert len(free) == 1 and free[0].damping_ratio == pytest.approx(zeta_true, rel=0.05)
    assert res.modes_at_bound() == []
    # a floor above the truth binds: the mode sits exactly at it and is reported
    with pytest.warns(UserWarning, match="minimum damping"):
        floored = pem(data, 4, focus="simulation", min_damping=4 * zeta_true)
    (mode,) = floored.modes_at_bound()
    assert mode.damping_ratio == pytest.approx(4 * zeta_true, rel=1e-2)


@pytest.mark.parametrize("bad", [-0.1, 1.0, "x", None])
def test_min_damping_is_checked(bad):
    data = IdData(np.zeros((200, 1)), np.zeros(200), 1.0)
    with pytest.raises(ValueError, match="min_damping"):
        pem(data, 2, min_damping=bad)
