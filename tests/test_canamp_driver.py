"""CanAmplifier against the simulated node on python-can's virtual bus: the exact frames each
driver action exchanges (the frame-level expected_protocol), the state the node ends in, settings
validation and software clamping."""

from __future__ import annotations

import uuid

import numpy as np
import pytest
from _canbus import ACK, CMD, EXCHANGE, RELAXED, wait_until
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.base import DriverError, Fault, FaultError
from drivers.canamp import CanAmplifier, SimAmplifierNode, open_amplifier
from drivers.canamp.protocol import ALL_CHANNELS, AckResult, Command
from drivers.canamp.traffic import FrameRecorder


def command(seq, cmd, channel, **payload):
    return ("tx", CMD, {"Sequence": seq, "Command": int(cmd), "Channel": channel, **payload})


def ack(seq, cmd, channel, result=AckResult.OK):
    return ("rx", ACK, {"Sequence": seq, "Command": int(cmd), "Channel": channel,
                        "Result": int(result)})


def exchanged(rec: FrameRecorder, since: int, count: int) -> list:
    """The command/ack frames after ``since``, once ``count`` of them have arrived."""
    wait_until(lambda: len(rec.frames(since, EXCHANGE)) >= count)
    return rec.frames(since, EXCHANGE)


@pytest.fixture
def bus_channel():
    return f"canamp-{uuid.uuid4().hex}"


@pytest.fixture
def rig(bus_channel):
    """A 2-channel node, a recorder on the same virtual channel, and an amplifier."""
    rec = FrameRecorder("virtual", bus_channel)
    node = SimAmplifierNode(bus_channel, channels=2).start()
    amp = CanAmplifier.open(interface="virtual", channel=bus_channel, channels=["act1", "act2"],
                            gain_v_per_v=20.0, limits_v=(-50.0, 150.0), **RELAXED)
    yield rec, node, amp
    amp.close()
    node.stop()
    rec.stop()


OPEN_EXCHANGE = [
    command(0, Command.DISABLE, ALL_CHANNELS), ack(0, Command.DISABLE, ALL_CHANNELS),
    command(1, Command.SET_GAIN, 0, Gain=20.0), ack(1, Command.SET_GAIN, 0),
    command(2, Command.SET_GAIN, 1, Gain=20.0), ack(2, Command.SET_GAIN, 1),
    command(3, Command.SET_LIMITS, 0, LimitLow=-50.0, LimitHigh=150.0),
    ack(3, Command.SET_LIMITS, 0),
    command(4, Command.SET_LIMITS, 1, LimitLow=-50.0, LimitHigh=150.0),
    ack(4, Command.SET_LIMITS, 1),
]


def test_open_disables_then_programs_gain_and_limits_channel_by_channel(rig):
    rec, node, amp = rig
    assert exchanged(rec, 0, len(OPEN_EXCHANGE)) == OPEN_EXCHANGE
    assert node.channel_state(0).gain_v_per_v == 20.0
    assert (node.channel_state(1).limit_low_v, node.channel_state(1).limit_high_v) == (-50, 150)
    assert amp.gain_v_per_v.tolist() == [20.0, 20.0]
    assert amp.limits_v.tolist() == [[-50.0, 150.0], [-50.0, 150.0]]
    assert not node.enabled.any()


def test_open_waits_for_heartbeat_and_status_then_sends_host_heartbeats(rig):
    rec, node, amp = rig
    first = rec.frames(0, ("HostHeartbeat",))[0]
    assert first[:2] == ("tx", 0x681)
    assert first[2]["TimeoutMs"] == 1000
    heartbeats = rec.frames(0, ("NodeHeartbeat",))
    assert heartbeats and heartbeats[0][2]["Channels"] == 2
    assert rec.wait_for("HostHeartbeat", State=1)  # RUNNING once connected


def test_enable_and_disable_exchange_one_command_for_all_channels(rig):
    rec, node, amp = rig
    mark = rec.mark()
    amp.enable()
    assert exchanged(rec, mark, 2) == [command(5, Command.ENABLE, ALL_CHANNELS),
                                       ack(5, Command.ENABLE, ALL_CHANNELS)]
    assert node.enabled.tolist() == [True, True]
    # the node sends the new status before the ack, so status() is current when enable returns
    assert amp.status().enabled.tolist() == [True, True]
    mark = rec.mark()
    amp.disable()
    assert exchanged(rec, mark, 2) == [command(6, Command.DISABLE, ALL_CHANNELS),
                                       ack(6, Command.DISABLE, ALL_CHANNELS)]
    assert node.enabled.tolist() == [False, False]
    assert amp.status().enabled.tolist() == [False, False]


