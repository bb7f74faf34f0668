"""``labrig rigs``: every rig with its channels; an invalid file is reported, not a traceback."""

from __future__ import annotations

from _rigfiles import shipped, write_calibration

from labrig.cli import main


def test_rigs_lists_beam_and_plate_with_their_channels(capsys) -> None:
    assert main(["rigs"]) == 0
    out = capsys.readouterr().out
    assert "beam: 2 actuators, 1 sensors, daq sim, amplifier sim, 5000 Hz" in out
    assert "act1 (ao0, 20 V/V, -50..150 V)" in out and "sensor (ai0, V, buffer" in out
    assert "act01..act25 on ao0..ao24" in out and "sen01..sen25 on ai0..ai24" in out


def test_an_invalid_calibration_is_listed_with_its_error(tmp_path, monkeypatch, capsys) -> None:
    data = shipped("beam")
    data["rig"]["name"] = "broken"
    data["actuators"]["act1"]["limits_v"] = [-50.0, 500.0]
    write_calibration(tmp_path, data, "broken")
    monkeypatch.setenv("LABRIG_CALIBRATIONS", str(tmp_path))
    assert main(["rigs"]) == 1
    out = capsys.readouterr().out
    assert "broken: INVALID:" in out and "[actuators.act1] limits_v must be within +-150 V" in out
    assert "beam: 2 actuators" in out
