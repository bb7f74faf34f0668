"""The beam rig with ``[amplifier] backend = "canamp"``: labrig.Rig opens the simulated DAQ and a
CAN amplifier in the real-time worker, whose simulated node (a process of its own, on the ipc bus)
drives the DAQ's power stage; an acquisition runs through it, and a power-stage fault during a
paced acquisition stops the run safely."""

from __future__ import annotations

import os
import re
import uuid
from pathlib import Path

import numpy as np
import pytest

from drivers.base import Fault
from labrig.errors import ConfigError, SafetyError
from labrig.rig import Rig

BEAM = Path(__file__).resolve().parents[1] / "calibrations" / "beam.toml"


def canamp_calibration(tmp_path: Path, extra: str = "") -> Path:
    text = BEAM.read_text()
    table = (
        '[amplifier]\nbackend = "canamp"\n\n[amplifier.canamp]\ninterface = "ipc"\n'
        f'channel = "rig-{uuid.uuid4().hex}"\nsimulate_node = true\nstatus_timeout_s = 0.5\n'
        "heartbeat_timeout_s = 1.0\nnode_watchdog_s = 1.0\nack_timeout_s = 0.2\n" + extra + "\n"
    )
    text, count = re.subn(r'\[amplifier\]\n(?:#.*\n)*backend = "sim"\n', table, text)
    assert count == 1
    path = tmp_path / "beam.toml"
    path.write_text(text)
    return path


def test_an_acquisition_runs_through_the_can_amplifier(tmp_path):
    with Rig.open(canamp_calibration(tmp_path)) as rig:
        # the drivers live in the real-time worker, the node in a process of its own; the node
        # drives the worker's simulated power stage over its link
        worker = rig.worker()
        assert rig.uses_worker(paced=False)
        assert worker.call("amplifier.sim_node.pid") not in (os.getpid(), worker.pid)
        assert worker.call("daq.power_stage.gain_v_per_v").tolist() == [20.0, 20.0]
        assert worker.call("daq.power_stage.limits_v").tolist() == [[-50.0, 150.0]] * 2
        assert rig.amplifier.gain_v_per_v.tolist() == [20.0, 20.0]
        t = np.arange(2500) / 5000.0
        run = rig.acquire(n_samples=2500, excitation={"act2": 20.0 * np.sin(2 * np.pi * 80 * t)})
        assert np.max(np.abs(run.sensors)) > 0.01  # the beam answered the disturbance patch
        assert not worker.call("amplifier.sim_node.enabled").any()
        assert not worker.call("daq.power_stage.enabled").any()
        assert worker.call("amplifier.faulted") is None


def test_a_stage_fault_during_a_paced_run_stops_it_with_the_amplifier_off(tmp_path):
    with Rig.open(canamp_calibration(tmp_path)) as rig:
        worker = rig.worker()
        worker.call("daq.power_stage.inject_fault", Fault.OUTPUT_TRIP, ["ao1"], at_s=0.05)
        with pytest.raises(SafetyError, match="amplifier fault"):
            rig.acquire(duration_s=1.0, paced=True, block_s=0.02,
                        excitation={"act2": np.full(5000, 10.0)})
        assert worker.call("amplifier.wait_fail_safe", 1.0)
        event = worker.call("amplifier.faulted")
        assert event.fault == Fault.OUTPUT_TRIP and event.channel == "act2"
        assert not worker.call("amplifier.sim_node.enabled").any()
        assert not worker.call("daq.power_stage.enabled").any()
        assert np.all(worker.call("daq.power_stage.output_v") == 0.0)
        assert rig.time_s < 0.5


def test_a_bad_canamp_setting_is_a_config_error_naming_the_table(tmp_path):
    with pytest.raises(ConfigError, match=r"amplifier\.canamp.*bogus"):
        Rig.open(canamp_calibration(tmp_path, "bogus = 1"))
