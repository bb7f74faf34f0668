"""H-infinity norm (labrig.synthesis.hinfnorm) against SLICOT AB13DD (control.linfnorm), numpy's
SVD and finite differences."""

from __future__ import annotations

import importlib
import math
import warnings

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
from hypothesis import given, settings
from hypothesis import strategies as st

import labrig.blas
from labrig.blas import blas_thread_counts, one_blas_thread
from labrig.synthesis.hinfnorm import (
    FrequencyResponse,
    freqresp,
    hinfnorm,
    peak_singular_vectors,
    sigma_max_derivative,
    sigma_max_gradient,
)
from labrig.synthesis.testsystems import beam_closed_loop, modal_system


def random_stable(rng: np.random.Generator, n: int, p: int, m: int, discrete: bool,
                  with_d: bool) -> control.StateSpace:
    """Random stable system: real and complex poles (damping 0.5 % to 100 %) in a random,
    moderately conditioned basis; discretised by zero-order hold when ``discrete``."""
    blocks = []
    k = 0
    while k < n:
        if k + 1 < n and rng.random() < 0.7:
            wn, z = 10 ** rng.uniform(-1, 1.5), 10 ** rng.uniform(-2.3, 0)
            blocks.append(np.array([[-z * wn, wn * np.sqrt(1 - z * z)],
                                    [-wn * np.sqrt(1 - z * z), -z * wn]]))
            k += 2
        else:
            blocks.append(np.array([[-(10 ** rng.uniform(-1, 1.5))]]))
            k += 1
    T = np.eye(n) + 0.4 * rng.standard_normal((n, n)) / np.sqrt(n)
    A = T @ scipy.linalg.block_diag(*blocks) @ np.linalg.inv(T)
    B = rng.standard_normal((n, m))
    C = rng.standard_normal((p, n))
    D = rng.standard_normal((p, m)) if with_d else np.zeros((p, m))
    sys = control.ss(A, B, C, D)
    if discrete:
        sys = control.c2d(sys, float(rng.uniform(0.01, 0.5)))
    return sys


def ab13dd(sys: control.StateSpace, tol: float) -> tuple[float, float]:
    """The reference: ``control.linfnorm`` (SLICOT AB13DD), with OpenBLAS (slycot's own copy too)
    on one thread (its many small threaded BLAS calls run 20x slower on a busy two-core machine)."""
    with one_blas_thread():
        gamma, omega = control.linfnorm(sys, tol)
    return float(gamma), float(omega)


def rel(a: float, b: float) -> float:
    return abs(a - b) / max(abs(b), 1e-300)


# ----------------------------------------------------------------------------------------------
# accuracy against AB13DD


@pytest.mark.parametrize("discrete", [False, True])
@pytest.mark.parametrize("with_d", [False, True])
def test_random_systems_match_ab13dd(discrete: bool, with_d: bool) -> None:
    rng = np.random.default_rng(11 + 2 * discrete + with_d)
    for _ in range(40):
        n, p, m = (int(x) for x in rng.integers(1, [15, 5, 5]))
        sys = random_stable(rng, n, p, m, discrete, with_d)
        ref, _ = ab13dd(sys, 1e-11)
        gamma, omega = hinfnorm(sys)
        assert rel(gamma, ref) <= 1e-6, (n, p, m)
        # the returned value is attained at the returned frequency
        assert rel(float(FrequencyResponse(sys).sigma_max(omega)[0]), gamma) <= 1e-12


@pytest.mark.parametrize("n_states,n_io", [(40, 3), (120, 10), (200, 25)])
def test_lightly_damped_modal_systems_match_ab13dd(n_states: int, n_io: int) -> None:
    rng = np.random.default_rng(n_states)
    sys = modal_system(n_states, n_io, n_io, rng, with_d=n_states == 120)
    ref, wref = ab13dd(sys, 1e-11)
    gamma, omega = hinfnorm(sys)
    assert rel(gamma, ref) <= 1e-6
    assert rel(omega, wref) <= 1e-4


@pytest.mark.slow
def test_modal_system_400_states_matches_ab13dd() -> None:
    rng = np.random.default_rng(400)
    sys = modal_system(400, 25, 25, rng, damping_ratio=(0.001, 0.02))
    ref, _ = ab13dd(sys, 1e-10)
    gamma, _ = hinfnorm(sys)
    assert rel(gamma, ref) <= 1e-6


def tustin_equivalent(sys: control.StateSpace) -> control.StateSpace:
    """Continuous system ``G_c(s) = G_d((1 + s) / (1 - s))``, which has the same H-infinity
    norm: an independent continuous-time reference for discrete systems."""
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    M = np.linalg.inv(A + np.eye(A.shape[0]))
    return control.ss(M @ (A - np.eye(A.shape[0])), np.sqrt(2) * M @ B, np.sqrt(2) * C @ M,
                      D - C @ M @ B)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 24),
    p=st.integers(1, 5),
    m=st.integers(1, 5),
    discrete=st.booleans(),
    with_d=st.booleans(),
)
def test_random_systems_property(seed: int, n: int, p: int, m: int, discrete: bool,
                                 with_d: bool) -> None:
    rng = np.random.default_rng(seed)
    sys = random_stable(rng, n, p, m, discrete, with_d)
    ref, _ = ab13dd(sys, 1e-11)
    gamma, omega = hinfnorm(sys)
    assert rel(gamma, ref) <= 1e-6
    if math.isfinite(omega):
        assert rel(float(FrequencyResponse(sys).sigma_max(omega)[0]), gamma) <= 1e-12


def test_lightly_damped_discrete_system_against_tustin_reference() -> None:
    # at 10 kHz sampling the poles sit at |z| ~ 0.9999, where AB13DD on the discrete model loses
    # digits; the same norm computed by AB13DD on the Tustin equivalent is the tight reference
    rng = np.random.default_rng(12)
    sys = control.c2d(modal_system(80, 6, 6, rng), 1e-4)
    ref, _ = ab13dd(tustin_equivalent(sys), 1e-12)
    gamma, omega = hinfnorm(sys)
    assert rel(gamma, ref) <= 1e-7
    assert rel(float(FrequencyResponse(sys).sigma_max(omega)[0]), gamma) <= 1e-12
    direct, _ = ab13dd(sys, 1e-12)
    assert gamma >= direct * (1 - 1e-9)  # never below what AB13DD found on the unit circle


