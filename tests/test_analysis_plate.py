"""Analysis functions added for the plate experiments: rms, match_modes, closed_loop; checked
against numpy, brute-force assignment and python-control's feedback."""

from __future__ import annotations

import itertools

import control
import numpy as np
import pytest

from labrig.analysis import Mode, closed_loop, match_modes, modal_table, rms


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


def _cost(ref, assigned):
    return sum(abs(np.log(b.frequency_hz / a.frequency_hz))
               for a, b in zip(ref, assigned, strict=True))


def test_match_modes_is_the_optimal_assignment():
    rng = np.random.default_rng(4)
    for _ in range(20):
        ref = [Mode(float(f), 0.01) for f in np.sort(rng.uniform(1, 100, 4))]
        new = [Mode(float(f), 0.02) for f in rng.uniform(1, 100, 5)]
        pairs = match_modes(ref, new)
        assert [a for a, _ in pairs] == ref
        assert len({id(b) for _, b in pairs}) == len(ref)

        best = min(_cost(ref, p) for p in itertools.permutations(new, len(ref)))
        assert _cost(ref, [b for _, b in pairs]) == pytest.approx(best, rel=1e-12)
    with pytest.raises(ValueError, match="fewer than"):
        match_modes([Mode(1.0, 0.0), Mode(2.0, 0.0)], [Mode(1.0, 0.0)])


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
    np.testing.assert_allclose(got[:3], want_y, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(got[3:], want_u[[1, 0]], rtol=1e-9, atol=1e-12)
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
