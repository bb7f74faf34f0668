"""Bus traffic of a run, logged with python-can's BLF and ASC writers next to the run file and read
back with can.LogReader, decoded and summarised with the DBC."""

from __future__ import annotations

import time
import uuid

import can
import pytest
from _canbus import RELAXED

from drivers.canamp import CanAmplifier, SimAmplifierNode, open_amplifier
from drivers.canamp.protocol import Protocol, decode_any, frame_bits
from drivers.canamp.traffic import TrafficLog, log_path_next_to, show, summarise


@pytest.mark.parametrize("fmt", ["blf", "asc"])
def test_a_run_logged_next_to_the_run_file_decodes_back_frame_for_frame(tmp_path, fmt):
    channel = f"canamp-log-{uuid.uuid4().hex}"
    run_file = tmp_path / "beam-0001.h5"
    with SimAmplifierNode(channel, channels=2) as node:
        amp = CanAmplifier.open(interface="virtual", channel=channel, channels=["act1", "act2"],
                                limits_v=(-50.0, 150.0), **RELAXED)
        path = amp.log_traffic(run_file, fmt)
        assert path == tmp_path / f"beam-0001.can.{fmt}"
        amp.enable()
        node.raise_fault(0, over_current=True)
        assert amp.wait_fail_safe(1.0)
        node.inject_bus_errors(2)
        time.sleep(0.05)
        assert amp.stop_traffic_log() == path
        written = amp.last_traffic_log.frames
        amp.close()
    messages = list(can.LogReader(path))
    assert len(messages) == written > 10
    decoded = [decode_any(m) for m in messages if not m.is_error_frame]
    assert all(f is not None for f in decoded)
    # direction survives the file: host frames are Tx, node frames Rx
    for msg, frame in zip([m for m in messages if not m.is_error_frame], decoded, strict=True):
        assert msg.is_rx == (frame.direction == "rx"), frame
    commands = [f.signals for f in decoded if f.name == "AmpCommand"]
    assert [(c["Command"], c["Channel"]) for c in commands] == [(1, 255), (2, 255)]
    assert any(f.name == "AmpStatus" and f.signals["OverCurrent"] for f in decoded)

    summary = summarise(path)
    assert summary.frames == len(messages)
    assert summary.error_frames == 2
    assert summary.fault_frames >= 1
    by_name = {row.name: row for row in summary.per_id}
    assert by_name["AmpCommand"].frames == 2 and by_name["AmpAck"].frames == 2
    assert by_name["AmpStatus"].arbitration_id == 0x201 and by_name["AmpStatus"].node_id == 1
    assert summary.undecoded_frames == 0
    bits = sum(frame_bits(len(m.data)) for m in messages if not m.is_error_frame)
    assert summary.bits == bits
    assert summary.bus_load == pytest.approx(bits / summary.duration_s / 1e6)
    text = show(path)
    assert "AmpStatus" in text and "error frames 2" in text and "bus load" in text


def test_summary_counts_frames_per_id_bus_off_and_foreign_frames(tmp_path):
    path = tmp_path / "bus.can.blf"
    log = TrafficLog(path)
    proto = Protocol(3)
    t0 = 1_700_000_000.0
    for k in range(100):
        msg = proto.encode("AmpStatus", Channel=k % 2, OutputVoltage=1.0, CurrentMonitor=0.0,
                           Temperature=30, Enabled=1, OverTemperature=0, OverCurrent=0,
                           OutputTrip=int(k == 50), LimitActive=0, HostLost=0, Counter=k % 16)
        msg.timestamp = t0 + k * 0.01
        msg.is_rx = True
        log.on_message_received(msg)
    foreign = can.Message(timestamp=t0 + 0.5, arbitration_id=0x7E0, data=bytes(8),
                          is_extended_id=False)
    log.on_message_received(foreign)
    log.on_message_received(can.Message(timestamp=t0 + 0.99, is_error_frame=True,
                                        arbitration_id=0x40, dlc=8, data=bytes(8)))
    log.stop()
    summary = summarise(path, bitrate_bps=500_000)
    assert summary.frames == 102 and summary.duration_s == pytest.approx(0.99)
    assert summary.error_frames == 1 and summary.bus_off_frames == 1
    assert summary.undecoded_frames == 1 and summary.fault_frames == 1
    assert summary.status_per_channel == {(3, 0): 50, (3, 1): 50}
    rows = {row.arbitration_id: row for row in summary.per_id}
    assert rows[0x203].frames == 100 and rows[0x203].name == "AmpStatus"
    assert rows[0x7E0].name == "(unknown)"
    assert summary.bits == 101 * 135
    assert summary.bus_load == pytest.approx(101 * 135 / 0.99 / 500_000)


def test_open_amplifier_logs_next_to_the_run_path(tmp_path):
    channel = f"canamp-log2-{uuid.uuid4().hex}"
    amp = open_amplifier({"interface": "ipc", "channel": channel, "simulate_node": True,
                          "log": "asc", "limits_v": [-10.0, 10.0], **RELAXED},
                         channels=["act1"], run_path=tmp_path / "run.h5")
    amp.enable()
    time.sleep(0.12)  # more than two heartbeat periods of both sides
    amp.close()
    path = tmp_path / "run.can.asc"
    assert path.is_file()
    names = {f.name for f in map(decode_any, can.LogReader(path)) if f is not None}
    assert {"AmpCommand", "AmpAck", "AmpStatus", "HostHeartbeat", "NodeHeartbeat"} <= names


def test_bad_log_paths_and_formats_are_refused(tmp_path):
    with pytest.raises(ValueError, match="fmt"):
        log_path_next_to(tmp_path / "run.h5", "mf4")
    with pytest.raises(ValueError, match="format"):
        TrafficLog(tmp_path / "run.txt")
    with pytest.raises(FileNotFoundError, match="no CAN traffic log"):
        summarise(tmp_path / "missing.can.blf")


@pytest.mark.parametrize("fmt", ["blf", "asc"])
def test_frames_from_a_bus_whose_channel_name_ends_in_digits_are_logged(tmp_path, fmt):
    # python-can's writers turn a channel name's trailing digits into a channel number; a
    # virtual channel "rig-4000000" would not fit BLF's 16-bit field
    log = TrafficLog(tmp_path / f"x.can.{fmt}")
    for name in ("rig-4000000", "can0", 3, None):
        log.on_message_received(can.Message(arbitration_id=0x701, data=[1, 1, 2],
                                            is_extended_id=False, channel=name))
    log.stop()
    assert log.error is None and log.frames == 4
    assert summarise(log.path).frames == 4


def test_the_backend_summarises_its_logs_for_labrig_show(tmp_path):
    import drivers.canamp
    from drivers.base import ShowsLogs

    assert isinstance(drivers.canamp, ShowsLogs)
    path = tmp_path / "run.can.asc"
    log = TrafficLog(path)
    proto = Protocol(1)
    for k in range(10):
        msg = proto.encode("HostHeartbeat", Counter=k, State=1, TimeoutMs=250)
        msg.timestamp = 1_700_000_000.0 + 0.05 * k
        log.on_message_received(msg)
    log.stop()
    assert drivers.canamp.is_log(path) and not drivers.canamp.is_log(tmp_path / "run.h5")
    text = drivers.canamp.log_summary(path, {"bitrate": 500_000})
    assert "HostHeartbeat" in text and "of 500 kbit/s" in text
