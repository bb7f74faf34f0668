"""Tunable blocks and structures: parameter round trips, exact derivatives, sparsity, sharing."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from labrig.synthesis import (
    Decentralized,
    Distributed,
    LocalBlock,
    StateSpaceBlock,
    StaticGain,
    grid_graph,
)


def _finite_difference(block, theta, h=1e-6):
    """Central differences of (A, B, C, D) with respect to each parameter."""
    out = [[], [], [], []]
    for k in range(theta.size):
        e = np.zeros(theta.size)
        e[k] = h
        plus, minus = block.matrices(theta + e), block.matrices(theta - e)
        for i in range(4):
            out[i].append((plus[i] - minus[i]) / (2 * h))
    return [np.array(o) for o in out]


BLOCKS = {
    "static": StaticGain(2, 3),
    "static-masked": StaticGain(3, 3, mask=np.eye(3, dtype=bool) | np.eye(3, k=1, dtype=bool)),
    "local": LocalBlock(),
    "highpass": LocalBlock(with_gain=False),
    "ss-siso-5": StateSpaceBlock(5),
    "ss-mimo-4": StateSpaceBlock(4, n_out=2, n_in=3),
    "ss-stable-5": StateSpaceBlock(5, stable=True),
    "decentralized-uniform": Decentralized(LocalBlock(), 4, uniform=True),
    "decentralized-relaxed": Decentralized(LocalBlock(), 4, uniform=False),
    "decentralized-ss": Decentralized(StateSpaceBlock(2), 3, uniform=False),
    "distributed-uniform": Distributed(grid_graph(2, 3), uniform=True),
    "distributed-relaxed": Distributed(grid_graph(2, 3), uniform=False),
    "distributed-ss-kernel": Distributed(
        grid_graph(1, 3), kernel=StateSpaceBlock(2), uniform=False
    ),
}


@pytest.mark.parametrize("name", sorted(BLOCKS))
def test_derivatives_match_finite_differences(name):
    block = BLOCKS[name]
    rng = np.random.default_rng(3)
    theta = block.initial_params(rng)
    exact = block.derivatives(theta)
    approx = _finite_difference(block, theta)
    for e, a in zip(exact, approx, strict=True):
        assert e.shape == (block.n_params, *a.shape[1:])
        scale = max(1.0, np.abs(a).max(initial=0.0))
        np.testing.assert_allclose(e, a, rtol=1e-6, atol=1e-6 * scale)


@pytest.mark.parametrize("name", sorted(BLOCKS))
def test_shapes_and_statespace(name):
    block = BLOCKS[name]
    theta = block.initial_params(np.random.default_rng(0))
    A, B, C, D = block.matrices(theta)
    assert A.shape == (block.n_states, block.n_states)
    assert B.shape == (block.n_states, block.n_in)
    assert C.shape == (block.n_out, block.n_states)
    assert D.shape == (block.n_out, block.n_in)
    K = block.statespace(theta)
    assert (K.ninputs, K.noutputs, K.nstates) == (block.n_in, block.n_out, block.n_states)
    with pytest.raises(ValueError, match="theta must have shape"):
        block.statespace(np.zeros(block.n_params + 1))


def test_static_gain_round_trip_and_mask():
    mask = np.array([[True, False, True], [False, True, False]])
    k = StaticGain(2, 3, mask=mask)
    assert k.n_params == 3
    K = np.array([[1.5, 0.0, -2.0], [0.0, 4.0, 0.0]])
    theta = k.pack(K=K)
    np.testing.assert_array_equal(k.unpack(theta)["K"], K)
    np.testing.assert_array_equal(k.pack(**k.unpack(theta)), theta)
    with pytest.raises(ValueError, match="mask fixes zeros"):
        k.pack(K=np.ones((2, 3)))
    with pytest.raises(ValueError, match="mask must have shape"):
        StaticGain(2, 3, mask=np.ones((3, 2), dtype=bool))


def test_local_block_is_p_s_over_s_plus_fc():
    k = LocalBlock()
    theta = k.pack(p=3.0, fc=25.0)
    np.testing.assert_allclose(k.pack(**k.unpack(theta)), theta)
    G = k.statespace(theta)
    for w in (0.1, 25.0, 1e3):
        s = 1j * w
        np.testing.assert_allclose(G(s), 3.0 * s / (s + 25.0), rtol=1e-12)
    with pytest.raises(ValueError, match="fc must be a positive"):
        k.pack(p=1.0, fc=-2.0)


@settings(max_examples=60, deadline=None)
@given(st.floats(-50, 50), st.floats(-40, 40))
def test_fc_stays_positive_for_every_parameter(p, log_fc):
    k = LocalBlock()
    A, _, _, _ = k.matrices(np.array([p, log_fc]))
    fc = k.unpack(np.array([p, log_fc]))["fc"]
    assert fc > 0
    assert A[0, 0] < 0  # the block's pole -fc stays in the left half-plane


def test_state_space_block_has_no_redundant_parameters():
    """The Jacobian of the frequency response with respect to theta has full column rank: every
    parameter direction changes the transfer function (no similarity is left)."""
    blk = StateSpaceBlock(5, n_out=2, n_in=2)
    assert blk.n_params == 5 * (2 + 2) + 2 * 2
    theta = blk.initial_params(np.random.default_rng(1))
    omegas = np.geomspace(0.01, 100, 40)

    def response(t):
        return np.concatenate([blk.statespace(t)(1j * w).ravel() for w in omegas])

    h = 1e-6
    J = np.column_stack(
        [
            (response(theta + h * e) - response(theta - h * e)) / (2 * h)
            for e in np.eye(blk.n_params)
        ]
    )
    J = np.vstack([J.real, J.imag])
    s = np.linalg.svd(J, compute_uv=False)
    assert s[-1] > 1e-6 * s[0]


@pytest.mark.parametrize("order,n_out,n_in", [(5, 1, 1), (4, 2, 3), (3, 2, 1)])
def test_state_space_block_round_trip(order, n_out, n_in):
    """pack() of any realisation gives the same transfer function, and is the identity on the
    block's own parameters (up to the order of the sections)."""
    blk = StateSpaceBlock(order, n_out=n_out, n_in=n_in)
    rng = np.random.default_rng(order)
    theta = blk.initial_params(rng)
    G = blk.statespace(theta)
    T = rng.standard_normal((order, order)) + 3 * np.eye(order)  # arbitrary similarity
    Gt = control.similarity_transform(G, T)
    theta2 = blk.pack(A=Gt.A, B=Gt.B, C=Gt.C, D=Gt.D)
    G2 = blk.statespace(theta2)
    for w in (0.05, 0.7, 3.0, 40.0):
        np.testing.assert_allclose(G2(1j * w), G(1j * w), rtol=1e-8, atol=1e-10)
    theta3 = blk.pack(**blk.unpack(theta2))
    np.testing.assert_allclose(theta3, theta2, rtol=1e-8, atol=1e-10)


