"""``CanAmplifier``: a multi-channel piezo amplifier configured and supervised over CAN.

Works on any python-can interface (socketcan, pcan, kvaser, vector, virtual, ...). Every command is
acknowledged by the node with the same sequence number; a command without an ack is sent again, then
fails loudly. A supervision thread reads the bus, sends the host heartbeat and ends the run
fail-safe on: a channel without status for ``status_timeout_s``, a node heartbeat missing for
``heartbeat_timeout_s``, a fault flag, a bus-off, or a command that failed. Fail-safe means: the
node is told to disable every channel (outputs at 0 V), the host heartbeat stops (so the node's own
watchdog disables it should the command not get through), the fault shows in :meth:`status`, the
``on_fault`` hook is called with a :class:`FaultEvent`, and the next call raises
``drivers.base.FaultError``.

Example::

    >>> from drivers.canamp.simnode import SimAmplifierNode
    >>> with SimAmplifierNode("doc-amp", channels=2):
    ...     amp = CanAmplifier.open(interface="virtual", channel="doc-amp",
    ...                             channels=["act1", "act2"], limits_v=(-50.0, 150.0))
    ...     amp.enable(); amp.status().enabled.tolist()
    ...     amp.close()
    [True, True]
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np

from drivers.base import Amplifier, AmplifierStatus, DriverError, Fault, FaultError
from drivers.canamp.protocol import (
    ALL_CHANNELS,
    MAX_CHANNELS,
    AckResult,
    Command,
    Frame,
    HostState,
    Protocol,
)
from drivers.canamp.traffic import TrafficLog

#: SocketCAN error classes in an error frame's identifier (linux/can/error.h).
CAN_ERR_BUSOFF = 0x040
#: SocketCAN controller-state byte (data[1]) bits for error-passive.
CAN_ERR_CRTL_PASSIVE = 0x30

#: Frames the supervision thread takes in one pass before it sends its heartbeat and checks the
#: timeouts again (so that a flooded bus cannot starve them).
MAX_FRAMES_PER_PASS = 256

#: Seconds between the supervision thread's reads of the bus while the run goes on (no command
#: waiting for its ack): the heartbeat's jitter and the timeouts' resolution.
POLL_PERIOD_S = 0.01

#: Limits the protocol can carry (``AmpCommand.LimitLow/LimitHigh``, int16 x 0.01 V).
PROTOCOL_LIMITS_V = (-327.68, 327.67)
#: Gains the protocol can carry (``AmpCommand.Gain``, uint16 x 0.01 V/V).
PROTOCOL_GAIN_V_PER_V = (0.01, 655.35)


def fault_text(fault: Fault) -> str:
    """Readable names of a combination of fault flags: ``"over-temperature + over-current"``.

    Example::

        >>> fault_text(Fault.OVER_CURRENT | Fault.OUTPUT_TRIP)
        'output trip + over-current'
    """
    names = [f.name.lower().replace("_", " ") for f in Fault if f and f in fault]
    return " + ".join(n.replace("over ", "over-") for n in names) or "no fault"


@dataclass(frozen=True)
class FaultEvent:
    """A fault that ended the run: wall-clock time (s since the epoch), the fault, the channel
    (``None`` for the whole amplifier), a sentence for the run file, and whether the node
    acknowledged the fail-safe disable."""

    time_s: float
    fault: Fault
    channel: str | None
    message: str
    disable_acknowledged: bool = False


class CanAmplifier(Amplifier):
    """An amplifier node on a python-can bus, speaking the protocol of ``amplifier.dbc``.

    ``bus``: an open python-can bus (closed by :meth:`close` when ``own_bus``). ``channels``: the
    logical channel names; ``node_channels``: their channel indices on the node (default 0, 1, ...).
    ``gain_v_per_v``: scalar or one per channel. ``limits_v``: ``(low, high)`` or shape
    ``(channels, 2)``, the envelope that :meth:`set_limits` may narrow but never widen. Times are
    in seconds. ``sim_node``: a simulated node this amplifier owns (stopped by :meth:`close`).

    Example::

        >>> from drivers.canamp.simnode import SimAmplifierNode
        >>> with SimAmplifierNode("doc-amp-2", channels=1):
        ...     with CanAmplifier(can.Bus(interface="virtual", channel="doc-amp-2"), ["act1"],
        ...                       gain_v_per_v=20.0, limits_v=(-50.0, 150.0)) as amp:
        ...         amp.limits_v.tolist()
        [[-50.0, 150.0]]
    """

    def __init__(
        self,
        bus: can.BusABC,
        channels: Sequence[str],
        *,
        node_id: int = 1,
        node_channels: Sequence[int] | None = None,
        gain_v_per_v: float | Sequence[float] = 20.0,
        limits_v: Any = None,
        status_period_s: float = 0.02,
        status_timeout_s: float = 0.1,
        heartbeat_period_s: float = 0.05,
        heartbeat_timeout_s: float = 0.25,
        node_watchdog_s: float = 0.25,
        ack_timeout_s: float = 0.05,
        retries: int = 2,
        connect_timeout_s: float = 1.0,
        clear_faults_on_open: bool = False,
        on_fault: Callable[[FaultEvent], None] | None = None,
        own_bus: bool = True,
        sim_node: Any = None,
    ) -> None:
        self.channels = tuple(str(c) for c in channels)
        n = len(self.channels)
        if not 1 <= n <= MAX_CHANNELS:
            raise ValueError(f"channels must name 1..{MAX_CHANNELS} channels, got {n}")
        if len(set(self.channels)) != n:
            raise ValueError(f"channels must be distinct, got {list(self.channels)}")
        if node_channels is None:
            node_channels = range(n)
        self.node_channels = tuple(int(i) for i in node_channels)
        if len(self.node_channels) != n or len(set(self.node_channels)) != n or not all(
            0 <= i < MAX_CHANNELS for i in self.node_channels
        ):
            raise ValueError(
                f"node_channels must be {n} distinct indices in 0..{MAX_CHANNELS - 1}, "
                f"got {list(self.node_channels)}"
            )
        self._check_times(status_period_s=status_period_s, status_timeout_s=status_timeout_s,
                          heartbeat_period_s=heartbeat_period_s,
                          heartbeat_timeout_s=heartbeat_timeout_s,
                          node_watchdog_s=node_watchdog_s, ack_timeout_s=ack_timeout_s,
                          connect_timeout_s=connect_timeout_s)
        if status_timeout_s <= 2 * status_period_s:
            raise ValueError(
                f"status_timeout_s ({status_timeout_s}) must exceed twice status_period_s "
                f"({status_period_s})"
            )
        if heartbeat_timeout_s <= 2 * heartbeat_period_s or node_watchdog_s <= heartbeat_period_s:
            raise ValueError(
                "heartbeat_timeout_s must exceed twice heartbeat_period_s and node_watchdog_s "
                "must exceed heartbeat_period_s"
            )
        if node_watchdog_s > 65.535:
            raise ValueError(f"node_watchdog_s must be at most 65.535 s (TimeoutMs is 16 bits), "
                             f"got {node_watchdog_s}")
        if not isinstance(retries, int) or retries < 0:
            raise ValueError(f"retries must be a non-negative integer, got {retries!r}")
        gain = self._per_channel_gain(gain_v_per_v)
        if limits_v is None:
            limits_v = np.column_stack([-10.0 * gain, 10.0 * gain])
        envelope = self._per_channel_limits(limits_v, "limits_v")

        self.bus = bus
        self.protocol = Protocol(node_id)
        self.node_id = node_id
        self.status_period_s = float(status_period_s)
        self.status_timeout_s = float(status_timeout_s)
        self.heartbeat_period_s = float(heartbeat_period_s)
        self.heartbeat_timeout_s = float(heartbeat_timeout_s)
        self.node_watchdog_s = float(node_watchdog_s)
        self.ack_timeout_s = float(ack_timeout_s)
        self.retries = retries
        self.on_fault = on_fault
        self._own_bus = own_bus
        self.sim_node = sim_node
        #: The traffic-log format the settings ask for ("blf", "asc") or None; whoever knows the
        #: run file passes it to :meth:`log_traffic`.
        self.log_format: str | None = None
        self._envelope_v = envelope
        self._gain = np.ones(n)
        self._limits = envelope.copy()
        self._index = {c: i for i, c in enumerate(self.node_channels)}

        self._lock = threading.RLock()
        self._send_lock = threading.Lock()
        self._command_lock = threading.Lock()
        self._ack_cond = threading.Condition(self._lock)
        self._acks: dict[tuple[int, int, int], Frame] = {}
        self._sequence = 0
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._acks_awaited = 0
        self._connected = threading.Event()
        self._heartbeat_on = True
        self._heartbeat_counter = 0
        self._fault_event: FaultEvent | None = None
        self._fault_events: list[FaultEvent] = []
        self._driver_faults = [Fault.NONE] * n
        self._fail_safe_done = threading.Event()
        self._fail_safe_thread: threading.Thread | None = None
        self._closed = False
        self._closing = False
        self._faults_armed = False
        self._host_lost_seen = np.ones(n, dtype=bool)
        self._traffic: TrafficLog | None = None
        self.last_traffic_log: TrafficLog | None = None
        self._send_errors = 0
        #: ``timeout_rechecks``: times a timeout seemed overdue only because this driver's
        #: thread had been held; the bus was read again and the frames were there.
        self.counters = {"frames_tx": 0, "frames_rx": 0, "bus_errors": 0, "retries": 0,
                         "other_frames": 0, "timeout_rechecks": 0}
        self._error_passive = False
        self._state_supported = True
        self._node_state: int | None = None
        self._node_channel_count: int | None = None
        self._last_heartbeat: float | None = None
        self._last_status = np.full(n, np.nan)
        self._enabled = np.zeros(n, dtype=bool)
        self._output_v = np.zeros(n)
        self._current_a = np.zeros(n)
        self._temperature_c = np.full(n, np.nan)
        self._limit_active = np.zeros(n, dtype=bool)
        self._node_faults = [Fault.NONE] * n

        self._thread = threading.Thread(target=self._supervise, name="canamp-supervisor",
                                        daemon=True)
        self._thread.start()
        try:
            self._connect(connect_timeout_s)
            self._command(Command.DISABLE, ALL_CHANNELS)
            if clear_faults_on_open:
                # the node sends the cleared status frames before the ack: the view is current
                self._command(Command.CLEAR_FAULTS, ALL_CHANNELS)
            self._arm_fault_supervision()
            self.set_gain(gain)
            self.set_limits(envelope)
        except BaseException:
            self._shutdown()
            raise

    # -- construction helpers ----------------------------------------------------------------

    @classmethod
    def open(
        cls,
        *,
        interface: str,
        channel: Any = None,
        bitrate: int | None = 1_000_000,
        channels: Sequence[str],
        bus_options: dict | None = None,
        **options: Any,
    ) -> CanAmplifier:
        """Open the python-can bus ``interface``/``channel`` at ``bitrate`` (bit/s; ``None`` keeps
        the interface's setting) and the amplifier on it. ``options`` go to the constructor.

        Example::

            >>> # CanAmplifier.open(interface="socketcan", channel="can0", channels=["act1"])
        """
        kwargs = dict(bus_options or {})
        if bitrate is not None and interface != "virtual":
            kwargs["bitrate"] = int(bitrate)
        try:
            bus = can.Bus(interface=interface, channel=channel, **kwargs)
        except (can.CanError, OSError, ImportError, ValueError) as exc:
            raise DriverError(
                f"cannot open CAN interface {interface!r} channel {channel!r}: {exc}"
            ) from exc
        try:
            return cls(bus, channels, own_bus=True, **options)
        except BaseException:
            bus.shutdown()  # idempotent: the constructor may have shut it down already
            raise

    @staticmethod
    def _check_times(**values: float) -> None:
        for name, value in values.items():
            if not (isinstance(value, int | float) and np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")

    def _per_channel_gain(self, gain_v_per_v: Any) -> np.ndarray:
        gain = np.broadcast_to(np.asarray(gain_v_per_v, dtype=float), (len(self.channels),))
        low, high = PROTOCOL_GAIN_V_PER_V
        if not np.all(np.isfinite(gain)) or np.any(gain < low) or np.any(gain > high):
            raise ValueError(
                f"gain_v_per_v must be in {low}..{high} V/V per channel, got {gain.tolist()}"
            )
        return gain.copy()

    def _per_channel_limits(self, limits_v: Any, name: str) -> np.ndarray:
        arr = np.asarray(limits_v, dtype=float)
        n = len(self.channels)
        if arr.shape == (2,):
            arr = np.tile(arr, (n, 1))
        if arr.shape != (n, 2):
            raise ValueError(f"{name} must be (low, high) or shaped ({n}, 2), got shape "
                             f"{arr.shape}")
        low, high = PROTOCOL_LIMITS_V
        if not np.all(np.isfinite(arr)) or np.any(arr[:, 0] >= arr[:, 1]):
            raise ValueError(f"{name} must be finite with low < high per channel, got "
                             f"{arr.tolist()}")
        if np.any(arr < low) or np.any(arr > high):
            raise ValueError(f"{name} must lie within {low}..{high} V, got {arr.tolist()}")
        return arr.copy()

    # -- Amplifier interface -----------------------------------------------------------------

    @property
    def gain_v_per_v(self) -> np.ndarray:
        """Voltage gain per channel (V/V), as acknowledged by the node, shape ``(channels,)``."""
        return self._gain.copy()

    @property
    def limits_v(self) -> np.ndarray:
        """Output limits per channel as acknowledged by the node, shape ``(channels, 2)``."""
        return self._limits.copy()

    @property
    def envelope_v(self) -> np.ndarray:
        """The limits :meth:`set_limits` may not widen (from the settings), ``(channels, 2)``."""
        return self._envelope_v.copy()

    def set_limits(self, limits_v: np.ndarray) -> None:
        """Program the output limits (``(low, high)`` or shape ``(channels, 2)``, volts) on the
        node, channel by channel; they must lie inside :attr:`envelope_v`.

        Example::

            >>> # amp.set_limits([[-20.0, 100.0], [-20.0, 100.0]])
        """
        limits = self._per_channel_limits(limits_v, "limits_v")
        outside = (limits[:, 0] < self._envelope_v[:, 0]) | (limits[:, 1] > self._envelope_v[:, 1])
        if np.any(outside):
            names = [self.channels[i] for i in np.flatnonzero(outside)]
            raise ValueError(
                f"limits_v of {names} exceed the configured envelope "
                f"{self._envelope_v[outside].tolist()}, got {limits[outside].tolist()}"
            )
        for i, ch in enumerate(self.node_channels):
            self._command(Command.SET_LIMITS, ch, LimitLow=float(limits[i, 0]),
                          LimitHigh=float(limits[i, 1]))
            self._limits[i] = limits[i]

    def set_gain(self, gain_v_per_v: float | Sequence[float]) -> None:
        """Program the voltage gain (V/V, scalar or one per channel) on the node.

        Example::

            >>> # amp.set_gain(20.0)
        """
        gain = self._per_channel_gain(gain_v_per_v)
        for i, ch in enumerate(self.node_channels):
            self._command(Command.SET_GAIN, ch, Gain=float(gain[i]))
            self._gain[i] = gain[i]

    def enable(self) -> None:
        """Enable every channel (one ``ENABLE`` command for all channels when the amplifier's
        channels are the node's first ones, else one per channel)."""
        for ch in self._targets():
            self._command(Command.ENABLE, ch)

    def disable(self) -> None:
        """Disable every channel (outputs to 0 V). Never raises on a faulted amplifier: it is the
        fail-safe path; a node that cannot be reached is disabled by its own watchdog."""
        if self._closed:
            return
        if self._fault_event is not None:
            self._fail_safe_done.wait(timeout=self._command_budget_s() + 0.5)
            return
        for ch in self._targets():
            self._command(Command.DISABLE, ch)

    def clear_faults(self) -> None:
        """Clear the node's latched fault flags (``CLEAR_FAULTS``); a driver that tripped stays
        tripped: open a new one to run again."""
        for ch in self._targets():
            self._command(Command.CLEAR_FAULTS, ch)

    def check(self) -> None:
        """Raise ``FaultError`` if the run was ended by a fault (cheap: for every loop block)."""
        event = self._fault_event
        if event is not None:
            raise FaultError(f"CAN amplifier node {self.node_id}: {event.message}")

    def fault_pending(self) -> bool:
        """Whether a fault ended the run: the per-tick safety check of a control loop (one
        attribute read, no lock; a node's fault flag trips the driver as its status frame
        arrives, so this sees it too).

        Example::

            >>> # amp.fault_pending()  -> False while the run is healthy
        """
        return self._fault_event is not None

    def status(self) -> AmplifierStatus:
        """The latest status of every channel; never raises. ``extra`` holds ``node_id``,
        ``status_age_s`` (per channel), ``limit_active``, ``bus_errors``, ``error_passive``,
        ``retries``, ``timeout_rechecks``, ``frames_tx``, ``frames_rx``, ``node_state``,
        ``fault_reason`` (a sentence or ``None``) and ``fault_events`` (list of
        :class:`FaultEvent`)."""
        now = time.monotonic()
        with self._lock:
            faults = [Fault(a | b) for a, b in zip(self._node_faults, self._driver_faults,
                                                   strict=True)]
            event = self._fault_event
            return AmplifierStatus(
                enabled=self._enabled.copy(),
                faults=faults,
                output_v=self._output_v.copy(),
                current_a=self._current_a.copy(),
                temperature_c=self._temperature_c.copy(),
                extra={
                    "node_id": self.node_id,
                    "status_age_s": now - self._last_status,
                    "limit_active": self._limit_active.copy(),
                    "bus_errors": self.counters["bus_errors"],
                    "error_passive": self._error_passive,
                    "retries": self.counters["retries"],
                    "timeout_rechecks": self.counters["timeout_rechecks"],
                    "frames_tx": self.counters["frames_tx"],
                    "frames_rx": self.counters["frames_rx"],
                    "node_state": self._node_state,
                    "fault_reason": None if event is None else event.message,
                    "fault_events": list(self._fault_events),
                },
            )

    def clamp_input_v(self, input_v: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Clamp amplifier input volts (the DAQ's output, shape ``(channels,)`` or
        ``(samples, channels)``) so that ``gain * input`` stays within :attr:`limits_v`; the
        node clamps as well. Writes into ``out`` if given (may be ``input_v``).

        Example::

            >>> # amp.clamp_input_v(np.array([9.0, -9.0]))  # gain 20, limits -50..150
            >>> # array([ 7.5, -2.5])
        """
        low = self._limits[:, 0] / self._gain
        high = self._limits[:, 1] / self._gain
        return np.clip(input_v, low, high, out=out)

    def close(self) -> None:
        """Disable the outputs, stop supervising, stop the traffic log and release the bus."""
        if self._closed:
            return
        try:
            if self._fault_event is None:
                self._command(Command.DISABLE, ALL_CHANNELS)
        except DriverError:
            pass
        finally:
            self._shutdown()

    def __enter__(self) -> CanAmplifier:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def faulted(self) -> FaultEvent | None:
        """The event that ended the run, or ``None``."""
        return self._fault_event

    def wait_fail_safe(self, timeout_s: float = 2.0) -> bool:
        """Block until the fail-safe sequence after a fault has finished; ``True`` if it has."""
        return self._fail_safe_done.wait(timeout_s)

    # -- traffic log -------------------------------------------------------------------------

    def log_traffic(self, next_to: str | Path, fmt: str = "blf") -> Path:
        """Log every frame sent and received (and error frames) with python-can's BLF or ASC
        writer, in a file next to ``next_to`` (``run.h5`` gives ``run.can.blf``). Returns its path.

        Example::

            >>> # amp.log_traffic("runs/beam-0001.h5", "asc")  # -> runs/beam-0001.can.asc
        """
        log = TrafficLog.next_to(next_to, fmt)
        with self._lock:
            previous, self._traffic = self._traffic, log
            self.last_traffic_log = log
        if previous is not None:
            previous.stop()
        return log.path

    def stop_traffic_log(self) -> Path | None:
        """Stop the traffic log (flushing it); returns its path, or ``None`` if none was open."""
        with self._lock:
            log, self._traffic = self._traffic, None
        if log is None:
            return None
        log.stop()
        return log.path

    # -- commands ----------------------------------------------------------------------------

    def _targets(self) -> list[int]:
        if self.node_channels == tuple(range(len(self.channels))) and (
            self._node_channel_count == len(self.channels)
        ):
            return [ALL_CHANNELS]
        return list(self.node_channels)

    def _command_budget_s(self) -> float:
        return (self.retries + 1) * self.ack_timeout_s

    def _channel_name(self, node_channel: int) -> str:
        if node_channel == ALL_CHANNELS:
            return "all channels"
        return repr(self.channels[self._index[node_channel]])

    def _command(self, command: Command, node_channel: int, *, fail_safe: bool = False,
                 **payload: float) -> None:
        if not fail_safe:
            self.check()
        if self._closed:
            raise DriverError(f"CAN amplifier node {self.node_id} is closed")
        with self._command_lock, self._awaiting_ack():
            with self._lock:
                sequence = self._sequence
                self._sequence = (self._sequence + 1) % 256
                self._acks.clear()  # late acks of earlier commands
            msg = self.protocol.encode("AmpCommand", Sequence=sequence, Command=command,
                                       Channel=node_channel, **payload)
            ack = None
            for attempt in range(self.retries + 1):
                if attempt:
                    with self._lock:
                        self.counters["retries"] += 1
                self._send(msg)
                ack = self._wait_ack((sequence, int(command), node_channel),
                                     time.monotonic() + self.ack_timeout_s, fail_safe)
                if ack is not None or (self._fault_event is not None and not fail_safe):
                    break
        what = f"{command.name} on {self._channel_name(node_channel)}"
        if ack is None:
            if self._fault_event is not None and not fail_safe:
                self.check()
            message = (
                f"node {self.node_id} did not acknowledge {what} (sequence {sequence}) after "
                f"{self.retries + 1} attempts of {self.ack_timeout_s * 1e3:.0f} ms on "
                f"{self.bus.channel_info}"
            )
            if not fail_safe:
                self._trip(Fault.COMMAND_FAILED, None, message)
                self.wait_fail_safe(self._command_budget_s() + 0.5)
            raise DriverError(f"CAN amplifier: {message}")
        result = ack.signals["Result"]
        if result != AckResult.OK:
            name = AckResult(result).name if result in set(AckResult) else f"result {result}"
            values = "".join(f" {k}={v:g}" for k, v in payload.items())
            text = f"CAN amplifier node {self.node_id} refused {what}{values}: {name}"
            if result == AckResult.FAULT_ACTIVE:
                raise FaultError(text)
            raise DriverError(text)

    @contextlib.contextmanager
    def _awaiting_ack(self) -> Iterator[None]:
        """While a command waits for its ack, the supervision thread reads every frame as it
        comes (else it reads the bus once per poll period)."""
        with self._lock:
            self._acks_awaited += 1
        self._wake.set()
        try:
            yield
        finally:
            with self._lock:
                self._acks_awaited -= 1

    def _wait_ack(self, key: tuple[int, int, int], deadline: float,
                  fail_safe: bool) -> Frame | None:
        """The ack whose (Sequence, Command, Channel) is ``key``, or ``None`` at the deadline."""
        with self._ack_cond:
            while key not in self._acks:
                if self._fault_event is not None and not fail_safe:
                    return None
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._ack_cond.wait(left)
            return self._acks.pop(key)

    def _send(self, msg: can.Message) -> bool:
        try:
            with self._send_lock:
                self.bus.send(msg, timeout=self.ack_timeout_s)
        except can.CanError as exc:
            with self._lock:
                self.counters["bus_errors"] += 1
                self._send_errors += 1
                failures = self._send_errors
            if failures >= 3:
                self._trip(Fault.BUS_OFF, None, f"{failures} sends in a row failed: {exc}")
            return False
        with self._lock:
            self._send_errors = 0
            self.counters["frames_tx"] += 1
            traffic = self._traffic
        if traffic is not None:
            logged = can.Message(
                timestamp=time.time(), arbitration_id=msg.arbitration_id, is_extended_id=False,
                data=msg.data, dlc=msg.dlc, is_rx=False, channel=msg.channel,
            )
            traffic.on_message_received(logged)
        return True

    # -- supervision -------------------------------------------------------------------------

    def _connect(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                heard = self._last_heartbeat is not None and not np.any(np.isnan(self._last_status))
                heard = heard and not np.any(self._host_lost_seen)
            if heard:
                break
            time.sleep(0.002)
        else:
            with self._lock:
                missing = [self.channels[i] for i in np.flatnonzero(np.isnan(self._last_status))]
                host_lost = [self.channels[i] for i in np.flatnonzero(self._host_lost_seen)]
                heartbeat = self._last_heartbeat is not None
            if not missing and heartbeat:
                raise DriverError(
                    f"CAN amplifier node {self.node_id} on {self.bus.channel_info}: channels "
                    f"{host_lost} still report a lost host heartbeat after {timeout_s} s; does "
                    "the node receive the host's frames?"
                )
            raise DriverError(
                f"CAN amplifier node {self.node_id} on {self.bus.channel_info}: within "
                f"{timeout_s} s, {'a heartbeat' if heartbeat else 'no heartbeat'} and no status "
                f"for channels {missing}; is the node powered, its id {self.node_id} and the "
                "bitrate right?"
            )
        if self._node_channel_count is not None and max(self.node_channels) >= (
            self._node_channel_count
        ):
            raise DriverError(
                f"CAN amplifier node {self.node_id} has {self._node_channel_count} channels; "
                f"node_channels {list(self.node_channels)} do not fit"
            )
        self._connected.set()

    def _arm_fault_supervision(self) -> None:
        """From now on a fault flag or a lost host heartbeat in a status frame trips the run;
        flags latched before (and not cleared) trip it at the next status frame."""
        with self._lock:
            self._faults_armed = True
            latched = [(i, f) for i, f in enumerate(self._node_faults) if f]
        if latched:
            i, fault = latched[0]
            self._trip(fault, i, f"channel {self.channels[i]!r} reports {fault_text(fault)}")
        self.check()

    def _supervise(self) -> None:
        next_heartbeat = time.monotonic()
        next_state_check = next_heartbeat
        next_poll = next_heartbeat
        while not self._stop.is_set():
            now = time.monotonic()
            if self._acks_awaited or not self._connected.is_set():
                # opening or a command under way: every frame as it comes
                timeout = max(0.0, min(POLL_PERIOD_S, next_heartbeat - now))
                if not self._read_bus(timeout):
                    break
            else:
                # running: wake once per poll period (or for a command) and take what came, so
                # that the worker's tick loop hands over the interpreter 100 times a second, not
                # at every frame
                self._wake.wait(max(0.0, min(next_poll, next_heartbeat) - now))
                self._wake.clear()
                if not self._read_bus(0.0):
                    break
            now = time.monotonic()
            if now >= next_poll:
                next_poll = max(next_poll + POLL_PERIOD_S, now)
            if now >= next_heartbeat:
                if self._heartbeat_on:
                    self._send_heartbeat()
                next_heartbeat = max(next_heartbeat + self.heartbeat_period_s, now)
            if now >= next_state_check:
                next_state_check = now + 0.05
                self._check_bus_state()
            if self._connected.is_set() and self._fault_event is None:
                if self._check_timeouts(now, trip=False):
                    # This thread may itself have been held (another thread of the process
                    # holding the interpreter) between reading the bus and this check: read what
                    # came meanwhile before calling the node silent.
                    self.counters["timeout_rechecks"] += 1
                    if not self._read_bus(0.0):
                        break
                    self._check_timeouts(time.monotonic())

    def _read_bus(self, timeout: float) -> bool:
        """Take the frames on the bus (waiting up to ``timeout`` s for the first, at most
        :data:`MAX_FRAMES_PER_PASS`); ``False`` when the driver is stopping."""
        try:
            msg = self.bus.recv(timeout=timeout)
            for _ in range(MAX_FRAMES_PER_PASS):
                if msg is None:
                    break
                self._receive(msg)
                msg = self.bus.recv(timeout=0.0)
            if msg is not None:
                self._receive(msg)
        except can.CanError as exc:
            with self._lock:
                self.counters["bus_errors"] += 1
            if self._stop.is_set():
                return False
            self._trip(Fault.BUS_OFF, None, f"receiving failed: {exc}")
            time.sleep(0.01)
        except Exception as exc:  # supervision must outlive any bad frame: trip, go on
            self._trip(Fault.COMMAND_FAILED, None,
                       f"supervision failed on a received frame: {exc!r}")
        return True

    def _check_bus_state(self) -> None:
        """Bus-off as the interface reports it (``bus.state``, where the interface knows it)."""
        if not self._state_supported:
            return
        try:
            state = self.bus.state
        except (can.CanError, OSError) as exc:
            self._trip(Fault.BUS_OFF, None, f"the CAN interface cannot report its state: {exc}")
            return
        except Exception:  # an interface without a state getter: rely on error frames and sends
            self._state_supported = False
            return
        if state is can.BusState.ERROR:
            self._trip(Fault.BUS_OFF, None, "the CAN controller reports bus-off")

    def _check_timeouts(self, now: float, trip: bool = True) -> bool:
        """Whether a channel's status or the node heartbeat is overdue at ``now``; with ``trip``,
        end the run on it."""
        with self._lock:
            age = now - self._last_status
            late = np.flatnonzero(age > self.status_timeout_s)
            heartbeat_age = now - (self._last_heartbeat or now)
        overdue = bool(late.size) or heartbeat_age > self.heartbeat_timeout_s
        if not trip or not overdue:
            return overdue
        if late.size:
            i = int(late[0])
            self._trip(
                Fault.HEARTBEAT_LOST, i,
                f"no status frame from channel {self.channels[i]!r} for "
                f"{age[i] * 1e3:.0f} ms (timeout {self.status_timeout_s * 1e3:.0f} ms)",
            )
        elif heartbeat_age > self.heartbeat_timeout_s:
            self._trip(
                Fault.HEARTBEAT_LOST, None,
                f"no node heartbeat for {heartbeat_age * 1e3:.0f} ms (timeout "
                f"{self.heartbeat_timeout_s * 1e3:.0f} ms)",
            )
        return True

    def _send_heartbeat(self) -> None:
        self._heartbeat_counter = (self._heartbeat_counter + 1) % 256
        state = HostState.RUNNING if self._connected.is_set() else HostState.IDLE
        self._send(self.protocol.encode(
            "HostHeartbeat", Counter=self._heartbeat_counter, State=state,
            TimeoutMs=int(round(self.node_watchdog_s * 1e3)),
        ))

    def _receive(self, msg: can.Message) -> None:
        with self._lock:
            self.counters["frames_rx"] += 1
            traffic = self._traffic
        if traffic is not None:
            traffic.on_message_received(msg)
        if msg.is_error_frame:
            self._error_frame(msg)
            return
        frame = self.protocol.decode(msg)
        if frame is None or frame.direction != "rx":
            with self._lock:
                self.counters["other_frames"] += 1
            return
        now = time.monotonic()
        if frame.name == "AmpStatus":
            self._status_frame(frame.signals, now)
        elif frame.name == "AmpAck":
            s = frame.signals
            with self._ack_cond:
                self._acks[(s["Sequence"], s["Command"], s["Channel"])] = frame
                self._ack_cond.notify_all()
        elif frame.name == "NodeHeartbeat":
            with self._lock:
                self._last_heartbeat = now
                self._node_state = frame.signals["State"]
                self._node_channel_count = frame.signals["Channels"]

    def _status_frame(self, s: dict, now: float) -> None:
        i = self._index.get(s["Channel"])
        if i is None:
            return
        fault = Fault.NONE
        if s["OutputTrip"]:
            fault |= Fault.OUTPUT_TRIP
        if s["OverTemperature"]:
            fault |= Fault.OVER_TEMPERATURE
        if s["OverCurrent"]:
            fault |= Fault.OVER_CURRENT
        with self._lock:
            self._host_lost_seen[i] = bool(s["HostLost"])
            self._last_status[i] = now
            self._enabled[i] = bool(s["Enabled"])
            self._output_v[i] = s["OutputVoltage"]
            self._current_a[i] = s["CurrentMonitor"]
            self._temperature_c[i] = s["Temperature"]
            self._limit_active[i] = bool(s["LimitActive"])
            self._node_faults[i] = fault
        if not self._faults_armed:
            return
        if fault:
            self._trip(fault, i, f"channel {self.channels[i]!r} reports {fault_text(fault)}")
        elif s["HostLost"]:
            self._trip(Fault.HEARTBEAT_LOST, i,
                       f"the node lost the host heartbeat and disabled channel "
                       f"{self.channels[i]!r}")

    def _error_frame(self, msg: can.Message) -> None:
        with self._lock:
            self.counters["bus_errors"] += 1
            if len(msg.data) > 1 and msg.data[1] & CAN_ERR_CRTL_PASSIVE:
                self._error_passive = True
        if msg.arbitration_id & CAN_ERR_BUSOFF:
            self._trip(Fault.BUS_OFF, None, "bus-off reported by the CAN interface")

    # -- fail-safe ---------------------------------------------------------------------------

    def _trip(self, fault: Fault, index: int | None, message: str) -> None:
        """Record the first fault, then disable the node from a separate thread."""
        driver_side = fault & (Fault.HEARTBEAT_LOST | Fault.BUS_OFF | Fault.COMMAND_FAILED)
        with self._lock:
            for i in range(len(self.channels)) if index is None else [index]:
                self._driver_faults[i] |= driver_side
            if self._fault_event is not None or self._closing:
                return
            channel = None if index is None else self.channels[index]
            self._fault_event = FaultEvent(time.time(), fault, channel, message)
            self._heartbeat_on = False
            self._ack_cond.notify_all()
            self._fail_safe_thread = threading.Thread(
                target=self._fail_safe, name="canamp-failsafe", daemon=True
            )
            self._fail_safe_thread.start()

    def _fail_safe(self) -> None:
        acknowledged = False
        try:
            self._command(Command.DISABLE, ALL_CHANNELS, fail_safe=True)
            acknowledged = True
        except DriverError:
            acknowledged = False
        with self._lock:
            event = self._fault_event
            assert event is not None
            event = FaultEvent(event.time_s, event.fault, event.channel, event.message,
                               acknowledged)
            self._fault_event = event
            self._fault_events.append(event)
        callback = self.on_fault
        try:
            if callback is not None:
                callback(event)
        finally:
            self._fail_safe_done.set()

    def _shutdown(self) -> None:
        with self._lock:
            self._closing = True
            thread = self._fail_safe_thread
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=self._command_budget_s() + 1.0)
        self._closed = True
        self._stop.set()
        self._wake.set()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout=1.0)
        self.stop_traffic_log()
        if self._own_bus:
            self.bus.shutdown()
        if self.sim_node is not None:
            self.sim_node.stop()
