"""``labrig acquire``: an acquisition on the simulated rig with a per-channel summary."""

from __future__ import annotations

import pytest

from labrig.cli import main
from labrig.commands.acquire import acquisition, excitation_signal
from labrig.errors import LabrigError
from labrig.rig import Rig


def test_acquire_prints_a_per_channel_summary_and_shows_progress(tmp_path, capsys) -> None:
    assert main(["acquire", "beam", "--duration", "0.4", "--excite", "act2:sine:20:80",
                 "--out", str(tmp_path), "--live", "off"]) == 0
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert lines[0].startswith("beam: 0.400 s at 5000 Hz (2000 samples), backend sim")
    act2 = next(line for line in lines if line.startswith("act2"))
    assert float(act2.split()[4]) == pytest.approx(20 / 2**0.5, rel=1e-3)  # rms of the sine
    assert "100% (0.40 / 0.40 s)" in captured.err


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
