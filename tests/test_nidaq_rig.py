"""A calibration selecting ``[daq] backend = "nidaq"`` reaches drivers.nidaq through labrig's rig
layer: its ``[daq.nidaq]`` table is the backend's settings, bad keys name the file, and on this
machine (no NI-DAQmx runtime) the rig stops with the driver's clear error."""

from __future__ import annotations

from pathlib import Path

import pytest

from labrig.errors import ConfigError, LabrigError
from labrig.rig import Rig

BEAM = Path(__file__).resolve().parents[1] / "calibrations" / "beam.toml"


def nidaq_calibration(tmp_path: Path, table: str) -> Path:
    """The beam calibration with its DAQ switched to the nidaq backend."""
    text = BEAM.read_text(encoding="utf-8")
    assert '[daq]\n' in text and 'backend = "sim"' in text
    head, rest = text.split("[daq]\n", 1)
    rest = rest.replace('backend = "sim"', 'backend = "nidaq"', 1)
    path = tmp_path / "beam-nidaq.toml"
    path.write_text(f"{head}[daq]\n{rest}\n[daq.nidaq]\n{table}\n", encoding="utf-8")
    return path


def _runtime_absent() -> bool:
    import nidaqmx.errors
    import nidaqmx.system

    try:
        nidaqmx.system.System.local()
    except nidaqmx.errors.DaqNotFoundError:
        return True
    return False


def test_without_the_ni_runtime_the_rig_reports_the_driver_error(tmp_path):
    if not _runtime_absent():
        pytest.skip("an NI-DAQmx runtime is installed on this machine")
    path = nidaq_calibration(tmp_path, 'device = "Dev1"\nterminal_config = "diff"')
    with pytest.raises(LabrigError, match=r"beam-nidaq.toml: the daq backend 'nidaq' could not "
                                          r"open: .*driver runtime is not"):
        Rig.open(path)


def test_a_misspelt_nidaq_key_names_the_calibration_file(tmp_path):
    path = nidaq_calibration(tmp_path, 'devise = "Dev1"')
    with pytest.raises(ConfigError, match=r"beam-nidaq.toml: \[daq\] nidaq must be settings the "
                                          r"'nidaq' backend accepts.*unknown key\(s\) devise"):
        Rig.open(path)
