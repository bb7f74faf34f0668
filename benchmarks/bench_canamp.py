"""Benchmark of drivers.canamp on python-can's virtual bus, and the protocol's bus-load budget.

Measures, in this run:
- anchor: raw frames per second between two python-can virtual buses (send + recv, no decoding);
- command round trips per second (command frame + ack, through the simulated node);
- status frames per second the node sends and the driver receives and decodes when the node runs
  25 channels as fast as it can;
- the driver's receive capacity: status frames flooded at it from a second bus;
and computes the bus load the protocol needs for 25 channels at its 20 ms status period against the
1 Mbit/s classic-CAN budget (frame lengths with worst-case bit stuffing, Davis et al. 2007).

Run: ``python benchmarks/bench_canamp.py``.
"""

from __future__ import annotations

import threading
import time
import uuid

import can

from drivers.canamp import CanAmplifier, SimAmplifierNode
from drivers.canamp.protocol import Protocol, bus_load, frame_bits

DURATION_S = 2.0
CHANNELS = 25
BUDGET_FRAMES_PER_S = 8000.0


def raw_virtual_frames_per_s(duration_s: float) -> float:
    """Anchor: one sender thread, one receiver, 8-byte frames, as fast as python-can goes."""
    channel = f"bench-raw-{uuid.uuid4().hex}"
    tx = can.Bus(interface="virtual", channel=channel)
    rx = can.Bus(interface="virtual", channel=channel)
    msg = can.Message(arbitration_id=0x201, data=bytes(8), is_extended_id=False)
    received = 0
    stop = threading.Event()

    def receive() -> None:
        nonlocal received
        while not stop.is_set():
            if rx.recv(timeout=0.01) is not None:
                received += 1

    thread = threading.Thread(target=receive)
    thread.start()
    start = time.perf_counter()
    while time.perf_counter() - start < duration_s:
        tx.send(msg)
    elapsed = time.perf_counter() - start
    while rx.queue.qsize():
        time.sleep(0.01)
    stop.set()
    thread.join()
    tx.shutdown()
    rx.shutdown()
    return received / elapsed


def command_round_trips_per_s(duration_s: float) -> float:
    """SET_GAIN commands back to back, each waiting for its ack."""
    channel = f"bench-cmd-{uuid.uuid4().hex}"
    with SimAmplifierNode(channel, channels=1):
        amp = CanAmplifier.open(interface="virtual", channel=channel, channels=["act1"],
                                status_timeout_s=1.0, heartbeat_timeout_s=2.0,
                                node_watchdog_s=2.0, ack_timeout_s=0.5)
        count = 0
        start = time.perf_counter()
        while time.perf_counter() - start < duration_s:
            amp.set_gain(10.0 + (count % 2))
            count += 1
        elapsed = time.perf_counter() - start
        amp.close()
    return count / elapsed


def status_stream_frames_per_s(duration_s: float) -> tuple[float, float]:
    """A 25-channel node told to send status every 0.1 ms (far beyond what it can): frames per
    second it sends, and frames per second the driver receives and decodes."""
    channel = f"bench-status-{uuid.uuid4().hex}"
    with SimAmplifierNode(channel, channels=CHANNELS, status_period_s=1e-4) as node:
        amp = CanAmplifier.open(interface="virtual", channel=channel,
                                channels=[f"act{i + 1:02d}" for i in range(CHANNELS)],
                                status_period_s=1e-4, status_timeout_s=1.0,
                                heartbeat_timeout_s=2.0, node_watchdog_s=2.0, ack_timeout_s=0.5)
        sent0, got0 = node.frames_sent, amp.counters["frames_rx"]
        start = time.perf_counter()
        time.sleep(duration_s)
        elapsed = time.perf_counter() - start
        sent, got = node.frames_sent - sent0, amp.counters["frames_rx"] - got0
        ok = amp.faulted is None
        amp.close()
    if not ok:
        raise RuntimeError("the driver tripped during the status benchmark")
    return sent / elapsed, got / elapsed


