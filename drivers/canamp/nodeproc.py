"""The simulated amplifier node in a process of its own, as a real node on the bus is.

:class:`NodeProcess` starts ``python -m drivers.canamp.nodeproc`` (a new session, so a Ctrl-C at
the terminal reaches the rig, not the amplifier) running a :class:`SimAmplifierNode` on an
inter-process bus (``interface = "ipc"``), and keeps a control link to it: a socket pair carrying
pickled messages (:class:`multiprocessing.connection.Connection`).

The link also wires the node to the simulated power stage of ``drivers.sim`` when there is one.
The stage lives with the simulated DAQ (its physics runs on the DAQ's ticks, in the process that
opened the rig), the node's firmware in the node process: the node sends each stage operation
(enable, disable, gain, limits, clear faults) over the link and, for a command from the host,
acknowledges on the bus only once the stage has applied it, as a real amplifier acknowledges once
its output stage has switched. The parent pushes the stage's outputs, temperatures and faults to
the node once per status period, which the node reports in its status frames.

The node dies with the rig: it exits when told to (:meth:`NodeProcess.stop`, also on SIGTERM),
and when the link closes because the process that started it died, it behaves as a real node whose
host vanished: its watchdog disables the outputs once the host heartbeat stops (status frames say
``HostLost``), then it exits (at the latest ``node_watchdog + 1 s`` after the link closed).

Run a node by hand, for a rig opened in another terminal with ``simulate_node = false``::

    python -m drivers.canamp.nodeproc --channel beam --channels 2

Example::

    >>> with NodeProcess("doc-nodeproc", channels=2) as node:
    ...     node.alive, node.enabled.tolist()
    (True, [False, False])
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from drivers.base import DriverError, Fault
from drivers.canamp.stage import PowerStageLink

#: Seconds the node waits for the power stage to apply a host command before it acknowledges
#: anyway (the stage's process is stalled or gone).
STAGE_APPLY_TIMEOUT_S = 0.25
#: Seconds a node process may take to start (import python-can, cantools, numpy; open the bus).
START_TIMEOUT_S = 60.0
#: Seconds after the link closed (the starting process died) within which the node exits even if
#: a host heartbeat still comes, beyond its watchdog time.
ORPHAN_GRACE_S = 1.0
#: Methods of :class:`SimAmplifierNode` the parent may call through :meth:`NodeProcess.call`.
REMOTE_METHODS = frozenset({
    "raise_fault", "set_temperature", "set_input_v", "drop_acks", "stop_heartbeat",
    "stop_status", "inject_bus_errors", "error_passive", "bus_off", "channel_state",
})
#: Attributes of the node the parent may read through :meth:`NodeProcess.get`.
REMOTE_ATTRIBUTES = frozenset({
    "enabled", "output_v", "host_lost", "channels", "commands_received", "frames_sent",
    "stage_timeouts",
})


class NodeProcessError(DriverError):
    """The simulated node's process could not start, or died."""


# -- the parent's side ------------------------------------------------------------------------