def test_status_frames_precede_the_ack_of_a_state_change(rig):
    rec, node, amp = rig
    mark = rec.mark()
    amp.enable()
    assert rec.wait_for("AmpAck", since=mark, Command=int(Command.ENABLE))
    frames = rec.frames(mark, ("AmpStatus", "AmpAck"))
    ack_at = next(i for i, f in enumerate(frames) if f[1] == ACK)
    before = {f[2]["Channel"]: f[2]["Enabled"] for f in frames[:ack_at]}
    assert before == {0: 1, 1: 1}


def test_set_limits_and_set_gain_exchange_one_command_per_channel(rig):
    rec, node, amp = rig
    mark = rec.mark()
    amp.set_limits(np.array([[-20.0, 100.0], [-10.0, 50.0]]))
    amp.set_gain([10.0, 25.5])
    assert exchanged(rec, mark, 8) == [
        command(5, Command.SET_LIMITS, 0, LimitLow=-20.0, LimitHigh=100.0),
        ack(5, Command.SET_LIMITS, 0),
        command(6, Command.SET_LIMITS, 1, LimitLow=-10.0, LimitHigh=50.0),
        ack(6, Command.SET_LIMITS, 1),
        command(7, Command.SET_GAIN, 0, Gain=10.0), ack(7, Command.SET_GAIN, 0),
        command(8, Command.SET_GAIN, 1, Gain=25.5), ack(8, Command.SET_GAIN, 1),
    ]
    assert amp.limits_v.tolist() == [[-20.0, 100.0], [-10.0, 50.0]]
    assert [node.channel_state(i).gain_v_per_v for i in range(2)] == [10.0, 25.5]


def test_close_disables_and_stops_the_heartbeat(rig):
    rec, node, amp = rig
    amp.enable()
    mark = rec.mark()
    amp.close()
    assert exchanged(rec, mark, 2) == [command(6, Command.DISABLE, ALL_CHANNELS),
                                       ack(6, Command.DISABLE, ALL_CHANNELS)]
    assert not node.enabled.any()
    after = rec.mark()
    assert not rec.wait_for("HostHeartbeat", timeout_s=0.15, since=after)
    amp.close()  # twice is harmless


def test_limits_outside_the_envelope_are_refused_without_a_frame(rig):
    rec, node, amp = rig
    mark = rec.mark()
    with pytest.raises(ValueError, match="envelope"):
        amp.set_limits([[-60.0, 150.0], [-50.0, 150.0]])
    with pytest.raises(ValueError, match=r"shaped \(2, 2\)"):
        amp.set_limits([[-10.0, 10.0]] * 3)
    with pytest.raises(ValueError, match="low < high"):
        amp.set_limits([10.0, -10.0])
    with pytest.raises(ValueError, match="gain_v_per_v"):
        amp.set_gain(-1.0)
    assert rec.frames(mark, EXCHANGE) == []


def test_a_command_the_node_refuses_raises_a_driver_error_naming_the_reason(rig):
    rec, node, amp = rig
    mark = rec.mark()
    with pytest.raises(DriverError, match="refused SET_GAIN on 'act1'.*OUT_OF_RANGE"):
        amp.set_gain([200.0, 20.0])  # the node's gain range is 1..100 V/V
    assert exchanged(rec, mark, 2) == [
        command(5, Command.SET_GAIN, 0, Gain=200.0),
        ack(5, Command.SET_GAIN, 0, AckResult.OUT_OF_RANGE),
    ]
    assert amp.gain_v_per_v.tolist() == [20.0, 20.0]
    assert amp.faulted is None  # a refusal is a configuration error, not a fault


