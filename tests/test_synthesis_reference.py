"""hinfsyn_reference and lmi_bound: the full-order bound and verified controller against COMPleib's
published full-order values, SLICOT SB10AD, an analytic singular optimum and SLICOT AB13DD, and the
weights / augmented plant helpers against python-control."""

from __future__ import annotations

import tomllib
from pathlib import Path

import control
import numpy as np
import pytest
import scipy.linalg
from _compleib import load_compleib

from labrig.models import plant_from_calibration
from labrig.models.plate import plate
from labrig.synthesis import (
    Decentralized,
    LocalBlock,
    augmented_plant,
    hinfnorm,
    hinfsyn_reference,
    lft,
    performance_weight,
    select_outputs,
    weight,
)
from labrig.synthesis.lft import split_plant
from labrig.synthesis.lmi import lmi_bound
from labrig.synthesis.reference import _regularise, riccati_feasible

# Full-order column of tests/data/compleib/README.md (an LMI solution, 5 digits). AC4's published
# 0.55845 is 2e-3 above what SB10AD and the LMIs both give (0.557291, verified by a controller
# reaching 0.557291): AC4 is checked against SB10AD instead (test_regular_compleib_...).
FULL_ORDER = {
    "AC2": 0.11149, "AC3": 2.9675, "AC7": 0.03787, "AC8": 1.6165, "HE1": 0.07362,
    "HE3": 0.79897, "REA1": 0.86172, "REA2": 1.1341, "DIS2": 0.94741, "DIS4": 0.73146,
    "EB2": 1.7676,
}
PUBLISHED_RTOL = 1e-4  # the published values' 5 digits


def _verified_by_ab13dd(P, ref, ny, nu):
    """The controller's closed loop on P by SLICOT AB13DD (control.linfnorm), independently of
    labrig's hinfnorm; the loop must be stable."""
    closed = lft(P, ref.controller, ny, nu)
    assert np.max(np.linalg.eigvals(closed.A).real) < 0
    return float(control.linfnorm(closed, tol=1e-10)[0])


@pytest.mark.parametrize("name", sorted(FULL_ORDER))
def test_compleib_full_order_bound_and_verified_controller(name):
    P, ny, nu = load_compleib(name)
    ref = hinfsyn_reference(P, ny, nu)
    published = FULL_ORDER[name]
    # the bound: the published optimum within its digits, never above the verified controller
    assert ref.bound == pytest.approx(published, rel=max(PUBLISHED_RTOL, ref.bound_tol))
    assert ref.bound <= ref.gamma
    # the controller: its closed loop on the original plant has the norm reported (hinfnorm
    # against AB13DD: 1e-6, and 5e-6 on AC8, whose SB10AD closed loop has cond(A) ~ 1e12)
    assert ref.gamma == pytest.approx(_verified_by_ab13dd(P, ref, ny, nu), rel=1e-5)
    assert ref.gamma == pytest.approx(published, rel=2e-4)


def test_routes_on_compleib():
    """Singular problems (D12 or D21 rank deficient) take the LMI route; AC8, regular, the exact
    Riccati bisection."""
    P, ny, nu = load_compleib("HE1")  # D21 = 0
    assert hinfsyn_reference(P, ny, nu).method == "lmi"
    P, ny, nu = load_compleib("AC8")
    ref = hinfsyn_reference(P, ny, nu)
    assert ref.method == "riccati" and ref.regularization == 0.0


def test_regular_compleib_problems_agree_with_sb10ad():
    """AC4 and AC8 meet SB10AD's rank conditions: SB10AD's optimal level, the LMI bound and the
    exact Riccati bisection agree."""
    for name in ("AC4", "AC8"):
        P, ny, nu = load_compleib(name)
        _, _, gamma_sb10ad, _ = control.hinfsyn(P, ny, nu)
        lmi = lmi_bound(split_plant(P, ny, nu))
        assert lmi.gamma == pytest.approx(gamma_sb10ad, rel=1e-4)
        exact = hinfsyn_reference(P, ny, nu, method="riccati")
        assert exact.regularization == 0.0
        assert exact.bound == pytest.approx(gamma_sb10ad, rel=1e-5)


