"""Supervision of the CAN amplifier: every failure ends the run fail-safe. Each case checks the
node (and the simulated power stage where it is used) ends disabled with its outputs at zero, the
fault shows in status(), the on_fault hook fired once, and the next call raises FaultError."""

from __future__ import annotations

import time
import uuid

import can
import numpy as np
import pytest
from _canbus import ACK, CMD, EXCHANGE, RELAXED, wait_until
from can.interfaces.virtual import VirtualBus

from drivers.base import DriverError, Fault, FaultError
from drivers.canamp import CanAmplifier, SimAmplifierNode
from drivers.canamp.protocol import ALL_CHANNELS, AckResult, Command, Protocol
from drivers.canamp.traffic import FrameRecorder
from drivers.sim.power import PowerStage


class Rig:
    """Node (optionally on a power stage), recorder and amplifier on a fresh virtual channel."""

    def __init__(self, stage=None, **amp_options):
        self.channel = f"canamp-fail-{uuid.uuid4().hex}"
        self.events = []
        self.rec = FrameRecorder("virtual", self.channel)
        self.stage = stage
        self.node = SimAmplifierNode(self.channel, channels=2, power_stage=stage).start()
        self.amp = CanAmplifier.open(
            interface="virtual", channel=self.channel, channels=["act1", "act2"],
            gain_v_per_v=20.0, limits_v=(-50.0, 150.0), on_fault=self.events.append,
            **{**RELAXED, **amp_options},
        )

    def close(self):
        self.amp.close()
        self.node.stop()
        self.rec.stop()

    def assert_safe(self, fault: Fault, timeout_s: float = 1.0):
        """Fail-safe reached: node off, outputs zero, fault shown, hook fired, calls refused."""
        assert self.amp.wait_fail_safe(timeout_s)
        assert wait_until(lambda: not self.node.enabled.any(), timeout_s)
        assert np.all(self.node.output_v == 0.0)
        if self.stage is not None:
            assert not self.stage.enabled.any()
            assert np.all(self.stage.output_v == 0.0)
        status = self.amp.status()
        assert not status.ok
        assert any(f & fault for f in status.faults)
        assert status.extra["fault_reason"]
        assert len(self.events) == 1 and self.events[0].fault & fault
        with pytest.raises(FaultError, match=f"node {self.amp.node_id}"):
            self.amp.enable()
        with pytest.raises(FaultError):
            self.amp.check()
        self.amp.disable()  # the fail-safe path never raises
        after = self.rec.mark()
        assert not self.rec.wait_for("HostHeartbeat", timeout_s=0.12, since=after)
        return status


@pytest.fixture
def stage():
    """The physical power stage of the simulated rig, driven by the node."""
    return PowerStage(["ao0", "ao1"])


@pytest.fixture
def make_rig():
    rigs = []

    def make(**kwargs):
        rig = Rig(**kwargs)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


def disable_all(seq):
    return ("tx", CMD, {"Sequence": seq, "Command": int(Command.DISABLE), "Channel": ALL_CHANNELS})


def test_an_over_current_flag_disables_the_amplifier_and_reports_it(make_rig):
    rig = make_rig()
    rig.amp.enable()
    rig.node.set_input_v(0, 1.0)
    assert wait_until(lambda: rig.amp.status().output_v[0] == 20.0)
    mark = rig.rec.mark()
    rig.node.raise_fault(1, over_current=True)
    status = rig.assert_safe(Fault.OVER_CURRENT)
    assert status.faults[1] == Fault.OVER_CURRENT and status.faults[0] == Fault.NONE
    assert status.output_v.tolist() == [0.0, 0.0]
    event = rig.events[0]
    assert event.channel == "act2" and event.disable_acknowledged
    assert "over-current" in event.message
    # the fault's status frame, then exactly the fail-safe DISABLE and its ack
    frames = rig.rec.frames(mark, ("AmpStatus", "AmpCommand", "AmpAck"))
    fault_at = next(i for i, f in enumerate(frames) if f[2].get("OverCurrent"))
    exchange = [f for f in frames[fault_at:] if f[1] in (CMD, ACK)]
    assert exchange == [disable_all(6), ("rx", ACK, {"Sequence": 6, "Command": 2,
                                                    "Channel": ALL_CHANNELS, "Result": 0})]


def test_over_temperature_on_the_node_ends_the_run(make_rig):
    rig = make_rig()
    rig.amp.enable()
    rig.node.set_temperature(0, 90.0)
    status = rig.assert_safe(Fault.OVER_TEMPERATURE)
    assert status.temperature_c[0] == 90.0
    assert rig.events[0].channel == "act1"


