"""Bus traffic of a run: logged with python-can's own BLF or ASC writer, summarised with the DBC.

:class:`TrafficLog` is a thread-safe ``can.Listener`` that the driver feeds with every frame it
sends and receives. :func:`summarise` reads a log back (any format ``can.LogReader`` knows) and
counts frames per identifier, error frames, bus-offs, fault flags and the bus load;
:func:`show` gives the text ``labrig show`` prints for a ``*.can.blf`` / ``*.can.asc`` file.

Example::

    >>> import tempfile, pathlib, can
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "run.h5"
    >>> log = TrafficLog.next_to(path, "asc")
    >>> msg = can.Message(arbitration_id=0x701, data=[1, 1, 2], is_extended_id=False)
    >>> log.on_message_received(msg)
    >>> log.stop(); summarise(log.path).frames
    1
"""

from __future__ import annotations

import copy
import queue
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import can
from can.util import channel2int

from drivers.canamp.protocol import FAULT_SIGNALS, Frame, decode_any, frame_bits

#: Log formats and the python-can writers used for them.
FORMATS = {"blf": can.BLFWriter, "asc": can.ASCWriter}
#: Seconds between the log thread's writes of the frames queued meanwhile.
WRITE_PERIOD_S = 0.2
#: SocketCAN error class of a bus-off in an error frame's identifier.
CAN_ERR_BUSOFF = 0x040


def log_path_next_to(path: str | Path, fmt: str = "blf") -> Path:
    """The traffic log's path for a run file: ``runs/x.h5`` gives ``runs/x.can.blf``.

    Example::

        >>> log_path_next_to("runs/beam-0001.h5", "asc").as_posix()
        'runs/beam-0001.can.asc'
    """
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {sorted(FORMATS)}, got {fmt!r}")
    path = Path(path)
    return path.with_name(f"{path.stem}.can.{fmt}")


class TrafficLog(can.Listener):
    """A BLF or ASC file written by python-can's writer, safe to feed from several threads.

    :meth:`on_message_received` only queues the frame: a thread of the log's own writes it, so
    that a slow disk (or BLF's compression) never delays the supervision thread that feeds the
    log, and with it the host heartbeat. :meth:`stop` writes what is queued and closes the file.

    Example::

        >>> # log = TrafficLog("run.can.blf"); bus_listener(log); ...; log.stop()
    """

    def __init__(self, path: str | Path, fmt: str | None = None) -> None:
        self.path = Path(path)
        fmt = fmt or self.path.suffix.lstrip(".").lower()
        if fmt not in FORMATS:
            raise ValueError(
                f"traffic log format must be one of {sorted(FORMATS)} (from the argument fmt or "
                f"the suffix of {self.path}), got {fmt!r}"
            )
        self.format = fmt
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = FORMATS[fmt](self.path)
        self._lock = threading.Lock()
        self._stopped = False
        self._queue: queue.SimpleQueue[can.Message | None] = queue.SimpleQueue()
        self.frames = 0
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._write, name="canamp-traffic-log",
                                        daemon=True)
        self._thread.start()

    @classmethod
    def next_to(cls, path: str | Path, fmt: str = "blf") -> TrafficLog:
        """A log in the file :func:`log_path_next_to` names for ``path``."""
        return cls(log_path_next_to(path, fmt), fmt)

    def on_message_received(self, msg: can.Message) -> None:
        """Queue ``msg`` for writing. Never raises nor blocks: a writer that fails stops the log
        and keeps the error in :attr:`error`, so that logging cannot stop the supervision that
        feeds it."""
        if not self._stopped:
            self._queue.put(msg)

    def _write(self) -> None:
        writer = self._writer
        while True:
            # wake a few times a second and write what came (not at every frame: in the real-time
            # worker each wake-up takes the interpreter from the tick loop)
            time.sleep(WRITE_PERIOD_S)
            batch = []
            while True:
                try:
                    batch.append(self._queue.get_nowait())
                except queue.Empty:
                    break
            if None in batch:
                self._write_batch(writer, batch[:batch.index(None)])
                break
            self._write_batch(writer, batch)
        try:
            writer.stop()
        except Exception as exc:  # a file that cannot be closed: keep the error, go on
            self.error = self.error or exc

    def _write_batch(self, writer: can.Listener, batch: list[can.Message]) -> None:
        for msg in batch:
            if self.error is not None:
                return
            number = channel2int(msg.channel)
            if msg.channel is not None and (number is None or not 0 <= number < 0xFFFF):
                msg = copy.copy(msg)  # a channel name the writer cannot store as a number
                msg.channel = None
            try:
                writer.on_message_received(msg)
            except Exception as exc:  # any writer failure ends the log, never the run
                self.error = exc
                return
            self.frames += 1

    def stop(self) -> None:
        """Write what is queued, then close the file (idempotent)."""
        with self._lock:
            if self._stopped:
                return
            self._stopped = True
            self._queue.put(None)
        self._thread.join()