def test_grid_graph_of_the_plate():
    g = grid_graph(5, 5)
    assert len(g) == 25
    assert sorted(g[12]) == [7, 11, 13, 17]  # centre patch 13
    assert sorted(g[0]) == [1, 5]  # a corner has two neighbours
    assert sum(len(n) for n in g) == 2 * (5 * 4 + 4 * 5)  # each edge counted twice
    for i, nbrs in enumerate(g):
        for j in nbrs:
            assert i in g[j]  # symmetric
    assert len(grid_graph(5, 5, diagonal=True)[12]) == 8


def test_decentralized_sparsity_and_sharing():
    n = 6
    law = Decentralized(LocalBlock(), n, uniform=True)
    assert law.n_params == 2
    theta = law.pack(p=2.0, fc=10.0)
    A, B, C, D = law.matrices(theta)
    for M in (A, B, C, D):
        np.testing.assert_array_equal(M != 0, np.eye(n, dtype=bool))
    np.testing.assert_allclose(np.diag(D), -2.0)  # u_i = -p s/(s+fc) y_i
    relaxed = Decentralized(LocalBlock(), n, uniform=False)
    assert relaxed.n_params == 2 * n
    theta_r = relaxed.pack(p=list(range(1, n + 1)), fc=[10.0] * n)
    np.testing.assert_allclose(-np.diag(relaxed.matrices(theta_r)[3]), np.arange(1, n + 1))
    # the uniform law equals the relaxed one with equal node parameters
    same = relaxed.pack(p=[2.0] * n, fc=[10.0] * n)
    np.testing.assert_allclose(relaxed.from_uniform(theta), same)
    for M1, M2 in zip(law.matrices(theta), relaxed.matrices(same), strict=True):
        np.testing.assert_allclose(M1, M2)


