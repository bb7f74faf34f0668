"""Gramians, Hankel singular values and balanced realisations against slycot (python-control)."""

from __future__ import annotations

import control
import numpy as np
import pytest

from labrig.models import (
    balanced_realization,
    beam,
    gramians,
    group_inputs,
    hankel_singular_values,
    modal_gramians,
    plate,
)


@pytest.fixture(scope="module")
def beam_sys():
    return beam(n_elements=20).state_space(6, forces={"f_tip": 0.25})


def test_gramians_match_slycot(beam_sys):
    Wc, Wo = gramians(beam_sys)
    for ours, kind in ((Wc, "c"), (Wo, "o")):
        ref = control.gram(beam_sys, kind)  # SLICOT SB03MD
        np.testing.assert_allclose(ours, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


def test_discrete_gramians_match_slycot(beam_sys):
    sysd = control.c2d(beam_sys, 1e-4)
    Wc, Wo = gramians(sysd)
    np.testing.assert_allclose(Wc, control.gram(sysd, "c"), rtol=1e-7,
                               atol=1e-10 * np.abs(Wc).max())
    np.testing.assert_allclose(Wo, control.gram(sysd, "o"), rtol=1e-7,
                               atol=1e-10 * np.abs(Wo).max())


def test_hankel_singular_values_match_control_hsvd(beam_sys):
    np.testing.assert_allclose(hankel_singular_values(beam_sys), control.hsvd(beam_sys),
                               rtol=1e-8)


def test_balanced_realisation_is_balanced_and_matches_balred(beam_sys):
    sysb, hsv = balanced_realization(beam_sys, order=6)
    Wc, Wo = gramians(sysb)
    np.testing.assert_allclose(Wc, np.diag(hsv[:6]), atol=1e-9 * hsv[0])
    np.testing.assert_allclose(Wo, np.diag(hsv[:6]), atol=1e-9 * hsv[0])
    ref = control.balred(beam_sys, 6)  # SLICOT AB09AD
    for f_hz in (3.0, 50.0, 300.0):
        s = 2j * np.pi * f_hz
        np.testing.assert_allclose(sysb(s), ref(s), rtol=1e-7, atol=1e-9 * np.abs(ref(s)).max())
    full = balanced_realization(beam_sys)[0]
    assert full.nstates == beam_sys.nstates
    np.testing.assert_allclose(full(1j * 300.0), beam_sys(1j * 300.0), rtol=1e-8)


def test_truncation_error_is_within_twice_the_tail(beam_sys):
    sysb, hsv = balanced_realization(beam_sys, order=4)
    err = control.linfnorm(beam_sys - sysb)[0]
    assert err <= 2 * hsv[4:].sum() * (1 + 1e-6)


def test_modal_gramians_approximate_the_exact_ones_for_light_damping():
    sys = plate(n_x=8, n_y=8).state_space(8, damping_ratio=0.005)
    g = modal_gramians(sys)
    np.testing.assert_allclose(g.controllability, g.controllability_approx, rtol=0.05,
                               atol=1e-3 * g.controllability.max())
    np.testing.assert_allclose(g.observability, g.observability_approx, rtol=0.05)
    np.testing.assert_allclose(g.frequencies_hz, plate(n_x=8, n_y=8).frequencies_hz[:8],
                               rtol=1e-9)
    exact = np.sort(hankel_singular_values(sys))[::-1][:2]
    assert np.sort(g.hsv_approx)[::-1][0] == pytest.approx(exact[0], rel=0.1)


def test_actuator_clusters(beam_sys):
    cluster = group_inputs(beam_sys, {"both": ["act1", "act2"]})
    np.testing.assert_allclose(cluster.B[:, 0], beam_sys.B[:, 0] + beam_sys.B[:, 1])
    g = modal_gramians(beam_sys, {"act1": ["act1"], "both": ["act1", "act2"]})
    assert g.inputs == ["act1", "both"]
    assert g.controllability.shape == (6, 2)
    Wc = control.gram(cluster, "c")
    np.testing.assert_allclose(g.controllability[:, 1], Wc.diagonal().reshape(6, 2).mean(1),
                               rtol=1e-9)
    with pytest.raises(ValueError, match="not an input"):
        group_inputs(beam_sys, {"x": ["act9"]})


def test_unstable_and_wrong_inputs_are_refused():
    with pytest.raises(ValueError, match="stable"):
        gramians(control.ss([[1.0]], [[1.0]], [[1.0]], [[0.0]]))
    with pytest.raises(TypeError, match="StateSpace"):
        gramians(np.eye(2))
    with pytest.raises(ValueError, match="modal"):
        modal_gramians(control.ss([[-1.0, 2.0, 3.0], [0, -2, 0], [1, 0, -3]], np.ones((3, 1)),
                                  np.ones((1, 3)), 0))