def test_an_output_trip_of_the_sim_power_stage_is_reported_over_can(make_rig, stage):
    rig = make_rig(stage=stage)
    assert stage.gain_v_per_v.tolist() == [20.0, 20.0]
    assert stage.limits_v.tolist() == [[-50.0, 150.0], [-50.0, 150.0]]
    rig.amp.enable()
    assert stage.enabled.tolist() == [True, True]
    stage.set_sample_rate(1000.0)
    assert stage.process(np.array([[1.0, 10.0]]))[0].tolist() == [20.0, 150.0]
    assert wait_until(lambda: rig.amp.status().output_v.tolist() == [20.0, 150.0])
    assert wait_until(lambda: rig.amp.status().extra["limit_active"].tolist() == [False, True])
    stage.inject_fault(Fault.OUTPUT_TRIP, [0])
    status = rig.assert_safe(Fault.OUTPUT_TRIP)
    assert status.faults[0] & Fault.OUTPUT_TRIP


def test_silent_status_for_100_ms_ends_the_run(make_rig):
    rig = make_rig(status_timeout_s=0.1)
    rig.amp.enable()
    stopped = time.monotonic()
    rig.node.stop_status()
    assert wait_until(lambda: rig.amp.faulted is not None, 1.0)
    latency = time.monotonic() - stopped
    rig.assert_safe(Fault.HEARTBEAT_LOST)
    assert 0.08 <= latency < 0.5
    assert "no status frame" in rig.events[0].message
    assert "timeout 100 ms" in rig.events[0].message


def test_a_lost_node_heartbeat_ends_the_run(make_rig):
    rig = make_rig(heartbeat_timeout_s=0.25)
    rig.amp.enable()
    rig.node.stop_heartbeat()
    rig.assert_safe(Fault.HEARTBEAT_LOST)
    assert "no node heartbeat" in rig.events[0].message
    assert rig.events[0].channel is None


def test_a_dropped_ack_is_retried_with_the_same_sequence(make_rig):
    rig = make_rig()
    mark = rig.rec.mark()
    rig.node.drop_acks(1)
    rig.amp.enable()
    assert wait_until(lambda: len(rig.rec.frames(mark, EXCHANGE)) >= 3)
    enable = ("tx", CMD, {"Sequence": 5, "Command": int(Command.ENABLE), "Channel": ALL_CHANNELS})
    assert rig.rec.frames(mark, EXCHANGE) == [
        enable, enable,
        ("rx", ACK, {"Sequence": 5, "Command": 1, "Channel": ALL_CHANNELS, "Result": 0}),
    ]
    assert rig.node.commands_received == 7  # the duplicate was answered, not applied twice
    assert rig.amp.status().extra["retries"] == 1
    assert rig.amp.faulted is None and rig.node.enabled.all()


def test_acks_that_never_come_fail_loudly_and_leave_the_node_disabled(make_rig):
    rig = make_rig(ack_timeout_s=0.03, retries=2)
    mark = rig.rec.mark()
    rig.node.drop_acks(None)
    with pytest.raises(DriverError, match=r"did not acknowledge ENABLE on all channels "
                                          r"\(sequence 5\) after 3 attempts of 30 ms"):
        rig.amp.enable()
    rig.assert_safe(Fault.COMMAND_FAILED)
    enable = ("tx", CMD, {"Sequence": 5, "Command": int(Command.ENABLE), "Channel": ALL_CHANNELS})
    assert rig.rec.frames(mark, EXCHANGE) == [enable] * 3 + [disable_all(6)] * 3
    assert not rig.events[0].disable_acknowledged
    assert all(f & Fault.COMMAND_FAILED for f in rig.amp.status().faults)


def test_bus_off_ends_the_run_and_the_node_watchdog_disables_the_outputs(make_rig, stage):
    rig = make_rig(stage=stage, node_watchdog_s=0.25)
    rig.amp.enable()
    assert stage.enabled.all()
    rig.node.bus_off()
    # the node hears nothing now: only its watchdog (250 ms) can disable it
    rig.assert_safe(Fault.BUS_OFF, timeout_s=1.5)
    assert rig.node.host_lost
    assert "bus-off" in rig.events[0].message
    assert not rig.events[0].disable_acknowledged


