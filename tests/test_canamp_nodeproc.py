"""The simulated node in a process of its own, with real processes and real signals: it is gone
after the amplifier closes; when the process that opened the amplifier is killed or stopped past
the node's watchdog, the node disables its outputs on the lost heartbeat (and exits, if its parent
died); a stall of another process trips nothing; Ctrl-C at the terminal does not reach it; a
node killed under a running amplifier trips the driver."""

from __future__ import annotations

import json
import os
import signal
import sys
import time
import uuid

import pytest
from _canbus import RELAXED, process_gone, process_state, start_owner, wait_until

from drivers.base import Fault
from drivers.canamp import NodeProcess, NodeProcessError, open_amplifier
from drivers.canamp.traffic import FrameRecorder


@pytest.fixture
def channel():
    return f"node-{uuid.uuid4().hex}"


def settings(channel: str, **extra) -> dict:
    return {"interface": "ipc", "channel": channel, "simulate_node": True,
            "limits_v": [-50.0, 150.0], **extra}


def test_the_node_runs_in_its_own_process_and_is_gone_after_close(channel):
    amp = open_amplifier(settings(channel, **RELAXED), channels=["act1", "act2"])
    node = amp.sim_node
    try:
        assert isinstance(node, NodeProcess) and node.alive
        assert node.pid != os.getpid() and not process_gone(node.pid)
        amp.enable()
        assert node.enabled.tolist() == [True, True]
    finally:
        amp.close()
    assert process_gone(node.pid) and not node.alive
    assert node.enabled.tolist() == [False, False]  # what the node reported as it exited


def test_killing_the_amplifiers_process_disables_the_node_on_the_lost_heartbeat(channel):
    rec = FrameRecorder("ipc", channel)
    owner, started = start_owner(settings(channel, node_watchdog_s=0.25), ["act1", "act2"])
    try:
        assert rec.wait_for("AmpStatus", timeout_s=5.0, Channel=1, Enabled=1, HostLost=0)
        mark = rec.mark()
        owner.kill()
        owner.wait(timeout=10)
        # no host heartbeat any more: the node's watchdog (250 ms) disables every channel
        for ch in (0, 1):
            assert rec.wait_for("AmpStatus", timeout_s=3.0, since=mark, Channel=ch, Enabled=0,
                                HostLost=1)
        assert not [f for f in rec.frames(mark, ("AmpStatus",))
                    if f[2]["HostLost"] and f[2]["Enabled"]]
        # ... and the node, orphaned, exits (within its watchdog time + 1 s)
        assert wait_until(lambda: process_gone(started["node_pid"]), 5.0)
    finally:
        rec.stop()
        if owner.poll() is None:
            owner.kill()


def test_a_stall_of_the_amplifiers_process_past_the_watchdog_trips_it(channel):
    rec = FrameRecorder("ipc", channel)
    owner, started = start_owner(settings(channel, node_watchdog_s=0.25), ["act1", "act2"])
    try:
        assert rec.wait_for("AmpStatus", timeout_s=5.0, Channel=0, Enabled=1)
        mark = rec.mark()
        os.kill(owner.pid, signal.SIGSTOP)
        assert wait_until(lambda: process_state(owner.pid) == "T", 2.0)
        # the node is not stopped with it: it disables its outputs on its own
        assert rec.wait_for("AmpStatus", timeout_s=3.0, since=mark, Channel=0, Enabled=0,
                            HostLost=1)
        assert not process_gone(started["node_pid"])
        os.kill(owner.pid, signal.SIGCONT)
        report = json.loads(owner.stdout.readline())
        assert "lost the host heartbeat" in report["fault"] or "no status" in report["fault"] \
            or "no node heartbeat" in report["fault"]
        os.kill(owner.pid, signal.SIGINT)
        assert json.loads(owner.stdout.readline()) == {"closed": True, "faulted": True}
        assert owner.wait(timeout=10) == 0
        assert wait_until(lambda: process_gone(started["node_pid"]), 5.0)
    finally:
        rec.stop()
        if owner.poll() is None:
            os.kill(owner.pid, signal.SIGCONT)
            owner.kill()


