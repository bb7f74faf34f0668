"""Benchmark of drivers.canamp: paced CAN-rig runs (issue 13), the driver on python-can's virtual
bus, and the protocol's bus-load budget.

Paced runs (``--runs N --duration S``; default 20 runs of 5 s, the issue's target): the beam rig
with ``[amplifier] backend = "canamp"``, the simulated node and a BLF traffic log, each run as
``labrig acquire beam --paced --excite act2:sine:20:80`` does it (a fresh rig, an Experiment with
the default live sink, ``live = "save"``). Two arrangements, measured in the same run:
- anchor, today's (before issue 13): the node a thread of the host process on python-can's
  ``virtual`` bus, the driver's supervision and the paced loop in the host process
  (``engine = "inprocess"``), registered here as the backend ``canamp-inprocess``;
- the real-time engine: the node in a process of its own on the ``ipc`` bus, the driver and the
  loop in the real-time worker (``engine = "auto"``).
It counts false trips (every trip here is false: nothing injects a fault) and, from each run's BLF
log, the host heartbeat intervals (period 50 ms; the node's watchdog fires at 250 ms).

Then, in this run:
- anchor: raw frames per second between two python-can virtual buses (send + recv, no decoding);
- command round trips per second (command frame + ack, through the simulated node);
- status frames per second the node sends and the driver receives and decodes when the node runs
  25 channels as fast as it can;
- the driver's receive capacity: status frames flooded at it from a second bus;
and computes the bus load the protocol needs for 25 channels at its 20 ms status period against the
1 Mbit/s classic-CAN budget (frame lengths with worst-case bit stuffing, Davis et al. 2007).

A paced 5 kHz control loop in the worker (``--loop S``, default 5 s): its lateness with the CAN
amplifier's supervision thread beside the tick loop, against the simulated amplifier (anchor), and
the heartbeat intervals.

Run: ``python benchmarks/bench_canamp.py`` (``--runs 0 --loop 0`` skips the rig runs, ``--runs 3
--duration 2`` for a short look).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import can
import numpy as np

from drivers import registry
from drivers.canamp import CanAmplifier, SimAmplifierNode
from drivers.canamp.protocol import Protocol, bus_load, decode_any, frame_bits

BEAM = Path(__file__).resolve().parents[1] / "calibrations" / "beam.toml"
HEARTBEAT_PERIOD_S = 0.05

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


# -- paced rig runs ----------------------------------------------------------------------------


class InProcessCanamp:
    """Backend ``canamp-inprocess``: today's arrangement, for the anchor. The simulated node is a
    thread of the process that opens the amplifier, on python-can's virtual bus, driving the
    simulated DAQ's power stage directly."""

    @staticmethod
    def open_amplifier(settings: dict, **context: Any) -> CanAmplifier:
        channel = settings["channel"]
        stage = getattr(context.get("daq"), "power_stage", None)
        node = SimAmplifierNode(channel, interface="virtual", power_stage=stage).start()
        amp = CanAmplifier.open(interface="virtual", channel=channel,
                                channels=list(context["channels"]),
                                gain_v_per_v=context["gains_v_per_v"],
                                limits_v=context["limits_v"], on_fault=context.get("on_fault"),
                                sim_node=node)
        amp.log_format = "blf"
        if context.get("run_path") is not None:
            amp.log_traffic(context["run_path"], "blf")
        return amp


def can_calibration(folder: Path, arrangement: str) -> Path:
    """The beam calibration with the CAN amplifier of ``arrangement`` ("inprocess"/"worker")."""
    channel = f"bench-rig-{uuid.uuid4().hex[:8]}"
    if arrangement == "inprocess":
        table = (f'[amplifier]\nbackend = "canamp-inprocess"\n\n[amplifier.canamp-inprocess]\n'
                 f'channel = "{channel}"\n')
    else:
        table = ('[amplifier]\nbackend = "canamp"\n\n[amplifier.canamp]\ninterface = "ipc"\n'
                 f'channel = "{channel}"\nsimulate_node = true\nlog = "blf"\n')
    text, count = re.subn(r'\[amplifier\]\n(?:#.*\n)*backend = "sim"\n', table, BEAM.read_text())
    if count != 1:
        raise RuntimeError(f"{BEAM}: no [amplifier] backend = \"sim\" table to replace")
    path = folder / f"beam-{arrangement}.toml"
    path.write_text(text)
    return path


