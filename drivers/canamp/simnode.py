"""A simulated amplifier node that speaks the DBC protocol on a python-can bus, in its own thread.

It behaves as the firmware of a real node would: it answers every command with an ``AmpAck``,
sends the status of every channel once per status period (and at once when a fault flag rises),
sends its heartbeat, and disables every channel when the host's heartbeat stops for the time the
host asked for (``HostHeartbeat.TimeoutMs``). It can be told to fail: a fault flag, a lost
heartbeat, silent status, dropped acks, bus errors, a bus-off.

When given a ``power_stage`` (the physical stage of ``drivers.sim``), the node drives it: enable,
disable, gain and limits go to the stage, and the stage's output is what the status frames report.
Standalone, the node computes its output from :meth:`SimAmplifierNode.set_input_v`.

Example::

    >>> import can
    >>> with SimAmplifierNode("doc-node", channels=2) as node:
    ...     node.channels
    2
"""

from __future__ import annotations

import queue
import threading
import time
from dataclasses import dataclass
from typing import Any

import can
import numpy as np

from drivers.canamp.protocol import (
    ALL_CHANNELS,
    MAX_CHANNELS,
    AckResult,
    Command,
    HostState,
    NodeState,
    Protocol,
)
from drivers.canamp.stage import PowerStageLink

#: SocketCAN error classes carried in an error frame's identifier (linux/can/error.h).
CAN_ERR_PROT = 0x008
CAN_ERR_BUSOFF = 0x040
CAN_ERR_CRTL = 0x004
#: Frames the node takes in one pass before its periodic frames and watchdog (flood-proof).
MAX_FRAMES_PER_PASS = 256
#: Watchdog time the node uses when the host heartbeat asks for ``TimeoutMs = 0``.
DEFAULT_WATCHDOG_S = 0.25


@dataclass
class ChannelState:
    """What one simulated channel is doing (values in volts, amperes, degrees Celsius)."""

    enabled: bool = False
    gain_v_per_v: float = 20.0
    limit_low_v: float = -10.0
    limit_high_v: float = 10.0
    input_v: float = 0.0
    output_v: float = 0.0
    current_a: float = 0.0
    temperature_c: float = 25.0
    over_temperature: bool = False
    over_current: bool = False
    output_trip: bool = False
    limit_active: bool = False
    counter: int = 0

    @property
    def faulted(self) -> bool:
        return self.over_temperature or self.over_current or self.output_trip


