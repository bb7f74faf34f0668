"""The amplifier's CAN protocol: the shipped DBC, read with cantools, for any node id.

The DBC file ``amplifier.dbc`` describes node 1. Every identifier is ``(function << 7) | node_id``
(11-bit, CANopen-like), so :class:`Protocol` re-bases the same messages for another node id. The
frame-length arithmetic used for the bus-load budget is here too.

Example::

    >>> proto = Protocol(node_id=3)
    >>> msg = proto.encode("AmpCommand", Sequence=7, Command=Command.ENABLE, Channel=ALL_CHANNELS)
    >>> hex(msg.arbitration_id), proto.decode(msg).signals["Command"]
    ('0x103', 1)
"""

from __future__ import annotations

import enum
import functools
from dataclasses import dataclass
from importlib import resources
from typing import Any

import can
import cantools
from cantools.database.can import Database

DBC_NODE_ID = 1
NODE_MASK = 0x07F
FUNCTION_MASK = 0x780
MAX_NODE_ID = 127
MAX_CHANNELS = 32
ALL_CHANNELS = 255

#: Messages the host sends; every other message of the DBC is sent by the amplifier node.
HOST_MESSAGES = frozenset({"AmpCommand", "HostHeartbeat"})

#: Status-frame fault flags (signal names), as raised by the node.
FAULT_SIGNALS = ("OutputTrip", "OverTemperature", "OverCurrent")


class Command(enum.IntEnum):
    """``AmpCommand.Command``: what the host asks."""

    ENABLE = 1
    DISABLE = 2
    SET_GAIN = 3
    SET_LIMITS = 4
    CLEAR_FAULTS = 5


class AckResult(enum.IntEnum):
    """``AmpAck.Result``: whether the node applied a command."""

    OK = 0
    BAD_CHANNEL = 1
    OUT_OF_RANGE = 2
    FAULT_ACTIVE = 3
    UNKNOWN_COMMAND = 4
    NO_HEARTBEAT = 5


class HostState(enum.IntEnum):
    """``HostHeartbeat.State``."""

    IDLE = 0
    RUNNING = 1


class NodeState(enum.IntEnum):
    """``NodeHeartbeat.State``."""

    BOOT = 0
    READY = 1
    ENABLED = 2
    FAULT = 3


@functools.cache
def load_database() -> Database:
    """The shipped DBC (node 1), loaded once with cantools.

    Example::

        >>> load_database().get_message_by_name("AmpStatus").frame_id
        513
    """
    text = resources.files("drivers.canamp").joinpath("amplifier.dbc").read_text("utf-8")
    return cantools.database.load_string(text, database_format="dbc")


def arbitration_id(dbc_frame_id: int, node_id: int) -> int:
    """The identifier a message of the DBC (given by its node-1 frame id) has on node ``node_id``.

    Example::

        >>> hex(arbitration_id(0x201, 5))
        '0x205'
    """
    _check_node_id(node_id)
    return (dbc_frame_id & FUNCTION_MASK) | node_id


@functools.cache
def database_for_node(node_id: int) -> Database:
    """A copy of the DBC whose identifiers are those of node ``node_id``.

    Useful to hand a log of another node to a tool that reads DBC files (``db.as_dbc_string()``).

    Example::

        >>> database_for_node(2).get_message_by_name("AmpAck").frame_id
        386
    """
    _check_node_id(node_id)
    db = cantools.database.load_string(load_database().as_dbc_string(), database_format="dbc")
    for message in db.messages:
        message.frame_id = arbitration_id(message.frame_id, node_id)
    db.refresh()
    return db


def _check_node_id(node_id: int) -> None:
    if not isinstance(node_id, int) or isinstance(node_id, bool) or not 1 <= node_id <= MAX_NODE_ID:
        raise ValueError(f"node_id must be an integer in 1..{MAX_NODE_ID}, got {node_id!r}")


@dataclass(frozen=True)
class Frame:
    """One decoded frame: message name, identifier on the bus, signals (raw enum values as ints)."""

    name: str
    arbitration_id: int
    node_id: int
    signals: dict[str, Any]

    @property
    def direction(self) -> str:
        """``"tx"`` for a frame the host sends, ``"rx"`` for one the node sends."""
        return "tx" if self.name in HOST_MESSAGES else "rx"


class Protocol:
    """Encoder and decoder of the amplifier protocol for one node id.

    Example::

        >>> proto = Protocol(1)
        >>> frame = proto.decode(proto.encode("NodeHeartbeat", Counter=4, State=1, Channels=2))
        >>> frame.name, frame.signals["Channels"]
        ('NodeHeartbeat', 2)
    """

    def __init__(self, node_id: int = DBC_NODE_ID) -> None:
        _check_node_id(node_id)
        self.node_id = node_id
        self.database = load_database()
        self._by_function = {m.frame_id & FUNCTION_MASK: m for m in self.database.messages}
        self.ids = {
            m.name: arbitration_id(m.frame_id, node_id) for m in self.database.messages
        }

    def encode(self, name: str, **signals: Any) -> can.Message:
        """A ``can.Message`` of message ``name`` with ``signals`` (physical values, enums as ints).

        Raises ``ValueError`` naming the message when a value is outside its signal's range.
        """
        message = self.database.get_message_by_name(name)
        values = {k: int(v) if isinstance(v, enum.IntEnum) else v for k, v in signals.items()}
        try:
            data = message.encode(values, scaling=True, strict=True)
        except (cantools.database.EncodeError, KeyError) as exc:
            raise ValueError(f"cannot encode {name} with {values}: {exc}") from exc
        return can.Message(
            arbitration_id=self.ids[name], is_extended_id=False, data=data, dlc=message.length
        )

    def decode(self, msg: can.Message) -> Frame | None:
        """The decoded frame if ``msg`` is one of this node's protocol frames, else ``None``."""
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return None
        if msg.arbitration_id & NODE_MASK != self.node_id:
            return None
        return decode_any(msg, self.database, self._by_function)

    def direction(self, name: str) -> str:
        """``"tx"`` if the host sends message ``name``, ``"rx"`` if the node does."""
        return "tx" if name in HOST_MESSAGES else "rx"