def heartbeat_intervals_s(blf: Path) -> np.ndarray:
    """Intervals between the host heartbeats (sent frames, id 0x681) in a BLF log, s."""
    times = [m.timestamp for m in can.LogReader(blf)
             if not m.is_error_frame and (f := decode_any(m)) is not None
             and f.name == "HostHeartbeat"]
    return np.diff(np.sort(times))


#: A fresh interpreter per run, as ``labrig acquire`` from a shell: what the first run of a
#: process imports and initialises (the live sink's Rerun) is part of every run.
LAUNCH = """
import sys
sys.path.insert(0, {bench!r})
from drivers import registry
import bench_canamp
registry.register("canamp-inprocess", bench_canamp.InProcessCanamp)
from labrig.cli import main
sys.exit(main(sys.argv[1:]))
"""


def paced_runs(arrangement: str, runs: int, duration_s: float, folder: Path) -> dict:
    """``runs`` times ``labrig acquire CAL --duration S --paced --excite act2:sine:20:80`` (default
    live sink), each in a fresh process; trips and host heartbeat intervals from the BLF logs."""
    calibration = can_calibration(folder, arrangement)
    env = dict(os.environ, LABRIG_ENGINE="inprocess" if arrangement == "inprocess" else "auto")
    code = LAUNCH.format(bench=str(Path(__file__).resolve().parent))
    trips: list[str] = []
    gaps: list[np.ndarray] = []
    first_second: list[int] = []
    start = time.perf_counter()
    for k in range(runs):
        out = folder / f"runs-{arrangement}-{k}"
        done = subprocess.run(
            [sys.executable, "-c", code, "acquire", str(calibration), "--duration",
             str(duration_s), "--paced", "--excite", "act2:sine:20:80", "--quiet", "--out",
             str(out)], env=env, capture_output=True, text=True, timeout=120 + 5 * duration_s)
        if done.returncode != 0:  # every trip is a false one: nothing injects a fault
            lines = (done.stderr or done.stdout or "no output").strip().splitlines()
            trips.append(lines[-1][:120] if lines else f"exit {done.returncode}")
        for blf in out.glob("*/*.can.blf"):
            intervals = heartbeat_intervals_s(blf)
            gaps.append(intervals)
            first_second.append(int(np.sum(np.cumsum(intervals) < 1.0)) + 1)
    elapsed = time.perf_counter() - start
    intervals = np.concatenate(gaps) if gaps else np.array([])
    return {"runs": runs, "trips": trips, "intervals_s": intervals, "elapsed_s": elapsed,
            "first_second": first_second, "load": os.getloadavg()}


def print_paced(name: str, result: dict) -> None:
    g = result["intervals_s"] * 1e3
    print(f"  {name}: {len(result['trips'])} false trips in {result['runs']} runs "
          f"({result['elapsed_s']:.0f} s, load {result['load'][0]:.1f} {result['load'][1]:.1f})")
    if g.size:
        print(f"    host heartbeat intervals (BLF, {g.size}): mean {g.mean():.1f} ms, p50 "
              f"{np.percentile(g, 50):.1f}, p99 {np.percentile(g, 99):.1f}, max {g.max():.1f} "
              f"(period {HEARTBEAT_PERIOD_S * 1e3:.0f} ms); over 100 ms: {int(np.sum(g > 100))}"
              f", over 250 ms: {int(np.sum(g > 250))}")
        if result["first_second"]:
            print(f"    host heartbeats in a run's first second: min "
                  f"{min(result['first_second'])}, median "
                  f"{int(np.median(result['first_second']))} (20 expected)")
    for message in sorted(set(result["trips"]))[:4]:
        print(f"    trip: {message} (x{result['trips'].count(message)})")