def test_a_stall_of_another_process_trips_nothing(channel):
    # The amplifier and its node live in other processes; this one holds its interpreter for
    # 500 ms (the GIL, as an import or a numpy computation does). Nothing trips.
    owner, started = start_owner(settings(channel), ["act1", "act2"])
    rec = FrameRecorder("ipc", channel)
    try:
        assert rec.wait_for("HostHeartbeat", timeout_s=5.0, State=1)
        mark = rec.mark()
        end = time.perf_counter() + 0.5
        while time.perf_counter() < end:
            pass
        time.sleep(0.2)
        beats = [m.timestamp for m in rec.messages(mark) if m.arbitration_id == 0x681]
        gaps = [b - a for a, b in zip(beats, beats[1:], strict=False)]
        assert len(beats) >= 10 and max(gaps) < 0.2  # the stall shows in no gap
        assert not [f for f in rec.frames(mark, ("AmpStatus",)) if f[2]["HostLost"]]
        os.kill(owner.pid, signal.SIGINT)
        assert json.loads(owner.stdout.readline()) == {"closed": True, "faulted": False}
    finally:
        rec.stop()
        if owner.poll() is None:
            owner.kill()
    assert wait_until(lambda: process_gone(started["node_pid"]), 5.0)


def test_ctrl_c_reaches_the_rig_and_not_the_node(channel):
    # Ctrl-C at a terminal signals the whole foreground process group; the node runs in a
    # session of its own, so it is still there to acknowledge the rig's disable.
    owner, started = start_owner(settings(channel, **RELAXED), ["act1"],
                                 start_new_session=True)
    try:
        os.killpg(owner.pid, signal.SIGINT)
        assert json.loads(owner.stdout.readline()) == {"closed": True, "faulted": False}
        assert owner.wait(timeout=10) == 0
        assert wait_until(lambda: process_gone(started["node_pid"]), 5.0)
    finally:
        if owner.poll() is None:
            owner.kill()


def test_a_node_killed_under_a_running_amplifier_trips_the_driver(channel):
    events = []
    amp = open_amplifier(settings(channel), channels=["act1", "act2"], on_fault=events.append)
    try:
        amp.enable()
        os.kill(amp.sim_node.pid, signal.SIGTERM)  # the node disables its outputs and exits
        assert amp.wait_fail_safe(3.0)
        assert events and events[0].fault == Fault.HEARTBEAT_LOST
        assert not events[0].disable_acknowledged
        assert wait_until(lambda: not amp.sim_node.alive, 3.0)
        assert amp.sim_node.enabled.tolist() == [False, False]
    finally:
        amp.close()


def test_a_node_that_cannot_start_says_why(channel):
    with pytest.raises(NodeProcessError, match=r"channels must be an integer in 1\.\.32"):
        NodeProcess(channel, channels=40).start()
    with pytest.raises(ValueError, match="virtual.*inside one process"):
        NodeProcess(channel, interface="virtual")


def test_the_drivers_thread_held_past_the_status_timeout_is_no_silent_node(channel):
    # The worker's tick loop and a long C call (a garbage collection, say) can hold the
    # interpreter while the driver's thread is between reading the bus and checking its
    # timeouts. The node (in its own process) kept sending: no trip. GIL switch interval as in
    # the real-time worker; each hold (builtin sum over a range: one C call, the GIL throughout)
    # lasts longer than the 100 ms status timeout (the watchdogs are set longer than the holds).
    events = []
    amp = open_amplifier(settings(channel, status_timeout_s=0.1, heartbeat_timeout_s=5.0,
                                  node_watchdog_s=5.0),
                         channels=["act1", "act2"], on_fault=events.append)
    interval = sys.getswitchinterval()
    sys.setswitchinterval(5e-5)
    try:
        amp.enable()
        start = time.perf_counter()
        sum(range(200_000))
        n = int(200_000 * 0.15 / max(time.perf_counter() - start, 1e-4))  # about 150 ms
        holds = []
        for _ in range(12):
            start = time.perf_counter()
            sum(range(n))
            holds.append(time.perf_counter() - start)
            time.sleep(0.03)
        assert max(holds) > 0.1 and max(holds) < 4.0
        time.sleep(0.1)
        assert events == [] and amp.faulted is None
        assert amp.status().ok and amp.sim_node.enabled.all()
    finally:
        sys.setswitchinterval(interval)
        amp.close()
