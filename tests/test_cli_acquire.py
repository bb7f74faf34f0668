"""``labrig acquire``: an acquisition on the simulated rig with a per-channel summary, recorded as
a run under ``--out`` (never in the repository: each test runs in an empty working directory and
fails if a default ``runs/`` folder appears there)."""

from __future__ import annotations

import numpy as np
import pytest

from labrig.cli import main
from labrig.commands.acquire import acquisition, excitation_signal
from labrig.errors import LabrigError
from labrig.rig import Rig
from labrig.store import open_run


@pytest.fixture(autouse=True)
def no_default_runs_folder(tmp_path_factory, monkeypatch):
    cwd = tmp_path_factory.mktemp("cwd")
    monkeypatch.chdir(cwd)
    yield
    assert not (cwd / "runs").exists(), "a labrig acquire call wrote to the default runs/"


def test_acquire_prints_a_per_channel_summary_and_records_the_run(tmp_path, capsys) -> None:
    assert main(["acquire", "beam", "--duration", "0.4", "--excite", "act2:sine:20:80",
                 "--excite", "act1:noise:2", "--out", str(tmp_path), "--live", "off"]) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert lines[0].startswith("beam: 0.400 s at 5000 Hz (2000 samples), backend sim")
    act2 = next(line for line in lines if line.startswith("act2"))
    assert float(act2.split()[4]) == pytest.approx(20 / 2**0.5, rel=1e-3)  # rms of the sine
    sensor_rms = float(next(line for line in lines if line.startswith("sensor")).split()[4])
    assert "100% (0.40 / 0.40 s)" in captured.err
    (folder,) = tmp_path.iterdir()
    assert lines[-1] == f"run {folder.name}: {folder / 'run.h5'}"
    with open_run(folder / "run.h5") as run:
        assert run.experiment == "acquire-beam" and run.status == "completed"
        assert run.streams["sensors"].shape == (2000, 1)
        act1 = run.streams["actuators"]["act1"]
        # the noise seed drawn for act1 is recorded: the excitation can be repeated exactly
        seed = run.metadata["seeds"]["excite_act1"]
        assert run.metadata["parameters"]["excite"][1] == f"act1:noise:2:{seed}"
        np.testing.assert_allclose(act1, excitation_signal(f"act1:noise:2:{seed}", 2000,
                                                           5000.0)[1])
        name, metric = run.headline
        assert name == "rms_sensor" and metric.value == pytest.approx(sensor_rms, rel=1e-3)


def test_acquire_errors_are_user_errors(tmp_path, capsys) -> None:
    out = ["--out", str(tmp_path), "--live", "off"]
    assert main(["acquire", "nosuchrig", "--duration", "1", *out]) == 2
    assert "known: " in capsys.readouterr().err
    assert main(["acquire", "beam", "--duration", "0.1", "--excite", "act9:dc:1", *out]) == 2
    assert "'act9' is not an actuator" in capsys.readouterr().err
    assert main(["acquire", "beam", "--duration", "0.1", "--excite", "act1:square:1", *out]) == 2
    assert "kind must be one of" in capsys.readouterr().err


def test_the_acquisition_function_takes_an_opened_rig() -> None:
    with Rig.open("beam") as rig:
        acq = acquisition(rig, 0.2, rate_hz=2000.0, excite=["act1:dc:200", "act2:noise:3:1"],
                          progress=False)
    assert acq.sample_rate_hz == 2000.0 and acq.sensors.shape == (400, 1)
    assert acq.clamped == {"act1": 400, "act2": 0} and acq.actuator("act1").max() == 150.0
    name, chirp = excitation_signal("act2:chirp:5:10:100", 1000, 1000.0)
    assert name == "act2" and abs(chirp).max() == pytest.approx(5.0, rel=1e-3)
    with pytest.raises(LabrigError, match="F0 < F1"):
        excitation_signal("act2:chirp:5:100:10", 1000, 1000.0)