def driver_receive_capacity_frames_per_s(duration_s: float) -> float:
    """Status frames a second bus floods at the driver (faster than it can take them): frames per
    second the driver's supervision thread receives, decodes and books."""
    channel = f"bench-flood-{uuid.uuid4().hex}"
    proto = Protocol(1)
    frames = [
        proto.encode("AmpStatus", Channel=i, OutputVoltage=1.0, CurrentMonitor=0.0,
                     Temperature=30, Enabled=0, OverTemperature=0, OverCurrent=0, OutputTrip=0,
                     LimitActive=0, HostLost=0, Counter=0)
        for i in range(CHANNELS)
    ]
    with SimAmplifierNode(channel, channels=CHANNELS):
        amp = CanAmplifier.open(interface="virtual", channel=channel,
                                channels=[f"act{i + 1:02d}" for i in range(CHANNELS)],
                                status_timeout_s=1.0, heartbeat_timeout_s=2.0,
                                node_watchdog_s=2.0, ack_timeout_s=0.5)
        flood = can.Bus(interface="virtual", channel=channel)
        got0 = amp.counters["frames_rx"]
        start = time.perf_counter()
        k = 0
        while time.perf_counter() - start < duration_s:
            flood.send(frames[k % CHANNELS])
            k += 1
        elapsed = time.perf_counter() - start
        got = amp.counters["frames_rx"] - got0
        flood.shutdown()
        amp.close()
    return got / elapsed


def decode_us_per_frame(count: int = 20000) -> float:
    proto = Protocol(1)
    msg = proto.encode("AmpStatus", Channel=3, OutputVoltage=12.5, CurrentMonitor=0.001,
                       Temperature=40, Enabled=1, OverTemperature=0, OverCurrent=0, OutputTrip=0,
                       LimitActive=0, HostLost=0, Counter=3)
    start = time.perf_counter()
    for _ in range(count):
        proto.decode(msg)
    return (time.perf_counter() - start) / count * 1e6


def main() -> None:
    anchor = raw_virtual_frames_per_s(DURATION_S)
    round_trips = command_round_trips_per_s(DURATION_S)
    node_fps, driver_fps = status_stream_frames_per_s(DURATION_S)
    capacity = driver_receive_capacity_frames_per_s(DURATION_S)
    decode_us = decode_us_per_frame()
    load = bus_load(CHANNELS, status_period_s=0.02, heartbeat_period_s=0.05)
    nominal = bus_load(CHANNELS, status_period_s=0.02, heartbeat_period_s=0.05,
                       worst_case_stuffing=False)

    print("drivers.canamp on python-can's virtual bus (this machine, this run)")
    print(f"  anchor: raw virtual-bus frames/s (send + recv)       {anchor:10.0f}")
    print(f"  command round trips/s (command + ack)                {round_trips:10.0f}"
          f"   = {2 * round_trips:.0f} frames/s, ratio to anchor {2 * round_trips / anchor:.3f}")
    print(f"  status frames/s sent by the node (25 channels)       {node_fps:10.0f}"
          f"   ratio to anchor {node_fps / anchor:.3f}")
    print(f"  status frames/s received + decoded by the driver     {driver_fps:10.0f}"
          f"   ratio to anchor {driver_fps / anchor:.3f}")
    print(f"  driver receive capacity (flooded), frames/s          {capacity:10.0f}"
          f"   ratio to anchor {capacity / anchor:.3f}")
    print(f"  cantools decode of one status frame                  {decode_us:10.1f} us")
    print()
    print(f"bus load of {CHANNELS} channels at a 20 ms status period, 50 ms heartbeats, "
          "1 Mbit/s classic CAN")
    print(f"  frame lengths (worst-case stuffing): status {frame_bits(8)} bits, host heartbeat "
          f"{frame_bits(4)}, node heartbeat {frame_bits(3)}")
    print(f"  needed frames/s                                      {load.frames_per_s:10.0f}")
    print(f"  budget frames/s (about 8,000)                        {BUDGET_FRAMES_PER_S:10.0f}"
          f"   ratio needed/budget {load.frames_per_s / BUDGET_FRAMES_PER_S:.3f}")
    print(f"  capacity in worst-case 8-byte frames/s               {load.max_frames_per_s:10.0f}"
          f"   ratio needed/capacity {load.frame_ratio:.3f}")
    print(f"  needed bit/s, worst case                             {load.bits_per_s:10.0f}"
          f"   bus load {load.bit_ratio:.3f} (nominal, no stuffing: {nominal.bit_ratio:.3f})")
    print(f"  driver receive capacity against the need             "
          f"{capacity / load.frames_per_s:10.1f} x")


if __name__ == "__main__":
    main()
