"""The sampled loop model (labrig.sampled): zero-order hold and latency, stability and margin,
time response and noise, each checked against an independent computation."""

import control
import numpy as np
import pytest

from labrig.ident import modal_statespace
from labrig.sampled import (
    closed_loop,
    latency_plant,
    loop_noise_rms,
    loop_sensitivity,
    loop_stability,
    modulus_margin_plant,
    simulate_loop,
)
from labrig.synthesis import hinfnorm, lft

DT = 1e-3


def _plant() -> control.StateSpace:
    """Two collocated patches on a two-mode structure (12 and 47 Hz), with a static coupling."""
    G = modal_statespace([12.0, 47.0], [0.01, 0.02], [[300.0, 100.0], [-200.0, 500.0]],
                         [[1.0, -0.6], [0.4, 1.0]], feedthrough=[[0.2, 0.0], [0.0, 0.15]])
    return control.ss(G.A, G.B, G.C, G.D, inputs=["a1", "a2"], outputs=["s1", "s2"])


def _law(gain: float = -0.8) -> control.StateSpace:
    """A decentralized high-pass law ``u_i = gain s/(s + 60) y_i``, Tustin at DT."""
    k = control.c2d(control.tf([gain, 0.0], [1.0, 60.0]), DT, "tustin")
    K = control.append(control.ss(k), control.ss(k))
    return control.ss(K.A, K.B, K.C, K.D, DT, inputs=["s1", "s2"], outputs=["a1", "a2"])


@pytest.mark.parametrize("latency", [0, 1, 3])
def test_latency_plant_is_the_hold_model_times_z_to_the_minus_latency(latency):
    G = _plant()
    Gz = latency_plant(G, DT, latency)
    zoh = control.c2d(G, DT, "zoh")
    for f in (0.5, 12.0, 47.0, 300.0, 499.0):
        z = np.exp(2j * np.pi * f * DT)
        np.testing.assert_allclose(Gz(z), zoh(z) * z ** (-latency), rtol=1e-9, atol=1e-12)
    assert Gz.input_labels == ["a1", "a2"] and Gz.output_labels == ["s1", "s2"]
    assert Gz.nstates == G.nstates + 2 * latency
    if latency:
        assert not np.any(np.asarray(Gz.D))


def test_latency_plant_adds_only_the_delay_to_a_sampled_plant():
    zoh = control.c2d(_plant(), DT, "zoh")
    Gz = latency_plant(zoh, DT, 1)
    z = np.exp(2j * np.pi * 30.0 * DT)
    np.testing.assert_allclose(Gz(z), zoh(z) / z, rtol=1e-10)


@pytest.mark.parametrize("kwargs, match", [
    ({"dt": 0.0}, "dt must be a positive"),
    ({"dt": DT, "latency_samples": -1}, "latency_samples"),
    ({"dt": DT, "latency_samples": 1.5}, "latency_samples"),
    ({"dt": 2 * DT}, "sampled at"),
])
def test_latency_plant_checks_its_arguments(kwargs, match):
    G = control.c2d(_plant(), DT, "zoh") if kwargs.get("dt") == 2 * DT else _plant()
    with pytest.raises(ValueError, match=match):
        latency_plant(G, **kwargs)


def _smallest_return_difference(Gz, Kz, n: int = 20_001) -> float:
    """min over a dense unit-circle grid of sigma_min(I - Gz Kz): the modulus margin from
    below (the grid can only miss the minimum)."""
    z = np.exp(1j * np.linspace(0.0, np.pi, n))
    values = []
    for zk in z:
        R = np.eye(2) - Gz(zk) @ Kz(zk)
        values.append(np.linalg.svd(R, compute_uv=False)[-1])
    return float(min(values))


