"""beam-identify end to end on the simulated beam rig, at reduced length: both records, the
identified model and its validation read back from the run file and the model file."""

from __future__ import annotations

import numpy as np
from _one_blas_thread import one_blas_thread  # noqa: F401  (autouse fixture)

from labrig.commands.run import run_experiment
from labrig.ident import IdData, modal_table
from labrig.ident.validation import compare
from labrig.modelfile import load_statespace
from labrig.rig import Rig
from labrig.store import iter_run_files, open_run

BAND_HZ = (3.0, 600.0)


def test_beam_identify_short_run(tmp_path, capsys):
    model_file = tmp_path / "beam14.h5"
    argv = ["--out", str(tmp_path / "runs"), "--live", "off", "--backend", "sim", "--seed", "3",
            "--period", "0.4", "--periods", "3", "--validation-periods", "2",
            "--model-file", str(model_file)]
    assert run_experiment("beam-identify", argv) == 0
    out = capsys.readouterr().out
    assert "validation fit" in out and "calibration: [plant] source = \"file\"" in out
    (path,) = list(iter_run_files(tmp_path / "runs"))
    with Rig.open("beam", backend="sim") as rig:
        reference = rig.measured_plant
    with open_run(path) as run:
        assert run.status == "completed" and run.experiment == "beam-identify"
        assert run.metadata["seeds"] == {"estimation": 3, "validation": 4}
        streams = run.streams
        names = {"sensors", "actuators", "validation_sensors", "validation_actuators"}
        assert names <= set(streams)
        assert streams["actuators"].channels == ["act1", "act2"]
        assert streams["sensors"].n_samples == 3 * 2000
        assert streams["validation_sensors"].n_samples == 2 * 2000
        # the two records are different multisine realisations within the patch limits
        u_est, u_val = streams["actuators"].data, streams["validation_actuators"].data
        assert np.max(np.abs(u_est)) <= 20.0 + 1e-9
        assert abs(np.corrcoef(u_est[:2000, 0], u_val[:2000, 0])[0, 1]) < 0.2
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
        # the validation fit is reproduced from the stored streams and model
        val = IdData.from_run(run, "validation_actuators", "validation_sensors")[2000:].detrend()
        assert compare(model, val).fit_percent[0] == np.float64(fit)
    # identified modes in the excited band sit within 0.5 % of the simulated plant's
    truth = [m.frequency_hz for m in modal_table(reference) if m.damping_ratio < 1]
    found = np.array([m.frequency_hz for m in modal_table(model) if m.damping_ratio < 0.5])
    in_band = [f for f in truth if BAND_HZ[0] * 2 <= f <= BAND_HZ[1]]
    assert in_band
    for f in in_band:
        assert np.min(np.abs(found / f - 1)) < 0.005, (f, found)
    # the model file and the run-file reference hold the same model
    ref = f"{path}:/results/models/beam14"
    for source in (model_file, ref):
        loaded = load_statespace(source)
        np.testing.assert_array_equal(loaded.A, model.A)
        np.testing.assert_array_equal(loaded.D, model.D)
