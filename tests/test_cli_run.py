"""``labrig run``: experiments are listed, found by name, and get their arguments."""

from __future__ import annotations

import numpy as np
import pytest
from _rigfiles import shipped, write_calibration

from labrig.cli import main
from labrig.store import open_run


def test_run_help_lists_the_experiments(capsys) -> None:
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = capsys.readouterr().out
    assert "beam-modes" in out and "Resonance frequencies of the beam" in out


def test_run_passes_arguments_and_returns_the_exit_code(tmp_path, monkeypatch, capsys) -> None:
    (tmp_path / "echo_args.py").write_text(
        '"""Print the arguments."""\n'
        "def main(argv=None):\n"
        "    print('got', argv)\n"
        "    return 3 if argv and argv[0] == '--fail' else 0\n")
    (tmp_path / "no_main.py").write_text('"""No main here."""\n')
    monkeypatch.setenv("LABRIG_EXPERIMENTS", str(tmp_path))
    assert main(["run", "echo-args", "--x", "1", "extra"]) == 0
    assert "got ['--x', '1', 'extra']" in capsys.readouterr().out
    assert main(["run", "echo_args", "--fail"]) == 3
    assert main(["run", "no-main"]) == 2
    assert "must define main(argv)" in capsys.readouterr().err
    assert main(["run", "missing"]) == 2
    assert "no experiment 'missing'" in capsys.readouterr().err


def test_beam_modes_finds_the_plant_resonances_and_records_the_run(tmp_path, capsys) -> None:
    data = shipped("beam")
    data["plant"] = {"source": "placeholder"}  # the five documented placeholder modes
    rig = write_calibration(tmp_path, data, "beam")
    copy = tmp_path / "copy.png"
    out = tmp_path / "runs"
    assert main(["run", "beam-modes", "--rig", str(rig), "--period", "4", "--periods", "2",
                 "--out", str(out), "--figure", str(copy)]) == 0
    text = capsys.readouterr().out
    rows = [line.split() for line in text.splitlines() if line.strip()[:1].isdigit()]
    errors = [abs(float(r[4])) for r in rows]
    assert len(rows) == 5, text  # the five placeholder modes between 4.5 and 533 Hz
    assert max(errors[1:]) < 0.3 and errors[0] < 2.0, text  # resolution 0.25 Hz at 7.35 Hz
    assert "not found" not in text

    (folder,) = out.iterdir()  # the run, and nothing else, went under --out
    assert f"run {folder.name}: {folder / 'run.h5'}" in text
    assert sorted(p.name for p in folder.iterdir()) == ["modes.png", "run.h5", "run.rrd"]
    assert (folder / "modes.png").stat().st_size > 10_000
    assert copy.read_bytes() == (folder / "modes.png").read_bytes()
    with open_run(folder / "run.h5") as run:
        assert run.experiment == "beam-modes" and run.status == "completed"
        params = run.metadata["parameters"]
        assert params["period_s"] == 4.0 and params["periods"] == 2
        assert params["plant_source"] == "placeholder"
        assert run.metadata["script_path"].endswith("experiments/beam_modes.py")
        sensors, actuators = run.streams["sensors"], run.streams["actuators"]
        assert sensors.shape == (2 * 4 * 5000, 1) and actuators.shape == (40_000, 2)
        assert np.max(np.abs(actuators["act2"])) == pytest.approx(20.0, rel=1e-3)
        results = run.results
        table = results.arrays["resonances"]
        assert table.shape == (5, 4)
        columns = list(results.array_attrs["resonances"]["columns"])
        assert columns == ["measured_hz", "damping_ratio", "model_hz", "error_percent"]
        # the table holds what was printed, and the model column is the placeholder's modes
        np.testing.assert_allclose(table[:, 0], [float(r[1]) for r in rows], atol=5e-4)
        np.testing.assert_allclose(table[:, 2], [7.353, 46.08, 129.02, 252.83, 417.94],
                                   rtol=1e-3)
        np.testing.assert_allclose(np.abs(table[:, 3]), errors, atol=5e-3)
        assert results.arrays["frf"].dtype.kind == "c"
        assert results.arrays["frf"].shape == results.arrays["frf_frequencies_hz"].shape
        assert results.metrics["modes_found"].value == 5
        assert results.metrics["modes_missed"].value == 0
        assert run.headline[0] == "modes_found"
        assert "resonances" in [e.kind for e in run.events]


def test_beam_modes_refuses_a_rig_without_act2_and_sensor_before_recording(tmp_path,
                                                                           capsys) -> None:
    out = tmp_path / "runs"
    assert main(["run", "beam-modes", "--rig", "plate", "--out", str(out), "--live", "off"]) == 2
    assert "has no actuator 'act2' or no sensor 'sensor'" in capsys.readouterr().err
    assert not out.exists()
