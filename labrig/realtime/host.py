"""The host's side of the real-time worker: start it, talk to it, drain its ring into the sinks.

:class:`WorkerClient` starts ``python -m labrig.realtime.worker`` with its end of a socket pair
(a fresh interpreter: nothing of the host's threads, locks or imports is inherited, and the
experiment script is not re-imported as ``multiprocessing``'s spawn would), and sends it requests.
:class:`WorkerDaq` and :class:`WorkerAmplifier` stand for the drivers the worker opened, so that
``rig.daq`` and ``rig.amplifier`` keep their interfaces. :class:`WorkerRun` is one run seen from
the host: commands at ticks (:meth:`WorkerRun.switch`, :meth:`WorkerRun.excite`,
:meth:`WorkerRun.stop`) and :meth:`WorkerRun.drain`, which copies the published rows out of the
ring and hands them to a callback (the sinks, clamp events, progress).

Nothing here runs between two ticks: the host may stall for as long as the ring holds (30 s of
samples by default) without the worker noticing.
"""

from __future__ import annotations

import os
import pickle
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from drivers.base import (
    Amplifier,
    AmplifierStatus,
    AnalogInput,
    AnalogOutput,
    ChannelSpec,
    Daq,
    DriverError,
    Timing,
)
from labrig.errors import LabrigError
from labrig.realtime.ring import SampleRing

#: Seconds the host waits for the worker to start (imports on a loaded machine can be slow).
START_TIMEOUT_S = 120.0
#: Seconds the host waits for an answer to a request, and for a stopped run to end.
REQUEST_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 5.0
#: Seconds of samples the ring holds (the longest host stall a run survives).
RING_SECONDS = 30.0


BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


class WorkerDied(LabrigError):
    """The real-time worker process ended without being asked to."""


