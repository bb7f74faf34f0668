"""Rig and Experiment together: a rig reused for several runs starts each one fresh; on the CAN
amplifier, a node fault during a run is recorded and stops it fail-safe, and the bus traffic of a
run is logged next to its run file and summarised by ``labrig show``."""

from __future__ import annotations

import can
import control
import h5py
import numpy as np
import pytest
from _rigfiles import static_beam
from test_canamp_rig import canamp_calibration

from drivers.canamp.protocol import decode_any
from drivers.canamp.traffic import summarise
from labrig.cli import main
from labrig.controllers import StateSpaceController
from labrig.errors import LabrigError, SafetyError
from labrig.experiment import Experiment
from labrig.loop import run_loop
from labrig.rig import Rig
from labrig.store import open_run


def test_a_rig_reused_for_a_second_experiment_starts_it_fresh(tmp_path) -> None:
    over = np.full(500, 200.0)  # beyond act1's +150 V: clamped, counted, reported
    with Rig.open(static_beam(tmp_path)) as rig:
        with Experiment("first", rig=rig, out=tmp_path / "runs", live="off") as first:
            rig.acquire(n_samples=500, excitation={"act1": over})
            rig.acquire(n_samples=500)  # a second acquisition of one run gets its own streams
        assert rig.clamped_samples == 500 and rig.time_s == pytest.approx(0.2)
        assert "clamp" in [kind for _, kind, _ in rig.events]
        with Experiment("second", rig=rig, out=tmp_path / "runs", live="off") as second:
            assert rig.time_s == 0.0 and rig.clamped_samples == 0 and rig.events == []
            rig.acquire(n_samples=250, excitation={"act2": np.full(250, 10.0)})
        assert rig.clamped_samples == 0
        assert [kind for _, kind, _ in rig.events] == []
    with h5py.File(first.path, "r") as f:
        assert sorted(f["streams"]) == ["actuators", "actuators_2", "sensors", "sensors_2"]
    with h5py.File(second.path, "r") as f:
        assert sorted(f["streams"]) == ["actuators", "sensors"]
        assert f["streams/sensors/data"].shape == (250, 1)
    with open_run(second.path) as run:
        assert run.status == "completed"
        assert run.streams["sensors"].t0 == 0.0 and run.streams["actuators"].t0 == 0.0
        np.testing.assert_array_equal(run.streams["actuators"]["act2"], 10.0)
        assert "clamp" not in [e.kind for e in run.events]
    with open_run(first.path) as run:
        assert run.streams["sensors_2"].t0 == pytest.approx(0.1)
        assert [e.kind for e in run.events].count("clamp") == 1


def test_a_node_fault_during_an_experiment_is_recorded_and_stops_it_fail_safe(tmp_path) -> None:
    # In-process (the engine before the real-time worker, still an option): the test reaches
    # the simulated node from a progress callback. The same trip through the worker is in
    # tests/test_realtime_can.py.
    with Rig.open(canamp_calibration(tmp_path), engine="inprocess") as rig:
        amp, stage = rig.amplifier, rig.daq.power_stage
        assert amp.on_fault is not None  # the rig passed its hook to the driver

        def fault_at_block_5(done: int, total: int) -> None:
            if done == 500:
                amp.sim_node.raise_fault(1, over_current=True)  # act2 is node channel 1

        with pytest.raises(SafetyError, match="over-current on channel act2") as raised:
            with Experiment("fault", rig=rig, out=tmp_path / "runs", live="off") as run:
                rig.acquire(duration_s=1.0, paced=True, block_s=0.02, progress=fault_at_block_5,
                            excitation={"act2": np.full(5000, 10.0)})
        assert amp.faulted is not None and amp.faulted.disable_acknowledged
        assert not amp.sim_node.enabled.any() and not stage.enabled.any()
        assert np.all(stage.output_v == 0.0) and not rig.daq.running
        assert np.all(rig.daq._writer.latched == 0.0)
    with open_run(run.path) as recorded:
        assert recorded.status == "failed"
        assert recorded.metadata["error"] == f"SafetyError: {raised.value}"
        faults = [e for e in recorded.events if e.kind == "amplifier_fault"]
        assert len(faults) == 1
        # the message comes from the driver's FaultEvent (the on_fault hook), not the status
        assert "over-current on channel act2" in faults[0].message
        assert "acknowledged the disable" in faults[0].message
        assert 0.1 <= faults[0].t < 0.5
        kinds = [e.kind for e in recorded.events]
        assert kinds.index("amplifier_fault") < kinds.index("safe_stop")
        n = recorded.streams["sensors"].n_samples
        assert 500 <= n < 2500  # the run stopped within a few blocks of the fault


