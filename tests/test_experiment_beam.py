"""The beam chain end to end on the simulated FEM beam: beam-identify (short record), beam-design
(one start), beam-80hz at reduced length; the reduction is recomputed from the raw sensor
stream of the run file. Plus the design's building blocks against independent references."""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import control
import numpy as np
import pytest

from labrig import analysis
from labrig.commands.run import REPOSITORY_EXPERIMENTS, run_experiment
from labrig.errors import LabrigError
from labrig.store import iter_run_files, open_run
from labrig.synthesis import lft

SWITCH_ON_S, DURATION_S, SETTLE_S, FADE_S = 2.0, 4.0, 0.5, 0.2


def _module(name: str):
    """An experiment script imported as a module (as ``labrig run`` does)."""
    path = REPOSITORY_EXPERIMENTS / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"test_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def fem_calibration(folder: Path) -> Path:
    """A copy of the shipped beam calibration with the simulator on the FEM plant."""
    text = (REPOSITORY_EXPERIMENTS.parent / "calibrations" / "beam.toml").read_text()
    text, n = re.subn(r'(?m)^source = "[a-z]+"', 'source = "fem"', text)
    assert n == 1
    path = folder / "beam.toml"
    path.write_text(text)
    return path


def _runs(folder: Path, experiment: str) -> list[Path]:
    out = []
    for path in iter_run_files(folder):
        with open_run(path) as run:
            if run.experiment == experiment:
                out.append(path)
    return out