class WorkerClient:
    """A real-time worker process and the host's end of its socket.

    Parameters
    ----------
    priority : int
        The worker's ``SCHED_FIFO`` priority (0: no real-time policy, nice -10 only).
    cpus : list of int, optional
        CPUs the worker runs on.

    Attributes
    ----------
    scheduling : dict
        What the worker got (policy, priority, nice, affinity, memory lock, pid) and
        ``start_s``, the seconds from launch to its first answer.

    Examples
    --------
    >>> client = WorkerClient()
    >>> client.wait_ready()["policy"] in ("SCHED_FIFO", "SCHED_OTHER")
    True
    >>> client.close()
    """

    def __init__(self, priority: int = 50, cpus: list[int] | None = None) -> None:
        host_end, worker_end = socket.socketpair()
        self._launched = time.perf_counter()
        argv = [sys.executable, "-m", "labrig.realtime.worker", str(worker_end.fileno()),
                "--priority", str(int(priority)),
                # PR_SET_PDEATHSIG fires when the launching *thread* ends: only from the main one.
                "--pdeathsig", "1" if threading.current_thread() is threading.main_thread()
                else "0"]
        if cpus:
            argv += ["--cpus", ",".join(str(c) for c in cpus)]
        env = dict(os.environ, LABRIG_WORKER_PATH=os.pathsep.join(p for p in sys.path if p))
        # One BLAS thread: OpenBLAS's helper threads spin while they wait, and in the worker
        # they would inherit SCHED_FIFO (and trip the kernel's RT throttling: 50 ms stalls).
        env.update({name: "1" for name in BLAS_THREAD_VARIABLES})
        try:
            self.process = subprocess.Popen(argv, pass_fds=(worker_end.fileno(),),
                                            stdin=subprocess.DEVNULL, env=env)
        finally:
            worker_end.close()
        self.conn = Connection(host_end.detach())
        self.scheduling: dict[str, Any] = {}
        self._ready = False
        self._closed = False
        self.current: WorkerRun | None = None

    @property
    def pid(self) -> int:
        """The worker's process id."""
        return self.process.pid

    @property
    def alive(self) -> bool:
        """Whether the worker process is running."""
        return self.process.poll() is None

    def _died(self, doing: str) -> WorkerDied:
        code = self.process.poll()
        how = (f"killed by signal {-code}" if code is not None and code < 0
               else f"exit status {code}" if code is not None else "it stopped answering")
        self._closed = True
        return WorkerDied(f"the real-time worker (pid {self.pid}) died while {doing} ({how})")

    def _receive(self, timeout_s: float, doing: str) -> tuple:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                if self.conn.poll(0.05):
                    return self.conn.recv()
            except (EOFError, OSError):
                self.process.wait(1.0) if self.process.poll() is None else None
                raise self._died(doing) from None
            if not self.alive:
                raise self._died(doing)
            if time.monotonic() > deadline:
                raise WorkerDied(f"the real-time worker (pid {self.pid}) gave no answer for "
                                 f"{timeout_s:g} s while {doing}")

    def wait_ready(self) -> dict[str, Any]:
        """Wait for the worker's first message; returns :attr:`scheduling`."""
        if not self._ready:
            msg = self._receive(START_TIMEOUT_S, "starting")
            self.scheduling = dict(msg[1])
            self.scheduling["start_s"] = time.perf_counter() - self._launched
            self._ready = True
        return self.scheduling

    def request(self, msg: tuple, doing: str, timeout_s: float = REQUEST_TIMEOUT_S) -> Any:
        """Send ``msg`` and return the answer's value; a worker error is raised here."""
        if self._closed:
            raise LabrigError("the real-time worker is closed")
        if self.current is not None:
            raise LabrigError(f"the real-time worker is running a run; cannot be {doing}")
        self.wait_ready()
        try:
            self.conn.send(msg)
        except OSError:
            raise self._died(doing) from None
        reply = self._receive(timeout_s, doing)
        if reply[0] == "error":
            raise _worker_error(reply)
        return reply[1]

    def call(self, path: str, *args: Any, **kwargs: Any) -> Any:
        """Call a driver method in the worker (``"amplifier.status"``, ``"daq.stop"``...)."""
        return self.request(("call", path, args, kwargs), f"calling {path}")

    def open_drivers(self, spec: dict[str, Any]) -> dict[str, Any]:
        """Open the rig's drivers in the worker (calibration path, backends, plant)."""
        return self.request(("open", spec), "opening the rig's drivers", START_TIMEOUT_S)

    def start_run(self, spec: dict[str, Any], ring: SampleRing) -> WorkerRun:
        """Send a run; returns its :class:`WorkerRun` (the worker starts at once)."""
        if self._closed:
            raise LabrigError("the real-time worker is closed")
        self.wait_ready()
        spec = dict(spec, ring=(ring.name, ring.capacity, ring.width))
        plan = spec.get("plan")
        if plan is not None and plan.controller is not None:
            # By value when its class lives in __main__ (an experiment script), so the worker
            # need not import the script; by reference otherwise.
            import copy

            import cloudpickle

            spec["controller"] = cloudpickle.dumps(plan.controller)
            spec["plan"] = copy.copy(plan)
            spec["plan"].controller = None
        try:
            self.conn.send(("run", spec))
        except OSError:
            raise self._died("starting a run") from None
        self.current = WorkerRun(self, ring)
        return self.current

    def close(self, timeout_s: float = 5.0) -> None:
        """Ask the worker to zero, disable, release and exit; kill it if it does not."""
        if not self._closed and self.alive:
            try:
                if self._ready or self.conn.poll(0):
                    self.wait_ready()
                    self.conn.send(("close",))
                    self._receive(timeout_s, "closing")
                else:
                    self.process.terminate()
            except (LabrigError, OSError):
                pass
        self._closed = True
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout_s)
        self.conn.close()


def _worker_error(reply: tuple) -> BaseException:
    _, kind, message, blob = reply
    if blob:
        try:
            exc = pickle.loads(blob)
            if isinstance(exc, tuple) and exc and exc[0] == "ConfigError":
                from labrig.errors import ConfigError

                return ConfigError(*exc[1:])
            if isinstance(exc, BaseException):
                return exc
        except Exception:  # noqa: BLE001 - fall back to the text
            pass
    return LabrigError(f"in the real-time worker: {kind}: {message}")


