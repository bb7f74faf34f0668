"""python-can interface ``ipc``: a CAN bus between the processes of one machine.

python-can's ``virtual`` interface connects buses inside one process only. This interface connects
every bus opened on the same ``channel`` (any name) on this machine, whatever process opened it:
each bus owns a UDP socket on the loopback address, registers its port in a folder named after the
channel, and sends each frame as one datagram to every other bus registered there. It behaves as a
CAN bus does where a test can tell: a frame reaches every other node, a node does not receive its
own frames (unless ``receive_own_messages``), a send never blocks on a slow or stopped receiver
(whose kernel buffer drops what does not fit, as a CAN controller's receive FIFO overruns), and
each frame is stamped as it arrives (by the kernel, ``SO_TIMESTAMPNS``), not when it is read.
There is no arbitration, bitrate or bit error: for those, a real interface.

Why not python-can's ``udp_multicast`` on loopback (measured on the development machine,
Linux 6, no ``vcan`` module, so no ``socketcan``): every socket bound to its port receives the
frames of every multicast group joined on the host (Linux's ``IP_MULTICAST_ALL``), so two rigs or
two tests on different "channels" hear each other; a bus receives its own frames back and cannot
tell them from another node's (all come from the same address and port); and with a default route
the frames also go out on the local network (TTL 1 still reaches the LAN).

The interface is registered under python-can's ``can.interface`` entry-point group (see
``pyproject.toml``), so ``can.Bus(interface="ipc", channel="beam")`` works in any process.

Example::

    >>> import can
    >>> a = can.Bus(interface="ipc", channel="doc-ipc")
    >>> b = can.Bus(interface="ipc", channel="doc-ipc")
    >>> a.send(can.Message(arbitration_id=0x101, data=[1, 2], is_extended_id=False))
    >>> msg = b.recv(timeout=1.0)
    >>> hex(msg.arbitration_id), bytes(msg.data), a.recv(timeout=0.05) is None
    ('0x101', b'\\x01\\x02', True)
    >>> a.shutdown(); b.shutdown()
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import tempfile
import time
from pathlib import Path
from typing import Any
from urllib.parse import quote, unquote

import can
from can.typechecking import AutoDetectedConfig

#: The interface's name in ``can.Bus(interface=...)`` and in calibration files.
INTERFACE = "ipc"
#: Header of a frame's datagram: arbitration id, flags, DLC, data length (then the data bytes).
_HEADER = struct.Struct("<IBBB")
_EXTENDED, _REMOTE, _ERROR, _FD, _BRS, _ESI = 1, 2, 4, 8, 16, 32
#: Seconds after which a bus lists its channel's folder again even if the folder's mtime did not
#: change (a safety net for file systems with coarse timestamps).
PEER_REFRESH_S = 0.5
#: Receive buffer asked of the kernel (bytes); the kernel caps it at ``net.core.rmem_max``.
RECEIVE_BUFFER_BYTES = 1 << 20


#: ``SO_TIMESTAMPNS`` (Linux): the kernel stamps each datagram as it arrives, so a receiver that
#: was busy or stopped still sees when a frame came.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_TIMESPEC = struct.Struct("@qq")
_TIMESTAMP_SPACE = socket.CMSG_SPACE(_TIMESPEC.size) if hasattr(socket, "CMSG_SPACE") else 0


def _kernel_timestamp(ancillary: list) -> float:
    """The arrival time (s since the epoch) from ``SO_TIMESTAMPNS`` data, else now."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            seconds, nanoseconds = _TIMESPEC.unpack_from(data)
            return seconds + nanoseconds * 1e-9
    return time.time()


def bus_root() -> Path:
    """The folder under which every channel has a folder of its buses' ports.

    ``$LABRIG_CANBUS_DIR`` if set, else ``<tmp>/labrig-canbus-<uid>``.

    Example::

        >>> bus_root().name.startswith("labrig-canbus") or "LABRIG_CANBUS_DIR" in os.environ
        True
    """
    root = os.environ.get("LABRIG_CANBUS_DIR")
    if root:
        return Path(root)
    uid = os.getuid() if hasattr(os, "getuid") else 0
    return Path(tempfile.gettempdir()) / f"labrig-canbus-{uid}"