def test_chain_identify_design_80hz_reduction_from_the_raw_stream(tmp_path, capsys):
    cal = str(fem_calibration(tmp_path))
    runs = str(tmp_path / "runs")
    assert run_experiment("beam-identify", [
        "--rig", cal, "--out", runs, "--live", "off", "--periods", "3",
        "--validation-periods", "2", "--seed", "3"]) == 0
    assert run_experiment("beam-design", [
        "--rig", cal, "--out", runs, "--live", "off", "--starts", "0",
        "--workers", "1", "--no-reference"]) == 0
    design_out = capsys.readouterr().out
    assert "predicted sensitivity at 80 Hz" in design_out
    assert run_experiment("beam-80hz", [
        "--rig", cal, "--out", runs, "--live", "off", "--duration", str(DURATION_S),
        "--switch-on", str(SWITCH_ON_S), "--settle", str(SETTLE_S),
        "--fade-in", str(FADE_S)]) == 0
    printed = capsys.readouterr().out

    (design,) = _runs(tmp_path / "runs", "beam-design")
    (test,) = _runs(tmp_path / "runs", "beam-80hz")
    with open_run(design) as run:
        assert run.status == "completed"
        K = run.results.controllers["K5"]
        assert K.nstates == 5 and K.dt == pytest.approx(1 / 5000.0)
        assert K.input_labels == ["sensor"] and K.output_labels == ["act1"]
        assert run.results.metrics["closed_loop_spectral_radius"].value < 1.0
        predicted = run.results.metrics["predicted_reduction_percent"].value
        # the discrete loop on the identified model amplifies no band by more than 6 dB (the
        # one-start design may leave gamma a little above 1 at the notch's skirt; it says so)
        gamma = run.results.metrics["gamma"].value
        assert ("WARNING: gamma > 1" in design_out) == (gamma > 1)
        predicted_max_s = run.results.metrics["max_sensitivity"].value
        assert predicted_max_s <= 2.0
        # the controller is stable: it can be switched on and off safely
        assert np.max(np.abs(np.linalg.eigvals(np.asarray(K.A)))) < 1.0
    with open_run(test) as run:
        assert run.status == "completed"
        params = run.metadata["parameters"]
        assert params["plant_source"] == "fem"
        assert params["controller"] == str(design)
        stream = run.streams["sensors"]
        rate = stream.sample_rate_hz
        y = stream["sensor"]
        assert y.size == int(DURATION_S * rate)
        before, _ = analysis.amplitude_at(y, rate, 80.0, FADE_S + SETTLE_S, SWITCH_ON_S)
        after, _ = analysis.amplitude_at(y, rate, 80.0, SWITCH_ON_S + SETTLE_S, DURATION_S)
        red = analysis.reduction(before, after)
        metrics = run.results.metrics
        assert metrics["reduction_percent"].unit == "%"
        assert metrics["reduction_percent"].value == pytest.approx(red.percent, rel=1e-9)
        assert metrics["reduction_db"].value == pytest.approx(red.db, rel=1e-9)
        assert metrics["amplitude_before_v"].value == pytest.approx(before, rel=1e-9)
        assert run.headline[0] == "reduction_percent"
        assert f"reduction: {red.percent:.1f} % ({red.db:.1f} dB)" in printed
        # the one-start design (the resonant start alone, in this process) removes almost all of
        # the 80 Hz response, and the FEM rig (noise, quantisation, unmodelled modes, latency)
        # agrees with the prediction on the identified model
        assert red.percent >= 95.0
        assert red.percent == pytest.approx(predicted, abs=1.5)
        # |S| measured from the raw stream (sensor noise spectra with the controller on / off)
        segment_s = min(SWITCH_ON_S - FADE_S - SETTLE_S, DURATION_S - SWITCH_ON_S - SETTLE_S) / 4
        f_s, s_measured = analysis.spectrum_ratio(
            y[int(round((FADE_S + SETTLE_S) * rate)):int(round(SWITCH_ON_S * rate))],
            y[int(round((SWITCH_ON_S + SETTLE_S) * rate)):], rate, segment_s=segment_s,
            band_hz=(max(2.0, 1 / segment_s), 0.45 * rate))
        np.testing.assert_allclose(metrics["measured_sensitivity"].value, s_measured, rtol=1e-9)
        assert np.max(s_measured) <= 2.0
        assert metrics["measured_max_sensitivity"].value == pytest.approx(np.max(s_measured))
        assert metrics["predicted_max_sensitivity"].value == pytest.approx(predicted_max_s)
        assert metrics["simulator_max_sensitivity"].value <= 2.0
        # the notch: the band holding 80 Hz is the deepest, far below the rest
        assert abs(f_s[np.argmin(s_measured)] - 80.0) < 10.0
        assert np.min(s_measured) < 0.1 < np.median(s_measured)
        assert metrics["predicted_reduction_percent"].value == pytest.approx(predicted)
        # the disturbance reaches the sensor (far above the noise) before the switch-on
        assert before > 20 * 5e-3
        (on,) = [e for e in run.events if e.kind == "controller_on"]
        assert on.t == pytest.approx(SWITCH_ON_S, abs=1 / rate)
        acts = run.streams["actuators"]
        u = acts.data
        limits = np.array([[-50.0, 150.0], [-50.0, 150.0]])
        assert np.all(u >= limits[:, 0]) and np.all(u <= limits[:, 1])
        act1 = acts["act1"]
        k_on = int(round(SWITCH_ON_S * rate))
        assert np.all(act1[:k_on] == 0.0)             # off until the switch-on
        assert np.max(np.abs(act1[k_on:])) > 0.1      # and working after it
        assert np.max(np.abs(np.diff(act1[k_on - 5:k_on + 50]))) < 1.0   # no bump
        assert metrics["peak_act1_v"].value == pytest.approx(np.max(np.abs(act1)))
        assert metrics["clamped_act1"].value == 0
        assert (test.parent / "beam_80hz.png").read_bytes()[:4] == b"\x89PNG"

    # off the design frequency the resonator rejects less; the simulator's linear plant predicts
    # how much, and the design's 80 Hz prediction is labelled as such
    assert run_experiment("beam-80hz", [
        "--rig", cal, "--out", runs, "--live", "off", "--duration", str(DURATION_S),
        "--switch-on", str(SWITCH_ON_S), "--settle", str(SETTLE_S),
        "--fade-in", str(FADE_S), "--frequency", "82"]) == 0
    assert re.search(r"the design predicted [0-9.]+ % at its 80 Hz", capsys.readouterr().out)
    (off_design,) = [r for r in _runs(tmp_path / "runs", "beam-80hz") if r != test]
    with open_run(off_design) as run:
        y = run.streams["sensors"]["sensor"]
        rate = run.streams["sensors"].sample_rate_hz
        before, _ = analysis.amplitude_at(y, rate, 82.0, FADE_S + SETTLE_S, SWITCH_ON_S)
        after, _ = analysis.amplitude_at(y, rate, 82.0, SWITCH_ON_S + SETTLE_S, DURATION_S)
        measured = analysis.reduction(before, after).percent
        linear = run.results.metrics["simulator_predicted_reduction_percent"].value
    assert measured == pytest.approx(linear, abs=3.0)
    assert measured < predicted - 1.0


def test_80hz_without_a_design_run_names_the_command_to_run(tmp_path):
    with pytest.raises(LabrigError, match="labrig run beam-design"):
        run_experiment("beam-80hz", ["--out", str(tmp_path / "empty"), "--live", "off"])