def decode_any(
    msg: can.Message, database: Database | None = None, by_function: dict | None = None
) -> Frame | None:
    """Decode a frame of any node id with the DBC; ``None`` for a frame that is not of it.

    Example::

        >>> msg = Protocol(9).encode("HostHeartbeat", Counter=1, State=0, TimeoutMs=250)
        >>> decode_any(msg).node_id
        9
    """
    if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
        return None
    node_id = msg.arbitration_id & NODE_MASK
    if node_id == 0:
        return None
    if by_function is None:
        database = database or load_database()
        by_function = {m.frame_id & FUNCTION_MASK: m for m in database.messages}
    message = by_function.get(msg.arbitration_id & FUNCTION_MASK)
    if message is None or len(msg.data) < message.length:
        return None
    try:
        signals = message.decode(bytes(msg.data), decode_choices=False, scaling=True)
    except (cantools.database.DecodeError, ValueError):
        return None
    return Frame(message.name, msg.arbitration_id, node_id, dict(signals))


def frame_bits(data_bytes: int, *, extended: bool = False, worst_case_stuffing: bool = True) -> int:
    """Bits a classic CAN data frame occupies on the bus, inter-frame space included.

    Davis, Burns, Bril, Lukkien (2007), "Controller Area Network (CAN) schedulability analysis:
    Refuted, revisited and revised": ``C = g + 8 s + 13 + floor((g + 8 s - 1) / 4)`` bits with
    ``g = 34`` (standard) or ``54`` (extended) bits exposed to stuffing and ``s`` data bytes.
    Without stuffing the last term is dropped.

    Example::

        >>> frame_bits(8), frame_bits(8, worst_case_stuffing=False)
        (135, 111)
    """
    if not isinstance(data_bytes, int) or not 0 <= data_bytes <= 8:
        raise ValueError(f"data_bytes must be an integer in 0..8, got {data_bytes!r}")
    g = 54 if extended else 34
    exposed = g + 8 * data_bytes
    stuff = (exposed - 1) // 4 if worst_case_stuffing else 0
    return exposed + 13 + stuff


@dataclass(frozen=True)
class BusLoad:
    """Frames and bits per second a configuration puts on the bus, against its capacity."""

    frames_per_s: float
    bits_per_s: float
    bitrate_bps: float
    max_frames_per_s: float

    @property
    def bit_ratio(self) -> float:
        """Fraction of the bitrate used (1.0 = saturated bus)."""
        return self.bits_per_s / self.bitrate_bps

    @property
    def frame_ratio(self) -> float:
        """Frames per second against the bus's capacity in worst-case 8-byte frames."""
        return self.frames_per_s / self.max_frames_per_s


def bus_load(
    channels: int,
    *,
    status_period_s: float = 0.02,
    heartbeat_period_s: float = 0.05,
    commands_per_s: float = 0.0,
    bitrate_bps: float = 1_000_000.0,
    worst_case_stuffing: bool = True,
) -> BusLoad:
    """The steady bus load of one node: status frames of every channel, both heartbeats, and
    ``commands_per_s`` commands with their acks.

    Example::

        >>> load = bus_load(25, status_period_s=0.02)
        >>> round(load.bit_ratio, 3), round(load.frames_per_s)
        (0.172, 1290)
    """
    if not isinstance(channels, int) or not 1 <= channels <= MAX_CHANNELS:
        raise ValueError(f"channels must be an integer in 1..{MAX_CHANNELS}, got {channels!r}")
    for name, value in (("status_period_s", status_period_s),
                        ("heartbeat_period_s", heartbeat_period_s), ("bitrate_bps", bitrate_bps)):
        if not value > 0:
            raise ValueError(f"{name} must be positive, got {value!r}")
    db = load_database()

    def bits(name: str) -> int:
        length = db.get_message_by_name(name).length
        return frame_bits(length, worst_case_stuffing=worst_case_stuffing)

    rates = {
        "AmpStatus": channels / status_period_s,
        "HostHeartbeat": 1.0 / heartbeat_period_s,
        "NodeHeartbeat": 1.0 / heartbeat_period_s,
        "AmpCommand": commands_per_s,
        "AmpAck": commands_per_s,
    }
    frames = sum(rates.values())
    bits_per_s = sum(rate * bits(name) for name, rate in rates.items())
    max_frames = bitrate_bps / frame_bits(8, worst_case_stuffing=worst_case_stuffing)
    return BusLoad(frames, bits_per_s, bitrate_bps, max_frames)