class WorkerRun:
    """One run on the worker, seen from the host (made by :meth:`WorkerClient.start_run`).

    Rows arrive in :attr:`rows` (the whole run, host memory) as :meth:`drain` copies them out of
    the ring. :attr:`info` is the worker's final report once :attr:`finished`.
    """

    def __init__(self, client: WorkerClient, ring: SampleRing) -> None:
        self.client = client
        self.ring = ring
        self.read = 0
        self.info: dict[str, Any] | None = None
        self.started = time.perf_counter()

    @property
    def finished(self) -> bool:
        """Whether the worker reported the run's end."""
        return self.info is not None

    def _send(self, msg: tuple) -> None:
        if self.info is None:
            try:
                self.client.conn.send(msg)
            except OSError:
                pass  # the worker is gone; drain() reports it

    def switch(self, tick: int, on: bool) -> None:
        """Switch the controller on (bumpless) or off at ``tick`` (applied at the next block
        boundary when ``tick`` has passed)."""
        self._send(("switch", int(tick), "on" if on else "off"))

    def excite(self, tick: int, values: np.ndarray) -> None:
        """Replace the excitation from ``tick`` on (``(m, actuators)`` patch volts)."""
        self._send(("excite", int(tick), np.ascontiguousarray(values, dtype=float)))

    def stop(self) -> None:
        """End the run at the next block boundary (outputs zeroed by the worker)."""
        self._send(("stop",))

    def drain(self, out: np.ndarray, wait_s: float,
              on_rows: Callable[[int, int], None]) -> bool:
        """Copy newly published rows into ``out[read:written]``, call ``on_rows(first, stop)``,
        then wait up to ``wait_s`` for the worker's final report. Returns whether the run is
        over and every row was drained. Raises :class:`WorkerDied` once the rows a dead worker
        published are drained."""
        written = self.ring.written
        if written > self.read:
            first = self.read
            self.ring.copy_out(first, written, out[first:written])
            self.read = written
            on_rows(first, written)
        if self.info is not None:
            return self.ring.written == self.read
        try:
            if self.client.conn.poll(wait_s):
                msg = self.client.conn.recv()
                if msg[0] == "done":
                    self.info = msg[1]
                    self.client.current = None
                    return False  # drain the last rows on the next call
        except (EOFError, OSError):
            pass
        if not self.client.alive:
            if self.ring.written > self.read:
                return False
            self.client.current = None
            raise self.client._died("running a run")
        return False


# -- the drivers as the host sees them --------------------------------------------------------
class WorkerDaq(Daq):
    """The DAQ opened in the real-time worker. Runs go through the worker (the rig does that);
    :meth:`stop` and :meth:`close` are requests to it.

    Examples
    --------
    ``Rig.open("beam", engine="worker").daq`` -> ``<WorkerDaq SimDaq in worker pid ...>``.
    """

    def __init__(self, client: WorkerClient, info: dict[str, Any]) -> None:
        self.client = client
        self.kind = info.get("daq_type", "")
        self.last_late_samples = 0

    def configure(self, timing: Timing, inputs: dict[str, ChannelSpec],
                  outputs: dict[str, ChannelSpec]) -> tuple[AnalogInput, AnalogOutput]:
        """Not available on the host: the worker configures its DAQ for each run."""
        raise DriverError("this DAQ is open in the real-time worker; runs go through "
                          "Rig.acquire and labrig.loop.run_loop")

    def start(self) -> None:
        """Not available on the host (see :meth:`configure`)."""
        raise DriverError("this DAQ is open in the real-time worker")

    def stop(self) -> None:
        """Stop the worker's DAQ (outputs to 0 V)."""
        if self.client.alive:
            self.client.call("daq.stop")

    @property
    def late_samples(self) -> int:
        """Late samples of the last run (the worker's DAQ count)."""
        return self.last_late_samples

    def close(self) -> None:
        """Stop it (the worker releases the device when the rig closes)."""
        if self.client.alive and not self.client._closed:
            self.client.call("daq.stop")

    def __repr__(self) -> str:
        return f"<WorkerDaq {self.kind} in worker pid {self.client.pid}>"