def _random_regular_plant(seed, n=5, nw=3, nu=2, nz=3, ny=2):
    """A random plant meeting SB10AD's rank conditions (D12, D21 of full rank, D11 != 0), open
    loop stable or unstable."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A -= (np.max(np.linalg.eigvals(A).real) + rng.uniform(-0.5, 0.5)) * np.eye(n)
    B = rng.standard_normal((n, nw + nu))
    C = rng.standard_normal((nz + ny, n))
    D = np.zeros((nz + ny, nw + nu))
    D[nz - nu : nz, nw:] = rng.uniform(0.5, 2.0) * np.eye(nu)
    D[nz:, nw - ny : nw] = rng.uniform(0.5, 2.0) * np.eye(ny)
    D[:nz, :nw] += 0.3 * rng.standard_normal((nz, nw))
    return control.ss(A, B, C, D), ny, nu


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lmi_bound_matches_sb10ad_on_random_regular_plants(seed):
    P, ny, nu = _random_regular_plant(seed)
    _, _, gamma_sb10ad, _ = control.hinfsyn(P, ny, nu)
    lmi = lmi_bound(split_plant(P, ny, nu))
    assert lmi.gamma == pytest.approx(gamma_sb10ad, rel=1e-4)
    assert lmi.tol < 1e-4


@pytest.mark.parametrize(("a", "rho"), [(-1.0, 1.0), (-2.0, 0.5), (1.0, 1.0), (0.5, 0.3)])
def test_singular_state_feedback_problem_has_its_analytic_optimum(a, rho):
    """``x' = a x + w + u``, ``z = [x; rho u]``, ``y = x`` (noise free: D21 = 0, singular). The
    state-feedback Riccati equation ``2 a X - X^2 (1/rho^2 - 1/gamma^2) + 1 = 0`` has a
    stabilising solution X >= 0 exactly for gamma > 1/sqrt(a^2 + 1/rho^2) when a < 0, and for
    gamma > rho when a >= 0 (an infimum no controller attains)."""
    P = control.ss([[a]], [[1.0, 1.0]], [[1.0], [0.0], [1.0]], [[0, 0], [0, rho], [0, 0]])
    optimum = 1.0 / np.sqrt(a * a + 1.0 / rho**2) if a < 0 else rho
    ref = hinfsyn_reference(P, 1, 1)
    assert ref.method == "lmi"
    assert ref.bound == pytest.approx(optimum, rel=max(1e-4, ref.bound_tol))
    assert ref.bound_tol < 1e-3
    assert optimum * (1 - 1e-6) <= ref.gamma <= optimum * (1 + 1e-3)
    assert ref.gamma == pytest.approx(_verified_by_ab13dd(P, ref, 1, 1), rel=1e-6)


def test_lightly_damped_fem_beam_lmi_and_exact_riccati_agree():
    """The shipped beam FEM (3 modes, lightly damped, poles from 0.6 to 790 rad/s) with the lab's
    weight on the sensor, an effort penalty and sensor noise: a regular plant. The scaled LMI
    bound and the exact two-Riccati bisection, two independent characterisations, agree."""
    path = Path(__file__).resolve().parents[1] / "calibrations" / "beam.toml"
    table = tomllib.loads(path.read_text())["plant"]
    table = dict(table, reduction=dict(table.get("reduction") or {}, n_modes=3))
    G = plant_from_calibration(table, path)
    aug = augmented_plant(G, ["act1", "act2"], ["sensor"], {"sensor": performance_weight()},
                          disturbances=["act1"], control_penalty={"act1": 0.01, "act2": 0.01},
                          noise=1e-3)
    P, ny, nu = aug.P, aug.nmeas, aug.ncon
    exact = hinfsyn_reference(P, ny, nu, method="riccati")
    assert exact.regularization == 0.0
    D = np.array(P.D)
    D[-ny:, -nu:] = 0.0  # the LMIs do not depend on D22 (a loop transformation)
    lmi = lmi_bound(split_plant(control.ss(P.A, P.B, P.C, D), ny, nu))
    assert lmi.gamma == pytest.approx(exact.bound, rel=1e-5)
    assert exact.bound <= exact.gamma <= exact.bound * (1 + 2e-3)
    assert exact.gamma == pytest.approx(_verified_by_ab13dd(P, exact, ny, nu), rel=1e-5)


def test_plate_fem_bound_against_lmi_and_a_structured_law():
    """The plate FEM (12 x 12 mesh, 4 modes, a force disturbance, 25 patch pairs) with the lab's
    weight: B2 ~ 1e-3 and C2 ~ 300, where the unscaled Riccati test accepted levels 7 % below the
    optimum. The bound agrees with the LMI bound, its controller comes within 1e-4 of it, and a
    stabilising decentralized law ``u_i = -p s/(s + fc) y_i`` that damps the plate (norm below the
    open loop's) stays above it."""
    G = plate(n_x=12, n_y=12).state_space(4, forces={"f": (0.30, 0.34)})
    actuators = [f"act{i:02d}" for i in range(1, 26)]
    sensors = [f"sen{i:02d}" for i in range(1, 26)]
    aug = augmented_plant(G, actuators, sensors, {"sen13": performance_weight()},
                          disturbances=["f"], control_penalty={a: 0.01 for a in actuators},
                          noise=1e-3)
    P, ny, nu = aug.P, aug.nmeas, aug.ncon
    ref = hinfsyn_reference(P, ny, nu)
    assert ref.method == "riccati" and ref.regularization == 0.0
    assert lmi_bound(split_plant(P, ny, nu)).gamma == pytest.approx(ref.bound, rel=1e-5)
    assert ref.bound <= ref.gamma <= ref.bound * (1 + 1e-4)
    assert ref.gamma == pytest.approx(_verified_by_ab13dd(P, ref, ny, nu), rel=1e-5)
    block = Decentralized(LocalBlock(), 25)
    closed = lft(P, block.statespace(block.pack(p=1000.0, fc=10.0)), ny, nu)
    assert np.max(np.linalg.eigvals(closed.A).real) < 0
    open_loop = lft(P, block.statespace(block.pack(p=0.0, fc=10.0)), ny, nu)
    assert ref.bound < hinfnorm(closed)[0] < hinfnorm(open_loop)[0]


def test_sb10ad_route_and_riccati_route_agree():
    """A plant meeting SB10AD's rank conditions: SB10AD and the exact bisection give the same
    bound and verified level."""
    rng = np.random.default_rng(1)
    n, nw, nu, nz, ny = 3, 2, 1, 2, 1
    D = np.zeros((nz + ny, nw + nu))
    D[nz - 1, nw:] = 1.0  # D12 full column rank
    D[nz:, nw - 1] = 1.0  # D21 full row rank
    P = control.ss(rng.standard_normal((n, n)) - np.eye(n), rng.standard_normal((n, nw + nu)),
                   rng.standard_normal((nz + ny, n)), D)
    a = hinfsyn_reference(P, ny, nu, method="sb10ad")
    b = hinfsyn_reference(P, ny, nu)
    assert a.method == "sb10ad" and b.method == "riccati" and b.regularization == 0.0
    assert a.bound == pytest.approx(b.bound, rel=1e-5)
    assert a.gamma == pytest.approx(b.gamma, rel=1e-4)
    for r in (a, b):
        assert r.gamma == pytest.approx(hinfnorm(lft(P, r.controller, ny, nu))[0], rel=1e-9)
        assert r.bound <= r.gamma * (1 + r.bound_tol)


def test_exact_riccati_bound_is_a_rejected_level():
    """On a regular plant the bisection's bound is a level the (necessary and sufficient)
    two-Riccati test rejects, and a level just above it is accepted."""
    P, ny, nu = load_compleib("EB2")
    ref = hinfsyn_reference(P, ny, nu, method="riccati")
    parts = split_plant(P, ny, nu)
    assert not riccati_feasible(parts, ref.bound)
    assert riccati_feasible(parts, ref.bound * (1 + 3 * ref.bound_tol))


def test_riccati_test_brackets_the_level():
    P, ny, nu = load_compleib("HE1")
    ref = hinfsyn_reference(P, ny, nu, method="riccati")
    assert ref.regularization > 0  # singular: the regularised route
    parts = split_plant(_regularise(P, ny, nu, ref.regularization), ny, nu)
    assert riccati_feasible(parts, ref.gamma_reported * 1.001)
    assert not riccati_feasible(parts, ref.gamma_reported * 0.999)
    assert ref.bound <= ref.gamma


def _max_eig_relative(M):
    return float(np.linalg.eigvalsh(0.5 * (M + M.T)).max()) / max(1.0, float(np.abs(M).max()))


@pytest.mark.parametrize("name", ["AC2", "HE3", "EB2"])
def test_lmi_solution_satisfies_the_lmis_on_the_original_plant(name):
    """The returned R, S (mapped back from the scaled coordinates) satisfy the Gahinet-Apkarian
    LMIs of the plant as given, strictly at a level 0.1 % above the optimum."""
    P, ny, nu = load_compleib(name)
    p = split_plant(P, ny, nu)
    res = lmi_bound(p)
    R, S, g = res.R, res.S, res.gamma * 1.001
    (n, nw, _, nz, _) = p.sizes
    NR = scipy.linalg.null_space(np.hstack([p.B2.T, p.D12.T]))
    NS = scipy.linalg.null_space(np.hstack([p.C2, p.D21]))
    M1 = np.block([[p.A @ R + R @ p.A.T, R @ p.C1.T, p.B1],
                   [p.C1 @ R, -g * np.eye(nz), p.D11],
                   [p.B1.T, p.D11.T, -g * np.eye(nw)]])
    W1 = scipy.linalg.block_diag(NR, np.eye(nw))
    M2 = np.block([[S @ p.A + p.A.T @ S, S @ p.B1, p.C1.T],
                   [p.B1.T @ S, -g * np.eye(nw), p.D11.T],
                   [p.C1, p.D11, -g * np.eye(nz)]])
    W2 = scipy.linalg.block_diag(NS, np.eye(nz))
    assert _max_eig_relative(W1.T @ M1 @ W1) < -1e-10
    assert _max_eig_relative(W2.T @ M2 @ W2) < -1e-10
    assert _max_eig_relative(-np.block([[R, np.eye(n)], [np.eye(n), S]])) < 1e-9


def test_lmi_bound_argument_errors():
    P, ny, nu = load_compleib("AC2")
    with pytest.raises(ValueError, match="passes"):
        lmi_bound(split_plant(P, ny, nu), passes=0)
    Pd = control.ss(P.A * 0.01, P.B, P.C, P.D, 0.1)
    with pytest.raises(ValueError, match="continuous"):
        lmi_bound(split_plant(Pd, ny, nu))


def test_bad_method_is_rejected():
    P, ny, nu = load_compleib("AC2")
    with pytest.raises(ValueError, match="method"):
        hinfsyn_reference(P, ny, nu, method="bogus")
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
