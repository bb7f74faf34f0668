"""The CAN amplifier opened in the real-time worker (``[amplifier] backend = "canamp"``).

The rig's drivers open in the worker process from the calibration: the python-can bus, the
amplifier's heartbeat and supervision threads and the simulated node all live there, the host has
stand-ins. Checked: the combination the real-time issue reported failing (CAN amplifier + the
default live sink + paced), the bus traffic log next to the run file, and a power-stage fault
during a paced loop reaching the worker's per-tick check through the driver's ``on_fault`` hook.
"""

from __future__ import annotations

import control
import numpy as np
import pytest
from test_canamp_rig import canamp_calibration

from drivers.base import Fault
from labrig.controllers import StateSpaceController
from labrig.errors import SafetyError
from labrig.experiment import Experiment
from labrig.loop import run_loop
from labrig.rig import Rig
from labrig.store import open_run


def test_a_paced_can_run_with_the_live_sink_completes_with_its_traffic_log(tmp_path) -> None:
    with Rig.open(canamp_calibration(tmp_path, 'log = "blf"')) as rig:
        assert rig.engine == "worker"
        assert "CanAmplifier" in repr(rig.amplifier) and "SimDaq" in repr(rig.daq)
        n = 5000
        drive = {"act2": 20.0 * np.sin(2 * np.pi * 80.0 * np.arange(n) / 5000.0)}
        with Experiment("can-live", rig=rig, out=tmp_path / "runs") as run:  # live="save"
            acq = rig.acquire(n_samples=n, paced=True, excitation=drive)
        status = rig.amplifier.status()
        assert status.ok and not status.enabled.any() and not status.output_v.any()
    assert np.max(np.abs(acq.sensors)) > 0.01  # the beam answered through the CAN amplifier
    assert sorted(p.name for p in run.folder.iterdir()) == ["run.can.blf", "run.h5", "run.rrd"]
    with open_run(run.path) as recorded:
        assert recorded.status == "completed"
        assert recorded.streams["sensors"].n_samples == n
        (log,) = [e for e in recorded.events if e.kind == "can_traffic_log"]
        assert "run.can.blf" in log.message and "frames" in log.message
        assert recorded.streams["sensors"].lateness["worker"]["pid"] == acq.worker["pid"]


def test_a_stage_fault_in_a_paced_can_loop_trips_through_the_fault_hook(tmp_path) -> None:
    k = StateSpaceController(control.ss([], [], [], [[-0.5]], 1 / 5000, inputs=["sensor"],
                                        outputs=["act1"]))
    with Rig.open(canamp_calibration(tmp_path)) as rig:
        rig.worker().call("daq.power_stage.inject_fault", Fault.OVER_CURRENT, ["ao1"], at_s=0.1)
        with pytest.raises(SafetyError, match="over-current on channel act2") as raised:
            with Experiment("can-fault", rig=rig, out=tmp_path / "runs", live="off") as run:
                run_loop(rig, k, 1.0, paced=True, excitation={"act2": np.full(5000, 10.0)})
        status = rig.amplifier.status()
        assert not status.enabled.any() and not status.output_v.any()
        assert status.faults[1] & Fault.OVER_CURRENT
    assert "acknowledged the disable" in str(raised.value)
    with open_run(run.path) as recorded:
        assert recorded.status == "failed"
        (fault,) = [e for e in recorded.events if e.kind == "amplifier_fault"]
        assert 0.1 <= fault.t < 0.5
        n = recorded.streams["sensors"].n_samples
        assert 500 <= n < 2500
