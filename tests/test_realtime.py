"""The real-time worker: real processes, real shared memory, real signals.

Runs go through ``python -m labrig.realtime.worker``; what is checked is what a user relies on:
the worker's samples are the in-process simulator's bit for bit, commands land on their tick,
safety trips on the tick a fault appears, per-tick lateness reaches the run file and
``labrig show``, and the fail-safe holds across the split (host SIGKILLed, worker SIGKILLed,
Ctrl-C and SIGTERM at the host), observed in the ring's header, which the worker writes when it
has zeroed the outputs and read the amplifier's state back.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import control
import numpy as np
import pytest
from _rigfiles import MemorySink, static_beam

from drivers.base import Fault
from labrig.commands.show import describe
from labrig.controllers import StateSpaceController
from labrig.errors import SafetyError
from labrig.experiment import Experiment
from labrig.loop import run_loop
from labrig.realtime import ring as ringmod
from labrig.realtime.ring import SampleRing
from labrig.rig import Rig
from labrig.store import open_run

RATE = 5000.0
REPO = Path(__file__).resolve().parents[1]


def _gain(k: float = -0.5) -> StateSpaceController:
    return StateSpaceController(control.ss([], [], [], [[k]], 1 / RATE, inputs=["sensor"],
                                           outputs=["act1"]), ramp_s=0.0)


def _drive(n: int) -> dict[str, np.ndarray]:
    return {"act2": 20.0 * np.sin(2 * np.pi * 80.0 * np.arange(n) / RATE)}


def test_the_ring_hands_rows_over_across_its_end() -> None:
    ring = SampleRing.create(capacity=6, width=2)
    other = SampleRing.attach(ring.name, 6, 2)  # the worker's view of the same memory
    try:
        out = np.empty((10, 2))
        for k in range(10):
            other.rows[k % 6] = [k, -k]
            if k in (3, 9):
                other.publish(k + 1)
                first = ring.read_count
                ring.copy_out(first, ring.written, out[first:ring.written])
        assert out[:, 0].tolist() == list(range(10)) and ring.read_count == other.read_count == 10
        with pytest.raises(ValueError, match="the ring holds 6"):
            ring.copy_out(0, 7, np.empty((7, 2)))
    finally:
        other.close()
        ring.close()
        ring.unlink()


def test_a_paced_worker_loop_gives_the_in_process_samples_and_its_lateness(tmp_path) -> None:
    n = 2500
    with Rig.open("beam", engine="inprocess") as rig:
        reference = run_loop(rig, _gain(), n_samples=n, excitation=_drive(n), switch_on_s=0.1)
    with Rig.open("beam") as rig:
        assert rig.engine == "lend"
        with Experiment("rt", rig=rig, out=tmp_path, live="off") as run:
            res = run_loop(rig, _gain(), n_samples=n, excitation=_drive(n), switch_on_s=0.1,
                           paced=True)
        stage = rig.daq.power_stage  # the simulator, back from the worker
        assert not stage.enabled.any() and not stage.output_v.any()
    np.testing.assert_array_equal(res.sensors, reference.sensors)
    np.testing.assert_array_equal(res.actuators, reference.actuators)
    assert res.worker is not None and res.worker["pid"] != os.getpid()
    assert res.worker["policy"] in ("SCHED_FIFO", "SCHED_OTHER")
    assert res.lateness is not None and res.lateness.ticks == n
    assert int(res.lateness.counts.sum()) == n and res.lateness_s.shape == (n,)
    assert 0.0 < res.lateness.p50_s <= res.lateness.p99_s <= res.lateness.max_s
    assert reference.lateness is None  # a fast in-process run does not follow a clock
    with open_run(run.path) as recorded:
        assert recorded.status == "completed"
        np.testing.assert_array_equal(recorded.streams["sensors"].data, reference.sensors)
        stored = recorded.streams["sensors"].lateness
        assert stored["ticks"] == n and stored["late"] == res.lateness.late
        assert stored["p99_s"] == pytest.approx(res.lateness.p99_s)
        assert stored["worker"]["pid"] == res.worker["pid"]
        assert "controller_on" in [e.kind for e in recorded.events]
        text = describe(recorded)
    assert f"lateness: {res.lateness.late} of {n} ticks late" in text
    assert f"worker pid {res.worker['pid']}, {res.worker['policy']}" in text


def test_commands_from_the_host_apply_on_their_ticks(tmp_path) -> None:
    n = 3000
    with Rig.open(static_beam(tmp_path)) as rig:
        started = []

        def on_start(run) -> None:
            run.switch(1200, True)  # ahead of the worker: it runs 50-tick blocks
            run.excite(2000, np.column_stack([np.zeros(1000), np.full(1000, 7.0)]))
            started.append(run)

        ctl = _gain(-0.25)
        res = run_loop(rig, ctl, n_samples=n, switch_on_s=None, paced=True, on_start=on_start,
                       block_s=0.01, excitation={"act2": np.full(n, 3.0)})
    assert started
    act1, act2 = res.actuator("act1"), res.actuator("act2")
    assert not act1[:1200].any() and act1[1201:].all()
    np.testing.assert_array_equal(act2[:2000], 3.0)
    np.testing.assert_array_equal(act2[2000:], 7.0)
    assert ("controller_on" in [kind for _, kind, _ in rig.events])
    t_on = [t for t, kind, _ in rig.events if kind == "controller_on"]
    assert t_on == [pytest.approx(1200 / RATE)]


def test_a_fault_in_the_worker_trips_on_its_tick_with_the_outputs_at_zero() -> None:
    sink = MemorySink()
    with Rig.open("beam") as rig:
        rig.sinks.append(sink)
        rig.daq.power_stage.inject_fault(Fault.OUTPUT_TRIP, channels=[0], at_s=0.05)
        with pytest.raises(SafetyError, match="amplifier fault"):
            run_loop(rig, _gain(), 0.2, paced=True, excitation={"act2": np.full(1000, 5.0)})
        stage = rig.daq.power_stage
        assert not stage.output_v.any() and not stage.enabled.any() and not rig.daq.running
        assert stage.faults[0] == Fault.OUTPUT_TRIP
    assert sink.data("sensors").shape[0] == 251  # tick 250 (0.05 s) is the last one run
    (trip,) = [e for e in sink.events if e[1] == "amplifier_fault"]
    assert trip[0] == pytest.approx(251 / RATE) and "outputs zeroed" in trip[2]


def test_an_over_range_in_the_worker_trips_on_its_tick(tmp_path) -> None:
    # static beam: the patch sees 1 x act2 V, the 10:1 buffer gives 15 V at the 10 V ADC
    n = 1000
    drive = np.zeros(n)
    drive[600:] = 150.0
    with Rig.open(static_beam(tmp_path, gain=[[0.0, 1.0]])) as rig:
        with pytest.raises(SafetyError, match="sensor over-range on sensor"):
            rig.sinks.append(sink := MemorySink())
            run_loop(rig, None, n_samples=n, paced=True, excitation={"act2": drive})
    # the command of tick 600 reaches the plant at tick 601, whose reading clips
    assert sink.data("sensors").shape[0] == 602


def test_a_500_ms_host_stall_does_not_hold_the_worker_up(tmp_path) -> None:
    n = int(2.0 * RATE)
    seen: dict[str, int] = {}
    with Rig.open(static_beam(tmp_path)) as rig:
        state: dict = {}

        def stall(done: int, total: int) -> None:
            if "before" not in seen and done >= int(0.5 * RATE):
                seen["before"] = state["run"].ring.written
                time.sleep(0.5)  # the host does something heavy
                seen["after"] = state["run"].ring.written

        res = run_loop(rig, None, n_samples=n, paced=True, progress=stall,
                       on_start=lambda run: state.update(run=run),
                       excitation={"act2": np.full(n, 2.0)})
    assert res.n_samples == n
    # the worker kept ticking while the host slept: about 2500 ticks went by
    assert seen["after"] - seen["before"] > int(0.2 * RATE)


HOST = textwrap.dedent(
    """
    import json, sys, time
    import control
    import numpy as np
    from labrig.controllers import StateSpaceController
    from labrig.experiment import Experiment
    from labrig.loop import run_loop
    from labrig.rig import Rig

    out, seconds = sys.argv[1], float(sys.argv[2])
    rig = Rig.open("beam")
    rate = rig.sample_rate_hz
    n = int(seconds * rate)
    k = StateSpaceController(control.ss([], [], [], [[-0.5]], 1 / rate, inputs=["sensor"],
                                        outputs=["act1"]))

    def started(run):
        print(json.dumps({"worker": run.client.pid, "ring": run.ring.name,
                          "capacity": run.ring.capacity, "width": run.ring.width}), flush=True)

    try:
        with Experiment("split", rig=rig, out=out, live="off") as exp:
            print(exp.path, flush=True)
            run_loop(rig, k, n_samples=n, paced=True, on_start=started,
                     excitation={"act2": np.full(n, 10.0)})
    except BaseException as exc:
        stage = rig.daq.power_stage
        print(json.dumps({"exc": type(exc).__name__, "outputs": stage.output_v.tolist(),
                          "enabled": stage.enabled.tolist()}), flush=True)
        rig.close()
        sys.exit(130 if isinstance(exc, KeyboardInterrupt) else 1)
    """
)


def _start_host(tmp_path: Path, seconds: float = 60.0) -> tuple[subprocess.Popen, Path, dict]:
    child = subprocess.Popen([sys.executable, "-c", HOST, str(tmp_path), str(seconds)],
                             stdout=subprocess.PIPE, text=True, cwd=REPO)
    assert child.stdout is not None
    path = Path(child.stdout.readline().strip())
    info = json.loads(child.stdout.readline())
    return child, path, info


def _wait_for_rows(ring: SampleRing, rows: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while ring.written < rows:
        assert time.monotonic() < deadline, "the worker published no samples"
        time.sleep(0.01)


def _gone(pid: int) -> bool:
    """Whether ``pid`` has exited (a zombie waiting for a reaper counts as exited)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")
    except FileNotFoundError:
        return True