def test_clamp_input_keeps_gain_times_input_within_the_limits(rig):
    _, node, amp = rig
    amp.set_limits([[-50.0, 150.0], [-20.0, 40.0]])
    u = np.array([[9.0, 9.0], [-9.0, -9.0], [1.0, 1.0]])
    clamped = amp.clamp_input_v(u)
    assert clamped.tolist() == [[7.5, 2.0], [-2.5, -1.0], [1.0, 1.0]]
    out = u.copy()
    assert amp.clamp_input_v(out, out=out) is out
    # the node clamps too: input 9 V at gain 20 on a 40 V limit reports 40 V and LimitActive
    amp.enable()
    node.set_input_v(1, 9.0)
    assert wait_until(lambda: amp.status().extra["limit_active"][1])
    status = amp.status()
    assert status.output_v[1] == pytest.approx(40.0)
    assert status.extra["limit_active"].tolist() == [False, True]


def test_a_node_with_more_channels_is_commanded_channel_by_channel(bus_channel):
    rec = FrameRecorder("virtual", bus_channel)
    with SimAmplifierNode(bus_channel, channels=4, node_id=7):
        amp = CanAmplifier.open(interface="virtual", channel=bus_channel, channels=["a", "b"],
                                node_id=7, node_channels=[3, 1], limits_v=(-10.0, 10.0),
                                **RELAXED)
        mark = rec.mark()
        amp.enable()
        frames = exchanged(rec, mark, 4)
        assert [(d, i, s["Channel"], s["Command"]) for d, i, s in frames] == [
            ("tx", 0x107, 3, Command.ENABLE), ("rx", 0x187, 3, Command.ENABLE),
            ("tx", 0x107, 1, Command.ENABLE), ("rx", 0x187, 1, Command.ENABLE),
        ]
        amp.close()
    rec.stop()


def test_no_node_on_the_bus_fails_to_open_with_a_clear_message(bus_channel):
    with pytest.raises(DriverError, match="no heartbeat and no status for channels"):
        CanAmplifier.open(interface="virtual", channel=bus_channel, channels=["act1"],
                          connect_timeout_s=0.1)


def test_constructor_arguments_are_validated_by_name(bus_channel):
    with SimAmplifierNode(bus_channel, channels=2):
        for kwargs, match in [
            ({"channels": []}, "channels"),
            ({"channels": ["a", "a"]}, "distinct"),
            ({"channels": ["a"], "node_channels": [40]}, "node_channels"),
            ({"channels": ["a"], "status_timeout_s": 0.03}, "status_timeout_s"),
            ({"channels": ["a"], "ack_timeout_s": -1}, "ack_timeout_s"),
            ({"channels": ["a"], "retries": -1}, "retries"),
            ({"channels": ["a"], "limits_v": (-400.0, 10.0)}, "limits_v"),
        ]:
            with pytest.raises(ValueError, match=match):
                CanAmplifier.open(interface="virtual", channel=bus_channel, **kwargs)


def test_open_amplifier_from_settings_with_a_simulated_node(bus_channel):
    amp = open_amplifier(
        {"backend": "canamp", "interface": "ipc", "channel": bus_channel,
         "simulate_node": True, "node_id": 4, "gain_v_per_v": [20.0, 30.0],
         "limits_v": [-50.0, 150.0], "status_period_s": 0.01, **RELAXED},
        channels=["act1", "act2"],
    )
    try:
        assert amp.node_id == 4 and amp.gain_v_per_v.tolist() == [20.0, 30.0]
        amp.enable()
        assert amp.sim_node.enabled.tolist() == [True, True]
        assert amp.status().ok
    finally:
        amp.close()
    assert not amp.sim_node.enabled.any()


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"channel": "x"}, "interface"),
        ({"interface": "virtual", "bogus": 1}, "unknown keys"),
        ({"interface": "virtual", "bitrate": "fast"}, "bitrate"),
        ({"interface": "virtual", "log": "mf4"}, "log"),
        ({"interface": "socketcan", "channel": "can0", "simulate_node": True}, "'ipc'"),
        ({"interface": "virtual", "channel": "x", "simulate_node": True},
         r"interface = 'virtual' with simulate_node = true.*one process only.*write interface "
         r"= 'ipc'"),
        ({"interface": "ipc", "simulate_node": True}, r"channel: expected a bus name"),
        ({"interface": "ipc", "channel": "x", "simulate_node": "yes"}, "simulate_node"),
        ({"interface": "virtual", "limits_v": "wide"}, "limits_v"),
    ],
)
def test_open_amplifier_names_the_bad_setting(settings, match):
    with pytest.raises(ValueError, match=match):
        open_amplifier(settings, channels=["act1"])