def test_discrete_delay_poles_at_zero_and_negative_real_poles() -> None:
    # one sample of latency on a lightly damped discrete mode (poles at z = 0) and a pole on the
    # negative real axis: no warnings (log z of those poles), AB13DD's value, with a warm start too
    rng = np.random.default_rng(12)
    mode = control.c2d(modal_system(4, 1, 1, rng), 1e-3)
    A = scipy.linalg.block_diag(np.asarray(mode.A), [[0.0]], [[-0.6]])
    A[:4, 4:5] = np.asarray(mode.B)  # the mode is driven by the delayed input
    B = np.vstack((np.zeros((4, 1)), [[1.0]], [[0.2]]))
    C = np.hstack((np.asarray(mode.C), [[0.0, 1.0]]))
    delayed = control.ss(A, B, C, [[0.0]], 1e-3)
    ref, _ = ab13dd(delayed, 1e-11)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gamma, omega = hinfnorm(delayed)
        assert rel(gamma, ref) <= 1e-6
        assert rel(hinfnorm(delayed, omega0=omega)[0], ref) <= 1e-6


def test_discrete_mode_near_nyquist() -> None:
    dt = 1e-3
    w = 0.99 * math.pi / dt
    cont = control.ss(control.tf([w * w], [1.0, 2 * 0.005 * w, w * w]))
    sys = control.c2d(cont + control.ss(control.tf([1.0], [1.0, 1.0, 2500.0])), dt)
    ref, _ = ab13dd(tustin_equivalent(sys), 1e-12)
    gamma, omega = hinfnorm(sys)
    assert rel(gamma, ref) <= 1e-8
    assert 0.9 * math.pi / dt < omega <= math.pi / dt


def pole_near_nyquist(seed: int, cond: float, n: int = 41, dt: float = 1e-3) -> control.StateSpace:
    """A discrete 2 x 2 system peaking at z = -1: a real pole at -0.995 and 20 pairs at radii
    0.9-0.99, in a modal basis of condition number ``cond`` (a non-normal closed loop), so that
    G(-1) evaluated from the modal factors and from the LU factors of A + I (the bilinear
    transform's D) differ by ~cond^2 eps."""
    rng = np.random.default_rng(seed)
    k = (n - 1) // 2
    radius, angle = rng.uniform(0.9, 0.99, k), rng.uniform(0.1, 2.5, k)
    pairs = [r * np.array([[math.cos(t), math.sin(t)], [-math.sin(t), math.cos(t)]])
             for r, t in zip(radius, angle, strict=True)]
    modal = scipy.linalg.block_diag([[-0.995]], *pairs)
    U = np.linalg.qr(rng.standard_normal((n, n)))[0]
    W = np.linalg.qr(rng.standard_normal((n, n)))[0]
    V = (U * np.geomspace(1.0, 1.0 / cond, n)) @ W.T
    return control.ss(V @ modal @ np.linalg.inv(V), rng.standard_normal((n, 2)),
                      rng.standard_normal((2, n)), 0.1 * rng.standard_normal((2, 2)), dt)


def delay_chain(taps: np.ndarray, dt: float = 1e-3) -> control.StateSpace:
    """FIR filter ``sum_k taps[k] z^-k`` as a chain of ``len(taps) - 1`` delays (poles at 0)."""
    n = len(taps) - 1
    return control.ss(np.eye(n, k=-1), np.eye(n, 1), np.asarray(taps[1:], float)[None, :],
                      [[taps[0]]], dt)


def all_pass_chain(poles: np.ndarray, dt: float = 1e-3) -> control.StateSpace:
    """Product of first-order all-pass sections ``(1 - a z) / (z - a)``: |G| = 1 at every
    frequency (its peak is everywhere, the Nyquist frequency included)."""
    A, B, C, D = np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.ones((1, 1))
    for a in poles:  # -a + (1 - a^2) / (z - a) after the sections so far
        n = A.shape[0]
        A = np.block([[A, np.zeros((n, 1))], [C, np.array([[a]])]])
        B = np.vstack((B, D))
        C = np.hstack((-a * C, np.array([[1.0 - a * a]])))
        D = -a * D
    return control.ss(A, B, C, D, dt)


def hidden_gain(dt: float = 1e-3) -> control.StateSpace:
    """A pure 2 x 2 gain behind 40 states: 20 driven by the inputs but unseen, 20 seen but not
    driven (G(z) = D at every z; the bilinear transform's D is D again)."""
    rng = np.random.default_rng(8)
    A = scipy.linalg.block_diag(*(0.95 * np.eye(20) + 0.01 * rng.standard_normal((20, 20))
                                  for _ in range(2)))
    B = np.vstack((rng.standard_normal((20, 2)), np.zeros((20, 2))))
    C = np.hstack((np.zeros((2, 20)), rng.standard_normal((2, 20))))
    return control.ss(A, B, C, [[2.0, 0.5], [-0.3, 1.0]], dt)


NYQUIST_PEAKS = {
    # the level test at peak (1 + tol) failed here for tol = 1e-10 and 1e-12 before (G(-1) by
    # the LU factors above the modal value by 9e-10 and 7e-9 relative): "Matrix is not
    # positive definite"; seed 3's is below it
    "pole near z = -1, seed 0": (pole_near_nyquist(0, 1e4), None, True),
    "pole near z = -1, seed 1": (pole_near_nyquist(1, 1e4), None, True),
    "pole near z = -1, seed 3": (pole_near_nyquist(3, 1e4), None, True),
    # 40 delays with alternating taps: G(-1) = sum |taps| = 24.6 exactly
    "alternating delay chain": (
        delay_chain((-1.0) ** np.arange(41) * np.linspace(1.0, 0.2, 41)), 24.6, True),
    # flat responses: |G| = 1 (a delay, an all-pass) or sigma_max(D) everywhere
    "40 delays": (delay_chain(np.eye(41)[-1]), 1.0, False),
    "all-pass chain": (all_pass_chain(np.linspace(-0.9, 0.9, 40)), 1.0, False),
    "pure gain behind 40 states": (
        hidden_gain(), float(np.linalg.norm([[2.0, 0.5], [-0.3, 1.0]], 2)), False),
}


