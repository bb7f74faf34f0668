"""hinfsyn_reference: the verified full-order level against COMPleib's published LMI values and
against SLICOT SB10AD, and the weights / augmented plant helpers against python-control."""

from __future__ import annotations

import control
import numpy as np
import pytest
from _compleib import load_compleib

from labrig.synthesis import (
    augmented_plant,
    hinfnorm,
    hinfsyn_reference,
    lft,
    performance_weight,
    select_outputs,
    weight,
)
from labrig.synthesis.lft import split_plant
from labrig.synthesis.reference import _regularise, riccati_feasible

# Full-order optimal levels from the README of tests/data/compleib (an LMI solution).
FULL_ORDER = {"AC2": 0.11149, "AC7": 0.03787, "HE1": 0.07362, "HE3": 0.79897, "DIS2": 0.94741}


@pytest.mark.parametrize("name", sorted(FULL_ORDER))
def test_riccati_route_reaches_the_published_full_order_level(name):
    P, ny, nu = load_compleib(name)
    ref = hinfsyn_reference(P, ny, nu)
    assert ref.method == "riccati"  # D21 or D12 rank deficient: SB10AD's conditions fail
    # verified: the controller's closed loop on the original plant has exactly this norm
    assert ref.gamma == pytest.approx(hinfnorm(lft(P, ref.controller, ny, nu))[0], rel=1e-9)
    assert ref.gamma == pytest.approx(FULL_ORDER[name], rel=2e-4)
    assert ref.gamma >= ref.gamma_reported * (1 - 1e-6)


def test_sb10ad_route_and_riccati_route_agree():
    """A plant meeting SB10AD's rank conditions: both routes give the same verified level."""
    rng = np.random.default_rng(1)
    n, nw, nu, nz, ny = 3, 2, 1, 2, 1
    A = rng.standard_normal((n, n)) - np.eye(n)
    B = rng.standard_normal((n, nw + nu))
    C = rng.standard_normal((nz + ny, n))
    D = np.zeros((nz + ny, nw + nu))
    D[nz - 1, nw:] = 1.0  # D12 full column rank
    D[nz:, nw - 1] = 1.0  # D21 full row rank
    P = control.ss(A, B, C, D)
    a = hinfsyn_reference(P, ny, nu)
    b = hinfsyn_reference(P, ny, nu, method="riccati")
    assert a.method == "sb10ad" and b.method == "riccati"
    assert a.gamma == pytest.approx(b.gamma, rel=1e-4)
    for r in (a, b):
        assert r.gamma == pytest.approx(hinfnorm(lft(P, r.controller, ny, nu))[0], rel=1e-9)


def test_riccati_test_brackets_the_level():
    P, ny, nu = load_compleib("HE1")
    ref = hinfsyn_reference(P, ny, nu)
    parts = split_plant(_regularise(P, ny, nu, ref.regularization), ny, nu)
    assert riccati_feasible(parts, ref.gamma_reported * 1.001)
    assert not riccati_feasible(parts, ref.gamma_reported * 0.999)


def test_bad_method_is_rejected():
    P, ny, nu = load_compleib("AC2")
    with pytest.raises(ValueError, match="method"):
        hinfsyn_reference(P, ny, nu, method="lmi")
    with pytest.raises(ValueError, match="full column rank"):
        hinfsyn_reference(P, ny, nu, method="sb10ad")


def test_weight_values():
    Wp = performance_weight()
    for w in (0.0, 0.5, 3.0, 40.0):
        s = 1j * w
        np.testing.assert_allclose(Wp(s), 512 * (s + 1) ** 3 / (s + 8) ** 3, rtol=1e-10)
    W = weight(2.0, [3.0], [10.0, 20.0])
    np.testing.assert_allclose(W(2j), 2.0 * (2j + 3) / ((2j + 10) * (2j + 20)), rtol=1e-12)
    with pytest.raises(ValueError, match="proper"):
        weight(1.0, [1.0, 2.0], [3.0])


def test_augmented_plant_matches_interconnect():
    rng = np.random.default_rng(2)
    n = 6
    G = control.ss(
        -np.diag(rng.uniform(0.5, 3.0, n)), rng.standard_normal((n, 4)),
        rng.standard_normal((3, n)), np.zeros((3, 4)),
        inputs=["act01", "act02", "act03", "f"], outputs=["sen01", "sen02", "sen03"],
    )
    Wp = performance_weight()
    aug = augmented_plant(
        G, controls=["act01", "act02", "act03"], measurements=["sen01", "sen02", "sen03"],
        performance={"sen02": Wp}, disturbances=["f", "act02"], control_penalty={"act01": 0.1},
        noise=0.01,
    )
    P = aug.P
    assert (aug.nmeas, aug.ncon) == (3, 3)
    assert P.input_labels == [
        "d_f", "d_act02", "n_sen01", "n_sen02", "n_sen03", "act01", "act02", "act03",
    ]
    assert P.output_labels == ["z_sen02", "z_act01", "sen01", "sen02", "sen03"]
    for w in (0.0, 0.7, 9.0):
        s = 1j * w
        Gs = G(s)
        M = P(s)
        u = np.eye(3)
        # z_sen02 from the controls and from the disturbances
        np.testing.assert_allclose(M[0, 5:], Wp(s) * Gs[1, :3], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(M[0, :2], Wp(s) * Gs[1, [3, 1]], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(M[1, 5:], 0.1 * u[0], atol=1e-14)
        np.testing.assert_allclose(M[2:, 5:], Gs[:, :3], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(M[2:, 2:5], 0.01 * np.eye(3), atol=1e-14)
    np.testing.assert_allclose(select_outputs(G, ["sen03"]).C, G.C[2:3])
    with pytest.raises(ValueError, match="sen99"):
        augmented_plant(G, ["act01"], ["sen99"], {"sen01": 1.0})
    with pytest.raises(ValueError, match="disturbances"):
        augmented_plant(G[:, :3], ["act01", "act02", "act03"], ["sen01"], {"sen01": 1.0})


def test_a_plant_with_d22_gets_the_level_of_its_d22_free_equivalent():
    """A feedthrough D22 from u to y is a loop transformation: the optimal level does not change,
    and the controller returned for P must achieve it on P itself (recomputed norm)."""
    A = np.array([[-0.5, 1.0], [-1.0, -0.5]])
    B = np.array([[1.0, 0.0, 1.0], [0.0, 1.0, 0.5]])  # [w1 w2 | u]
    C = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])  # [z1 z2 | y]
    D0 = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])
    D = D0.copy()
    D[2, 2] = 0.7
    with_d22 = hinfsyn_reference(control.ss(A, B, C, D), 1, 1)
    without = hinfsyn_reference(control.ss(A, B, C, D0), 1, 1)
    assert with_d22.gamma == pytest.approx(without.gamma, rel=1e-5)
    closed = control.ss(A, B, C, D).lft(with_d22.controller, 1, 1)
    assert hinfnorm(closed)[0] == pytest.approx(with_d22.gamma, rel=1e-6)