def test_the_host_killed_leaves_the_worker_to_zero_the_outputs_and_exit(tmp_path) -> None:
    child, _, info = _start_host(tmp_path)
    ring = SampleRing.attach(info["ring"], info["capacity"], info["width"])
    try:
        _wait_for_rows(ring, 2000)
        assert ring.header[ringmod.STATE] == ringmod.RUNNING
        killed_ns = time.monotonic_ns()
        child.send_signal(signal.SIGKILL)
        deadline = time.monotonic() + 10.0
        while not _gone(info["worker"]):
            assert time.monotonic() < deadline, "the worker outlived its host by 10 s"
            time.sleep(0.001)
        exited_ns = time.monotonic_ns()
        child.wait(10)
        header = ring.header.copy()
    finally:
        ring.close()
    assert header[ringmod.STATE] == ringmod.SAFE
    assert ringmod.REASONS[int(header[ringmod.REASON])] in ("SIGTERM", "host gone")
    assert header[ringmod.ENABLED_AFTER] == 0 and header[ringmod.OUTPUT_UV_AFTER] == 0
    # How fast is measured by benchmarks/bench_realtime.py (no timed pass/fail here); the
    # outputs were zeroed after the kill and before the worker was gone:
    assert killed_ns < header[ringmod.SAFE_NS] < exited_ns


