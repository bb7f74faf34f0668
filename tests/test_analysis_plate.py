"""Analysis functions added for the plate experiments: rms, match_modes, closed_loop; checked
against numpy, brute-force assignment, the analytic poles of a two-mode loop and python-control's
feedback."""

from __future__ import annotations

import itertools

import control
import numpy as np
import pytest

from labrig.analysis import (
    Mode,
    closed_loop,
    frequency_shifts,
    match_modes,
    modal_table,
    rms,
)


def test_rms_of_a_sine_and_a_window():
    fs = 1000.0
    t = np.arange(0, 2, 1 / fs)
    x = np.where(t < 1, 3.0 * np.sin(2 * np.pi * 10 * t), 0.0)
    assert rms(x, fs, 0.0, 1.0) == pytest.approx(3 / np.sqrt(2), rel=1e-9)
    assert rms(x, fs, 1.0, 2.0) == 0.0
    assert rms(x) == pytest.approx(np.sqrt(np.mean(x**2)))
    with pytest.raises(ValueError, match="sample_rate_hz"):
        rms(x, None, 0.0, 1.0)
    with pytest.raises(ValueError, match="outside the record"):
        rms(x, fs, 1.0, 5.0)
    with pytest.raises(ValueError, match="1-D"):
        rms(np.ones((2, 2)))


def _pole(m):
    w = 2 * np.pi * m.frequency_hz
    return complex(-m.damping * w, w * np.sqrt(1 - m.damping**2))


def _distance(a, b):
    return abs(_pole(b) - _pole(a)) / abs(_pole(a))


def _brute_force(ref, new, max_distance):
    """Least total cost over every partial one-to-one map (each reference mode to a distinct
    modified mode within max_distance, or to nothing at a cost of max_distance)."""
    best = np.inf
    options = [*range(len(new)), *[None] * len(ref)]
    for choice in itertools.permutations(options, len(ref)):
        if any(j is not None and _distance(a, new[j]) > max_distance
               for a, j in zip(ref, choice, strict=True)):
            continue
        best = min(best, sum(max_distance if j is None else _distance(a, new[j])
                             for a, j in zip(ref, choice, strict=True)))
    return best


def test_match_modes_is_the_optimal_assignment_in_the_s_plane():
    rng = np.random.default_rng(4)
    for trial in range(15):
        ref = [Mode(float(f), 0.01) for f in np.sort(rng.uniform(10, 60, 4))]
        new = [Mode(float(f), float(z)) for f, z in zip(rng.uniform(10, 60, 5),
                                                       rng.uniform(0.005, 0.6, 5), strict=True)]
        max_distance = 0.3 if trial % 2 else 10.0
        pairs = match_modes(ref, new, max_distance=max_distance)
        assert [p.reference for p in pairs] == ref
        got = [p.matched for p in pairs if p.matched is not None]
        assert len({id(b) for b in got}) == len(got)
        cost = sum(max_distance if p.matched is None else p.distance for p in pairs)
        assert cost == pytest.approx(_brute_force(ref, new, max_distance), rel=1e-12)
        for p in pairs:
            if p.matched is not None:
                assert p.distance == pytest.approx(_distance(p.reference, p.matched), rel=1e-12)
                assert p.distance <= max_distance


def test_a_close_mode_keeps_its_partner_from_a_distant_one():
    # A (10 Hz) could take x at distance 0.4; B (10.5 Hz) is 0.05 from x and far from all else:
    # leaving A unpaired (0.5) and pairing B beats pairing A and leaving B (0.4 + 0.5)
    a, b = Mode(10.0, 0.01), Mode(10.5, 0.01)
    x = Mode(10.5 * 1.05, 0.01)
    assert _distance(a, x) < 0.5
    pairs = match_modes([a, b], [x])
    assert pairs[0].matched is None and pairs[1].matched == x
    assert np.isnan(pairs[0].frequency_hz) and np.isnan(pairs[0].shift_percent)
    assert np.isnan(pairs[0].damping) and np.isnan(pairs[0].distance)


