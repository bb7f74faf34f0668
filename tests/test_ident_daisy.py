"""PEM on two measured DaISy records against a subspace baseline, and the minimum damping bound.

DaISy (KU Leuven) gives no reference fits for these records, so the baseline is computed here on
the same split: ``n4sid`` (MOESP weighting, x0 estimated). Fits are
``100 (1 - ||y - yhat|| / ||y - mean(y)||)`` on the second half, x0 estimated there.
"""

import warnings
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from labrig.ident import IdData, compare, n4sid, pem

DATA = Path(__file__).parent / "data"


def _flutter() -> IdData:
    raw = scipy.io.loadmat(DATA / "flutter.mat")["flutter"]
    return IdData(raw[:, 0], raw[:, 1], 1.0, ["u"], ["y"]).detrend()


def _cd_player_arm() -> IdData:
    raw = scipy.io.loadmat(DATA / "cd_player_arm.mat")["CD_player_arm_dat"]
    return IdData(raw[:, :2], raw[:, 2:], 1.0, ["u1", "u2"], ["y1", "y2"]).detrend()


def _pole_radius(res) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(np.asarray(res.sys.A)))))


def test_flutter_pem_beats_the_subspace_baseline_and_keeps_a_damping_margin():
    est, val = _flutter().split(0.5)
    baseline = compare(n4sid(est, 6), val).fit_percent[0]
    with pytest.warns(UserWarning, match="minimum damping"):
        res = pem(est, 6, focus="simulation")
    fit = compare(res, val).fit_percent[0]
    # measured here: subspace 25.1 %, PEM 53.8 %
    assert fit >= 50.0 and fit >= baseline + 20.0
    # the pair near 0.0495 cycles/sample that the data do not damp sits at the floor, reported
    at_bound = res.modes_at_bound()
    assert len(at_bound) == 1 and abs(at_bound[0].frequency_hz - 0.0495) < 1e-3
    assert at_bound[0].damping_ratio == pytest.approx(res.min_damping, rel=1e-2)
    assert all(m.damping_ratio >= res.min_damping * (1 - 1e-6) for m in res.modal_table())
    # every pole inside the circle with the floor's margin: |z| <= exp(-zeta_min theta)
    theta = 2 * np.pi * at_bound[0].frequency_hz
    assert _pole_radius(res) <= np.exp(-0.99 * res.min_damping * theta)


def test_flutter_without_the_floor_reaches_the_unit_circle():
    """The failure the floor exists for: with ``min_damping=0`` the same pair's damping runs far
    below any physical value (2.5e-6 measured here, a pole 8e-7 from the unit circle)."""
    est, _ = _flutter().split(0.5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no floor, so no mode can be reported at it
        res = pem(est, 6, focus="simulation", min_damping=0.0)
    assert res.modes_at_bound() == []
    assert min(m.damping_ratio for m in res.modal_table()) < 1e-5
    assert 1.0 - _pole_radius(res) < 2e-6


@pytest.mark.slow
def test_cd_player_arm_pem_beats_the_subspace_baseline_on_both_outputs():
    est, val = _cd_player_arm().split(0.5)
    baseline = compare(n4sid(est, 10), val).fit_percent
    res = pem(est, 10, focus="simulation")
    fit = compare(res, val).fit_percent
    # measured here: subspace 72.8 / 78.0 %, PEM 76.1 / 78.7 %
    assert np.all(fit >= baseline + 0.3), (fit, baseline)
    assert fit[0] >= 75.0 and fit[1] >= 78.0
    assert _pole_radius(res) < 1.0
    assert all(m.damping_ratio >= res.min_damping * (1 - 1e-6) for m in res.modal_table())
