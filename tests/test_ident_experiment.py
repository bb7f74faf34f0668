"""beam-identify end to end on the simulated FEM beam rig at the issue's noise level (sensor noise
1 % of the readings' RMS: the shipped calibration's ADC noise raised from 0.5 to 1.3 mV), at
reduced length (2 + 2 periods of 1 s kept instead of 5 + 3), the same method: the issue's targets
(validation fit >= 95 %, in-band modes within 0.5 % of the physics model's, whiteness and
input-independence tests passed at 99 % on the validation record, PEM not worse than its
subspace start) at order 14, and the records, the model and its validation read back from the
run file and the model file."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from labrig.commands.run import run_experiment
from labrig.ident import IdData, modal_table
from labrig.ident.validation import compare, residual_test
from labrig.modelfile import load_statespace
from labrig.rig import Rig
from labrig.store import iter_run_files, open_run

BAND_HZ = (3.0, 600.0)


NOISE_RMS_V = 1.3e-3  # at the ADC: 13 mV in reading units (10:1 buffer), 1 % of ~1.3 V RMS


def noisy_calibration(folder: Path) -> Path:
    """The shipped beam calibration on the FEM plant with the sensor noise at NOISE_RMS_V."""
    text = (Path(__file__).parents[1] / "calibrations" / "beam.toml").read_text()
    text, n = re.subn(r"(?m)^noise_rms_v = .*$", f"noise_rms_v = {NOISE_RMS_V!r}", text)
    text, m = re.subn(r'(?m)^source = "[a-z]+"', 'source = "fem"', text)
    assert n == 1 and m == 1
    path = folder / "beam.toml"
    path.write_text(text)
    return path


def test_beam_identify_short_run(tmp_path, capsys):
    model_file = tmp_path / "beam14.h5"
    cal = noisy_calibration(tmp_path)
    argv = ["--rig", str(cal), "--out", str(tmp_path / "runs"), "--live", "off", "--seed", "3",
            "--periods", "3", "--validation-periods", "3", "--model-file", str(model_file)]
    assert run_experiment("beam-identify", argv) == 0
    out = capsys.readouterr().out
    assert "validation fit" in out and "calibration: [plant] source = \"file\"" in out
    (path,) = list(iter_run_files(tmp_path / "runs"))
    with Rig.open(cal) as rig:
        reference = rig.plant  # the FEM structure, without the sensor front end
        noise = NOISE_RMS_V / rig.calibration.sensors["sensor"].volts_per_unit
    with open_run(path) as run:
        assert run.status == "completed" and run.experiment == "beam-identify"
        assert run.metadata["seeds"] == {"estimation": 3, "validation": 4}
        streams = run.streams
        names = {"sensors", "actuators", "validation_sensors", "validation_actuators"}
        assert names <= set(streams)
        assert streams["actuators"].channels == ["act1", "act2"]
        assert streams["sensors"].n_samples == 3 * 5000
        assert streams["validation_sensors"].n_samples == 3 * 5000
        # the two records are different multisine realisations within the patch limits
        u_est, u_val = streams["actuators"].data, streams["validation_actuators"].data
        assert 0.008 < noise / np.std(streams["validation_sensors"].data[5000:]) < 0.012
        assert np.max(np.abs(u_est)) <= 20.0 + 1e-9
        assert abs(np.corrcoef(u_est[:5000, 0], u_val[:5000, 0])[0, 1]) < 0.2
        res = run.results
        model = res.models["beam14"]
        assert model.nstates == 14 and model.dt == 1 / 5000.0
        assert list(model.input_labels) == ["act1", "act2"]
        assert list(model.output_labels) == ["sensor"]
        fit = res.metrics["validation_fit_percent"].value
        assert fit >= 95.0
        assert run.metadata["headline"] == "validation_fit_percent"
        assert res.metrics["subspace_fit_percent"].value <= fit
        assert "beam14_subspace" in res.models
        assert res.arrays["innovations_gain"].shape == (14, 1)
        assert res.array_attrs["modal_table"]["columns"] == ["frequency_hz", "damping_ratio"]
        assert res.models["beam14_readings"].nstates == 15
        # the validation fit and residual tests are reproduced from the stored streams, the
        # stored front-end prefilter and the model: the record relates high-passed patch volts
        # to the readings, the model is the structure without the front end
        b, a = res.arrays["front_end_numerator"], res.arrays["front_end_denominator"]
        val = IdData.from_run(run, "validation_actuators", "validation_sensors")
        val = val.prefilter(b, a, outputs=False)[5000:]
        assert compare(model, val).fit_percent[0] == np.float64(fit)
        K = res.arrays["innovations_gain"]
        rt = residual_test(model, val, K=K)
        assert rt.passed, (rt.whiteness_statistic, rt.independence_statistic)
        assert res.metrics["residual_tests_passed"].value == 1
        assert res.metrics["whiteness_statistic"].value == pytest.approx(
            rt.whiteness_statistic[0], rel=1e-9)
        # the raw readings against the model with the front end: the same fit
        raw = IdData.from_run(run, "validation_actuators", "validation_sensors")[5000:]
        assert compare(res.models["beam14_readings"], raw).fit_percent[0] >= 95.0
        # the modal table holds the in-band modes only; the residual states are stored apart
        table = res.arrays["modal_table"]
        assert np.all((table[:, 0] >= BAND_HZ[0]) & (table[:, 0] <= BAND_HZ[1]))
        assert res.arrays["residual_dynamics"].shape == (2, 2)
        assert np.all(res.arrays["residual_dynamics"][:, 0] > BAND_HZ[1])
    # identified modes in the excited band sit within 0.5 % of the simulated plant's
    truth = [m.frequency_hz for m in modal_table(reference) if m.damping_ratio < 1]
    in_band = [f for f in truth if BAND_HZ[0] <= f <= BAND_HZ[1]]
    assert len(in_band) == len(table) == 5
    for f, found in zip(in_band, table[:, 0], strict=True):
        assert abs(found / f - 1) < 0.005, (f, found)
    # the model file and the run-file reference hold the same model
    ref = f"{path}:/results/models/beam14"
    for source in (model_file, ref):
        loaded = load_statespace(source)
        np.testing.assert_array_equal(loaded.A, model.A)
        np.testing.assert_array_equal(loaded.D, model.D)


def test_front_end_prefilter_is_the_bilinear_high_pass_of_the_calibration():
    # the bilinear map of s / (s + 1/tau): (1 - z^-1) / (1 + alpha) over
    # 1 - (1 - alpha) / (1 + alpha) z^-1, alpha = dt / (2 tau); plus the script's doctests
    import doctest
    import importlib.util

    path = Path(__file__).parents[1] / "experiments" / "beam_identify.py"
    spec = importlib.util.spec_from_file_location("beam_identify_under_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert doctest.testmod(module).failed == 0
    with Rig.open("beam", backend="sim") as rig:
        sensor = rig.calibration.sensors["sensor"]
    tau = sensor.front_end.time_constant_s
    alpha = 1 / 5000.0 / (2 * tau)
    b, a = module.front_end_filter(sensor, 5000.0)
    np.testing.assert_allclose(b, np.array([1.0, -1.0]) / (1 + alpha), rtol=1e-12)
    np.testing.assert_allclose(a, [1.0, -(1 - alpha) / (1 + alpha)], rtol=1e-12)
    assert tau == pytest.approx(1e7 * 3.87e-8)  # 10 MOhm and the 38.7 nF patch: 0.41 Hz