def test_design_without_an_identify_run_names_the_command_to_run(tmp_path):
    with pytest.raises(LabrigError, match="labrig run beam-identify"):
        run_experiment("beam-design", ["--out", str(tmp_path / "empty"), "--live", "off"])


def test_80hz_refuses_windows_too_short_for_the_lock_in(tmp_path, capsys):
    with pytest.raises(SystemExit):
        run_experiment("beam-80hz", ["--out", str(tmp_path), "--duration", "2.1",
                                     "--switch-on", "2.0"])
    assert "holds fewer than 10 periods" in capsys.readouterr().err


def _two_mode_plant() -> control.StateSpace:
    """A collocated two-mode beam-like model (act1, act2 -> sensor), 30 and 140 Hz."""
    w = 2 * np.pi * np.array([30.0, 140.0])
    A = np.zeros((4, 4))
    for i, wi in enumerate(w):
        A[2 * i:2 * i + 2, 2 * i:2 * i + 2] = [[0, 1], [-wi**2, -2 * 0.01 * wi]]
    B = np.array([[0, 0], [1.0, 0.6], [0, 0], [1.0, -0.8]]) * 2e3
    C = np.array([[1.0, 0.0, 1.0, 0.0]])
    return control.ss(A, B, C, [[0.01, 0.0]], inputs=["act1", "act2"], outputs=["sensor"])


def test_generalised_plant_gives_wp_s_and_wu_ks_for_the_reference():
    bd = _module("beam_design")
    G = _two_mode_plant()
    w0 = 2 * np.pi * 80.0
    design = bd.DesignWeights(w0, 0.2, 50.0, 1 / 5000.0)
    P = design.generalised_plant(G)
    assert P.input_labels == ["d_act2", "d_ref", "act1"]
    assert P.output_labels == ["z_deviation", "z_act1", "sensor"]
    k = -3.0
    T = lft(P, control.ss([], [], [], [[k]]), nmeas=1, ncon=1)
    for f in (20.0, 80.0, 300.0):
        s = 2j * np.pi * f
        g1 = complex(G(s)[0, 0]) * complex(design.latency(s))
        g2 = complex(G(s)[0, 1])
        S = 1 / (1 - g1 * k)                  # positive feedback u = k y, as in the loop
        wp, wu, wd = complex(design.Wp(s)), complex(design.Wu(s)), complex(design.Wd(s))
        t = np.asarray(T(s))
        np.testing.assert_allclose(t[0, 1], -wp * S * design.y0, rtol=1e-8)
        np.testing.assert_allclose(t[1, 1], -wu * k * S * design.y0, rtol=1e-8)
        np.testing.assert_allclose(t[0, 0], wp * S * g2 * wd, rtol=1e-8)
    assert abs(complex(design.Wp(1j * w0))) * design.y0 == pytest.approx(bd.WP_PEAK)
    assert abs(complex(design.Wd(1j * w0))) == pytest.approx(bd.DISTURBANCE_V)


@pytest.fixture(scope="module")
def fem_beam(tmp_path_factory) -> control.StateSpace:
    """The simulated beam's plant as the readings see it (FEM + sensor front end), continuous."""
    from labrig.rig import Rig

    with Rig.open(fem_calibration(tmp_path_factory.mktemp("cal"))) as rig:
        return rig.measured_plant


def test_resonant_start_sets_the_loop_gain_at_80hz(fem_beam):
    bd = _module("beam_design")
    G = fem_beam
    w0 = 2 * np.pi * 80.0
    design = bd.DesignWeights(w0, 0.2, 50.0, 1 / 5000.0)
    K0 = bd.resonant_start(G, design)
    assert K0.nstates == bd.ORDER
    s = 1j * w0
    loop = complex(G(s)[0, 0]) * complex(design.latency(s)) * complex(K0(s))
    assert loop == pytest.approx(-bd.START_LOOP_GAIN, rel=1e-9)