class NodeProcess:
    """A :class:`~drivers.canamp.simnode.SimAmplifierNode` in a child process.

    Parameters
    ----------
    channel
        The bus channel (for ``interface = "ipc"``, any name).
    interface
        A python-can interface that reaches other processes (default ``"ipc"``).
    power_stage
        Optional ``drivers.sim`` power stage (in this process) the node drives.
    **node_options
        Passed to :class:`~drivers.canamp.simnode.SimAmplifierNode` (``node_id``, ``channels``,
        ``status_period_s``, ``heartbeat_period_s``, ``gain_range_v_per_v``, ...).

    Examples
    --------
    >>> node = NodeProcess("doc-nodeproc-2", channels=1).start()
    >>> node.call("set_temperature", 0, 47.0); node.channel_state(0).temperature_c
    47.0
    >>> node.stop(); node.alive
    False
    """

    def __init__(self, channel: Any, *, interface: str = "ipc", power_stage: Any = None,
                 bus_options: dict | None = None, **node_options: Any) -> None:
        if interface == "virtual":
            raise ValueError("interface 'virtual' connects buses inside one process only; a node "
                             "process needs an inter-process bus such as 'ipc'")
        channels = node_options.get("channels")
        if channels is None:
            channels = 2 if power_stage is None else len(power_stage.channels)
        node_options["channels"] = channels
        self.channel = channel
        self.interface = interface
        self.power_stage = power_stage
        self._link = PowerStageLink(power_stage, channels) if power_stage is not None else None
        self._config = {"channel": channel, "interface": interface,
                        "bus_options": dict(bus_options or {}), "node": node_options,
                        "stage": power_stage is not None}
        self.status_period_s = float(node_options.get("status_period_s", 0.02))
        self._process: subprocess.Popen | None = None
        self._conn: Connection | None = None
        self._send_lock = threading.Lock()
        self._replies: dict[int, tuple[bool, Any]] = {}
        self._reply_cond = threading.Condition()
        self._next_call = 0
        self._thread: threading.Thread | None = None
        self._stopping = False
        self.channels = int(channels)
        self.exit_reason: str | None = None
        #: What the node reported as it exited (``enabled``, ``output_v``, ``host_lost``, ...),
        #: read by :meth:`get` once the process is gone.
        self.final_state: dict | None = None

    @property
    def pid(self) -> int | None:
        """The node process's id (``None`` before :meth:`start`)."""
        return None if self._process is None else self._process.pid

    @property
    def alive(self) -> bool:
        """The node process is running."""
        return self._process is not None and self._process.poll() is None

    def start(self, timeout_s: float = START_TIMEOUT_S) -> NodeProcess:
        """Start the process and wait until its node is on the bus; returns ``self``.

        Raises
        ------
        NodeProcessError
            If the process exits or does not report ready within ``timeout_s``, with its output.
        """
        if self._process is not None:
            raise RuntimeError("the node process is already started")
        parent, child = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            self._process = subprocess.Popen(
                [sys.executable, "-m", "drivers.canamp.nodeproc", "--link-fd",
                 str(child.fileno())],
                pass_fds=(child.fileno(),), stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, start_new_session=True,
            )
        finally:
            child.close()
        self._conn = Connection(parent.detach())
        try:
            self._send(("config", self._config))
            deadline = time.monotonic() + timeout_s
            while True:
                if not self._conn.poll(max(0.0, deadline - time.monotonic())):
                    raise NodeProcessError(f"the simulated node on {self.interface} channel "
                                           f"{self.channel!r} did not start within {timeout_s} s")
                message = self._conn.recv()
                if message[0] == "ready":
                    break
                if message[0] == "error":
                    raise NodeProcessError(f"the simulated node failed to start: {message[1]}")
                self._handle(message)  # the node disables the stage as it starts
        except (EOFError, OSError, NodeProcessError) as exc:
            output = self._kill_and_read()
            if isinstance(exc, NodeProcessError):
                raise NodeProcessError(f"{exc}\n{output}".rstrip()) from None
            raise NodeProcessError(
                f"the simulated node on {self.interface} channel {self.channel!r} exited at "
                f"start:\n{output}".rstrip()) from None
        self._thread = threading.Thread(target=self._serve, name="canamp-node-link", daemon=True)
        self._thread.start()
        return self

    def _kill_and_read(self) -> str:
        process = self._process
        if process is None:
            return ""
        if process.poll() is None:
            process.kill()
        try:
            out, _ = process.communicate(timeout=5.0)
        except subprocess.TimeoutExpired:
            out = b""
        return (out or b"").decode(errors="replace")

    def _send(self, message: tuple) -> None:
        conn = self._conn
        if conn is None:
            raise NodeProcessError("the node process is not running")
        try:
            with self._send_lock:
                conn.send(message)
        except OSError as exc:
            raise NodeProcessError(f"the simulated node (pid {self.pid}) is gone: "
                                   f"{self.exit_reason or exc}") from exc

    def _serve(self) -> None:
        """The link thread: apply the node's stage operations, answer calls, push stage state."""
        conn = self._conn
        assert conn is not None
        period = self.status_period_s  # each status frame reports a push at most that old
        next_push = time.monotonic()
        while True:
            timeout = max(0.0, next_push - time.monotonic()) if self._link is not None else None
            try:
                ready = conn.poll(timeout)
                while ready:
                    self._handle(conn.recv())
                    ready = conn.poll(0.0)
                if self._link is not None and time.monotonic() >= next_push:
                    next_push = time.monotonic() + period
                    self._send(("state", self._stage_state()))
            except (EOFError, OSError, NodeProcessError):
                break
        with self._reply_cond:
            self.exit_reason = self.exit_reason or "the node process closed its link"
            self._reply_cond.notify_all()

    def _stage_state(self) -> tuple:
        stage = self.power_stage
        faults = [int(f) for f in stage.faults]
        temperature = getattr(stage, "temperature_c", None)
        return (np.asarray(stage.output_v, dtype=float).tolist(), faults,
                None if temperature is None else np.asarray(temperature, dtype=float).tolist())

    def _handle(self, message: tuple) -> None:
        kind = message[0]
        if kind == "stage":
            _, sequence, operation, args = message
            try:
                getattr(self._link, operation)(*args)
                result = None
            except Exception as exc:  # report to the node, keep the link
                result = repr(exc)
            self._send(("applied", sequence, result, self._stage_state()))
        elif kind == "exited":
            self.final_state = message[1]
        elif kind == "reply":
            _, call, ok, value = message
            with self._reply_cond:
                self._replies[call] = (ok, value)
                self._reply_cond.notify_all()

    def call(self, method: str, *args: Any, timeout_s: float = 5.0, **kwargs: Any) -> Any:
        """Call ``method`` of the node in its process (failure injection: ``raise_fault``,
        ``stop_heartbeat``, ``bus_off``, ...); returns its result.

        Raises
        ------
        ValueError
            For a method not in :data:`REMOTE_METHODS`.
        NodeProcessError
            If the process does not answer within ``timeout_s``.
        """
        if method not in REMOTE_METHODS:
            raise ValueError(f"method must be one of {sorted(REMOTE_METHODS)}, got {method!r}")
        return self._call(method, args, kwargs, timeout_s)

    def get(self, name: str, timeout_s: float = 5.0) -> Any:
        """Read attribute ``name`` of the node (one of :data:`REMOTE_ATTRIBUTES`)."""
        if name not in REMOTE_ATTRIBUTES:
            raise ValueError(f"name must be one of {sorted(REMOTE_ATTRIBUTES)}, got {name!r}")
        if self.final_state is not None and name in self.final_state:  # the node has exited
            return self.final_state[name]
        return self._call("__get__", (name,), {}, timeout_s)

    def _call(self, method: str, args: tuple, kwargs: dict, timeout_s: float) -> Any:
        with self._reply_cond:
            call = self._next_call
            self._next_call += 1
        self._send(("call", call, method, args, kwargs))
        deadline = time.monotonic() + timeout_s
        with self._reply_cond:
            while call not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or self.exit_reason is not None:
                    raise NodeProcessError(
                        f"the simulated node (pid {self.pid}) did not answer {method}: "
                        f"{self.exit_reason or f'no reply within {timeout_s} s'}")
                self._reply_cond.wait(left)
            ok, value = self._replies.pop(call)
        if not ok:
            raise NodeProcessError(f"the simulated node's {method} failed: {value}")
        return value

    @property
    def enabled(self) -> np.ndarray:
        """Per channel: the node's output stage is enabled, shape ``(channels,)``."""
        return np.asarray(self.get("enabled"))

    @property
    def output_v(self) -> np.ndarray:
        """Per channel: the output voltage the node reports (V), shape ``(channels,)``."""
        return np.asarray(self.get("output_v"))

    @property
    def host_lost(self) -> bool:
        """The node's watchdog fired: the host heartbeat stopped."""
        return bool(self.get("host_lost"))

    def channel_state(self, index: int) -> Any:
        """A copy of channel ``index``'s :class:`~drivers.canamp.simnode.ChannelState`."""
        return self.call("channel_state", index)

    # Failure injection, as on SimAmplifierNode (see there), carried out in the node's process.

    def raise_fault(self, index: int, *, output_trip: bool = False,
                    over_temperature: bool = False, over_current: bool = False) -> None:
        """Latch fault flags on channel ``index`` (see ``SimAmplifierNode.raise_fault``)."""
        self.call("raise_fault", index, output_trip=output_trip,
                  over_temperature=over_temperature, over_current=over_current)

    def set_temperature(self, index: int, temperature_c: float) -> None:
        """Channel ``index``'s stage temperature (degC)."""
        self.call("set_temperature", index, temperature_c)

    def set_input_v(self, index: int, input_v: float) -> None:
        """Standalone node: the voltage at channel ``index``'s input (V)."""
        self.call("set_input_v", index, input_v)

    def drop_acks(self, count: int | None = None) -> None:
        """Drop the next ``count`` acknowledgements (``None``: all from now on)."""
        self.call("drop_acks", count)

    def stop_heartbeat(self) -> None:
        """Stop sending the node heartbeat."""
        self.call("stop_heartbeat")

    def stop_status(self) -> None:
        """Stop sending status frames."""
        self.call("stop_status")

    def bus_off(self) -> None:
        """The node goes bus-off (see ``SimAmplifierNode.bus_off``)."""
        self.call("bus_off")

    def stop(self, timeout_s: float = 5.0) -> None:
        """Tell the node to disable its outputs and exit; kill it if it does not within
        ``timeout_s`` (idempotent)."""
        process = self._process
        if process is None or self._stopping:
            return
        self._stopping = True
        try:
            self._send(("stop",))
        except (NodeProcessError, OSError):
            pass
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5.0)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)  # it reads the node's last words, then EOF
        if process.stdout is not None:
            process.stdout.close()
        if self._conn is not None:
            self._conn.close()

    def __enter__(self) -> NodeProcess:
        return self if self._process is not None else self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


