"""The inter-process CAN bus (python-can interface ``ipc``) between real processes: frames reach
every other bus on the channel and never the sender, channels are separate buses, a stopped
receiver never blocks a sender, frames are stamped when they arrive, and a killed process leaves
no peer behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import uuid

import can
import pytest
from _canbus import wait_until

from drivers.canamp.ipcbus import IpcBus, channel_folder, peers

#: A child that answers every frame with the same frame at id | 0x400 until it gets id 0x7FF.
ECHO = """
import sys, can
bus = can.Bus(interface="ipc", channel=sys.argv[1])
print("ready", flush=True)
while True:
    msg = bus.recv(5.0)
    if msg is None or msg.arbitration_id == 0x7FF:
        break
    msg.arbitration_id |= 0x400
    bus.send(msg)
bus.shutdown()
"""


@pytest.fixture
def channel():
    return f"ipc-{uuid.uuid4().hex}"


def start_echo(channel: str) -> subprocess.Popen:
    child = subprocess.Popen([sys.executable, "-c", ECHO, channel], stdout=subprocess.PIPE,
                             text=True)
    assert child.stdout.readline().strip() == "ready"
    return child


def frame(arbitration_id: int, data: bytes = b"", **kwargs) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=data,
                       is_extended_id=kwargs.pop("is_extended_id", False), **kwargs)


def test_frames_cross_between_processes_and_no_bus_hears_itself(channel):
    child = start_echo(channel)
    bus = can.Bus(interface="ipc", channel=channel)
    try:
        assert isinstance(bus, IpcBus)  # found through python-can's can.interface entry point
        sent = [frame(0x100 + i, bytes([i, 255 - i])) for i in range(50)]
        sent += [frame(0x1ABCDE, b"\x01", is_extended_id=True),
                 frame(0x123, is_remote_frame=True, dlc=4),
                 frame(0x124, bytes(range(64)), is_fd=True, bitrate_switch=True),
                 can.Message(arbitration_id=0x040, is_error_frame=True, dlc=8, data=bytes(8),
                             is_extended_id=False)]
        for msg in sent:
            bus.send(msg)
        got = [bus.recv(2.0) for _ in sent]
        assert all(m is not None for m in got)
        for s, g in zip(sent, got, strict=True):
            assert g.arbitration_id == s.arbitration_id | 0x400  # an echo, never our own frame
            assert bytes(g.data) == bytes(s.data) and g.dlc == s.dlc
            assert (g.is_extended_id, g.is_remote_frame, g.is_fd, g.bitrate_switch,
                    g.is_error_frame) == (s.is_extended_id, s.is_remote_frame, s.is_fd,
                                          s.bitrate_switch, s.is_error_frame)
            assert g.is_rx and g.channel == channel
        assert bus.recv(0.1) is None
        bus.send(frame(0x7FF))
        assert child.wait(timeout=10) == 0
    finally:
        bus.shutdown()
        if child.poll() is None:
            child.kill()


def test_channels_are_separate_buses_and_frames_reach_every_other_bus(channel):
    a, b, c = (IpcBus(channel) for _ in range(3))
    other = IpcBus(channel + "-other")
    try:
        a.send(frame(0x10, b"x"))
        assert b.recv(1.0).arbitration_id == 0x10 and c.recv(1.0).arbitration_id == 0x10
        assert a.recv(0.05) is None and other.recv(0.05) is None
        other.send(frame(0x11))
        assert a.recv(0.05) is None
        assert sorted(port for _, port in peers(channel)) == sorted(
            bus._port for bus in (a, b, c))
    finally:
        for bus in (a, b, c, other):
            bus.shutdown()
    assert peers(channel) == []


def test_receive_own_messages_and_filters(channel):
    a = IpcBus(channel, receive_own_messages=True,
               can_filters=[{"can_id": 0x200, "can_mask": 0x780}])
    b = IpcBus(channel)
    try:
        a.send(frame(0x201))
        assert a.recv(1.0).arbitration_id == 0x201  # its own frame, as asked
        b.send(frame(0x101))
        b.send(frame(0x27F))
        assert a.recv(0.2).arbitration_id == 0x27F  # 0x101 did not pass the filter
        assert a.recv(0.05) is None
    finally:
        a.shutdown()
        b.shutdown()


def test_a_stopped_receiver_never_blocks_the_sender_and_frames_keep_their_arrival_time(channel):
    child = start_echo(channel)
    bus = IpcBus(channel)
    try:
        os.kill(child.pid, signal.SIGSTOP)
        done = threading.Event()

        def flood() -> None:
            for i in range(20000):  # far more than the receiver's kernel buffer holds
                bus.send(frame(0x300 + i % 64, b"\x00" * 8))
            done.set()

        sender = threading.Thread(target=flood, daemon=True)
        sender.start()
        assert done.wait(30.0), "a send blocked on a stopped receiver"
        os.kill(child.pid, signal.SIGCONT)
        # the receiver comes back and works; what overflowed its buffer was dropped
        while bus.recv(0.5) is not None:
            pass
        sent_at = time.time()
        bus.send(frame(0x055, b"\x01"))
        echo = bus.recv(5.0)
        while echo is not None and echo.arbitration_id != 0x455:
            echo = bus.recv(5.0)
        assert echo is not None
        # a frame read late carries the time it arrived, not the time it was read
        late = IpcBus(channel)
        bus.send(frame(0x056))
        arrived = time.time()
        time.sleep(0.3)
        msg = late.recv(1.0)
        assert msg.arbitration_id == 0x056 and abs(msg.timestamp - arrived) < 0.1
        assert msg.timestamp >= sent_at
        late.shutdown()
        bus.send(frame(0x7FF))
        assert child.wait(timeout=10) == 0
    finally:
        bus.shutdown()
        if child.poll() is None:
            os.kill(child.pid, signal.SIGCONT)
            child.kill()


def test_a_killed_process_leaves_no_peer_behind(channel):
    child = start_echo(channel)
    assert [pid for pid, _ in peers(channel)] == [child.pid]
    child.kill()
    child.wait(timeout=10)
    assert any(channel_folder(channel).iterdir())  # its entry is still there ...
    assert peers(channel) == []  # ... until the next look removes it
    bus = IpcBus(channel)
    bus.send(frame(0x1))  # nobody listens: a send still succeeds, as on a bus without nodes
    bus.shutdown()


def test_python_can_lists_the_open_channels(channel):
    bus = can.Bus(interface="ipc", channel=channel)
    try:
        configs = can.detect_available_configs(interfaces=["ipc"])
        assert {"interface": "ipc", "channel": channel} in configs
        assert bus.channel_info == f"ipc channel {channel!r}"
        assert bus.state is can.BusState.ACTIVE
    finally:
        bus.shutdown()
    assert {"interface": "ipc", "channel": channel} not in can.detect_available_configs(
        interfaces=["ipc"])
    with pytest.raises(can.CanOperationError, match="shut down"):
        bus.send(frame(0x1))
    assert wait_until(lambda: peers(channel) == [])