class WorkerAmplifier(Amplifier):
    """The amplifier opened in the real-time worker: every method is a request to it. It also
    answers the traffic-log capability (:class:`drivers.base.TrafficLogging`) for a backend
    that logs its bus (``log_format`` is ``None`` otherwise).
    """

    def __init__(self, client: WorkerClient, info: dict[str, Any]) -> None:
        self.client = client
        self.channels = tuple(info["channels"])
        self._gains = np.asarray(info["gains_v_per_v"], dtype=float)
        self._limits = np.asarray(info["limits_v"], dtype=float)
        self.kind = info.get("amplifier_type", "")
        self.log_format: str | None = info.get("log_format") if info.get("traffic_logging") \
            else None

    @property
    def gain_v_per_v(self) -> np.ndarray:
        """Gains (V/V) the worker's amplifier reported when it opened."""
        return self._gains.copy()

    @property
    def limits_v(self) -> np.ndarray:
        """Output limits (V), shape ``(channels, 2)``."""
        return self._limits.copy()

    def set_limits(self, limits_v: np.ndarray) -> None:
        """Program the limits in the worker's amplifier."""
        self.client.call("amplifier.set_limits", np.asarray(limits_v, dtype=float))
        self._limits = np.asarray(limits_v, dtype=float).copy()

    def enable(self) -> None:
        """Enable (a run does this itself in the worker)."""
        self.client.call("amplifier.enable")

    def disable(self) -> None:
        """Disable every channel (outputs to 0 V)."""
        if self.client.alive:
            self.client.call("amplifier.disable")

    def status(self) -> AmplifierStatus:
        """The worker's amplifier status."""
        return self.client.call("amplifier.status")

    def close(self) -> None:
        """Disable (the worker releases it when the rig closes)."""
        if self.client.alive and not self.client._closed:
            self.client.call("amplifier.disable")

    # traffic logging, forwarded
    def log_traffic(self, next_to: str | Path, fmt: str = "blf") -> Path:
        """Start the worker amplifier's bus log next to ``next_to``."""
        return Path(self.client.call("amplifier.log_traffic", str(next_to), fmt))

    def stop_traffic_log(self) -> Path | None:
        """Stop the worker amplifier's bus log."""
        path = self.client.call("amplifier.stop_traffic_log")
        return None if path is None else Path(path)

    @property
    def last_traffic_log(self) -> Any:
        """``path``, ``frames`` and ``error`` of the last log, as the worker reports them."""
        from types import SimpleNamespace

        fields = {}
        for name in ("path", "frames", "error"):
            try:
                value = self.client.call(f"amplifier.last_traffic_log.{name}")
            except (AttributeError, LabrigError):
                value = None
            fields[name] = Path(value) if name == "path" and value is not None else value
        return SimpleNamespace(**fields)

    def __repr__(self) -> str:
        return f"<WorkerAmplifier {self.kind} in worker pid {self.client.pid}>"


def ring_capacity(n_samples: int, block: int, sample_rate_hz: float) -> int:
    """Rows of the ring for a run: the whole run or :data:`RING_SECONDS`, a multiple of
    ``block`` (so that no block wraps).

    Examples
    --------
    >>> ring_capacity(1000, 50, 5000.0), ring_capacity(10**7, 50, 5000.0)
    (1000, 150000)
    """
    rows = min(n_samples, int(RING_SECONDS * sample_rate_hz))
    blocks = -(-rows // block)
    return max(1, blocks) * block


def ignore_sigint_while(fn: Callable[[], Any]) -> Any:
    """Run ``fn`` with SIGINT ignored (in the main thread): a second Ctrl-C must not cut the
    end of a stopped run short."""
    if threading.current_thread() is not threading.main_thread():
        return fn()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        return fn()
    finally:
        signal.signal(signal.SIGINT, previous)