@pytest.mark.parametrize("case", NYQUIST_PEAKS)
def test_discrete_peak_at_nyquist_matches_ab13dd(case: str) -> None:
    sys, exact, at_nyquist = NYQUIST_PEAKS[case]
    ref, _ = ab13dd(sys, 1e-12)
    if exact is not None:
        assert rel(ref, exact) <= 1e-9
    nyquist = math.pi / sys.dt
    for tol in (1e-8, 1e-10, 1e-12):
        for omega0 in (None, [10.0, nyquist]):
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                gamma, omega = hinfnorm(sys, tol, omega0)
            assert rel(gamma, ref) <= 1e-8, (tol, omega0)
            assert 0.0 <= omega <= nyquist
            if at_nyquist:
                assert omega == pytest.approx(nyquist, rel=1e-6)
            # attained at omega (control's own evaluation of G, within the rounding of G there)
            value = np.linalg.norm(np.asarray(sys(np.exp(1j * omega * sys.dt))).reshape(
                sys.noutputs, sys.ninputs), 2)
            assert rel(gamma, value) <= 1e-8


def test_discrete_modal_system_matches_ab13dd() -> None:
    rng = np.random.default_rng(5)
    sys = control.c2d(modal_system(60, 4, 4, rng, frequency_rad_s=(50.0, 3000.0)), 1e-3)
    ref, wref = ab13dd(sys, 1e-11)
    gamma, omega = hinfnorm(sys)
    assert rel(gamma, ref) <= 1e-6
    assert rel(omega, wref) <= 1e-4
    assert 0.0 <= omega <= math.pi / 1e-3


# ----------------------------------------------------------------------------------------------
# properties and special cases


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    scale=st.floats(1e-3, 1e3) | st.floats(-1e3, -1e-3),
    discrete=st.booleans(),
)
def test_norm_is_absolutely_homogeneous(seed: int, scale: float, discrete: bool) -> None:
    rng = np.random.default_rng(seed)
    sys = random_stable(rng, int(rng.integers(1, 10)), 2, 3, discrete, bool(rng.integers(2)))
    gamma, _ = hinfnorm(sys)
    gamma_scaled, _ = hinfnorm(scale * sys)
    assert rel(gamma_scaled, abs(scale) * gamma) <= 1e-7


def test_unstable_system_is_infinite() -> None:
    sys = control.ss([[0.0, 1.0], [-4.0, 0.1]], [[0.0], [1.0]], [[1.0, 0.0]], [[0.0]])
    gamma, omega = hinfnorm(sys)
    assert gamma == math.inf
    assert omega == pytest.approx(math.sqrt(4.0 - 0.0025), rel=1e-9)
    integrator = control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]])
    assert hinfnorm(integrator)[0] == math.inf
    assert hinfnorm(control.ss([[1.01]], [[1.0]], [[1.0]], [[0.0]], 0.1))[0] == math.inf


def test_static_gain_and_zero_input_or_output() -> None:
    D = np.array([[1.0, 2.0], [0.0, -1.0]])
    assert hinfnorm(control.ss([], [], [], D))[0] == pytest.approx(np.linalg.norm(D, 2))
    A = np.diag([-1.0, -2.0])
    assert hinfnorm(control.ss(A, np.zeros((2, 1)), [[1.0, 1.0]], [[0.5]]))[0] == 0.5
    assert hinfnorm(control.ss(A, [[1.0], [1.0]], np.zeros((1, 2)), [[0.0]]))[0] == 0.0


def test_peak_at_zero_and_at_infinity() -> None:
    # 1/(s + 1) peaks at w = 0; (s + 0.1)/(s + 1) = 1 - 0.9/(s + 1) increases to 1 at infinity
    gamma, omega = hinfnorm(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]))
    assert (gamma, omega) == (pytest.approx(1.0, rel=1e-12), 0.0)
    gamma, omega = hinfnorm(control.ss([[-1.0]], [[1.0]], [[-0.9]], [[1.0]]))
    assert gamma == pytest.approx(1.0, rel=1e-12)
    assert omega == math.inf


@pytest.mark.parametrize("dt", [0.0, 0.05])
def test_band_pass_of_real_poles(dt: float) -> None:
    # s / (s + 1)^2 vanishes at w = 0, the only imaginary part of its poles; peak 1/2 at w = 1
    sys = control.ss(control.tf([1.0, 0.0], [1.0, 2.0, 1.0]))
    if dt:
        sys = control.c2d(sys, dt)
    ref, wref = ab13dd(sys, 1e-12)
    gamma, omega = hinfnorm(sys)
    assert rel(gamma, ref) <= 1e-9
    assert omega == pytest.approx(wref, rel=1e-4)


def test_nearly_unstable_pole() -> None:
    zeta = 1e-7
    sys = control.ss(control.tf([1.0], [1.0, 2 * zeta, 1.0]))
    gamma, omega = hinfnorm(sys)
    exact = 1.0 / (2 * zeta * math.sqrt(1 - zeta**2))
    assert rel(gamma, exact) <= 1e-6
    assert omega == pytest.approx(math.sqrt(1 - 2 * zeta**2), rel=1e-9)


def test_warm_start_gives_the_same_answer() -> None:
    rng = np.random.default_rng(3)
    sys = modal_system(80, 4, 4, rng)
    gamma, omega = hinfnorm(sys)
    for w0 in (omega, omega * 1.001, [10.0, omega, 2000.0], 1234.5, math.inf, [math.nan]):
        g2, w2 = hinfnorm(sys, omega0=w0)
        assert rel(g2, gamma) <= 1e-8
        assert rel(w2, omega) <= 1e-5


def test_highest_peak_not_at_the_least_damped_mode() -> None:
    # mode 1: 0.1 % damping, small residue (peak 5); mode 2: 2 % damping, large residue (peak 50)
    w1, w2, z1, z2 = 10.0, 300.0, 0.001, 0.02
    A = np.zeros((4, 4))
    A[0:2, 0:2] = [[0.0, 1.0], [-(w1**2), -2 * z1 * w1]]
    A[2:4, 2:4] = [[0.0, 1.0], [-(w2**2), -2 * z2 * w2]]
    B = np.array([[0.0], [1.0], [0.0], [1.0]])
    C = np.array([[5.0 * 2 * z1 * w1**2, 0.0, 50.0 * 2 * z2 * w2**2, 0.0]])
    sys = control.ss(A, B, C, [[0.0]])
    ref, wref = ab13dd(sys, 1e-12)
    gamma, omega = hinfnorm(sys)
    assert rel(gamma, ref) <= 1e-8
    assert omega == pytest.approx(wref, rel=1e-4)
    assert abs(omega - w2) < abs(omega - w1)
    # a warm start at the wrong (least damped) mode must not fool the certification
    assert rel(hinfnorm(sys, omega0=w1)[0], ref) <= 1e-8


