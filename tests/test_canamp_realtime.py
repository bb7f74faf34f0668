"""The CAN amplifier with the real-time engine: the rig's drivers open in the real-time worker
(its own process), the simulated node in a process of its own, the bus between them the ipc bus.
With real processes and real signals: the combination that failed in issue 13 (CAN amplifier +
default live sink + paced, from a fresh ``labrig acquire``) passes; a 500 ms stall of the host
during a run trips nothing; a SIGSTOP of the worker past the node's watchdog trips the amplifier;
the node process is gone after the rig closes and after the worker is SIGKILLed, having disabled
its outputs on the lost heartbeat."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
from _canbus import process_gone, wait_until

from drivers.canamp.protocol import decode_any
from drivers.canamp.traffic import FrameRecorder
from labrig.errors import LabrigError
from labrig.experiment import Experiment
from labrig.rig import Rig
from labrig.store import open_run

BEAM = Path(__file__).resolve().parents[1] / "calibrations" / "beam.toml"


def issue_calibration(tmp_path: Path) -> tuple[Path, str]:
    """The issue's calibration (default supervision times, BLF log), on the ipc bus."""
    channel = f"rt-{uuid.uuid4().hex}"
    table = ('[amplifier]\nbackend = "canamp"\n\n[amplifier.canamp]\ninterface = "ipc"\n'
             f'channel = "{channel}"\nsimulate_node = true\nlog = "blf"\n')
    text, count = re.subn(r'\[amplifier\]\n(?:#.*\n)*backend = "sim"\n', table, BEAM.read_text())
    assert count == 1
    path = tmp_path / "beam.toml"
    path.write_text(text)
    return path, channel


def host_heartbeats(blf: Path) -> np.ndarray:
    """Send times of the host heartbeats in a BLF log (s)."""
    return np.array([m.timestamp for m in can.LogReader(blf)
                     if (f := decode_any(m)) is not None and f.name == "HostHeartbeat"])


def host_lost_frames(blf: Path) -> int:
    return sum(1 for m in can.LogReader(blf)
               if (f := decode_any(m)) is not None and f.name == "AmpStatus"
               and f.signals["HostLost"])


def test_the_issue_13_command_passes_with_the_default_live_sink(tmp_path):
    # A fresh interpreter, as from a shell: the live sink's import and start happen while the
    # amplifier is live, which is what stalled the heartbeats when both shared the interpreter.
    calibration, _ = issue_calibration(tmp_path)
    out = tmp_path / "runs"
    done = subprocess.run(
        [sys.executable, "-m", "labrig.cli", "acquire", str(calibration), "--duration", "2",
         "--paced", "--excite", "act2:sine:20:80", "--quiet", "--out", str(out)],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    (run_file,) = out.glob("*/run.h5")
    with open_run(run_file) as run:
        assert run.status == "completed"
        assert run.streams["sensors"].n_samples == 10000
    (blf,) = out.glob("*/run.can.blf")
    beats = host_heartbeats(blf)
    gaps = np.diff(beats)
    assert np.sum(beats - beats[0] < 1.0) >= 18  # 20 in the first second (the issue saw 6)
    assert gaps.max() < 0.25  # never near the node's watchdog
    assert host_lost_frames(blf) == 0


def test_a_500_ms_stall_of_the_host_during_a_run_trips_nothing(tmp_path):
    calibration, _ = issue_calibration(tmp_path)
    stalled = []

    def stall_once(done: int, total: int) -> None:
        if done >= total // 4 and not stalled:
            start = time.perf_counter()
            a = np.random.default_rng(0).standard_normal((300, 300))
            while time.perf_counter() - start < 0.5:  # pure Python and numpy: the GIL held
                a = np.tanh(a @ a.T / 300.0)
            stalled.append(time.perf_counter() - start)

    with Rig.open(calibration) as rig:
        assert rig.uses_worker(paced=True)
        with Experiment("stall", rig=rig, out=tmp_path / "runs", live="off") as exp:
            rig.acquire(duration_s=2.0, paced=True, progress=stall_once,
                        excitation={"act2": np.full(10000, 10.0)})
        assert rig.amplifier.status().ok
    assert stalled and stalled[0] >= 0.5
    with open_run(exp.path) as run:
        assert run.status == "completed" and run.streams["sensors"].n_samples == 10000
    blf = exp.path.with_name("run.can.blf")
    assert np.diff(host_heartbeats(blf)).max() < 0.25
    assert host_lost_frames(blf) == 0


def test_a_sigstop_of_the_worker_past_the_watchdog_trips_the_amplifier(tmp_path):
    calibration, channel = issue_calibration(tmp_path)
    rec = FrameRecorder("ipc", channel)
    try:
        with Rig.open(calibration) as rig:
            worker = rig.worker().pid

            def stop_then_continue() -> None:
                os.kill(worker, signal.SIGSTOP)
                time.sleep(0.6)  # the node's watchdog: 250 ms
                os.kill(worker, signal.SIGCONT)

            stopper = threading.Timer(0.8, stop_then_continue)
            with pytest.raises(LabrigError, match="amplifier fault.*lost the host heartbeat"):
                with Experiment("sigstop", rig=rig, out=tmp_path / "runs", live="off") as exp:
                    stopper.start()
                    rig.acquire(duration_s=3.0, paced=True,
                                excitation={"act2": np.full(15000, 10.0)})
            stopper.join()
            assert not rig.amplifier.status().ok
        # the node did it on its own, while the worker was stopped
        assert rec.wait_for("AmpStatus", timeout_s=1.0, Channel=1, Enabled=0, HostLost=1)
    finally:
        rec.stop()
    with open_run(exp.path) as run:
        assert run.status == "failed"
        assert [e for e in run.events if e.kind == "amplifier_fault"]
        assert run.streams["sensors"].n_samples < 15000  # stopped before its end (3 s)


def test_the_node_is_gone_after_the_rig_closes_and_after_the_worker_is_killed(tmp_path):
    calibration, channel = issue_calibration(tmp_path)
    with Rig.open(calibration) as rig:
        node = rig.worker().call("amplifier.sim_node.pid")
        assert node not in (os.getpid(), rig.worker().pid) and not process_gone(node)
    assert wait_until(lambda: process_gone(node), 5.0)

    rec = FrameRecorder("ipc", channel)
    try:
        with Rig.open(calibration) as rig:
            node = rig.worker().call("amplifier.sim_node.pid")
            killer = threading.Timer(0.8, os.kill, (rig.worker().pid, signal.SIGKILL))
            with pytest.raises(LabrigError, match="worker"):
                with Experiment("killed", rig=rig, out=tmp_path / "runs", live="off") as exp:
                    killer.start()
                    rig.acquire(duration_s=3.0, paced=True,
                                excitation={"act2": np.full(15000, 10.0)})
            killer.join()
        mark_enabled = [f for f in rec.frames(0, ("AmpStatus",)) if f[2]["Enabled"]]
        assert mark_enabled  # the amplifier was on when the worker died
        for ch in (0, 1):
            assert rec.wait_for("AmpStatus", timeout_s=2.0, Channel=ch, Enabled=0, HostLost=1)
        assert wait_until(lambda: process_gone(node), 5.0)
    finally:
        rec.stop()
    with open_run(exp.path) as run:
        assert run.status == "failed"
        assert run.streams["sensors"].n_samples > 0