def test_the_worker_killed_leaves_a_failed_run_with_every_sample_received(tmp_path) -> None:
    child, path, info = _start_host(tmp_path)
    ring = SampleRing.attach(info["ring"], info["capacity"], info["width"])
    try:
        _wait_for_rows(ring, 3000)
        os.kill(info["worker"], signal.SIGKILL)
        out, _ = child.communicate(timeout=60)
        published = int(ring.written)
    finally:
        ring.close()
    assert child.returncode == 1
    assert json.loads(out.strip().splitlines()[-1])["exc"] == "WorkerDied"
    with open_run(path) as recorded:
        assert recorded.status == "failed"
        assert "real-time worker" in recorded.metadata["error"]
        assert "signal 9" in recorded.metadata["error"]
        n = recorded.streams["sensors"].n_samples
        assert n == published >= 3000
        np.testing.assert_array_equal(recorded.streams["actuators"]["act2"], 10.0)


@pytest.mark.parametrize(("signum", "error"), [(signal.SIGINT, "KeyboardInterrupt"),
                                               (signal.SIGTERM, "SIGTERM")])
def test_ctrl_c_or_sigterm_at_the_host_aborts_with_the_outputs_at_zero(tmp_path, signum,
                                                                      error) -> None:
    child, path, info = _start_host(tmp_path)
    ring = SampleRing.attach(info["ring"], info["capacity"], info["width"])
    try:
        _wait_for_rows(ring, 2000)
        child.send_signal(signum)
        out, _ = child.communicate(timeout=60)
        header = ring.header.copy()
        published = int(ring.written)
    finally:
        ring.close()
    assert child.returncode == 130
    state = json.loads(out.strip().splitlines()[-1])
    assert state["outputs"] == [0.0, 0.0] and state["enabled"] == [False, False]
    assert header[ringmod.STATE] == ringmod.SAFE
    assert ringmod.REASONS[int(header[ringmod.REASON])] == "stopped by the host"
    assert header[ringmod.ENABLED_AFTER] == 0 and header[ringmod.OUTPUT_UV_AFTER] == 0
    with open_run(path) as recorded:
        assert recorded.status == "aborted" and recorded.metadata["error"] == error
        assert recorded.streams["sensors"].n_samples == published
        assert recorded.events[-1].kind == "safe_stop"