def test_distributed_sparsity_and_law():
    graph = grid_graph(5, 5)
    law = Distributed(graph, uniform=True)
    assert law.n_params == 3
    theta = law.pack(p1=1.5, p2=0.25, fc=20.0)
    A, B, C, D = law.matrices(theta)
    pattern = np.eye(25, dtype=bool)
    for i, nbrs in enumerate(graph):
        pattern[i, nbrs] = True
    np.testing.assert_array_equal(D != 0, pattern)
    np.testing.assert_array_equal(B != 0, pattern)
    np.testing.assert_array_equal(A != 0, np.eye(25, dtype=bool))
    # u_i = -k(s) (p1 y_i + p2 sum_j y_j) with k = s/(s+fc): check the transfer matrix
    K = law.statespace(theta)
    s = 7j
    adjacency = pattern & ~np.eye(25, dtype=bool)
    expected = -(s / (s + 20.0)) * (1.5 * np.eye(25) + 0.25 * adjacency)
    np.testing.assert_allclose(K(s), expected, rtol=1e-12, atol=1e-14)
    relaxed = Distributed(graph, uniform=False)
    assert relaxed.n_params == 75
    vals = relaxed.unpack(relaxed.initial_params(np.random.default_rng(0)))
    assert len(vals["p1"]) == len(vals["fc"]) == 25
    np.testing.assert_allclose(relaxed.unpack(relaxed.pack(**vals))["p2"], vals["p2"])


def test_bad_graph_and_kernel_are_rejected():
    with pytest.raises(ValueError, match="own neighbour"):
        Distributed([[0], []])
    with pytest.raises(ValueError, match="outside"):
        Distributed([[5], [0]])
    with pytest.raises(ValueError, match="single-input single-output"):
        Distributed(grid_graph(1, 2), kernel=StaticGain(2, 1))
    with pytest.raises(TypeError, match="Tunable"):
        Decentralized("p s/(s+fc)", 3)


def _sections(blk: StateSpaceBlock, theta: np.ndarray) -> np.ndarray:
    """theta with its second-order sections sorted by their denominators (pack orders sections
    by pole type and magnitude; the transfer function does not depend on the order)."""
    chunks = [theta[p0 : p0 + count] for _, size, p0, count in blk._layout if size == 2]
    rest = [theta[p0 : p0 + count] for _, size, p0, count in blk._layout if size == 1]
    chunks.sort(key=lambda c: tuple(np.round(c[:2], 6)))
    return np.concatenate([*chunks, *rest, theta[blk._d_offset :]])


def _poly(poles) -> list[float]:
    """Section denominator [a0, a1] (or [a0]) of the given poles."""
    return list(np.real(np.poly(poles))[1:][::-1])


# (order, n_out, n_in, denominators of the sections): repeated real, complex, mixed
POLE_CASES = {
    "repeated-real": (5, 1, 1, [[-1.0, -1.0], [-2.0 + 3.0j, -2.0 - 3.0j], [-4.0]]),
    "two-repeated-real": (4, 1, 1, [[-0.5, -0.5], [-3.0, -3.0]]),
    "complex-pairs": (5, 1, 1, [[-0.1 + 1.0j, -0.1 - 1.0j], [-1 + 5.0j, -1 - 5.0j], [-2.0]]),
    "mixed-real": (5, 1, 1, [[-0.2 + 2.0j, -0.2 - 2.0j], [-1.0, -1.5], [-6.0]]),
    "repeated-mimo": (4, 2, 3, [[-2.0, -2.0], [-0.3 + 0.9j, -0.3 - 0.9j]]),
    "repeated-and-pair": (5, 1, 1, [[-1.0, -2.0], [-3.0, -3.0], [-7.0]]),
}


@pytest.mark.parametrize("case", sorted(POLE_CASES))
def test_state_space_block_pack_unpack_round_trips(case):
    """pack(unpack(theta)) gives theta back (up to the order of the sections), also when a
    section has a repeated real pole (a1^2 = 4 a0, a Jordan block), and unpack(pack(K)) of any
    realisation of K (random similarity, which perturbs a Jordan block's computed eigenvalues)
    is the same transfer function, checked against K's own frequency response."""
    order, n_out, n_in, poles = POLE_CASES[case]
    blk = StateSpaceBlock(order, n_out=n_out, n_in=n_in)
    rng = np.random.default_rng(len(case))
    theta = rng.standard_normal(blk.n_params)
    for (_, size, p0, _), section in zip(blk._layout, poles, strict=True):
        theta[p0 : p0 + size] = _poly(section)
    A, _, _, _ = blk.matrices(theta)
    expected = np.sort_complex(np.concatenate([np.asarray(s, dtype=complex) for s in poles]))
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A)), expected, atol=1e-6)
    back = blk.pack(**blk.unpack(theta))
    np.testing.assert_allclose(_sections(blk, back), _sections(blk, theta), atol=1e-9)
    G = blk.statespace(theta)
    for _ in range(3):
        T = rng.standard_normal((order, order)) + 2 * np.eye(order)
        Gt = control.similarity_transform(G, T)
        theta2 = blk.pack(A=Gt.A, B=Gt.B, C=Gt.C, D=Gt.D)
        G2 = blk.statespace(theta2)
        for w in (0.05, 0.7, 1.0, 3.0, 40.0):
            ref = np.asarray(G(1j * w))
            np.testing.assert_allclose(G2(1j * w), ref, rtol=1e-6,
                                       atol=1e-9 * np.abs(ref).max())
        np.testing.assert_allclose(_sections(blk, theta2), _sections(blk, theta), atol=1e-5)