def bench_paced(runs: int, duration_s: float) -> None:
    registry.register("canamp-inprocess", InProcessCanamp)
    print(f"paced CAN-rig runs: {runs} x {duration_s:g} s, beam 5 kHz, default live sink "
          f"(load {os.getloadavg()[0]:.1f})")
    with tempfile.TemporaryDirectory(prefix="bench-canamp-") as tmp:
        anchor = paced_runs("inprocess", runs, duration_s, Path(tmp))
        print_paced("anchor, today's in-process arrangement (virtual bus, node thread)", anchor)
        new = paced_runs("worker", runs, duration_s, Path(tmp))
        print_paced("real-time engine (worker + node process on the ipc bus)", new)
    a, n = anchor["intervals_s"], new["intervals_s"]
    if a.size and n.size:
        print(f"  ratio of worst heartbeat interval, engine / anchor: {n.max() / a.max():.3f}; "
              f"false-trip rate {len(new['trips'])}/{runs} against {len(anchor['trips'])}/{runs}")
    print()


def loop_with_amplifier(arrangement: str, duration_s: float, folder: Path) -> dict:
    """A 5 kHz paced single-point loop (a static gain on the beam) in the real-time worker, with
    the CAN amplifier (its supervision thread beside the tick loop) or the simulated one: the
    run's lateness and, for CAN, the host heartbeat intervals of its BLF log."""
    import control

    from labrig.controllers import StateSpaceController
    from labrig.experiment import Experiment
    from labrig.loop import run_loop
    from labrig.rig import Rig

    calibration = can_calibration(folder, "worker") if arrangement == "canamp" else BEAM
    k = StateSpaceController(control.ss([], [], [], [[-0.5]], 1 / 5000, inputs=["sensor"],
                                        outputs=["act1"]))
    n = int(round(duration_s * 5000))
    t = np.arange(n) / 5000.0
    trip = None
    with Rig.open(calibration) as rig:
        with Experiment(f"bench-loop-{arrangement}", rig=rig, out=folder / "loops",
                        live="save") as exp:
            try:
                result = run_loop(rig, k, duration_s, paced=True,
                                  excitation={"act2": 20.0 * np.sin(2 * np.pi * 80 * t)})
            except Exception as exc:  # a false trip: reported, not raised
                trip, result = str(exc).splitlines()[0][:110], None
    blf = exp.path.with_name("run.can.blf")
    return {"lateness": None if result is None else result.lateness, "trip": trip,
            "intervals_s": heartbeat_intervals_s(blf) if blf.is_file() else np.array([]),
            "load": os.getloadavg()}


def bench_loop(duration_s: float) -> None:
    print(f"5 kHz paced control loop in the worker, {duration_s:g} s, default live sink "
          f"(load {os.getloadavg()[0]:.1f})")
    with tempfile.TemporaryDirectory(prefix="bench-canamp-loop-") as tmp:
        for arrangement in ("sim", "canamp"):
            r = loop_with_amplifier(arrangement, duration_s, Path(tmp))
            what = ("simulated amplifier (anchor)" if arrangement == "sim"
                    else "CAN amplifier, supervision thread in the worker")
            print(f"  {what}: {r['lateness'] if r['lateness'] is not None else 'no lateness'}"
                  f"; trip: {r['trip']}; load {r['load'][0]:.1f}")
            g = r["intervals_s"] * 1e3
            if g.size:
                print(f"    host heartbeat intervals (BLF, {g.size}): mean {g.mean():.1f} ms, p99 "
                      f"{np.percentile(g, 99):.1f}, max {g.max():.1f}")
    print()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=20, help="paced runs per arrangement")
    parser.add_argument("--duration", type=float, default=5.0, help="seconds per run")
    parser.add_argument("--loop", type=float, default=5.0, metavar="S",
                        help="seconds of the paced 5 kHz loop, CAN against sim (0 skips it)")
    args = parser.parse_args()
    if args.runs > 0:
        bench_paced(args.runs, args.duration)
    if args.loop > 0:
        bench_loop(args.loop)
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