def test_a_node_fault_during_a_control_loop_stops_it_and_the_next_run_is_refused(tmp_path):
    k = StateSpaceController(control.ss([], [], [], [[-0.5]], 1 / 5000, inputs=["sensor"],
                                        outputs=["act1"]))
    with Rig.open(canamp_calibration(tmp_path), engine="inprocess") as rig:  # as above
        amp, stage = rig.amplifier, rig.daq.power_stage

        def fault_at_100_ms(done: int, total: int) -> None:
            if done == 500:
                amp.sim_node.raise_fault(0, over_temperature=True)  # act1, the control patch

        with pytest.raises(SafetyError, match="over-temperature on channel act1"):
            with Experiment("loop", rig=rig, out=tmp_path / "runs", live="off") as run:
                run_loop(rig, k, 1.0, paced=True, block_s=0.02, progress=fault_at_100_ms,
                         excitation={"act2": np.full(5000, 10.0)})
        assert not amp.sim_node.enabled.any() and np.all(stage.output_v == 0.0)
        # the driver stays tripped: the next run fails at the start, the amplifier still off
        with pytest.raises(LabrigError, match="over-temperature"):
            with Experiment("again", rig=rig, out=tmp_path / "runs", live="off") as again:
                rig.acquire(0.1)
        assert not amp.sim_node.enabled.any() and not stage.enabled.any()
    with open_run(run.path) as recorded:
        assert recorded.status == "failed" and "SafetyError" in recorded.metadata["error"]
        (fault,) = [e for e in recorded.events if e.kind == "amplifier_fault"]
        assert "acknowledged the disable" in fault.message and 0.1 <= fault.t < 0.5
        assert "controller_on" in [e.kind for e in recorded.events]
    with open_run(again.path) as recorded:
        assert recorded.status == "failed" and "over-temperature" in recorded.metadata["error"]
        assert "sensors" in recorded.streams and recorded.streams["sensors"].n_samples == 0


@pytest.mark.parametrize("fmt", ["blf", "asc"])
def test_the_bus_traffic_of_a_run_is_logged_next_to_it_and_shown(tmp_path, capsys, fmt) -> None:
    out = tmp_path / "runs"
    with Rig.open(canamp_calibration(tmp_path, f'log = "{fmt}"\nbitrate = 500000')) as rig:
        with Experiment("logged", rig=rig, out=out, live="off") as run:
            rig.acquire(duration_s=0.2, paced=True, excitation={"act2": np.full(1000, 5.0)})
        log = run.folder / f"run.can.{fmt}"
        assert log.is_file() and sorted(p.name for p in run.folder.iterdir()) == sorted(
            ["run.h5", log.name])
        with Experiment("second", rig=rig, out=out, live="off") as again:
            pass  # a second run on the same rig gets a log of its own
        assert (again.folder / f"run.can.{fmt}").is_file()
    summary = summarise(log, bitrate_bps=500_000)
    with open_run(run.path) as recorded:
        events = [e for e in recorded.events if e.kind == "can_traffic_log"]
    assert len(events) == 1 and f"run.can.{fmt}" in events[0].message
    assert f"{summary.frames} frames" in events[0].message
    frames = [decode_any(m) for m in can.LogReader(log)]
    commands = [f.signals["Command"] for f in frames if f is not None and f.name == "AmpCommand"]
    assert commands[0] == 1 and commands[-1] == 2  # from the run's ENABLE to its final DISABLE
    rows = {row.name: row for row in summary.per_id}
    assert rows["AmpStatus"].frames >= 10 and rows["HostHeartbeat"].frames >= 2

    assert main(["show", str(run.folder)]) == 0
    text = capsys.readouterr().out
    assert f"CAN traffic log {log}" in text and f"{summary.frames} frames in" in text
    assert "of 500 kbit/s" in text  # the bitrate of the run's calibration
    for name, row in rows.items():
        assert any(name in line and line.split()[-2] == str(row.frames)
                   for line in text.splitlines()), (name, text)

    assert main(["show", str(log), "--bitrate", "1000000"]) == 0
    direct = capsys.readouterr().out
    assert direct.startswith(f"CAN traffic log {log}") and "of 1000 kbit/s" in direct
    assert f"{summary.frames} frames in" in direct


def test_show_refuses_a_traffic_log_it_cannot_read(tmp_path, capsys) -> None:
    bad = tmp_path / "run.can.blf"
    bad.write_bytes(b"not a binary logging format file")
    assert main(["show", str(bad)]) == 2
    assert "cannot be read as a CAN traffic log" in capsys.readouterr().err
    assert main(["show", str(tmp_path / "missing.can.asc")]) == 2
    assert "no such CAN traffic log" in capsys.readouterr().err