class SimAmplifierNode:
    """A simulated amplifier node on ``channel`` of python-can ``interface`` (default virtual).

    ``channels``: number of amplifier channels (1..32; default: the power stage's, else 2).
    Periods and thresholds are in seconds, volts and degrees Celsius. ``power_stage``: an
    optional ``drivers.sim`` power stage to drive; ``stage_link``: instead, an object with the
    surface of :class:`~drivers.canamp.stage.PowerStageLink` (a stage in another process,
    :class:`drivers.canamp.nodeproc.RemoteStage`).

    Example::

        >>> node = SimAmplifierNode("doc-node-2", channels=4, status_period_s=0.01)
        >>> _ = node.start(); node.enabled.tolist()
        [False, False, False, False]
        >>> node.stop()
    """

    def __init__(
        self,
        channel: Any,
        *,
        interface: str = "virtual",
        node_id: int = 1,
        channels: int | None = None,
        status_period_s: float = 0.02,
        heartbeat_period_s: float = 0.05,
        gain_range_v_per_v: tuple[float, float] = (1.0, 100.0),
        output_range_v: tuple[float, float] = (-250.0, 250.0),
        over_temperature_c: float = 85.0,
        load_capacitance_f: float = 50e-9,
        power_stage: Any = None,
        bus_options: dict | None = None,
        stage_link: Any = None,
    ) -> None:
        if channels is None:
            channels = 2 if power_stage is None else len(power_stage.channels)
        if power_stage is not None and stage_link is not None:
            raise ValueError("give power_stage or stage_link, not both")
        if not isinstance(channels, int) or not 1 <= channels <= MAX_CHANNELS:
            raise ValueError(f"channels must be an integer in 1..{MAX_CHANNELS}, got {channels!r}")
        if not status_period_s > 0 or not heartbeat_period_s > 0:
            raise ValueError("status_period_s and heartbeat_period_s must be positive")
        self.protocol = Protocol(node_id)
        self.channels = channels
        self.status_period_s = float(status_period_s)
        self.heartbeat_period_s = float(heartbeat_period_s)
        self.gain_range_v_per_v = (float(gain_range_v_per_v[0]), float(gain_range_v_per_v[1]))
        self.output_range_v = (float(output_range_v[0]), float(output_range_v[1]))
        self.over_temperature_c = float(over_temperature_c)
        self.load_capacitance_f = float(load_capacitance_f)
        self.stage = (PowerStageLink(power_stage, channels) if power_stage is not None
                      else stage_link)
        self._bus_args = {"interface": interface, "channel": channel, **(bus_options or {})}
        self._bus: can.BusABC | None = None
        self._state = [ChannelState() for _ in range(channels)]
        self._lock = threading.RLock()
        self._send_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._heartbeat_counter = 0
        self._host_deadline: float | None = None
        self._host_lost = False
        self._watchdog_s: float | None = None
        self._last_command: tuple[bytes, can.Message] | None = None
        self._acks_to_drop: int | None = 0
        self._heartbeat_on = True
        self._status_on = True
        self._bus_off = False
        self._pending_status: set[int] = set()
        self._command_queue: queue.SimpleQueue | None = None
        self._command_thread: threading.Thread | None = None
        self.commands_received = 0
        self.frames_sent = 0

    # -- life cycle --------------------------------------------------------------------------

    def start(self) -> SimAmplifierNode:
        """Open the bus and start the node's thread; returns the node."""
        if self._thread is not None:
            raise RuntimeError("the simulated node is already running")
        self._bus = can.Bus(**self._bus_args)
        self._stop.clear()
        with self._lock:
            self._disable(range(self.channels))
        if hasattr(self.stage, "wait_applied"):
            self._command_queue = queue.SimpleQueue()
            self._command_thread = threading.Thread(
                target=self._serve_commands, name="canamp-simnode-commands", daemon=True)
            self._command_thread.start()
        self._thread = threading.Thread(
            target=self._run, name=f"canamp-simnode-{self.protocol.node_id}", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the bus; every channel is disabled."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._command_queue is not None:
            self._command_queue.put(None)
            self._command_thread.join(timeout=2.0)
            self._command_queue = None
        with self._lock:
            self._disable(range(self.channels))
        if self._bus is not None:
            self._bus.shutdown()
            self._bus = None

    def __enter__(self) -> SimAmplifierNode:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- what the node is doing --------------------------------------------------------------

    @property
    def enabled(self) -> np.ndarray:
        """Per channel: the output stage is enabled, shape ``(channels,)``."""
        with self._lock:
            return np.array([s.enabled for s in self._state])

    @property
    def output_v(self) -> np.ndarray:
        """Per channel: the output voltage the node reports, shape ``(channels,)``."""
        with self._lock:
            return np.array([self._output(i)[0] for i in range(self.channels)])

    @property
    def host_lost(self) -> bool:
        """The node's watchdog fired: no host heartbeat came within the host's timeout."""
        return self._host_lost

    def watchdog_s(self, default: float = DEFAULT_WATCHDOG_S) -> float:
        """The watchdog time the host's heartbeats last asked for (s), else ``default``."""
        return self._watchdog_s if self._watchdog_s is not None else default

    def awaiting_host(self) -> bool:
        """A host heartbeat came and the watchdog has not fired since: the node follows a host."""
        return self._host_deadline is not None

    def stage_faults_raised(self, indices: list[int]) -> None:
        """The power stage latched a fault on ``indices``: their status goes out at once (and
        disables them), as :meth:`raise_fault` does."""
        with self._lock:
            self._pending_status.update(indices)

    def channel_state(self, index: int) -> ChannelState:
        """A copy of channel ``index``'s state."""
        with self._lock:
            return ChannelState(**vars(self._state[index]))

    def set_input_v(self, index: int, input_v: float) -> None:
        """Standalone node: the voltage at channel ``index``'s input (the DAQ's output)."""
        with self._lock:
            self._state[index].input_v = float(input_v)

    # -- failure injection -------------------------------------------------------------------

    def raise_fault(
        self,
        index: int,
        *,
        output_trip: bool = False,
        over_temperature: bool = False,
        over_current: bool = False,
    ) -> None:
        """Latch fault flags on channel ``index``: the channel is disabled and its status frame
        goes out at once. ``CLEAR_FAULTS`` clears them."""
        if not (output_trip or over_temperature or over_current):
            raise ValueError("raise_fault needs at least one of output_trip, over_temperature, "
                             "over_current")
        with self._lock:
            state = self._state[index]
            state.output_trip |= output_trip
            state.over_temperature |= over_temperature
            state.over_current |= over_current
            self._disable([index])
            self._pending_status.add(index)

    def set_temperature(self, index: int, temperature_c: float) -> None:
        """Channel ``index``'s stage temperature (degC); at the threshold it latches
        over-temperature."""
        with self._lock:
            self._state[index].temperature_c = float(temperature_c)
            if temperature_c >= self.over_temperature_c:
                self.raise_fault(index, over_temperature=True)

    def drop_acks(self, count: int | None = None) -> None:
        """Drop the next ``count`` acknowledgements (``None``: every one from now on). The commands
        are still carried out: only the answer is lost, as when the ack frame is lost."""
        with self._lock:
            self._acks_to_drop = count

    def stop_heartbeat(self) -> None:
        """Stop sending the node heartbeat (status frames go on)."""
        self._heartbeat_on = False

    def stop_status(self) -> None:
        """Stop sending status frames (the heartbeat goes on)."""
        self._status_on = False

    def inject_bus_errors(self, count: int = 1) -> None:
        """Put ``count`` protocol-error frames on the bus, as a controller reports a stuff or CRC
        error (SocketCAN error class ``CAN_ERR_PROT``)."""
        for _ in range(count):
            self._send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_PROT,
                                   is_extended_id=False, dlc=8, data=bytes([0, 0, 0x04, 0, 0, 0,
                                                                            0, 0])))

    def error_passive(self) -> None:
        """Report the controller error-passive (class ``CAN_ERR_CRTL``, data[1] RX and TX
        passive), as an interface does when its error counters pass 127."""
        self._send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_CRTL,
                               is_extended_id=False, dlc=8, data=bytes([0, 0x30, 0, 0, 0, 0, 0,
                                                                        0])))

    def bus_off(self) -> None:
        """The bus goes off: an error frame of class ``CAN_ERR_BUSOFF`` reaches the host, then the
        node neither hears nor sends anything; its watchdog disables the outputs."""
        self._send(can.Message(is_error_frame=True, arbitration_id=CAN_ERR_BUSOFF,
                               is_extended_id=False, dlc=8, data=bytes(8)))
        self._bus_off = True

    # -- the node's thread -------------------------------------------------------------------

    def _run(self) -> None:
        bus = self._bus
        assert bus is not None
        now = time.monotonic()
        next_status = now
        next_heartbeat = now
        while not self._stop.is_set():
            now = time.monotonic()
            wait = min(next_status, next_heartbeat) - now
            if self._host_deadline is not None:
                wait = min(wait, self._host_deadline - now)
            msg = bus.recv(timeout=min(max(wait, 0.0), 0.005))
            for _ in range(MAX_FRAMES_PER_PASS):
                if msg is None:
                    break
                if not self._bus_off:
                    self._handle(msg)
                msg = bus.recv(timeout=0.0)
            if msg is not None and not self._bus_off:
                self._handle(msg)
            now = time.monotonic()
            with self._lock:
                if self._host_deadline is not None and now >= self._host_deadline:
                    self._host_deadline = None
                    self._host_lost = True
                    self._last_command = None
                    self._disable(range(self.channels))
                    self._pending_status.update(range(self.channels))
                pending = sorted(self._pending_status)
                self._pending_status.clear()
            for index in pending:
                self._send_status(index)
            if now >= next_status:
                if self._status_on:
                    for index in range(self.channels):
                        self._send_status(index)
                next_status = max(next_status + self.status_period_s, now)
            if now >= next_heartbeat:
                if self._heartbeat_on:
                    self._send_heartbeat()
                next_heartbeat = max(next_heartbeat + self.heartbeat_period_s, now)

    def _send(self, msg: can.Message) -> None:
        if self._bus_off or self._bus is None:
            return
        with self._send_lock:
            self._bus.send(msg)
            self.frames_sent += 1

    def _handle(self, msg: can.Message) -> None:
        frame = self.protocol.decode(msg)
        if frame is None:
            return
        if frame.name == "HostHeartbeat":
            with self._lock:
                timeout_s = frame.signals["TimeoutMs"] / 1000.0 or DEFAULT_WATCHDOG_S
                self._watchdog_s = timeout_s
                self._host_deadline = time.monotonic() + timeout_s
                self._host_lost = False
                if frame.signals["State"] == HostState.IDLE:
                    self._last_command = None
        elif frame.name == "AmpCommand":
            self.commands_received += 1
            if self._command_queue is not None:
                self._command_queue.put((bytes(msg.data), frame.signals))
            else:
                self._command(bytes(msg.data), frame.signals)

    def _command(self, data: bytes, signals: dict) -> None:
        changed: list[int] = []
        with self._lock:
            fresh = self._last_command is None or self._last_command[0] != data
            if not fresh:
                ack = self._last_command[1]
            else:
                result, changed = self._apply(signals)
                ack = self.protocol.encode(
                    "AmpAck", Sequence=signals["Sequence"], Command=signals["Command"],
                    Channel=signals["Channel"], Result=result,
                )
                self._last_command = (data, ack)
        wait_applied = getattr(self.stage, "wait_applied", None)
        if fresh and wait_applied is not None:
            wait_applied()  # a stage in another process: ack once it has switched (lock free)
        for index in changed:
            self._send_status(index)
        with self._lock:
            if self._acks_to_drop is None:
                return
            if self._acks_to_drop > 0:
                self._acks_to_drop -= 1
                return
        self._send(ack)

    def _serve_commands(self) -> None:
        """Commands, in order, when the power stage is in another process: waiting for it to
        apply one must not hold up the status frames and the heartbeat of the node's loop."""
        assert self._command_queue is not None
        while True:
            item = self._command_queue.get()
            if item is None:
                return
            if not self._bus_off:
                self._command(*item)

    def _apply(self, signals: dict) -> tuple[AckResult, list[int]]:
        """Carry out a command; the result, and the channels whose status changed (their status
        frames go out before the ack, so the host sees the new state when the ack arrives)."""
        channel = signals["Channel"]
        if channel == ALL_CHANNELS:
            targets = list(range(self.channels))
        elif channel < self.channels:
            targets = [channel]
        else:
            return AckResult.BAD_CHANNEL, []
        try:
            command = Command(signals["Command"])
        except ValueError:
            return AckResult.UNKNOWN_COMMAND, []
        states = [self._state[i] for i in targets]
        if command is Command.ENABLE:
            if self._host_deadline is None:
                return AckResult.NO_HEARTBEAT, []
            if any(s.faulted for s in states):
                return AckResult.FAULT_ACTIVE, []
            for s in states:
                s.enabled = True
            if self.stage is not None:
                self.stage.enable(targets)
        elif command is Command.DISABLE:
            self._disable(targets, wait=True)
        elif command is Command.SET_GAIN:
            gain = signals["Gain"]
            low, high = self.gain_range_v_per_v
            if not low <= gain <= high:
                return AckResult.OUT_OF_RANGE, []
            for s in states:
                s.gain_v_per_v = gain
            if self.stage is not None:
                self.stage.set_gain(targets, gain)
        elif command is Command.SET_LIMITS:
            low_v, high_v = signals["LimitLow"], signals["LimitHigh"]
            if not (self.output_range_v[0] <= low_v < high_v <= self.output_range_v[1]):
                return AckResult.OUT_OF_RANGE, []
            for s in states:
                s.limit_low_v, s.limit_high_v = low_v, high_v
            if self.stage is not None:
                self.stage.set_limits(targets, low_v, high_v)
        elif command is Command.CLEAR_FAULTS:
            if any(s.temperature_c >= self.over_temperature_c for s in states):
                return AckResult.FAULT_ACTIVE, []
            for s in states:
                s.over_temperature = s.over_current = s.output_trip = False
            if self.stage is not None:
                self.stage.clear_faults(targets)
        changes_state = command in (Command.ENABLE, Command.DISABLE, Command.CLEAR_FAULTS)
        return AckResult.OK, targets if changes_state else []

    def _disable(self, targets: Any, wait: bool = False) -> None:
        """Disable ``targets``; ``wait``: until the power stage has switched off (for a host
        command, acknowledged once done; the node's own disables do not wait)."""
        targets = list(targets)
        for i in targets:
            self._state[i].enabled = False
        if self.stage is not None:
            self.stage.disable(targets, wait=wait)

    def _output(self, index: int) -> tuple[float, bool]:
        state = self._state[index]
        if self.stage is not None:
            output_v = self.stage.output_v(index)
            low, high = state.limit_low_v, state.limit_high_v
            return output_v, state.enabled and not low < output_v < high
        if not state.enabled:
            return 0.0, False
        wanted = state.gain_v_per_v * state.input_v
        clamped = min(max(wanted, state.limit_low_v), state.limit_high_v)
        return clamped, clamped != wanted

    def _send_status(self, index: int) -> None:
        with self._lock:
            state = self._state[index]
            output_v, limit_active = self._output(index)
            if self.stage is not None:
                stage_faults = self.stage.faults(index)
                state.output_trip |= stage_faults.get("output_trip", False)
                state.over_current |= stage_faults.get("over_current", False)
                state.over_temperature |= stage_faults.get("over_temperature", False)
                temperature_c = self.stage.temperature_c(index)
                if temperature_c is not None:
                    state.temperature_c = temperature_c
                if state.faulted and state.enabled:
                    self._disable([index])
            dv = output_v - state.output_v
            state.current_a = self.load_capacitance_f * dv / self.status_period_s
            state.output_v = output_v
            state.limit_active = limit_active
            state.counter = (state.counter + 1) % 16
            msg = self.protocol.encode(
                "AmpStatus",
                Channel=index,
                OutputVoltage=float(np.clip(output_v, -327.68, 327.67)),
                CurrentMonitor=float(np.clip(state.current_a, -0.32768, 0.32767)),
                Temperature=int(np.clip(round(state.temperature_c), -40, 215)),
                Enabled=int(state.enabled),
                OverTemperature=int(state.over_temperature),
                OverCurrent=int(state.over_current),
                OutputTrip=int(state.output_trip),
                LimitActive=int(limit_active),
                HostLost=int(self._host_lost),
                Counter=state.counter,
            )
        self._send(msg)

    def _send_heartbeat(self) -> None:
        with self._lock:
            if any(s.faulted for s in self._state) or self._host_lost:
                node_state = NodeState.FAULT
            elif any(s.enabled for s in self._state):
                node_state = NodeState.ENABLED
            else:
                node_state = NodeState.READY
            self._heartbeat_counter = (self._heartbeat_counter + 1) % 256
            msg = self.protocol.encode(
                "NodeHeartbeat", Counter=self._heartbeat_counter, State=node_state,
                Channels=self.channels,
            )
        self._send(msg)