class FrameRecorder:
    """Listens on a bus of its own and keeps every frame seen, decoded with the DBC: a bus monitor
    for protocol tests and benchmarks.

    Example::

        >>> rec = FrameRecorder("virtual", "doc-recorder")
        >>> # ... traffic ...
        >>> rec.stop(); rec.frames()
        []
    """

    def __init__(self, interface: str, channel: object, **bus_options: object) -> None:
        self._bus = can.Bus(interface=interface, channel=channel, **bus_options)
        self._records: list[tuple[can.Message, Frame | None]] = []
        self._lock = threading.Lock()
        self._drained = threading.Condition(self._lock)
        self._idle_polls = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="canamp-recorder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self._bus.recv(timeout=0.002)
            with self._lock:
                if msg is None:
                    self._idle_polls += 1
                    self._drained.notify_all()
                else:
                    self._records.append((msg, decode_any(msg)))

    def mark(self, timeout_s: float = 1.0) -> int:
        """The number of frames recorded so far, once every frame already on the bus when this
        is called has been recorded (to slice what follows an action)."""
        with self._drained:
            start = self._idle_polls
            self._drained.wait_for(lambda: self._idle_polls > start + 1, timeout_s)
            return len(self._records)

    def messages(self, since: int = 0) -> list[can.Message]:
        """Raw messages recorded from index ``since`` on (error frames included)."""
        with self._lock:
            return [msg for msg, _ in self._records[since:]]

    def frames(self, since: int = 0, names: tuple[str, ...] | None = None) -> list[tuple]:
        """Decoded frames from index ``since`` on as ``(direction, arbitration_id, signals)``,
        only messages ``names`` if given (e.g. ``("AmpCommand", "AmpAck")``)."""
        with self._lock:
            records = self._records[since:]
        return [
            (f.direction, f.arbitration_id, f.signals)
            for _, f in records
            if f is not None and (names is None or f.name in names)
        ]

    def wait_for(
        self, name: str, timeout_s: float = 1.0, since: int = 0, **signals: object
    ) -> bool:
        """Wait until a frame ``name`` with the given signal values is recorded after ``since``."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                records = self._records[since:]
            for _, f in records:
                if f is not None and f.name == name and all(
                    f.signals.get(k) == v for k, v in signals.items()
                ):
                    return True
            time.sleep(0.002)
        return False

    def stop(self) -> None:
        """Stop listening and close the bus."""
        self._stop.set()
        self._thread.join(timeout=1.0)
        self._bus.shutdown()


@dataclass
class IdCount:
    """Frames of one identifier in a log; bits are the on-bus length, worst-case stuffing."""

    arbitration_id: int
    name: str
    node_id: int | None
    direction: str
    frames: int = 0
    bits: int = 0


@dataclass
class TrafficSummary:
    """What a traffic log holds. ``duration_s`` spans the first to the last frame; the bus load is
    the frames' worst-case bits (:func:`~drivers.canamp.protocol.frame_bits`) over that span."""

    path: Path
    frames: int
    duration_s: float
    bitrate_bps: float
    per_id: list[IdCount]
    error_frames: int
    bus_off_frames: int
    undecoded_frames: int
    fault_frames: int
    host_lost_frames: int
    status_per_channel: dict[tuple[int, int], int] = field(default_factory=dict)
    bits: int = 0

    @property
    def bus_load(self) -> float:
        """Fraction of the bitrate the logged frames used (nan for a log shorter than a frame)."""
        if self.duration_s <= 0:
            return float("nan")
        return self.bits / self.duration_s / self.bitrate_bps

    @property
    def frames_per_s(self) -> float:
        if self.duration_s <= 0:
            return float("nan")
        return self.frames / self.duration_s

    def format(self) -> str:
        """A table for the terminal."""
        lines = [
            f"CAN traffic log {self.path}",
            f"  {self.frames} frames in {self.duration_s:.3f} s ({self.frames_per_s:.0f} frames/s),"
            f" bus load {100 * self.bus_load:.1f} % of {self.bitrate_bps / 1e3:.0f} kbit/s "
            "(worst-case stuffing)",
            f"  error frames {self.error_frames} (bus-off {self.bus_off_frames}), "
            f"status frames with a fault flag {self.fault_frames}, "
            f"with host heartbeat lost {self.host_lost_frames}, undecoded {self.undecoded_frames}",
            f"  {'id':>6}  {'node':>4}  {'dir':>3}  {'message':<14} {'frames':>8} {'frames/s':>9}",
        ]
        for row in sorted(self.per_id, key=lambda r: r.arbitration_id):
            rate = row.frames / self.duration_s if self.duration_s > 0 else float("nan")
            node = "" if row.node_id is None else str(row.node_id)
            lines.append(
                f"  0x{row.arbitration_id:03X}  {node:>4}  {row.direction:>3}  {row.name:<14} "
                f"{row.frames:>8} {rate:>9.1f}"
            )
        return "\n".join(lines)


