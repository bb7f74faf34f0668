"""Lower LFT against python-control's interconnections, and the closed-loop gradients against
finite differences (H-infinity norm at a simple peak, spectral abscissa) for every block type and
structure."""

from __future__ import annotations

import control
import numpy as np
import pytest

from labrig.synthesis import (
    Decentralized,
    Distributed,
    LocalBlock,
    StateSpaceBlock,
    StaticGain,
    closed_loop_derivatives,
    closed_loop_matrices,
    grid_graph,
    hinfnorm,
    lft,
    split_plant,
)
from labrig.synthesis.lft import bilinear_continuous
from labrig.synthesis.optimizer import Objective
from labrig.synthesis.structures import Sampled


def _plant(n, nw, nu, nz, ny, seed, d22=False, stable=True):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    if stable:
        A -= (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(n)
    B = rng.standard_normal((n, nw + nu))
    C = rng.standard_normal((nz + ny, n))
    D = 0.3 * rng.standard_normal((nz + ny, nw + nu))
    if not d22:
        D[nz:, nw:] = 0.0
    return control.ss(
        A, B, C, D,
        inputs=[f"w{i}" for i in range(nw)] + [f"u{i}" for i in range(nu)],
        outputs=[f"z{i}" for i in range(nz)] + [f"y{i}" for i in range(ny)],
    )


@pytest.mark.parametrize("d22", [False, True])
def test_lft_matches_control_interconnect(d22):
    P = _plant(4, 2, 2, 3, 2, seed=1, d22=d22)
    K = control.ss(
        [[-2.0, 1.0], [0.0, -3.0]], [[1.0, 0.5], [0.2, 1.0]], [[0.3, 0.1], [0.0, 0.2]],
        [[0.1, 0.0], [0.05, -0.1]], inputs=["y0", "y1"], outputs=["u0", "u1"],
    )
    T = lft(P, K, nmeas=2, ncon=2)
    assert T.input_labels == ["w0", "w1"] and T.output_labels == ["z0", "z1", "z2"]
    for w in (0.0, 0.3, 2.0, 17.0):
        # frequency-domain definition F_l(P, K) = P11 + P12 K (I - P22 K)^-1 P21
        G, Kw = P(1j * w), K(1j * w)
        P11, P12, P21, P22 = G[:3, :2], G[:3, 2:], G[3:, :2], G[3:, 2:]
        expected = P11 + P12 @ Kw @ np.linalg.solve(np.eye(2) - P22 @ Kw, P21)
        np.testing.assert_allclose(T(1j * w), expected, rtol=1e-10, atol=1e-12)
    if not d22:  # python-control's interconnect (no algebraic loop without D22)
        ref = control.interconnect(
            [P, K], inplist=["w0", "w1"], outlist=["z0", "z1", "z2"], check_unused=False
        )
        for w in (0.0, 0.3, 2.0, 17.0):
            np.testing.assert_allclose(T(1j * w), ref(1j * w), rtol=1e-10, atol=1e-12)


def test_lft_with_static_gain_matches_feedback():
    """One w, one z, one y, one u: T = P11 + P12 K P21 / (1 - P22 K) = control.feedback form."""
    P = _plant(3, 1, 1, 1, 1, seed=2)
    k = -0.7
    T = lft(P, control.ss([], [], [], [[k]]), 1, 1)
    P11, P12, P21, P22 = (P[i, j] for i, j in ((0, 0), (0, 1), (1, 0), (1, 1)))
    ref = P11 + P12 * control.feedback(control.ss([], [], [], [[k]]), P22, sign=1) * P21
    for w in (0.0, 1.0, 10.0):
        np.testing.assert_allclose(T(1j * w), ref(1j * w), rtol=1e-10)


def test_closed_loop_matrices_follow_the_readme_convention():
    """COMPleib convention: Acl = A + B K C, Bcl = B1 + B K D21, Ccl = C1 + D12 K C, Dcl =
    D11 + D12 K D21 for a static K."""
    P = _plant(5, 2, 2, 3, 3, seed=4)
    p = split_plant(P, 3, 2)
    blk = StaticGain(2, 3)
    theta = np.random.default_rng(0).standard_normal(6)
    K = blk.unpack(theta)["K"]
    Acl, Bcl, Ccl, Dcl = closed_loop_matrices(P, blk, theta, 3, 2)
    np.testing.assert_allclose(Acl, p.A + p.B2 @ K @ p.C2)
    np.testing.assert_allclose(Bcl, p.B1 + p.B2 @ K @ p.D21)
    np.testing.assert_allclose(Ccl, p.C1 + p.D12 @ K @ p.C2)
    np.testing.assert_allclose(Dcl, p.D11 + p.D12 @ K @ p.D21)


@pytest.mark.parametrize("d22", [False, True])
def test_closed_loop_derivatives_match_finite_differences(d22):
    P = _plant(4, 2, 3, 2, 3, seed=5, d22=d22)
    blk = Decentralized(LocalBlock(), 3, uniform=False)
    theta = blk.initial_params(np.random.default_rng(1))
    theta[0::2] *= 0.3  # small gains keep I - D22 Dk well conditioned
    exact = closed_loop_derivatives(P, blk, theta, 3, 3)
    h = 1e-6
    for k in range(theta.size):
        e = np.zeros(theta.size)
        e[k] = h
        plus = closed_loop_matrices(P, blk, theta + e, 3, 3)
        minus = closed_loop_matrices(P, blk, theta - e, 3, 3)
        for i in range(4):
            np.testing.assert_allclose(
                exact[i][k], (plus[i] - minus[i]) / (2 * h), rtol=1e-5, atol=1e-7
            )


def _structures():
    return {
        "static": (StaticGain(2, 3), (5, 2, 2, 3, 3)),
        "static-masked": (StaticGain(3, 3, mask=np.eye(3, dtype=bool)), (5, 2, 3, 2, 3)),
        "local": (LocalBlock(fc_range_rad_s=(0.5, 5.0)), (4, 2, 1, 2, 1)),
        "state-space-3": (StateSpaceBlock(3, pole_range_rad_s=(0.5, 5.0)), (4, 2, 1, 2, 1)),
        "state-space-mimo": (StateSpaceBlock(2, n_out=2, n_in=2), (4, 2, 2, 2, 2)),
        "decentralized-uniform": (Decentralized(LocalBlock(), 3, uniform=True), (5, 2, 3, 2, 3)),
        "decentralized-relaxed": (Decentralized(LocalBlock(), 3, uniform=False), (5, 2, 3, 2, 3)),
        "distributed-uniform": (Distributed(grid_graph(2, 2), uniform=True), (6, 2, 4, 2, 4)),
        "distributed-relaxed": (Distributed(grid_graph(2, 2), uniform=False), (6, 2, 4, 2, 4)),
    }


def _simple_peak(cl) -> bool:
    """One local maximum of sigma_max within 1 % of the largest (on a fine grid, with w = 0 and
    w = infinity), and a top singular value separated from the second there."""
    _, omega = hinfnorm(cl.statespace())
    grid = np.concatenate([[0.0], np.geomspace(1e-3, 1e4, 500), [np.inf]])
    s1 = np.array([np.linalg.svd(cl.response(w)[0], compute_uv=False)[0] for w in grid])
    top = s1.max()
    is_max = np.r_[s1[0] >= s1[1], (s1[1:-1] >= s1[:-2]) & (s1[1:-1] >= s1[2:]), s1[-1] >= s1[-2]]
    if np.sum(is_max & (s1 > 0.99 * top)) != 1:
        return False
    s = np.linalg.svd(cl.response(omega)[0], compute_uv=False)
    return s.size == 1 or s[1] < 0.99 * s[0]


@pytest.mark.parametrize("name", sorted(_structures()))
@pytest.mark.parametrize("d22", [False, True])
def test_hinf_gradient_matches_finite_differences_at_simple_peaks(name, d22):
    controller, sizes = _structures()[name]
    n, nw, nu, nz, ny = sizes
    checked = 0
    for seed in range(12):
        P = _plant(n, nw, nu, nz, ny, seed=100 + seed, d22=d22)
        obj = Objective(split_plant(P, ny, nu), controller)
        theta = controller.initial_params(np.random.default_rng(seed))
        gamma, grad = obj.hinf(theta)
        if not np.isfinite(gamma):
            continue
        if not _simple_peak(obj.close(theta)):
            continue
        h = 1e-6 * max(1.0, np.linalg.norm(theta))
        fd = np.array(
            [
                (obj.hinf(theta + h * e)[0] - obj.hinf(theta - h * e)[0]) / (2 * h)
                for e in np.eye(theta.size)
            ]
        )
        np.testing.assert_allclose(grad, fd, rtol=2e-4, atol=2e-5 * max(1.0, gamma))
        checked += 1
        if checked == 2:
            break
    assert checked >= 1, "no random closed loop with a simple peak was found"


@pytest.mark.parametrize("name", ["static", "local", "state-space-3", "distributed-relaxed"])
def test_spectral_abscissa_gradient_matches_finite_differences(name):
    controller, sizes = _structures()[name]
    n, nw, nu, nz, ny = sizes
    P = _plant(n, nw, nu, nz, ny, seed=7, stable=False)
    obj = Objective(split_plant(P, ny, nu), controller)
    theta = controller.initial_params(np.random.default_rng(2))
    alpha, grad = obj.abscissa(theta)
    lam = np.linalg.eigvals(obj.close(theta).Acl)
    top = np.sort(lam.real)[::-1]
    # a simple rightmost eigenvalue (or a complex pair, which has one real part)
    assert top[0] - top[2 if abs(lam[np.argmax(lam.real)].imag) > 0 else 1] > 1e-3
    h = 1e-7
    fd = np.array(
        [
            (obj.abscissa(theta + h * e)[0] - obj.abscissa(theta - h * e)[0]) / (2 * h)
            for e in np.eye(theta.size)
        ]
    )
    np.testing.assert_allclose(grad, fd, rtol=1e-4, atol=1e-6)


def test_discrete_time_closed_loop_and_gradient():
    """Discrete plants: the norm uses z = exp(j w dt) and the stability measure is |lambda|."""
    Pc = _plant(4, 1, 1, 1, 1, seed=11)
    P = control.c2d(Pc, 0.05)
    controller = StaticGain(1, 1)
    obj = Objective(split_plant(P, 1, 1), controller)
    theta = np.array([0.1])
    gamma, grad = obj.hinf(theta)
    assert np.isfinite(gamma)
    np.testing.assert_allclose(
        gamma, hinfnorm(lft(P, controller.statespace(theta), 1, 1))[0], rtol=1e-8
    )
    h = 1e-6
    fd = (obj.hinf(theta + h)[0] - obj.hinf(theta - h)[0]) / (2 * h)
    np.testing.assert_allclose(grad, [fd], rtol=1e-4, atol=1e-8)
    rho, grad_rho = obj.abscissa(theta)
    assert rho == pytest.approx(np.max(np.abs(np.linalg.eigvals(obj.close(theta).Acl))))
    fd_rho = (obj.abscissa(theta + h)[0] - obj.abscissa(theta - h)[0]) / (2 * h)
    np.testing.assert_allclose(grad_rho, [fd_rho], rtol=1e-4, atol=1e-8)


def _sampled_blocks():
    return {
        "local": Sampled(LocalBlock(fc_range_rad_s=(50.0, 500.0)), 1e-3),
        "state-space-3": Sampled(StateSpaceBlock(3, pole_range_rad_s=(5.0, 50.0)), 0.01),
        "decentralized-relaxed": Sampled(Decentralized(LocalBlock(), 3, uniform=False), 5e-4),
        "distributed-relaxed": Sampled(Distributed(grid_graph(2, 2), uniform=False), 5e-4),
        "static": Sampled(StaticGain(2, 3), 0.1),
    }


@pytest.mark.parametrize("name", sorted(_sampled_blocks()))
def test_sampled_block_is_control_c2d_tustin_with_exact_derivatives(name):
    """Sampled(block, dt) realises python-control's Tustin discretisation of the block (compared
    on the unit circle: the realisations differ by a state scaling), and its derivatives are the
    central differences of its matrices."""
    blk = _sampled_blocks()[name]
    theta = blk.initial_params(np.random.default_rng(3))
    Kz = blk.statespace(theta)
    ref = control.c2d(blk.block.statespace(theta), blk.dt, "tustin")
    assert Kz.dt == blk.dt
    for w in np.pi / blk.dt * np.array([0.0, 0.01, 0.2, 0.7, 0.99]):
        z = np.exp(1j * w * blk.dt)
        np.testing.assert_allclose(Kz(z), ref(z), rtol=1e-9, atol=1e-12)
    exact = blk.derivatives(theta)
    h = 1e-6
    for k in range(theta.size):
        e = np.zeros(theta.size)
        e[k] = h
        plus, minus = blk.matrices(theta + e), blk.matrices(theta - e)
        for i in range(4):
            np.testing.assert_allclose(
                exact[i][k], (plus[i] - minus[i]) / (2 * h), rtol=1e-5, atol=1e-8
            )
    np.testing.assert_allclose(blk.pack(**blk.unpack(theta)), theta, rtol=1e-12, atol=1e-14)
    # the adjoint pull-back of a gradient with respect to Kt = [[Ad, Bd], [Cd, Dd]]
    ns = blk.n_states
    GK = np.random.default_rng(8).standard_normal((ns + blk.n_out, ns + blk.n_in))
    dKt = np.concatenate([np.concatenate([exact[0], exact[1]], axis=2),
                          np.concatenate([exact[2], exact[3]], axis=2)], axis=1)
    np.testing.assert_allclose(blk.parameter_gradient(theta, GK),
                               np.tensordot(dKt, GK, axes=([1, 2], [0, 1])), rtol=1e-9,
                               atol=1e-12)


def test_sampled_errors():
    with pytest.raises(ValueError, match="dt must be a positive"):
        Sampled(LocalBlock(), 0.0)
    with pytest.raises(TypeError, match="already sampled"):
        Sampled(Sampled(LocalBlock(), 1e-3), 1e-3)
    with pytest.raises(TypeError, match="block must be a Tunable"):
        Sampled("k", 1e-3)


def test_sampled_controller_on_a_sampled_plant_is_the_loop_python_control_closes():
    """A Sampled law in the discrete LFT gives the closed loop of control.c2d(K, "tustin") with
    the zero-order-hold plant, and the H-infinity gradient there is the finite difference."""
    dt = 0.02
    Pc = _plant(4, 2, 3, 2, 3, seed=21)
    P = control.c2d(Pc, dt, "zoh")
    blk = Sampled(Decentralized(LocalBlock(fc_range_rad_s=(2.0, 20.0)), 3, uniform=False), dt)
    theta = blk.initial_params(np.random.default_rng(4))
    theta[0::2] *= 0.2
    T = lft(P, blk.statespace(theta), 3, 3)
    Kref = control.c2d(blk.block.statespace(theta), dt, "tustin")
    Tref = lft(P, Kref, 3, 3)
    for w in (0.1, 3.0, 50.0):
        z = np.exp(1j * w * dt)
        np.testing.assert_allclose(T(z), Tref(z), rtol=1e-9, atol=1e-12)
    obj = Objective(split_plant(P, 3, 3), blk)
    gamma, grad = obj.hinf(theta)
    assert gamma == pytest.approx(hinfnorm(Tref)[0], rel=1e-8)
    if _simple_peak(obj.close(theta)):
        h = 1e-6
        fd = np.array([(obj.hinf(theta + h * e)[0] - obj.hinf(theta - h * e)[0]) / (2 * h)
                       for e in np.eye(theta.size)])
        np.testing.assert_allclose(grad, fd, rtol=2e-4, atol=2e-5 * max(1.0, gamma))


def test_bilinear_continuous_inverts_tustin_and_keeps_closed_loop_norms():
    """bilinear_continuous(c2d(Pc, "tustin")) is Pc again (python-control's Tustin as the
    reference), and a closed loop of the continuous equivalent has the H-infinity norm of the
    sampled closed loop with the Tustin controller."""
    dt = 0.05
    Pc = _plant(4, 2, 2, 2, 2, seed=31, d22=True)
    Pz = control.c2d(Pc, dt, "tustin")
    back = bilinear_continuous(Pz)
    assert back.dt == 0 and back.input_labels == Pc.input_labels
    for w in (0.0, 0.4, 3.0, 80.0):
        np.testing.assert_allclose(back(1j * w), Pc(1j * w), rtol=1e-9, atol=1e-12)
    Kc = control.ss([[-3.0]], [[0.2, -0.1]], [[0.5], [0.3]], [[0.05, 0.0], [0.0, -0.05]])
    Kz = control.c2d(Kc, dt, "tustin")
    np.testing.assert_allclose(hinfnorm(lft(Pz, Kz, 2, 2))[0],
                               hinfnorm(lft(back, Kc, 2, 2))[0], rtol=1e-7)
    with pytest.raises(ValueError, match="must be discrete"):
        bilinear_continuous(Pc)
    with pytest.raises(ValueError, match="pole at z = -1"):
        bilinear_continuous(control.ss([[-1.0]], [[1.0]], [[1.0]], [[0.0]], dt))


def test_discrete_norm_with_a_peak_at_nyquist():
    """The norm of a discrete system peaking at z = -1 (|G(-1)| = 1/0.5 + 0.3), with and without
    a warm start elsewhere, and of its continuous equivalent."""
    G = control.ss([[-0.5]], [[1.0]], [[1.0]], [[-0.3]], 0.01)
    for hint in (None, 10.0, [10.0, np.pi / 0.01]):
        gamma, omega = hinfnorm(G, 1e-10, hint)
        assert gamma == pytest.approx(2.3, rel=1e-9)
        assert omega == pytest.approx(np.pi / 0.01)
    assert hinfnorm(bilinear_continuous(G))[0] == pytest.approx(2.3, rel=1e-9)