def _two_mode_loop(f_hz, zeta, stiffness, velocity, filt=None):
    """Two uncoupled unit-mass modes, act_i forcing mode i, sensors pos_i and vel_i, closed by
    u_i = -k_i pos_i - c_i vel_i. With ``filt = (f, zeta)`` the law also has a second-order
    filter reading pos1 and driving act2: the loop is block-triangular (mode 1 -> filter ->
    mode 2), so its poles are the filter's and each mode's
    s^2 + (2 zeta w + c) s + w^2 + k = 0 exactly."""
    w = 2 * np.pi * np.asarray(f_hz)
    A = np.zeros((4, 4))
    B = np.zeros((4, 2))
    for i in range(2):
        A[2 * i, 2 * i + 1] = 1.0
        A[2 * i + 1, 2 * i] = -w[i] ** 2
        A[2 * i + 1, 2 * i + 1] = -2 * zeta[i] * w[i]
        B[2 * i + 1, i] = 1.0
    C = np.eye(4)[[0, 2, 1, 3]]
    G = control.ss(A, B, C, np.zeros((4, 2)), inputs=["act1", "act2"],
                   outputs=["pos1", "pos2", "vel1", "vel2"])
    Dk = -np.array([[stiffness[0], 0, velocity[0], 0], [0, stiffness[1], 0, velocity[1]]])
    if filt is None:
        K = control.ss([], [], [], Dk, inputs=G.output_labels, outputs=["act1", "act2"])
    else:
        wf = 2 * np.pi * filt[0]
        Ak = [[0, 1], [-wf**2, -2 * filt[1] * wf]]
        Bk = [[0, 0, 0, 0], [1e3, 0, 0, 0]]
        Ck = [[0, 0], [1.0, 0]]
        K = control.ss(Ak, Bk, Ck, Dk, inputs=G.output_labels, outputs=["act1", "act2"])
    return G, closed_loop(G, K)


def _analytic(f_hz, zeta, k, c):
    w = 2 * np.pi * f_hz
    wc = np.sqrt(w**2 + k)
    return wc / (2 * np.pi), (2 * zeta * w + c) / (2 * wc)


def test_known_shifts_of_a_two_mode_system():
    f, zeta = np.array([10.0, 30.0]), np.array([0.01, 0.01])
    k = np.array([0.1025 * (2 * np.pi * 10) ** 2, 0.21 * (2 * np.pi * 30) ** 2])
    c = np.array([0.08 * 2 * np.pi * 10, 0.1 * 2 * np.pi * 30])
    G, T = _two_mode_loop(f, zeta, k, c)
    pairs = match_modes(modal_table(G), modal_table(T))
    for i, p in enumerate(pairs):
        f_cl, z_cl = _analytic(f[i], zeta[i], k[i], c[i])
        assert p.reference.frequency_hz == pytest.approx(f[i], rel=1e-12)
        assert p.frequency_hz == pytest.approx(f_cl, rel=1e-10)
        assert p.damping == pytest.approx(z_cl, rel=1e-10)
        assert p.shift_percent == pytest.approx(100 * (f_cl - f[i]) / f[i], rel=1e-9)
    assert pairs[0].shift_percent == pytest.approx(5.0, rel=1e-9)  # sqrt(1.1025) = 1.05
    assert pairs[1].shift_percent == pytest.approx(10.0, rel=1e-9)  # sqrt(1.21) = 1.1
    # unpacks as (reference, matched), as the frequency-only match did
    (a, b), _ = pairs
    assert (a, b) == (pairs[0].reference, pairs[0].matched)


def test_a_heavily_damped_pair_near_a_mode_does_not_take_its_place():
    f, zeta = np.array([10.0, 30.0]), np.array([0.01, 0.01])
    k = np.array([0.1025 * (2 * np.pi * 10) ** 2, 0.21 * (2 * np.pi * 30) ** 2])
    c = np.array([0.08 * 2 * np.pi * 10, 0.1 * 2 * np.pi * 30])
    G, T = _two_mode_loop(f, zeta, k, c, filt=(29.0, 0.9))
    closed = modal_table(T)
    assert len(closed) == 3
    # nearest frequency takes the filter's 29 Hz pair, 90 % damped, for the 30 Hz mode
    assert frequency_shifts(modal_table(G), closed)[1][1] == pytest.approx(29.0, rel=1e-9)
    pairs = match_modes(modal_table(G), closed)
    f_cl, z_cl = _analytic(f[1], zeta[1], k[1], c[1])
    assert pairs[1].frequency_hz == pytest.approx(f_cl, rel=1e-10)  # 33 Hz
    assert pairs[1].damping == pytest.approx(z_cl, rel=1e-10)
    assert pairs[0].frequency_hz == pytest.approx(_analytic(f[0], zeta[0], k[0], c[0])[0])