def test_loop_stability_matches_eigenvalues_and_a_frequency_sweep():
    Gz, Kz = latency_plant(_plant(), DT), _law()
    radius, margin = loop_stability(Gz, Kz)
    loop = closed_loop(Gz, Kz)
    assert radius == pytest.approx(np.max(np.abs(np.linalg.eigvals(np.asarray(loop.A)))),
                                   rel=1e-12)
    assert radius < 1.0
    swept = _smallest_return_difference(Gz, Kz)
    assert margin <= swept * (1 + 1e-9) and margin == pytest.approx(swept, rel=1e-3)
    assert loop_stability(Gz, None) == (pytest.approx(max(abs(np.linalg.eigvals(
        np.asarray(Gz.A))))), float("inf"))


def test_an_unstable_loop_has_no_margin():
    Gz = latency_plant(_plant(), DT)
    radius, margin = loop_stability(Gz, _law(gain=-40.0))
    assert radius >= 1.0 and margin == 0.0


def test_modulus_margin_plant_closes_on_the_scaled_sensitivity():
    Gz, Kz = latency_plant(_plant(), DT), _law()
    _, margin = loop_stability(Gz, Kz)
    M = modulus_margin_plant(Gz, 0.5)
    level = float(hinfnorm(lft(M, Kz, 2, 2))[0])
    assert level == pytest.approx(0.5 / margin, rel=1e-6)


def test_simulate_loop_matches_python_control():
    Gz, Kz = latency_plant(_plant(), DT), _law()
    rng = np.random.default_rng(3)
    w = rng.normal(size=(400, 2))
    y, u = simulate_loop(Gz, Kz, w)
    ref = control.forced_response(closed_loop(Gz, Kz), U=w.T).outputs.T
    np.testing.assert_allclose(y, ref[:, :2], rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(u, ref[:, 2:], rtol=1e-9, atol=1e-12)
    y0, u0 = simulate_loop(Gz, None, w)
    np.testing.assert_allclose(y0, control.forced_response(Gz, U=w.T).outputs.T, atol=1e-12)
    assert not u0.any()
    with pytest.raises(ValueError, match="excitation must have shape"):
        simulate_loop(Gz, Kz, w[:, :1])


def test_loop_noise_rms_matches_a_long_simulation():
    """The Lyapunov RMS against white noise fed through the loop for 400,000 ticks."""
    Gz, Kz = latency_plant(_plant(), DT), _law()
    noise = np.array([2e-3, 1e-3])
    expected = loop_noise_rms(Gz, Kz, noise, 0)
    n = 400_000
    e = np.random.default_rng(11).normal(size=(n, 2)) * noise
    plant = control.ss(Gz.A, np.hstack([Gz.B, np.zeros((Gz.nstates, 2))]), Gz.C,
                       np.hstack([Gz.D, np.eye(2)]), DT, inputs=["a1", "a2", "n1", "n2"],
                       outputs=["s1", "s2"])
    loop = closed_loop(plant, Kz)
    y = control.forced_response(loop, U=np.hstack([np.zeros((n, 2)), e]).T).outputs[0]
    assert np.std(y[1000:]) == pytest.approx(expected, rel=0.02)
    assert loop_noise_rms(Gz, None, noise, 1) == pytest.approx(1e-3)


@pytest.mark.parametrize("latency", [0, 1, 2])
def test_loop_sensitivity_is_one_over_the_return_difference(latency):
    G = _plant()
    k = control.c2d(control.tf([-0.8, 0.0], [1.0, 60.0]), DT, "tustin")
    K = control.ss(control.ss(k).A, control.ss(k).B, control.ss(k).C, control.ss(k).D, DT,
                   inputs=["s1"], outputs=["a1"])
    f = np.array([5.0, 12.0, 47.0, 200.0])
    S = loop_sensitivity(G, K, f, latency_samples=latency)
    g = control.c2d(control.ss(G.A, G.B[:, [0]], G.C[[0]], G.D[[0]][:, [0]]), DT, "zoh")
    z = np.exp(2j * np.pi * f * DT)
    direct = 1.0 / (1.0 - np.array([g(zk) * k(zk) for zk in z]).ravel() * z ** (-latency))
    np.testing.assert_allclose(S, direct, rtol=1e-9)


def test_docstring_examples_run():
    import doctest

    import labrig.sampled

    result = doctest.testmod(labrig.sampled)
    assert result.attempted >= 8 and result.failed == 0
