"""Subspace identification against known systems and against nfoursid's N4SID."""

import control
import numpy as np
import pandas as pd
import pytest
from nfoursid.nfoursid import NFourSID
from scipy import linalg

from labrig.ident import IdData, choose_order, modal_statespace, n4sid
from labrig.ident.validation import compare


def _system(seed=0):
    """A stable 6th-order, 2-input, 2-output discrete system with well separated poles."""
    rng = np.random.default_rng(seed)
    poles = [0.9 * np.exp(0.3j), 0.8 * np.exp(1.1j), 0.6 * np.exp(2.2j)]
    blocks = [np.array([[p.real, -p.imag], [p.imag, p.real]]) for p in poles]
    A = np.zeros((6, 6))
    for k, b in enumerate(blocks):
        A[2 * k: 2 * k + 2, 2 * k: 2 * k + 2] = b
    T = rng.normal(size=(6, 6))
    A = T @ A @ np.linalg.inv(T)
    sys = control.ss(A, rng.normal(size=(6, 2)), rng.normal(size=(2, 6)),
                     rng.normal(size=(2, 2)), 1.0)
    true = np.concatenate([poles, np.conj(poles)])
    return sys, true


def _record(sys, n, noise, seed):
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, sys.ninputs))
    y = control.forced_response(sys, U=u.T).outputs.T
    y = y + noise * y.std(axis=0) * rng.normal(size=y.shape)
    return IdData(u, y, float(sys.dt))


def _match(est, true):
    est = np.asarray(est)
    return np.array([np.min(np.abs(est - t)) for t in true])


@pytest.mark.parametrize("weighting", ["moesp", "n4sid", "cva"])
def test_noise_free_data_give_the_system_exactly(weighting):
    sys, true = _system()
    data = _record(sys, 2000, 0.0, 1)
    res = n4sid(data, 6, weighting=weighting)
    assert res.nx == 6 and res.sys.dt == 1.0
    assert np.max(_match(np.linalg.eigvals(res.sys.A), true)) < 1e-8
    assert np.all(compare(res, data).fit_percent > 99.9999)
    # the singular values drop after the true order: to round-off for the unweighted methods; CVA's
    # canonical correlations are bounded below by the ridge that regularises noise-free data
    s = res.singular_values
    assert s[6] < (1e-3 if weighting == "cva" else 1e-8) * s[5]
    assert choose_order(s, 20) == 6


def test_noisy_data_recover_the_poles_as_well_as_nfoursid():
    sys, true = _system(3)
    data = _record(sys, 4000, 0.05, 2)
    ours = n4sid(data, 6, horizon=10)
    frame = pd.DataFrame(np.hstack([data.u, data.y]), columns=["u1", "u2", "y1", "y2"])
    ref = NFourSID(frame, output_columns=["y1", "y2"], input_columns=["u1", "u2"],
                   num_block_rows=10)
    ref.subspace_identification()
    ref_ss, _ = ref.system_identification(rank=6)
    err_ours = np.max(_match(np.linalg.eigvals(ours.sys.A), true))
    err_ref = np.max(_match(np.linalg.eigvals(ref_ss.a), true))
    assert err_ours < 0.01
    assert err_ours < 1.5 * err_ref + 1e-3


def innovations_system(seed=5):
    """(deterministic system, Kalman gain) of a 2 x 2 innovations model with coloured noise."""
    sys, _ = _system(seed)
    A, C = np.asarray(sys.A), np.asarray(sys.C)
    P = linalg.solve_discrete_are(A.T, C.T, np.eye(6), np.eye(2))
    return sys, A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + np.eye(2))


def innovations_record(sys, K, n, noise_std, seed):
    rng = np.random.default_rng(seed)
    u, e = rng.normal(size=(n, 2)), noise_std * rng.normal(size=(n, 2))
    full = control.ss(sys.A, np.hstack([sys.B, K]), sys.C, np.hstack([sys.D, np.eye(2)]), 1.0)
    y = control.forced_response(full, U=np.hstack([u, e]).T).outputs.T
    return IdData(u, y, 1.0), e


def test_innovations_gain_improves_one_step_prediction():
    sys, K = innovations_system()
    data, _ = innovations_record(sys, K, 6000, 0.3, 7)
    res = n4sid(data, 6)
    F = np.asarray(res.sys.A) - res.K @ np.asarray(res.sys.C)
    assert np.max(np.abs(np.linalg.eigvals(F))) < 1.0
    sim = compare(res, data)
    pred = compare(res, data, prediction=True)
    assert np.all(pred.fit_percent > sim.fit_percent + 1.0)


def test_decimation_keeps_slow_modes_of_fast_sampled_structures():
    fs = 5000.0
    csys = modal_statespace([6.0, 40.0, 300.0], [0.01, 0.01, 0.01],
                            np.array([[1.0], [1.0], [1.0]]) * (2 * np.pi * np.array([[6.0], [40.0],
                                                                                     [300.0]])),
                            [[0.05, 0.05, 0.05]])
    dsys = control.c2d(csys, 1 / fs)
    rng = np.random.default_rng(1)
    u = rng.normal(size=(12000, 1))
    y = control.forced_response(dsys, U=u.T).outputs.T.reshape(-1, 1)
    y = y + 0.01 * y.std() * rng.normal(size=y.shape)
    data = IdData(u, y, 1 / fs)
    res = n4sid(data, 6, decimation=4)
    poles_c = np.log(np.linalg.eigvals(res.sys.A).astype(complex)) * fs
    f_est = np.sort(np.abs(poles_c[poles_c.imag > 0])) / (2 * np.pi)
    np.testing.assert_allclose(f_est, [6.0, 40.0, 300.0], rtol=0.05)


def test_arguments_are_checked():
    sys, _ = _system()
    data = _record(sys, 500, 0.0, 1)
    with pytest.raises(ValueError, match="weighting"):
        n4sid(data, 4, weighting="pca")
    with pytest.raises(ValueError, match="exceeds future horizon"):
        n4sid(data, 30, horizon=10)
    with pytest.raises(ValueError, match="samples"):
        n4sid(data, 6, horizon=60)
    with pytest.raises(ValueError, match="decimation"):
        n4sid(data, 4, decimation=0)
    with pytest.raises(TypeError, match="IdData"):
        n4sid(np.zeros((10, 2)), 2)