def test_an_overdamped_mode_gets_no_partner_beyond_the_threshold():
    # mode 2 overdamped by the velocity gain (zeta 1.6: two real poles, not in the table), the
    # filter's 29 Hz pair is the only candidate left for it
    f, zeta = np.array([10.0, 30.0]), np.array([0.01, 0.01])
    k = np.array([0.0, 0.0])
    c = np.array([0.08 * 2 * np.pi * 10, 3.18 * 2 * np.pi * 30])
    G, T = _two_mode_loop(f, zeta, k, c, filt=(29.0, 0.9))
    ref, closed = modal_table(G), modal_table(T)
    assert len(closed) == 2
    pairs = match_modes(ref, closed)
    assert pairs[0].damping == pytest.approx(0.05, rel=1e-10)  # 0.01 + 0.08 / 2
    assert pairs[1].matched is None and np.isnan(pairs[1].damping)
    # 2 sin((asin 0.9 - asin 0.01) / 2) = 1.05 from the 30 Hz pole: paired without a threshold
    loose = match_modes(ref, closed, max_distance=None)
    assert loose[1].frequency_hz == pytest.approx(29.0, rel=1e-9)
    assert loose[1].distance == pytest.approx(
        abs(_pole(Mode(29.0, 0.9)) - _pole(ref[1])) / abs(_pole(ref[1])), rel=1e-9)
    assert match_modes(ref, closed, max_distance=1.1)[1].frequency_hz == pytest.approx(29.0)
    # fewer modified modes than reference modes: the rest get None
    assert match_modes(ref, closed[:1], max_distance=None)[1].matched is None


def test_sampled_loop_with_a_delay_state_gives_the_same_pairs():
    # z = exp(s dt) of the zero-order-hold sampled loop, plus a one-sample delay (a pole at
    # z = 0, which has no finite s = log(z) / dt)
    f, zeta = np.array([10.0, 30.0]), np.array([0.01, 0.01])
    k = np.array([0.1025 * (2 * np.pi * 10) ** 2, 0.21 * (2 * np.pi * 30) ** 2])
    c = np.array([0.08 * 2 * np.pi * 10, 0.1 * 2 * np.pi * 30])
    G, T = _two_mode_loop(f, zeta, k, c, filt=(29.0, 0.9))
    Tz = control.c2d(T, 1e-3, "zoh")
    n = Tz.nstates
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = Tz.A
    A[n, 0] = 1.0
    delayed = control.ss(A, np.vstack([Tz.B, np.zeros((1, Tz.ninputs))]),
                         np.hstack([Tz.C, np.zeros((Tz.noutputs, 1))]), Tz.D, 1e-3)
    with np.errstate(divide="ignore", invalid="ignore"):
        closed = modal_table(delayed)
    # two modes, the filter's pair and the delay's pole, seen as a mode of infinite frequency
    assert len(closed) == 4 and np.isinf(closed[-1].frequency_hz)
    pairs = match_modes(modal_table(G), closed)
    for i, p in enumerate(pairs):
        f_cl, z_cl = _analytic(f[i], zeta[i], k[i], c[i])
        assert p.frequency_hz == pytest.approx(f_cl, rel=1e-9)
        assert p.damping == pytest.approx(z_cl, rel=1e-8)


def test_match_modes_ignores_delay_poles_and_checks_its_arguments():
    ref = [Mode(10.0, 0.01)]
    pairs = match_modes(ref, [Mode(float("inf"), float("nan")), Mode(10.2, 0.02)])
    assert pairs[0].frequency_hz == 10.2
    assert match_modes([], [Mode(10.0, 0.01)]) == []
    assert match_modes(ref, [])[0].matched is None
    with pytest.raises(ValueError, match="max_distance"):
        match_modes(ref, ref, max_distance=0.0)
    with pytest.raises(ValueError, match="reference modes"):
        match_modes([Mode(0.0, 0.01)], ref)
    with pytest.raises(TypeError, match="damping"):
        match_modes(ref, [10.0])