def test_open_amplifier_needs_channel_names():
    with pytest.raises(ValueError, match="channels"):
        open_amplifier({"interface": "virtual"})


def test_an_unknown_interface_is_a_driver_error_naming_it():
    with pytest.raises(DriverError, match="no-such-interface"):
        CanAmplifier.open(interface="no-such-interface", channel="x", channels=["a"])


def test_status_reports_every_channel_with_its_age(rig):
    _, node, amp = rig
    node.set_temperature(1, 47.0)
    assert wait_until(lambda: amp.status().temperature_c[1] == 47.0)
    status = amp.status()
    assert status.ok and status.faults == [Fault.NONE, Fault.NONE]
    assert status.temperature_c.tolist()[1] == 47.0
    assert np.all(status.extra["status_age_s"] < 0.1)
    assert status.extra["node_id"] == 1 and status.extra["fault_reason"] is None


def test_the_default_supervision_times_are_the_documented_ones(bus_channel):
    rec = FrameRecorder("virtual", bus_channel)
    with SimAmplifierNode(bus_channel, channels=1):
        amp = CanAmplifier.open(interface="virtual", channel=bus_channel, channels=["act1"])
        assert (amp.status_timeout_s, amp.heartbeat_period_s, amp.heartbeat_timeout_s,
                amp.node_watchdog_s, amp.ack_timeout_s, amp.retries) == (0.1, 0.05, 0.25, 0.25,
                                                                         0.05, 2)
        assert rec.wait_for("HostHeartbeat", TimeoutMs=250)
        assert amp.limits_v.tolist() == [[-200.0, 200.0]]  # default: gain 20 x +-10 V input
        amp.close()
    rec.stop()


def test_clear_faults_is_one_command_for_all_channels_and_clears_the_node(rig):
    rec, node, amp = rig
    node.raise_fault(0, output_trip=True)
    assert amp.wait_fail_safe(1.0)
    with pytest.raises(FaultError):
        amp.clear_faults()  # a run that tripped stays tripped
    node_channel = f"canamp-{uuid.uuid4().hex}"
    with SimAmplifierNode(node_channel, channels=2) as fresh:
        fresh.raise_fault(1, over_current=True)
        rec2 = FrameRecorder("virtual", node_channel)
        amp2 = CanAmplifier.open(interface="virtual", channel=node_channel,
                                 channels=["act1", "act2"], clear_faults_on_open=True, **RELAXED)
        assert exchanged(rec2, 0, 4)[2:4] == [command(1, Command.CLEAR_FAULTS, ALL_CHANNELS),
                                              ack(1, Command.CLEAR_FAULTS, ALL_CHANNELS)]
        assert not fresh.channel_state(1).faulted and amp2.status().ok
        amp2.close()
        rec2.stop()


def test_host_heartbeats_count_up_while_connected(rig):
    rec, node, amp = rig
    mark = rec.mark()
    assert wait_until(lambda: len(rec.frames(mark, ("HostHeartbeat",))) >= 4)
    counters = [s["Counter"] for _, _, s in rec.frames(mark, ("HostHeartbeat",))]
    assert all((b - a) % 256 == 1 for a, b in zip(counters, counters[1:], strict=False))
    assert {s["State"] for _, _, s in rec.frames(mark, ("HostHeartbeat",))} == {1}


@given(u=st.lists(st.floats(-1e3, 1e3), min_size=2, max_size=2))
@settings(max_examples=60, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
def test_clamped_inputs_never_drive_the_output_past_the_limits(rig, u):
    _, _, amp = rig
    clamped = amp.clamp_input_v(np.array(u))
    out_v = clamped * amp.gain_v_per_v
    limits = amp.limits_v
    assert np.all(out_v >= limits[:, 0] - 1e-9) and np.all(out_v <= limits[:, 1] + 1e-9)
    assert np.array_equal(amp.clamp_input_v(clamped), clamped)  # idempotent
    inside = (np.array(u) * amp.gain_v_per_v >= limits[:, 0]) & (
        np.array(u) * amp.gain_v_per_v <= limits[:, 1])
    assert np.array_equal(clamped[inside], np.array(u)[inside])  # untouched within the limits