def test_certification_finds_a_peak_the_candidates_missed(monkeypatch: pytest.MonkeyPatch) -> None:
    # keep only the single most promising pole frequency as a start: the Hamiltonian level test
    # must then find the real peak (Bruinsma-Steinbuch iteration), on both eigenvalue routes
    # the package re-exports the function under the module's name: fetch the module itself
    module = importlib.import_module("labrig.synthesis.hinfnorm")
    monkeypatch.setattr(module, "_MAX_POLE_CANDIDATES", 1)
    rng = np.random.default_rng(31)
    for n_states in (20, 60):
        k = n_states // 2
        wn = np.linspace(100.0, 1000.0, k)
        zeta = np.full(k, 0.01)
        zeta[0] = 0.0005  # the least damped mode: highest isolated estimate, not the norm
        A = scipy.linalg.block_diag(*[np.array([[0.0, 1.0], [-w**2, -2 * z * w]])
                                      for w, z in zip(wn, zeta, strict=True)])
        B = np.zeros((2 * k, 2))
        B[1::2] = rng.uniform(0.5, 1.0, (k, 2))
        C = np.zeros((2, 2 * k))
        C[:, 0::2] = rng.uniform(0.5, 1.0, (2, k)) * wn**2
        C[:, 0] *= 0.01  # small residue: isolated estimate ~ 0.01 / 0.0005 = 20 x baseline
        C[:, 2 * (k // 2)] *= 40.0  # a mid-band mode with 40 x residue, 1 % damping: the peak
        sys = control.ss(A, B, C, np.zeros((2, 2)))
        ref, wref = ab13dd(sys, 1e-12)
        gamma, omega = hinfnorm(sys)
        assert rel(gamma, ref) <= 1e-8
        assert omega == pytest.approx(wref, rel=1e-4)
        assert abs(omega - wn[k // 2]) < abs(omega - wn[0])


def test_hamiltonian_eigenvalue_routes_agree() -> None:
    # the squared (isotropic Arnoldi) route and the dense route give the same eigenvalues as
    # numpy on the explicit Hamiltonian
    from labrig.synthesis._hamiltonian import Hamiltonian, balance, dense_hamiltonian

    rng = np.random.default_rng(2)
    for with_d in (False, True):
        sys = modal_system(80, 4, 3, rng, with_d=with_d)
        A, B, C = balance(np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C))
        D = np.asarray(sys.D)
        gamma = 0.5 * (hinfnorm(sys)[0] + np.linalg.norm(np.asarray(sys.D), 2))
        H = dense_hamiltonian(A, B, C, D, gamma)
        ham = Hamiltonian(A, B, C, D, gamma)  # scaled by a symplectic similarity
        Hs = ham.dense()
        w = rng.standard_normal(160)
        np.testing.assert_allclose(ham.matvec(w), Hs @ w, rtol=1e-10,
                                   atol=1e-12 * np.abs(Hs @ w).max())
        lam = np.linalg.eigvals(H)
        scale = np.abs(lam).max()
        assert spectral_distance(np.linalg.eigvals(Hs), lam) <= 1e-10 * scale
        mu = lam[lam.imag > 0] ** 2  # one of each +-lambda (no real ones here)
        assert spectral_distance(ham.squared_eigvals(), mu) <= 1e-10 * scale**2


@pytest.mark.parametrize("kind", ["modal", "modal_d", "random_d", "discrete"])
def test_squared_eigenvalues_against_dense_eigenvalues(kind: str) -> None:
    # the isotropic Arnoldi with selective reorthogonalisation, against numpy's eigenvalues of the
    # 2n x 2n Hamiltonian squared, below, at and above the norm
    from labrig.synthesis._hamiltonian import Hamiltonian, balance

    rng = np.random.default_rng({"modal": 5, "modal_d": 10, "random_d": 8, "discrete": 8}[kind])
    if kind == "modal":
        sys = modal_system(120, 25, 25, rng)
    elif kind == "modal_d":
        # on this one, skipping the second Gram-Schmidt pass when the first cancels less than
        # 3/4 of the vector (a selective reorthogonalisation) left errors of 1e-2 ||H||^2
        sys = modal_system(120, 5, 3, rng, damping_ratio=(0.001, 0.05), with_d=True)
    elif kind == "random_d":
        sys = random_stable(rng, 60, 4, 3, False, True)
    else:
        sys = control.c2d(modal_system(60, 10, 10, rng), 1e-4)
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    gamma = hinfnorm(sys)[0]
    if sys.dt:
        hin = importlib.import_module("labrig.synthesis.hinfnorm")
        A, B, C, D = hin._bilinear(A, B, C, D)
    A, B, C = balance(A, B, C)
    d_norm = float(np.linalg.norm(D, 2))
    for level, err in ((d_norm + 0.7 * (gamma - d_norm), 1e-13), (gamma * (1 + 1e-8), 1e-11),
                       (1.5 * gamma, 1e-13)):
        # next to the norm, the eigenvalues near the axis come in close, ill-conditioned pairs
        ham = Hamiltonian(A, B, C, D, level)
        H = ham.dense()
        W = ham.squared()  # from its blocks for the real modal forms without D
        assert np.abs(W - H @ H).max() <= 1e-14 * np.abs(W).max()
        lam = np.linalg.eigvals(H)
        mu = ham.squared_eigvals()
        # each mu is a double eigenvalue of H^2: match it twice against lam^2
        d = np.abs(np.concatenate((mu, mu))[:, None] - (lam**2)[None, :])
        rows, cols = scipy.optimize.linear_sum_assignment(d)
        assert d[rows, cols].max() <= err * ham.norm_estimate() ** 2


def test_repeated_uncoupled_modes_restart_the_arnoldi_process() -> None:
    # 20 identical uncoupled modes (a symmetric structure's repeated frequencies): every eigenvalue
    # of H^2 has multiplicity 20, the Krylov space stops growing after two steps and the process
    # restarts from the complement again and again; the eigenvalues and the norm stay right
    from labrig.synthesis._hamiltonian import Hamiltonian, balance

    block = np.array([[0.0, 1.0], [-400.0, -0.4]])
    A = np.kron(np.eye(20), block)
    B = np.kron(np.eye(20), [[0.0], [1.0]])
    C = np.kron(np.eye(20), [[400.0, 0.0]])
    sys = control.ss(A, B, C, np.zeros((20, 20)))
    ref, _ = ab13dd(sys, 1e-11)
    gamma, _ = hinfnorm(sys)
    assert rel(gamma, ref) <= 1e-8
    Ab, Bb, Cb = balance(A, B, C)
    ham = Hamiltonian(Ab, Bb, Cb, np.zeros((20, 20)), 0.9 * gamma)
    lam = np.linalg.eigvals(ham.dense())
    mu = ham.squared_eigvals()
    d = np.abs(np.concatenate((mu, mu))[:, None] - (lam**2)[None, :])
    rows, cols = scipy.optimize.linear_sum_assignment(d)
    assert d[rows, cols].max() <= 1e-9 * ham.norm_estimate() ** 2


def test_tridiagonal_detection() -> None:
    from labrig.synthesis._hamiltonian import is_tridiagonal

    A = np.diag(np.arange(1.0, 7.0)) + np.diag(np.ones(5), 1) - np.diag(np.ones(5), -1)
    assert is_tridiagonal(A) and is_tridiagonal(np.zeros((6, 6))) and is_tridiagonal(A[:2, :2])
    for i, j in ((0, 2), (5, 3), (0, 5)):
        B = A.copy()
        B[i, j] = 1e-300
        assert not is_tridiagonal(B)


def test_hessenberg_eigenvalues_against_numpy() -> None:
    from labrig.synthesis._hamiltonian import hessenberg_eigvals

    module = importlib.import_module("labrig.synthesis._hamiltonian")
    assert module._DLAHQR is not None and module._DHSEQR is not None  # scipy's LP64 LAPACK
    rng = np.random.default_rng(6)
    for n in (1, 7, 60):
        Hk = np.triu(rng.standard_normal((n, n)), -1)
        lam = np.linalg.eigvals(Hk)
        assert spectral_distance(hessenberg_eigvals(Hk), lam) <= 1e-10 * np.abs(lam).max()
    for n in (100, 300):  # dlahqr up to 256, dhseqr above: a normal matrix, known eigenvalues
        lam = rng.uniform(-2.0, -0.1, n // 2) + 1j * rng.uniform(0.0, 10.0, n // 2)
        blocks = [np.array([[z.real, z.imag], [-z.imag, z.real]]) for z in lam]
        Q = np.linalg.qr(rng.standard_normal((n, n)))[0]
        Hk = scipy.linalg.hessenberg(Q @ scipy.linalg.block_diag(*blocks) @ Q.T)
        exact = np.concatenate((lam, lam.conj()))
        assert spectral_distance(hessenberg_eigvals(Hk), exact) <= 1e-12 * np.abs(exact).max()


def spectral_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Largest distance from an element of either set to the nearest element of the other."""
    d = np.abs(a[:, None] - b[None, :])
    assert a.size == b.size
    return float(max(d.min(axis=0).max(), d.min(axis=1).max()))


def test_level_crossings_are_singular_values() -> None:
    # at every flagged frequency some singular value of G equals the level (no spurious ones on
    # this well-damped system), and every crossing found by a fine sweep is flagged
    from labrig.synthesis._hamiltonian import imaginary_axis_frequencies

    rng = np.random.default_rng(9)
    sys = random_stable(rng, 8, 2, 3, False, True)
    fr = FrequencyResponse(sys)
    gamma = hinfnorm(sys)[0]
    level = 0.5 * (gamma + np.linalg.norm(np.asarray(sys.D), 2))
    A, B, C, D = (np.asarray(M) for M in (sys.A, sys.B, sys.C, sys.D))
    nu = imaginary_axis_frequencies(A, B, C, D, level, float(np.abs(fr.poles).min()))
    assert nu.size > 0
    for w in nu:
        s = np.linalg.svd(fr.response(w)[0], compute_uv=False)
        assert np.min(np.abs(s - level)) <= 1e-8 * level
    grid = np.linspace(0.0, 3.0 * nu.max() + 10.0, 20001)
    above = np.linalg.svd(fr.response(grid), compute_uv=False)[:, 0] > level
    sweep = grid[1:][above[1:] != above[:-1]]
    for w in sweep:
        assert np.min(np.abs(nu - w)) <= 2 * (grid[1] - grid[0])


def test_dense_and_squared_routes_flag_the_same_crossings() -> None:
    from labrig.synthesis._hamiltonian import balance, imaginary_axis_frequencies

    rng = np.random.default_rng(41)
    sys = modal_system(60, 3, 3, rng, with_d=True)
    gamma = hinfnorm(sys)[0]
    A, B, C = balance(np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C))
    D = np.asarray(sys.D)
    min_pole = float(np.abs(np.linalg.eigvals(A)).min())
    d_norm = float(np.linalg.norm(D, 2))
    for level in (d_norm + 0.3 * (gamma - d_norm), d_norm + 0.8 * (gamma - d_norm)):
        dense = imaginary_axis_frequencies(A, B, C, D, level, min_pole, method="dense")
        squared = imaginary_axis_frequencies(A, B, C, D, level, min_pole, method="squared")
        assert dense.size >= 2
        assert dense.size == squared.size
        np.testing.assert_allclose(squared, dense, rtol=1e-9)
    with pytest.raises(ValueError, match="method"):
        imaginary_axis_frequencies(A, B, C, D, gamma, min_pole, method="qz")


def test_bad_arguments() -> None:
    with pytest.raises(TypeError, match="sys"):
        hinfnorm(np.eye(2))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="tol"):
        hinfnorm(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]]), tol=0.0)
    with pytest.raises(ValueError, match="sys.A must have finite entries"):
        hinfnorm(control.ss([[np.nan]], [[1.0]], [[1.0]], [[0.0]]))
    with pytest.raises(ValueError, match="inconsistent shapes"):
        FrequencyResponse.from_arrays(np.eye(2), np.ones((3, 1)), np.ones((1, 2)), np.zeros((1, 1)))


def test_factorisation_reused_from_arrays() -> None:
    rng = np.random.default_rng(23)
    sys = random_stable(rng, 9, 2, 2, False, True)
    fr = FrequencyResponse.from_arrays(sys.A, sys.B, sys.C, sys.D)
    gamma, omega = hinfnorm(fr)
    assert (gamma, omega) == hinfnorm(sys)
    sigma, *_ = sigma_max_gradient(fr, omega)
    assert sigma == pytest.approx(gamma, rel=1e-12)


# ----------------------------------------------------------------------------------------------
# frequency response, singular vectors and gradients


@pytest.mark.parametrize("dt", [0.0, 0.05])
def test_frequency_response_and_peak_vectors_against_numpy(dt: float) -> None:
    rng = np.random.default_rng(8)
    sys = random_stable(rng, 7, 3, 2, False, True)
    if dt:
        sys = control.c2d(sys, dt)
    omega = np.array([0.0, 0.3, 2.0, 17.0])
    G = freqresp(sys, omega)
    for k, w in enumerate(omega):
        s = 1j * w if not dt else np.exp(1j * w * dt)
        direct = sys.C @ np.linalg.solve(s * np.eye(7) - sys.A, sys.B) + sys.D
        np.testing.assert_allclose(G[k], direct, rtol=1e-10, atol=1e-12)
        sigma, u, v = peak_singular_vectors(sys, float(w))
        assert sigma == pytest.approx(np.linalg.svd(direct, compute_uv=False)[0], rel=1e-12)
        np.testing.assert_allclose(direct @ v, sigma * u, rtol=1e-10, atol=1e-12)
        assert np.vdot(u, direct @ v).real == pytest.approx(sigma, rel=1e-12)


def test_closed_form_modal_route_matches_direct_solves() -> None:
    rng = np.random.default_rng(13)
    sys = modal_system(60, 3, 2, rng, with_d=True)
    fr = FrequencyResponse(sys)
    assert fr.modal
    np.testing.assert_allclose(np.sort_complex(fr.poles),
                               np.sort_complex(np.linalg.eigvals(np.asarray(sys.A))), rtol=1e-12)
    w = np.array([0.0, 77.0, 1234.5, 4999.0])
    A, B, C, D = (np.asarray(M) for M in (sys.A, sys.B, sys.C, sys.D))
    for k, G in enumerate(fr.response(w)):
        direct = C @ np.linalg.solve(1j * w[k] * np.eye(60) - A, B) + D
        np.testing.assert_allclose(G, direct, rtol=1e-9, atol=1e-12 * np.abs(direct).max())
    # the gradient partials on this route, against central differences of sigma_max(G(j w))
    sigma, dA, dB, _, _ = sigma_max_gradient(fr, 1234.5)

    def sigma_at(A_: np.ndarray, B_: np.ndarray) -> float:
        return peak_singular_vectors(control.ss(A_, B_, C, D), 1234.5)[0]

    for name, dM, idx in (("A", dA, (21, 20)), ("B", dB, (21, 1))):
        h = 1e-6 * max(abs((A if name == "A" else B)[idx]), 1.0)
        E = np.zeros_like(A if name == "A" else B)
        E[idx] = h
        if name == "A":
            sp, sm = sigma_at(A + E, B), sigma_at(A - E, B)
        else:
            sp, sm = sigma_at(A, B + E), sigma_at(A, B - E)
        assert dM[idx] == pytest.approx((sp - sm) / (2 * h), rel=1e-5)


def test_schur_fallback_for_defective_a() -> None:
    # a Jordan block: the eigenvectors are (numerically) dependent, the Schur route is used
    A = np.array([[-1.0, 1.0, 0.0], [0.0, -1.0, 1.0], [0.0, 0.0, -1.0]])
    sys = control.ss(A, [[0.0], [0.0], [1.0]], [[1.0, 0.0, 0.0]], [[0.0]])
    fr = FrequencyResponse(sys)
    assert not fr.modal
    w = np.array([0.0, 0.5, 3.0])
    np.testing.assert_allclose(fr.response(w)[:, 0, 0], 1.0 / (1j * w + 1.0) ** 3, rtol=1e-12)
    G, dG = fr.response_and_derivative(w)
    np.testing.assert_allclose(dG[:, 0, 0], -3j / (1j * w + 1.0) ** 4, rtol=1e-12)
    assert hinfnorm(sys)[0] == pytest.approx(1.0, rel=1e-10)


@pytest.mark.parametrize("route", ["real_modal", "discrete", "eigenvectors", "schur"])
def test_screened_candidates_reuse_their_response(route: str) -> None:
    # the screening keeps the G it computed for the selected candidates and adds only dG/dw:
    # values and slopes must be those of a full evaluation there (real modal, eigenvector and
    # Schur routes), and the slopes must match finite differences
    hinf = importlib.import_module("labrig.synthesis.hinfnorm")
    rng = np.random.default_rng(7)
    if route == "schur":
        n = 40  # a chain of 40 equal poles: defective, the Schur route
        A = -np.eye(n) + np.diag(np.full(n - 1, 0.5), 1)
        sys = control.ss(A, rng.standard_normal((n, 3)), rng.standard_normal((2, n)),
                         np.zeros((2, 3)))
    else:
        sys = modal_system(60, 4, 3, rng)
        if route == "discrete":
            sys = control.c2d(sys, 1e-4)  # still block diagonal
        elif route == "eigenvectors":
            Q = np.linalg.qr(rng.standard_normal((60, 60)))[0]
            sys = control.ss(Q.T @ sys.A @ Q, Q.T @ sys.B, sys.C @ Q, sys.D)
    fr = FrequencyResponse(sys)
    assert fr.real_modal == (route in ("real_modal", "discrete"))
    assert fr.modal == (route != "schur")
    peak = hinf._Peak(fr, 1e-8)
    top = 3000.0 * 1e-4 if route == "discrete" else 3000.0
    w = np.linspace(0.0, top, 12)[1:]
    sel, f, g, upper = peak.screened_values_and_slopes(w, 0.0)
    assert sel.size == w.size
    f_ref, g_ref = peak.values_and_slopes(w)
    np.testing.assert_allclose(f, f_ref, rtol=1e-13)
    np.testing.assert_allclose(g, g_ref, rtol=1e-10, atol=1e-12 * float(np.abs(g_ref).max()))
    np.testing.assert_allclose(upper, f_ref, rtol=1e-13)
    h = 1e-6 * top
    fd = (peak.values(w + h) - peak.values(w - h)) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-4, atol=1e-6 * float(np.abs(fd).max()))


@pytest.mark.parametrize("n_states", [40, 100])
def test_real_modal_balancing_on_the_diagonals(n_states: int) -> None:
    # the closed-form balancing of a real modal form touches only the three diagonals: it must
    # equal the dense similarity T^-1 A T, leave every 2 x 2 block with |b| = |c|, and keep G
    hinf = importlib.import_module("labrig.synthesis.hinfnorm")
    sys = modal_system(n_states, 3, 2, np.random.default_rng(11))
    A, B, C = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C))
    As, Bs, Cs = hinf._balance_real_modal(A, B, C)
    # the scaling T: from C T on the displacement states, from T^-1 B on the velocity states
    c2, b2 = np.einsum("pk,pk->k", C, C), np.einsum("km,km->k", B, B)
    assert np.all((c2 > 0.0) | (b2 > 0.0))
    t = np.where(c2 > 0.0, np.einsum("pk,pk->k", Cs, C) / np.where(c2 > 0.0, c2, 1.0),
                 b2 / np.where(c2 > 0.0, 1.0, np.einsum("km,km->k", Bs, B)))
    np.testing.assert_allclose(Cs, C * t[None, :], rtol=1e-14)
    np.testing.assert_allclose(As, A * (1.0 / t)[:, None] * t[None, :], rtol=1e-13, atol=0.0)
    np.testing.assert_allclose(Bs * t[:, None], B, rtol=1e-13)
    up, lo = np.diag(As, 1), np.diag(As, -1)
    pair = (up != 0.0) & (lo != 0.0)
    assert pair.sum() == n_states // 2
    np.testing.assert_allclose(np.abs(up[pair]), np.abs(lo[pair]), rtol=1e-14)
    w = np.array([60.0, 700.0, 4000.0])
    np.testing.assert_allclose(
        FrequencyResponse.from_arrays(As, Bs, Cs, sys.D).response(w), freqresp(sys, w),
        rtol=1e-10,
    )


def test_beam_closed_loop_on_the_schur_route() -> None:
    # the beam design's kind of closed loop (27 states, nearly defective A): Schur route, its
    # response, frequency derivative and gradient partials against direct solves, AB13DD's norm
    sys = beam_closed_loop(np.random.default_rng(80))
    assert sys.nstates == 27
    fr = FrequencyResponse(sys)
    assert not fr.modal
    A, B, C, D = (np.asarray(M) for M in (sys.A, sys.B, sys.C, sys.D))
    w = np.array([0.0, 0.37, 1.0, 1.9, 11.0])
    G, dG = fr.response_and_derivative(w)
    for k, wk in enumerate(w):
        # normwise: ||A|| ~ 2e5 against eigenvalues of order 1 costs digits on both sides
        X = np.linalg.solve(1j * wk * np.eye(27) - A, B)
        direct = C @ X + D
        assert np.abs(G[k] - direct).max() <= 1e-7 * np.abs(direct).max()
        direct = -1j * C @ np.linalg.solve(1j * wk * np.eye(27) - A, X)
        assert np.abs(dG[k] - direct).max() <= 1e-7 * np.abs(direct).max()
    ref, wref = ab13dd(sys, 1e-11)
    gamma, omega = hinfnorm(sys)
    assert rel(gamma, ref) <= 1e-6
    assert rel(omega, wref) <= 1e-4
    sigma, dA, dB, dC, _ = sigma_max_gradient(fr, 1.9)

    def sigma_at(A_: np.ndarray) -> float:
        Gd = C @ np.linalg.solve(1.9j * np.eye(27) - A_, B) + D
        return float(np.linalg.svd(Gd, compute_uv=False)[0])

    # so sensitive (a nearly defective pole) that the difference step must be tiny
    E = np.zeros_like(A)
    E[0, 0] = h = 1e-8 * max(abs(A[0, 0]), 1.0)
    assert dA[0, 0] == pytest.approx((sigma_at(A + E) - sigma_at(A - E)) / (2 * h), rel=1e-5)
    U, S, Vh = np.linalg.svd(G[3])
    u, v = U[:, 0], Vh[0].conj()
    x = np.linalg.solve(1.9j * np.eye(27) - A, B @ v)
    np.testing.assert_allclose(dC, np.real(np.outer(np.conj(u), x)), rtol=1e-8,
                               atol=1e-9 * np.abs(x).max())


def test_openblas_on_one_thread_inside_then_restored(monkeypatch: pytest.MonkeyPatch) -> None:
    # the real OpenBLAS copies (labrig.blas): one thread during the norm (tiny threaded calls
    # stall on a busy machine), the previous count afterwards, also after an exception
    module = importlib.import_module("labrig.synthesis.hinfnorm")
    pools = labrig.blas._pools()
    if not pools:
        pytest.skip("numpy and scipy do not use OpenBLAS here: no thread count to manage")
    old = blas_thread_counts()
    for pool in pools:
        pool.put(2)
    seen: list[set[int]] = []
    level_test = module.imaginary_axis_frequencies

    def recording(*args: object, **kwargs: object) -> np.ndarray:
        seen.append(set(blas_thread_counts().values()))
        return level_test(*args, **kwargs)

    monkeypatch.setattr(module, "imaginary_axis_frequencies", recording)
    try:
        sys = modal_system(40, 3, 3, np.random.default_rng(3))
        gamma, _ = hinfnorm(sys)
        assert seen and all(counts == {1} for counts in seen)
        assert set(blas_thread_counts().values()) == {2}
        with pytest.raises(ValueError, match="finite"):
            hinfnorm(control.ss(np.array([[np.nan]]), [[1.0]], [[1.0]], [[0.0]]))
        assert set(blas_thread_counts().values()) == {2}
        assert rel(gamma, ab13dd(sys, 1e-10)[0]) <= 1e-6
    finally:
        for pool in pools:
            pool.put(old[pool.name])


def test_frequency_derivative_against_finite_differences() -> None:
    rng = np.random.default_rng(21)
    for dt in (0.0, 0.1):
        sys = random_stable(rng, 6, 2, 3, False, True)
        if dt:
            sys = control.c2d(sys, dt)
        fr = FrequencyResponse(sys)
        w, h = np.array([0.7, 3.1]), 1e-6
        _, dG = fr.response_and_derivative(w)
        fd = (fr.response(w + h) - fr.response(w - h)) / (2 * h)
        np.testing.assert_allclose(dG, fd, rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("shape", [(1, 25, 25), (1, 30, 9), (1, 9, 30), (3, 25, 25), (1, 4, 3),
                                   (2, 1, 5), (2, 5, 1)])
def test_top_singular_triple_against_numpy_svd(shape: tuple[int, int, int]) -> None:
    # every route of the top singular triple (Gram eigenvector for one large matrix, batched SVD,
    # closed form for a row or a column), against numpy's SVD; with a dominant rank-one part too
    module = importlib.import_module("labrig.synthesis.hinfnorm")
    rng = np.random.default_rng(sum(shape))
    G = rng.standard_normal(shape) + 1j * rng.standard_normal(shape)
    for Gk in (G, G + 30.0 * np.einsum("ki,kj->kij", rng.standard_normal(shape[:2]),
                                        rng.standard_normal((shape[0], shape[2])))):
        sigma, u, v = module._top_singular(Gk)
        S = np.linalg.svd(Gk, compute_uv=False)[:, 0]
        np.testing.assert_allclose(sigma, S, rtol=1e-13)
        np.testing.assert_allclose(np.einsum("kij,kj->ki", Gk, v), sigma[:, None] * u,
                                   atol=1e-12 * S.max())
        np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, rtol=1e-13)
        np.testing.assert_allclose(np.linalg.norm(v, axis=1), 1.0, rtol=1e-13)


def test_sigma_max_derivative_against_finite_differences() -> None:
    # G(t) = G0 + t G1 at a fixed frequency: d sigma / dt = Re(u^H G1 v) where sigma is simple
    rng = np.random.default_rng(4)
    G0 = rng.standard_normal((3, 4)) + 1j * rng.standard_normal((3, 4))
    G1 = rng.standard_normal((2, 3, 4)) + 1j * rng.standard_normal((2, 3, 4))
    U, S, Vh = np.linalg.svd(G0)
    d = sigma_max_derivative(U[:, 0], Vh[0].conj(), G1)
    h = 1e-7
    for i in range(2):
        fd = (np.linalg.svd(G0 + h * G1[i], compute_uv=False)[0]
              - np.linalg.svd(G0 - h * G1[i], compute_uv=False)[0]) / (2 * h)
        assert d[i] == pytest.approx(fd, rel=1e-6)


@pytest.mark.parametrize("dt", [0.0, 0.1])
def test_gradient_of_the_norm_with_respect_to_a_parameter(dt: float) -> None:
    # a parameterised system: the gradient of gamma(t) at its (simple) peak is Re(u^H dG v),
    # assembled from sigma_max_gradient's partials dA..dD
    rng = np.random.default_rng(17)
    base = random_stable(rng, 6, 2, 2, False, True)
    if dt:
        base = control.c2d(base, dt)
    A0, B0, C0, D0 = (np.asarray(M) for M in (base.A, base.B, base.C, base.D))
    dA, dB, dC, dD = (0.05 * rng.standard_normal(M.shape) for M in (A0, B0, C0, D0))

    def system(t: float) -> control.StateSpace:
        return control.ss(A0 + t * dA, B0 + t * dB, C0 + t * dC, D0 + t * dD, dt)

    gamma, omega = hinfnorm(system(0.0), tol=1e-12)
    sigma, gA, gB, gC, gD = sigma_max_gradient(system(0.0), omega)
    assert sigma == pytest.approx(gamma, rel=1e-12)
    predicted = sum(float(np.sum(g * d)) for g, d in zip((gA, gB, gC, gD), (dA, dB, dC, dD),
                                                         strict=True))
    h = 1e-6
    fd = (hinfnorm(system(h), tol=1e-13)[0] - hinfnorm(system(-h), tol=1e-13)[0]) / (2 * h)
    assert predicted == pytest.approx(fd, rel=1e-4, abs=1e-8)


@pytest.mark.parametrize("n_states", [4, 40])
def test_level_test_below_sigma_max_of_d_is_a_clear_error(n_states: int) -> None:
    # dense (n < 32) and low-rank Hamiltonians need gamma > sigma_max(D) = 2 here
    from labrig.synthesis._hamiltonian import imaginary_axis_frequencies

    A = -np.diag(np.arange(1.0, n_states + 1.0))
    B, C, D = np.ones((n_states, 2)), np.ones((2, n_states)), np.diag([2.0, 0.5])
    for gamma in (2.0, 1.0):
        with pytest.raises(ValueError, match=r"gamma must exceed sigma_max\(D\) = 2"):
            imaginary_axis_frequencies(A, B, C, D, gamma, 1.0)
    # just above it: sigma_max(G(j w)) falls from sigma_max(G(0)) > 4 towards 2, and crosses
    # the level at a returned frequency
    level = 2.0 * (1.0 + 1e-6)
    nu = imaginary_axis_frequencies(A, B, C, D, level, 1.0)
    sigma = [np.linalg.norm(C @ np.linalg.solve(1j * w * np.eye(n_states) - A, B) + D, 2)
             for w in nu]
    assert nu.size and min(abs(sv / level - 1.0) for sv in sigma) <= 1e-6


def test_modal_test_system_has_the_documented_modes() -> None:
    rng = np.random.default_rng(4)
    sys = modal_system(30, 2, 3, rng, damping_ratio=(0.002, 0.01), frequency_rad_s=(100.0, 900.0),
                       with_d=True)
    poles = sys.poles()
    wn, zeta = np.abs(poles), -poles.real / np.abs(poles)
    assert poles.size == 30 and np.all((100.0 <= wn) & (wn <= 900.0))
    assert np.all((0.002 - 1e-12 <= zeta) & (zeta <= 0.01 + 1e-12))
    assert (sys.ninputs, sys.noutputs) == (2, 3) and np.any(np.asarray(sys.D) != 0.0)
    # each mode's resonance: |G(j w_i)| ~ |c_i b_i| / (2 zeta_i w_i), all within a few decades
    peaks = [float(np.linalg.norm(freqresp(sys, [w])[0], 2)) for w in np.unique(wn.round(6))]
    assert max(peaks) / min(peaks) < 1e4
    for bad, match in ((dict(n_states=1), "n_states"), (dict(n_inputs=0), "n_inputs"),
                       (dict(damping_ratio=(0.02, 0.01)), "damping_ratio"),
                       (dict(frequency_rad_s=(0.0, 10.0)), "frequency_rad_s")):
        args = dict(n_states=4, n_inputs=1, n_outputs=1, rng=rng) | bad
        with pytest.raises(ValueError, match=match):
            modal_system(**args)


def test_docstring_examples() -> None:
    import doctest

    for name in ("labrig.synthesis.hinfnorm", "labrig.synthesis._hamiltonian",
                 "labrig.synthesis.testsystems"):
        mod = importlib.import_module(name)
        result = doctest.testmod(mod, optionflags=doctest.ELLIPSIS)
        assert result.attempted > 0
        assert result.failed == 0