def test_match_modes_takes_identified_modes():
    from labrig.ident import Mode as IdentMode

    w = 2 * np.pi * 10.3
    ident = IdentMode(10.3, 0.03, complex(-0.03 * w, w * np.sqrt(1 - 0.03**2)))
    (p,) = match_modes([Mode(10.0, 0.01)], [ident])
    assert p.matched is ident and p.damping == 0.03


def _random_pair(dt):
    rng = np.random.default_rng(11)
    G = control.rss(6, 3, 2, strictly_proper=False)
    G = control.ss(G.A, G.B, G.C, 0.3 * rng.standard_normal((3, 2)),
                   inputs=["a1", "a2"], outputs=["s1", "s2", "s3"])
    K = control.rss(2, 2, 2, strictly_proper=False)
    K = control.ss(K.A, K.B, 0.2 * np.asarray(K.C), 0.2 * rng.standard_normal((2, 2)),
                   inputs=["s3", "s1"], outputs=["a2", "a1"])
    if dt:
        G, K = control.c2d(G, dt), control.c2d(K, dt)
        G = control.ss(G.A, G.B, G.C, G.D, dt, inputs=["a1", "a2"], outputs=["s1", "s2", "s3"])
        K = control.ss(K.A, K.B, K.C, K.D, dt, inputs=["s3", "s1"], outputs=["a2", "a1"])
    return G, K


@pytest.mark.parametrize("dt", [0.0, 0.01])
def test_closed_loop_matches_python_control_feedback(dt):
    G, K = _random_pair(dt)
    T = closed_loop(G, K)
    assert T.input_labels == ["a1", "a2"]
    assert T.output_labels == ["s1", "s2", "s3", "u_a2", "u_a1"]
    # reference: K reordered to the plant's channel order, positive feedback on the full loop
    Kfull = control.ss(K.A, np.asarray(K.B)[:, [1, 0]] @ np.array([[1, 0, 0], [0, 0, 1]]),
                       np.asarray(K.C)[[1, 0]], np.asarray(K.D)[[1, 0]][:, [1, 0]]
                       @ np.array([[1, 0, 0], [0, 0, 1]]), dt)
    ref = control.feedback(control.ss(G.A, G.B, G.C, G.D, dt), Kfull, sign=1)
    u_ref = Kfull * ref
    w = np.array([0.3, 1.7, 4.0])
    if dt:
        w = w / 10
    got = np.asarray(control.frequency_response(T, w, squeeze=False).complex)
    want_y = np.asarray(control.frequency_response(ref, w, squeeze=False).complex)
    want_u = np.asarray(control.frequency_response(u_ref, w, squeeze=False).complex)
    # the reference is a series of a feedback: its own rounding reaches ~1e-8 relative on this
    # random pair, depending on the BLAS build and thread count (7.7e-9 seen in a fresh CI venv)
    np.testing.assert_allclose(got[:3], want_y, rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(got[3:], want_u[[1, 0]], rtol=1e-7, atol=1e-12)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(T.A)),
                               np.sort_complex(ref.poles()), rtol=1e-8, atol=1e-10)


def test_closed_loop_damps_a_collocated_mode():
    # velocity feedback on a 1 % mode: u = -c dy/dt adds damping, modal_table sees it
    w0 = 2 * np.pi * 10
    G = control.ss([[0, w0], [-w0, -2 * 0.01 * w0]], [[0], [1]], [[0, 1]], [[0]],
                   inputs=["act"], outputs=["sen"])
    K = control.ss([], [], [], [[-2 * 0.09 * w0]], inputs=["sen"], outputs=["act"])
    (mode,) = modal_table(closed_loop(G, K))
    assert mode.damping == pytest.approx(0.1, rel=1e-9)


def test_closed_loop_refuses_unknown_channels_and_mixed_rates():
    G, K = _random_pair(0.0)
    bad = control.ss([], [], [], [[1.0]], inputs=["nope"], outputs=["a1"])
    with pytest.raises(ValueError, match="output 'nope'"):
        closed_loop(G, bad)
    Gd, _ = _random_pair(0.01)
    with pytest.raises(ValueError, match="same sampling period"):
        closed_loop(Gd, K)