# -- the node's side --------------------------------------------------------------------------


class RemoteStage:
    """The node's view of a power stage in the parent process (the surface of
    :class:`~drivers.canamp.stage.PowerStageLink`), over the control link."""

    def __init__(self, conn: Connection, send_lock: threading.Lock, channels: int) -> None:
        self._conn = conn
        self._send_lock = send_lock
        self._cond = threading.Condition()
        self._sequence = 0
        self._applied = -1
        self._output_v = [0.0] * channels
        self._faults = [0] * channels
        self._temperature_c: list[float] | None = None
        self.timeouts = 0
        self.errors: list[str] = []
        self.on_new_faults: Any = None

    def _operate(self, operation: str, args: tuple, wait: bool) -> None:
        """Send the operation; never waits (the node calls :meth:`wait_applied` once it has let
        go of its lock, before it acknowledges the host's command)."""
        with self._cond:
            self._sequence += 1
            sequence = self._sequence
        try:
            with self._send_lock:
                self._conn.send(("stage", sequence, operation, args))
        except OSError:
            return  # the stage's process is gone

    def wait_applied(self, timeout_s: float = STAGE_APPLY_TIMEOUT_S) -> bool:
        """Wait until the stage has applied every operation sent so far (at most ``timeout_s``;
        a stage whose process is stalled or gone is then given up on and counted)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            sequence = self._sequence
            while self._applied < sequence:
                left = deadline - time.monotonic()
                if left <= 0:
                    self.timeouts += 1
                    return False
                self._cond.wait(left)
        return True

    def applied(self, sequence: int, error: str | None, state: tuple) -> None:
        with self._cond:
            self._applied = max(self._applied, sequence)
            if error is not None:
                self.errors.append(error)
            self._cond.notify_all()
        self.update(state)

    def update(self, state: tuple) -> None:
        output_v, faults, temperature_c = state
        with self._cond:
            new = [i for i, (a, b) in enumerate(zip(self._faults, faults, strict=False))
                   if b & ~a]
            self._output_v, self._faults, self._temperature_c = output_v, faults, temperature_c
        if new and self.on_new_faults is not None:
            self.on_new_faults(new)

    def enable(self, indices: Sequence[int], wait: bool = True) -> None:
        self._operate("enable", (list(indices),), wait)

    def disable(self, indices: Sequence[int], wait: bool = True) -> None:
        self._operate("disable", (list(indices),), wait)

    def set_gain(self, indices: Sequence[int], gain_v_per_v: float, wait: bool = True) -> None:
        self._operate("set_gain", (list(indices), gain_v_per_v), wait)

    def set_limits(self, indices: Sequence[int], low_v: float, high_v: float,
                   wait: bool = True) -> None:
        self._operate("set_limits", (list(indices), low_v, high_v), wait)

    def clear_faults(self, indices: Sequence[int], wait: bool = True) -> None:
        self._operate("clear_faults", (list(indices),), wait)
        with self._cond:
            self._faults = [0] * len(self._faults)

    def output_v(self, index: int) -> float:
        return float(self._output_v[index])

    def temperature_c(self, index: int) -> float | None:
        temperature = self._temperature_c
        return None if temperature is None else float(temperature[index])

    def faults(self, index: int) -> dict[str, bool]:
        fault = Fault(self._faults[index])
        return {
            "output_trip": bool(fault & Fault.OUTPUT_TRIP),
            "over_temperature": bool(fault & Fault.OVER_TEMPERATURE),
            "over_current": bool(fault & Fault.OVER_CURRENT),
        }


def _own_scheduling() -> None:
    """Schedule the node as hardware of its own. A child inherits its parent's policy and CPUs: a
    node started by the real-time worker would run ``SCHED_FIFO`` at the worker's priority on the
    worker's CPUs, where a tick loop that spins would starve it (equal FIFO priorities do not
    share a CPU). So: one priority below the parent's real-time one (other load still cannot
    starve it), and every CPU of the machine."""
    try:
        if os.sched_getscheduler(0) in (os.SCHED_FIFO, os.SCHED_RR):
            priority = os.sched_getparam(0).sched_priority
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(max(1, priority - 1)))
    except (OSError, AttributeError):
        pass
    try:
        os.sched_setaffinity(0, range(os.cpu_count() or 1))
    except (OSError, AttributeError, ValueError):
        pass


def _serve_node(conn: Connection) -> int:
    """The node process: build the node from the parent's config, then serve the link."""
    from drivers.canamp.simnode import DEFAULT_WATCHDOG_S, SimAmplifierNode

    send_lock = threading.Lock()
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    kind, config = conn.recv()
    assert kind == "config"
    options = dict(config["node"])
    stage = None
    try:
        if config["stage"]:
            stage = RemoteStage(conn, send_lock, int(options["channels"]))
        node = SimAmplifierNode(config["channel"], interface=config["interface"],
                                bus_options=config["bus_options"], stage_link=stage, **options)
        node.start()
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return 1
    if stage is not None:
        stage.on_new_faults = node.stage_faults_raised
    conn.send(("ready", os.getpid()))
    orphaned_at = None
    try:
        while not stop.is_set():
            try:
                if not conn.poll(0.05):
                    continue
                message = conn.recv()
            except (EOFError, OSError):
                orphaned_at = time.monotonic()
                break
            kind = message[0]
            if kind == "stop":
                break
            if kind == "state" and stage is not None:
                stage.update(message[1])
            elif kind == "applied" and stage is not None:
                stage.applied(message[1], message[2], message[3])
            elif kind == "call":
                _, call, method, args, kwargs = message
                try:
                    if method == "__get__":
                        value = getattr(node, args[0]) if args[0] != "stage_timeouts" else (
                            0 if stage is None else stage.timeouts)
                    else:
                        value = getattr(node, method)(*args, **kwargs)
                    if isinstance(value, np.ndarray):
                        value = value.tolist()
                    reply = ("reply", call, True, value)
                except Exception as exc:  # the caller gets the error, the node goes on
                    reply = ("reply", call, False, f"{type(exc).__name__}: {exc}")
                with send_lock:
                    conn.send(reply)
        if orphaned_at is not None:
            # The process that started the node died: a real node stays on the bus, its watchdog
            # disables the outputs once the host heartbeat stops. Do that, then exit.
            limit = orphaned_at + node.watchdog_s(DEFAULT_WATCHDOG_S) + ORPHAN_GRACE_S
            while node.awaiting_host() and time.monotonic() < limit:
                time.sleep(0.005)
            time.sleep(node.status_period_s * 1.5)  # the HostLost status goes out
    finally:
        node.stop()
        if orphaned_at is None:
            final = {name: getattr(node, name) for name in ("enabled", "output_v", "host_lost",
                                                            "commands_received", "frames_sent")}
            final = {k: v.tolist() if isinstance(v, np.ndarray) else v for k, v in final.items()}
            try:
                with send_lock:
                    conn.send(("exited", final))
            except OSError:
                pass
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m drivers.canamp.nodeproc``: run a simulated node until Ctrl-C or SIGTERM (or,
    with ``--link-fd``, as the child of a :class:`NodeProcess`)."""
    parser = argparse.ArgumentParser(
        prog="python -m drivers.canamp.nodeproc",
        description="A simulated CAN amplifier node on an inter-process bus, until Ctrl-C.")
    parser.add_argument("--link-fd", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--interface", default="ipc", help="python-can interface (default ipc)")
    parser.add_argument("--channel", default="default", help="bus channel (default 'default')")
    parser.add_argument("--node-id", type=int, default=1, help="node id 1..127 (default 1)")
    parser.add_argument("--channels", type=int, default=2, help="amplifier channels (default 2)")
    parser.add_argument("--status-period", type=float, default=0.02, metavar="S",
                        help="status frame period, s (default 0.02)")
    parser.add_argument("--heartbeat-period", type=float, default=0.05, metavar="S",
                        help="node heartbeat period, s (default 0.05)")
    args = parser.parse_args(argv)
    if args.link_fd is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the rig's, not the amplifier's
        _own_scheduling()
        conn = Connection(args.link_fd)
        try:
            return _serve_node(conn)
        except (EOFError, OSError):
            return 1
    from drivers.canamp.simnode import SimAmplifierNode

    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    node = SimAmplifierNode(args.channel, interface=args.interface, node_id=args.node_id,
                            channels=args.channels, status_period_s=args.status_period,
                            heartbeat_period_s=args.heartbeat_period)
    with node:
        print(f"simulated amplifier node {args.node_id} ({args.channels} channels) on "
              f"{args.interface} channel {args.channel!r}, pid {os.getpid()}; Ctrl-C stops it",
              flush=True)
        try:
            while not stop.wait(0.2):
                pass
        except KeyboardInterrupt:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