def channel_folder(channel: object) -> Path:
    """The folder of ``channel`` (its name percent-encoded, so any string is a channel).

    Example::

        >>> channel_folder("beam rig").name
        'ch-beam%20rig'
    """
    return bus_root() / ("ch-" + quote(str(channel), safe=""))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def peers(channel: object) -> list[tuple[int, int]]:
    """The buses open on ``channel``: ``(pid, port)`` pairs, stale entries of dead processes
    removed.

    Example::

        >>> peers("doc-no-such-channel")
        []
    """
    folder = channel_folder(channel)
    found = []
    try:
        entries = list(os.scandir(folder))
    except FileNotFoundError:
        return []
    for entry in entries:
        name = entry.name
        if not name.endswith(".peer"):
            continue
        try:
            pid_text, port_text = name[:-5].split("-", 1)
            pid, port = int(pid_text), int(port_text)
        except ValueError:
            continue
        if not _pid_alive(pid):
            try:
                os.unlink(entry.path)
            except OSError:
                pass
            continue
        found.append((pid, port))
    return sorted(found)


class IpcBus(can.BusABC):
    """A bus on ``channel`` shared with every process of this machine that opens the same channel.

    Parameters
    ----------
    channel
        Any name (``str(channel)`` is used); buses on the same name hear each other.
    receive_own_messages
        Also receive the frames this bus sends (as socketcan's option of that name).
    **kwargs
        Passed to :class:`can.BusABC` (``can_filters``, ...); python-can's generic arguments
        such as ``bitrate`` are accepted and ignored.

    Raises
    ------
    can.CanInitializationError
        If the channel's folder cannot be created or the socket cannot be opened.

    Examples
    --------
    >>> bus = IpcBus("doc-ipc-2")
    >>> bus.channel_info
    "ipc channel 'doc-ipc-2'"
    >>> bus.shutdown()
    """

    def __init__(self, channel: Any = "default", receive_own_messages: bool = False,
                 **kwargs: Any) -> None:
        kwargs.pop("bitrate", None)
        super().__init__(channel, **kwargs)
        self.channel = str(channel)
        self.channel_info = f"ipc channel {self.channel!r}"
        self.receive_own_messages = bool(receive_own_messages)
        self._folder = channel_folder(self.channel)
        try:
            self._folder.mkdir(parents=True, exist_ok=True)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        except OSError as exc:
            raise can.CanInitializationError(
                f"cannot open the ipc CAN bus {self.channel!r} in {self._folder}: {exc}"
            ) from exc
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
            try:
                sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            except OSError:  # not Linux: frames are stamped when read
                pass
            sock.bind(("127.0.0.1", 0))
            sock.setblocking(False)
            self._port = sock.getsockname()[1]
            self._entry = self._folder / f"{os.getpid()}-{self._port}.peer"
            self._entry.touch()
        except OSError as exc:
            sock.close()
            raise can.CanInitializationError(
                f"cannot open the ipc CAN bus {self.channel!r} in {self._folder}: {exc}"
            ) from exc
        self._sock = sock
        self._peers: list[tuple[str, int]] = []
        self._folder_mtime = -1
        self._listed_at = 0.0
        self._closed = False
        self.frames_dropped = 0
        self._refresh_peers(force=True)

    # -- peers -------------------------------------------------------------------------------

    def _refresh_peers(self, force: bool = False) -> None:
        now = time.monotonic()
        try:
            mtime = os.stat(self._folder).st_mtime_ns
        except FileNotFoundError:  # someone removed the folder: register again
            self._folder.mkdir(parents=True, exist_ok=True)
            self._entry.touch()
            mtime = -1
        if not force and mtime == self._folder_mtime and now - self._listed_at < PEER_REFRESH_S:
            return
        self._folder_mtime = mtime
        self._listed_at = now
        ports = [port for _, port in peers(self.channel)]
        if not self._entry.exists():  # removed by hand or by a tidy-up: register again
            self._entry.touch()
        self._peers = [("127.0.0.1", port) for port in ports
                       if port != self._port or self.receive_own_messages]
        if self.receive_own_messages and ("127.0.0.1", self._port) not in self._peers:
            self._peers.append(("127.0.0.1", self._port))

    # -- python-can interface ----------------------------------------------------------------

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to every other bus on the channel; never blocks (a receiver whose buffer
        is full drops the frame, counted in :attr:`frames_dropped`)."""
        if self._closed:
            raise can.CanOperationError(f"the ipc CAN bus {self.channel!r} is shut down")
        flags = ((_EXTENDED if msg.is_extended_id else 0) | (_REMOTE if msg.is_remote_frame else 0)
                 | (_ERROR if msg.is_error_frame else 0) | (_FD if msg.is_fd else 0)
                 | (_BRS if msg.bitrate_switch else 0) | (_ESI if msg.error_state_indicator
                                                          else 0))
        data = bytes(msg.data)
        packet = _HEADER.pack(msg.arbitration_id, flags, msg.dlc, len(data)) + data
        self._refresh_peers()
        for address in self._peers:
            try:
                self._sock.sendto(packet, address)
            except (BlockingIOError, ConnectionRefusedError):
                self.frames_dropped += 1
            except OSError as exc:
                if exc.errno in (errno.ENOBUFS, errno.EAGAIN, errno.ECONNREFUSED):
                    self.frames_dropped += 1
                    continue
                raise can.CanOperationError(
                    f"sending on the ipc CAN bus {self.channel!r} failed: {exc}") from exc

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._closed:
            raise can.CanOperationError(f"the ipc CAN bus {self.channel!r} is shut down")
        try:
            packet, ancillary, _, _ = self._sock.recvmsg(128, _TIMESTAMP_SPACE)
        except BlockingIOError:
            try:
                ready, _, _ = select.select([self._sock], [], [], timeout)
            except (OSError, ValueError) as exc:
                if self._closed:
                    return None, False
                raise can.CanOperationError(
                    f"receiving on the ipc CAN bus {self.channel!r} failed: {exc}") from exc
            if not ready:
                return None, False
            try:
                packet, ancillary, _, _ = self._sock.recvmsg(128, _TIMESTAMP_SPACE)
            except BlockingIOError:
                return None, False
        except OSError as exc:
            raise can.CanOperationError(
                f"receiving on the ipc CAN bus {self.channel!r} failed: {exc}") from exc
        stamp = _kernel_timestamp(ancillary)
        if len(packet) < _HEADER.size:
            return None, False
        arbitration_id, flags, dlc, length = _HEADER.unpack_from(packet)
        msg = can.Message(
            timestamp=stamp, arbitration_id=arbitration_id, is_extended_id=bool(flags & _EXTENDED),
            is_remote_frame=bool(flags & _REMOTE), is_error_frame=bool(flags & _ERROR),
            is_fd=bool(flags & _FD), bitrate_switch=bool(flags & _BRS),
            error_state_indicator=bool(flags & _ESI), dlc=dlc,
            data=packet[_HEADER.size:_HEADER.size + length], channel=self.channel, is_rx=True,
            check=False,
        )
        return msg, False

    def fileno(self) -> int:
        """The socket's file descriptor (for ``can.Notifier`` and ``select``)."""
        return self._sock.fileno()

    @property
    def state(self) -> can.BusState:
        """Always ``BusState.ACTIVE``: this bus has no error counters."""
        return can.BusState.ACTIVE

    def shutdown(self) -> None:
        """Leave the channel and close the socket (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._entry.unlink()
        except OSError:
            pass
        self._sock.close()
        super().shutdown()

    @staticmethod
    def _detect_available_configs() -> list[AutoDetectedConfig]:
        """The channels that have at least one bus open on this machine."""
        root = bus_root()
        try:
            names = [e.name for e in os.scandir(root) if e.is_dir() and e.name.startswith("ch-")]
        except FileNotFoundError:
            return []
        configs: list[AutoDetectedConfig] = []
        for name in sorted(names):
            channel = unquote(name[3:])
            if peers(channel):
                configs.append({"interface": INTERFACE, "channel": channel})
        return configs