def summarise(path: str | Path, *, bitrate_bps: float = 1_000_000.0) -> TrafficSummary:
    """Read a BLF or ASC log and decode it with the DBC (any node id).

    ``bitrate_bps`` is the bus's bitrate (logs do not record it), for the load estimate.

    Example::

        >>> # print(summarise("runs/beam-0001.can.blf").format())
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no CAN traffic log at {path}")
    if not bitrate_bps > 0:
        raise ValueError(f"bitrate_bps must be positive, got {bitrate_bps!r}")
    per_id: dict[int, IdCount] = {}
    status_per_channel: Counter[tuple[int, int]] = Counter()
    frames = errors = bus_off = undecoded = faults = host_lost = bits = 0
    first = last = None
    for msg in can.LogReader(path):
        frames += 1
        first = msg.timestamp if first is None else min(first, msg.timestamp)
        last = msg.timestamp if last is None else max(last, msg.timestamp)
        if msg.is_error_frame:
            errors += 1
            bus_off += bool(msg.arbitration_id & CAN_ERR_BUSOFF)
            continue
        length = frame_bits(min(len(msg.data), 8), extended=msg.is_extended_id)
        bits += length
        frame = decode_any(msg)
        if frame is None:
            undecoded += 1
            row = per_id.setdefault(
                msg.arbitration_id, IdCount(msg.arbitration_id, "(unknown)", None,
                                            "rx" if msg.is_rx else "tx"))
        else:
            row = per_id.setdefault(
                msg.arbitration_id,
                IdCount(msg.arbitration_id, frame.name, frame.node_id, frame.direction))
            if frame.name == "AmpStatus":
                status_per_channel[(frame.node_id, frame.signals["Channel"])] += 1
                faults += any(frame.signals[s] for s in FAULT_SIGNALS)
                host_lost += bool(frame.signals["HostLost"])
        row.frames += 1
        row.bits += length
    duration = 0.0 if first is None else float(last - first)
    return TrafficSummary(
        path=path, frames=frames, duration_s=duration, bitrate_bps=float(bitrate_bps),
        per_id=list(per_id.values()), error_frames=errors, bus_off_frames=bus_off,
        undecoded_frames=undecoded, fault_frames=faults, host_lost_frames=host_lost,
        status_per_channel=dict(status_per_channel), bits=bits,
    )


def show(path: str | Path, *, bitrate_bps: float = 1_000_000.0) -> str:
    """The summary ``labrig show`` prints for a CAN traffic log.

    Example::

        >>> # print(show("runs/beam-0001.can.blf"))
    """
    return summarise(path, bitrate_bps=bitrate_bps).format()