def test_predicted_sensitivity_matches_a_time_domain_simulation(fem_beam):
    """predict()'s |S(80 Hz)| against the steady state of the simulated discrete loop
    (python-control forced_response with the one-sample delay), an independent route."""
    bd = _module("beam_design")
    rate = 5000.0
    G = fem_beam
    design = bd.DesignWeights(2 * np.pi * 80.0, 0.2, 50.0, 1 / rate)
    Kd = control.c2d(bd.resonant_start(G, design), 1 / rate, "tustin",
                     prewarp_frequency=2 * np.pi * 80.0)
    Gz = control.c2d(G, 1 / rate, "zoh")
    pred = bd.predict(Gz, G, Kd, rate, 80.0)
    assert pred.spectral_radius < 1.0
    z1 = control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], 1 / rate)
    g1 = control.ss(Gz.A, Gz.B[:, [0]], Gz.C, Gz.D[:, [0]], 1 / rate)
    g2 = control.ss(Gz.A, Gz.B[:, [1]], Gz.C, Gz.D[:, [1]], 1 / rate)
    n = int(4 * rate)
    t = np.arange(n) / rate
    d = np.sin(2 * np.pi * 80.0 * t)
    y_open = control.forced_response(g2, T=t, U=d).outputs
    # the disturbance's sensor response enters the loop as an output disturbance
    y_closed = control.forced_response(control.feedback(1, z1 * g1 * Kd, sign=1), T=t,
                                       U=y_open).outputs
    a_open, _ = analysis.amplitude_at(y_open, rate, 80.0, 2.0)
    a_closed, _ = analysis.amplitude_at(y_closed, rate, 80.0, 2.0)
    assert a_closed / a_open == pytest.approx(pred.sensitivity_80, rel=1e-3)
    # labrig.analysis.loop_sensitivity (from the continuous plant, ZOH inside) agrees
    s80 = analysis.loop_sensitivity(G, control.ss(Kd.A, Kd.B, Kd.C, Kd.D, Kd.dt,
                                                  inputs=["sensor"], outputs=["act1"]),
                                    np.array([80.0]))
    assert abs(s80[0]) == pytest.approx(a_closed / a_open, rel=1e-3)


def test_fade_in_and_load_controller_of_a_model_file(tmp_path):
    b80 = _module("beam_80hz")
    env = b80.fade_in(np.linspace(0, 1, 11), 0.5)
    assert env[0] == 0.0 and env[5] == 1.0 and np.all(np.diff(env) >= 0)
    from labrig.modelfile import save_statespace

    K = control.ss([[0.5]], [[1.0]], [[2.0]], [[0.1]], 1 / 5000.0, inputs=["sensor"],
                   outputs=["act1"])
    save_statespace(tmp_path / "k.h5", K)
    loaded = b80.load_controller(tmp_path / "k.h5")
    np.testing.assert_allclose(loaded.A, K.A)
    assert loaded.output_labels == ["act1"]
    with pytest.raises(LabrigError, match="does not exist"):
        b80.load_controller(tmp_path / "missing.h5")


def test_spectrum_ratio_recovers_a_known_filter_from_noise():
    """White noise through a resonant digital filter (scipy.signal.lfilter): the band ratios of
    the spectra after / before match the filter's |H| (scipy.signal.freqz) averaged the same way,
    an independent route; and bad arguments are named."""
    from scipy import signal

    rate = 5000.0
    rng = np.random.default_rng(7)
    n = rng.standard_normal(int(20 * rate))
    # a resonance at 300 Hz (damping 0.05) plus a direct path: |H| from 0.5 to about 5
    b, a = signal.iirpeak(300.0, 10.0, fs=rate)
    y = 0.5 * n + 5.0 * signal.lfilter(b, a, n)
    f, r = analysis.spectrum_ratio(n, y, rate, segment_s=0.5)
    _, h = signal.freqz(b, a, worN=np.linspace(0, rate / 2, 1251), fs=rate)
    grid = np.linspace(0, rate / 2, 1251)
    H = np.abs(0.5 + 5.0 * h)
    expected = np.interp(f, grid, H)
    peak = np.argmax(r)
    assert abs(f[peak] - 300.0) < 25.0     # 1/6-octave bands: 35 Hz wide at 300 Hz
    smooth = (np.abs(f - 300.0) > 60.0)  # bands where |H| hardly varies inside a band
    np.testing.assert_allclose(r[smooth], expected[smooth], rtol=0.1)
    assert 3.0 < r[peak] < 5.6
    with pytest.raises(ValueError, match="segment_s"):
        analysis.spectrum_ratio(n[:100], y[:100], rate, segment_s=1.0)
    with pytest.raises(ValueError, match="band_hz"):
        analysis.spectrum_ratio(n, y, rate, band_hz=(10.0, 4000.0))
    with pytest.raises(ValueError, match="1-D"):
        analysis.spectrum_ratio(n.reshape(-1, 2), y, rate)