def test_state_space_block_packs_the_resonant_start_with_a_double_roll_off_pole():
    """A resonator times a double and a single real roll-off pole (the beam design's start
    shape), from python-control's own realisation of the transfer function."""
    s = control.tf("s")
    K = control.ss(control.tf([0.3, 2.0], [1.0, 0.04, 1.0]) / (s / 5 + 1) ** 2 / (s / 8 + 1))
    blk = StateSpaceBlock(5)
    G = blk.statespace(blk.pack(A=K.A, B=K.B, C=K.C, D=K.D))
    for w in (0.1, 0.99, 1.0, 5.0, 50.0):
        np.testing.assert_allclose(complex(G(1j * w)), complex(K(1j * w)), rtol=1e-8)
    A = blk.unpack(blk.pack(A=K.A, B=K.B, C=K.C, D=K.D))["A"]
    poles = np.sort_complex(np.linalg.eigvals(A))
    np.testing.assert_allclose(poles.real[:2], [-8.0, -5.0], rtol=1e-6, atol=0)


def test_state_space_block_refuses_what_the_parallel_form_cannot_hold():
    s = control.tf("s")
    blk = StateSpaceBlock(5)
    triple = control.ss(control.tf([1.0, 1.0], [1.0, 0.1, 1.0]) / (s + 3) ** 3)
    with pytest.raises(ValueError, match="not representable|repeated more than twice"):
        blk.pack(A=triple.A, B=triple.B, C=triple.C, D=triple.D)
    # a diagonalisable double pole in a single-output controller: not observable from one output
    two = StateSpaceBlock(2)
    with pytest.raises(ValueError, match="unobservable from its first output"):
        two.pack(A=-np.eye(2), B=[[1.0], [2.0]], C=[[1.0, 1.0]], D=[[0.0]])
    with pytest.raises(ValueError, match="must have shapes"):
        blk.pack(A=np.eye(4), B=np.ones((4, 1)), C=np.ones((1, 4)), D=[[0.0]])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-8, 8), min_size=11, max_size=11))
def test_stable_state_space_block_is_stable_for_every_parameter(values):
    """stable=True: every theta gives a Hurwitz A (positive section coefficients)."""
    blk = StateSpaceBlock(5, stable=True)
    A, _, _, _ = blk.matrices(np.array(values))
    for x0, size, _, _ in blk._layout:
        block = A[x0 : x0 + size, x0 : x0 + size]
        assert np.all(np.linalg.eigvals(block).real < 0)


def test_stable_state_space_block_round_trip_and_refuses_an_unstable_controller():
    blk = StateSpaceBlock(5, stable=True)
    plain = StateSpaceBlock(5)
    order, _, _, poles = POLE_CASES["repeated-real"]
    theta = plain.default_params()
    theta[:] = np.random.default_rng(5).standard_normal(plain.n_params)
    for (_, size, p0, _), section in zip(plain._layout, poles, strict=True):
        theta[p0 : p0 + size] = _poly(section)
    K = plain.statespace(theta)
    log_theta = blk.pack(A=K.A, B=K.B, C=K.C, D=K.D)
    G = blk.statespace(log_theta)
    for w in (0.1, 1.0, 3.0):
        np.testing.assert_allclose(G(1j * w), K(1j * w), rtol=1e-9)
    np.testing.assert_allclose(blk.pack(**blk.unpack(log_theta)), log_theta, atol=1e-9)
    with pytest.raises(ValueError, match="not stable"):
        blk.pack(A=[[0.5, 0, 0, 0, 0], [0, -1, 1, 0, 0], [0, -1, -1, 0, 0], [0, 0, 0, -2, 0],
                    [0, 0, 0, 0, -3]], B=np.ones((5, 1)), C=[[1.0, 1.0, 0.0, 1.0, 1.0]],
                 D=[[0.0]])