def test_bus_errors_are_counted_without_ending_the_run(make_rig):
    rig = make_rig()
    rig.node.inject_bus_errors(5)
    assert wait_until(lambda: rig.amp.status().extra["bus_errors"] == 5)
    assert not rig.amp.status().extra["error_passive"]
    rig.node.error_passive()
    assert wait_until(lambda: rig.amp.status().extra["error_passive"])
    assert rig.amp.status().extra["bus_errors"] == 6
    assert rig.amp.faulted is None
    rig.amp.enable()
    assert rig.node.enabled.all()


def test_a_latched_fault_at_open_raises_unless_cleared(make_rig):
    channel = f"canamp-latched-{uuid.uuid4().hex}"
    with SimAmplifierNode(channel, channels=1) as node:
        node.raise_fault(0, output_trip=True)
        with pytest.raises(FaultError, match="output trip"):
            CanAmplifier.open(interface="virtual", channel=channel, channels=["act1"], **RELAXED)
        amp = CanAmplifier.open(interface="virtual", channel=channel, channels=["act1"],
                                clear_faults_on_open=True, **RELAXED)
        amp.enable()
        assert node.enabled.all() and amp.status().ok
        amp.close()


def send_frames(bus, proto, *frames):
    for name, signals in frames:
        bus.send(proto.encode(name, **signals))


def test_standalone_node_refuses_enable_without_a_host_heartbeat_and_times_out():
    channel = f"canamp-node-{uuid.uuid4().hex}"
    proto = Protocol(1)
    rec = FrameRecorder("virtual", channel)
    host = can.Bus(interface="virtual", channel=channel)
    with SimAmplifierNode(channel, channels=2) as node:
        enable = {"Sequence": 1, "Command": Command.ENABLE, "Channel": ALL_CHANNELS}
        send_frames(host, proto, ("AmpCommand", enable))
        assert rec.wait_for("AmpAck", Sequence=1, Result=int(AckResult.NO_HEARTBEAT))
        assert not node.enabled.any()
        send_frames(host, proto,
                    ("HostHeartbeat", {"Counter": 1, "State": 1, "TimeoutMs": 100}),
                    ("AmpCommand", {**enable, "Sequence": 2}))
        assert rec.wait_for("AmpAck", Sequence=2, Result=int(AckResult.OK))
        assert node.enabled.all()
        sent = time.monotonic()
        assert wait_until(lambda: not node.enabled.any(), 1.0)
        assert time.monotonic() - sent >= 0.09
        assert node.host_lost
        assert rec.wait_for("AmpStatus", HostLost=1, Enabled=0)
        send_frames(host, proto, ("AmpCommand", {**enable, "Sequence": 3, "Channel": 9}))
        assert rec.wait_for("AmpAck", Sequence=3, Result=int(AckResult.BAD_CHANNEL))
    host.shutdown()
    rec.stop()


class ControllerBus(VirtualBus):
    """The virtual bus plus the two things only a CAN controller can do: report its state
    (bus.state, as pcan or kvaser do) and refuse to send (a socketcan send fails with ENOBUFS or
    ENETDOWN once the controller is bus-off). This is the hardware boundary, so it is stood in."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.reported_state = can.BusState.ACTIVE
        self.refuse_sends = False

    @property
    def state(self):
        return self.reported_state

    def send(self, msg, timeout=None):
        if self.refuse_sends:
            raise can.CanOperationError("No buffer space available", 105)
        super().send(msg, timeout)


@pytest.mark.parametrize("how", ["state", "sends"])
def test_bus_off_reported_by_the_controller_ends_the_run(how, stage):
    channel = f"canamp-ctrl-{uuid.uuid4().hex}"
    events = []
    with SimAmplifierNode(channel, channels=2, power_stage=stage) as node:
        bus = ControllerBus(channel=channel)
        amp = CanAmplifier(bus, ["act1", "act2"], limits_v=(-50.0, 150.0), on_fault=events.append,
                           **{**RELAXED, "node_watchdog_s": 0.25})
        amp.enable()
        assert stage.enabled.all()
        if how == "state":
            bus.reported_state = can.BusState.ERROR
            expected = "controller reports bus-off"
        else:
            bus.refuse_sends = True
            expected = "3 sends in a row failed: No buffer space"
        assert amp.wait_fail_safe(2.0)
        assert events[0].fault == Fault.BUS_OFF and expected in events[0].message
        # the fail-safe DISABLE (if it gets out) or else the node's watchdog disables the node;
        # the host heartbeat has stopped either way, so the watchdog fires in the end
        assert wait_until(lambda: not node.enabled.any() and not stage.enabled.any(), 1.0)
        assert wait_until(lambda: node.host_lost, 1.0)
        with pytest.raises(FaultError, match="bus-off|sends in a row"):
            amp.check()
        amp.close()
