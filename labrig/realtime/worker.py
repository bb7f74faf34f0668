"""The real-time worker process: it owns the rig's drivers while a run keeps time.

Started by :class:`labrig.realtime.host.WorkerClient` as ``python -m labrig.realtime.worker FD``
(``FD``: its end of a socket pair to the host). It raises its own scheduling
(:func:`labrig.realtime.sched.make_realtime`), then either opens the rig's drivers from the
calibration (hardware, CAN amplifiers) or receives the simulator from the host at each run, and
serves the host's requests:

- ``run``: a single-point loop or a block acquisition; every tick's row goes into the shared
  ring (:mod:`labrig.realtime.ring`), published once per block; between blocks it applies the
  host's commands (``stop``, ``switch`` the controller at tick ``k``, ``excite`` from tick ``k``),
  and checks that the host is alive;
- ``call``: a driver request (``daq.stop``, ``amplifier.status``, traffic log start / stop...);
- ``close``: outputs zero, amplifiers off, drivers released, exit.

Fail-safe: on every way out of a run (end, safety trip, host command, error, SIGTERM, the host's
death) the outputs are zeroed and the amplifiers disabled before anything else happens. The host's
death is seen three ways: ``PR_SET_PDEATHSIG`` (SIGTERM from the kernel), the socket's EOF and
``getppid()`` changing, the last two checked once per block (10 ms by default) and every 20 ms
while idle. SIGINT is ignored: Ctrl-C is the host's to handle (it stops the run through the
socket).
"""

from __future__ import annotations

import gc
import os
import pickle
import signal
import sys
import time
import traceback
from collections import deque
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from drivers.base import DriverError, Timing, TimingMode
from labrig.realtime import ring as ringmod
from labrig.realtime.ring import SampleRing
from labrig.realtime.sched import make_realtime, set_parent_death_signal
from labrig.realtime.ticks import LoopPlan, Safety, Scaling, TickLoop, Tripped

IDLE_POLL_S = 0.02
#: Sleep margin of the simulated clock under SCHED_FIFO (s): wake-ups are then punctual.
FIFO_SLEEP_MARGIN_S = float(os.environ.get("LABRIG_FIFO_MARGIN_S", "1e-4"))


class HostGone(Exception):  # noqa: N818 - a reason to stop, not a user-facing error
    """The host process died or closed its end."""


class Terminated(BaseException):  # noqa: N818
    """SIGTERM (from a user, or the kernel when the host died)."""


def _on_sigterm(signum: int, frame: Any) -> None:
    raise Terminated()


class Worker:
    """The worker's state: the connection, the scheduling it got, the drivers it holds."""

    def __init__(self, conn: Connection, ppid: int) -> None:
        self.conn = conn
        self.ppid = ppid
        self.scheduling: dict[str, Any] = {}
        self.daq: Any = None
        self.amplifier: Any = None
        self.faults: deque | None = None
        self.opened: Any = None
        self.handover = False
        self._run_actuators: tuple[str, ...] = ()
        self.ring: SampleRing | None = None

    # -- life ----------------------------------------------------------------------------------
    def host_alive(self) -> bool:
        return os.getppid() == self.ppid

    def safe_stop(self, reason: int = 0) -> list[str]:
        """Outputs to 0 V, amplifier off; the errors as text (every step runs). During a run,
        the ring's header records when, why, and what the amplifier reports afterwards."""
        errors = []
        for part, action in (("daq", "stop"), ("amplifier", "disable")):
            obj = getattr(self, part)
            if obj is None:
                continue
            try:
                getattr(obj, action)()
            except Exception as exc:  # noqa: BLE001 - the other step must still run
                errors.append(f"{part}.{action}: {type(exc).__name__}: {exc}")
        ring = self.ring
        if ring is not None and ring.header is not None and reason:
            header = ring.header
            if header[ringmod.STATE] == ringmod.RUNNING:  # the first stop of the run counts
                header[ringmod.SAFE_NS] = time.monotonic_ns()
                header[ringmod.REASON] = reason
                enabled, output_uv = -1, -1
                try:
                    status = self.amplifier.status()
                    enabled = int(np.count_nonzero(status.enabled))
                    if status.output_v is not None:
                        output_uv = int(round(float(np.max(np.abs(status.output_v))) * 1e6))
                except Exception as exc:  # noqa: BLE001 - unknown, said as -1
                    errors.append(f"amplifier.status: {type(exc).__name__}: {exc}")
                header[ringmod.ENABLED_AFTER] = enabled
                header[ringmod.OUTPUT_UV_AFTER] = output_uv
                header[ringmod.STATE] = ringmod.SAFE_STOP_FAILED if errors else ringmod.SAFE
        return errors

    def serve(self) -> None:
        while True:
            if not self.host_alive():
                raise HostGone()
            try:
                if not self.conn.poll(IDLE_POLL_S):
                    continue
                raw = self.conn.recv_bytes()
            except (EOFError, OSError):
                raise HostGone() from None
            try:
                msg = pickle.loads(raw)
            except Exception as exc:  # noqa: BLE001 - e.g. a controller class it cannot import
                self.conn.send(("error", type(exc).__name__,
                                f"the worker could not read the request: {exc}", b""))
                continue
            kind = msg[0]
            if kind == "close":
                self.safe_stop()
                self.close_drivers()
                self.conn.send(("closed",))
                return
            if kind == "run":
                self.run(msg[1])
            elif kind == "call":
                self.call(msg[1], msg[2], msg[3])
            elif kind == "open":
                self.open(msg[1])
            else:
                self.conn.send(("error", "ValueError", f"unknown request {kind!r}", ""))

    def close_drivers(self) -> None:
        if self.opened is not None:
            try:
                self.opened.close()
            except Exception:  # noqa: BLE001 - closing on the way out
                pass
        self.opened = None

    # -- requests ------------------------------------------------------------------------------
    def open(self, spec: dict) -> None:
        """Open the drivers from the calibration (``spec``: path, backends, plant matrices)."""
        try:
            from labrig.calibration import load_calibration
            from labrig.realtime.opening import open_drivers

            cal = load_calibration(spec["calibration_path"])
            # every object of the imports moves to the permanent generation now, before a driver
            # thread (a CAN heartbeat) exists: the collection at each run's start then only
            # walks what was made since, instead of holding the interpreter for ~55 ms while
            # the heartbeat thread waits
            gc.collect()
            gc.freeze()
            opened = open_drivers(cal, spec["daq_backend"], spec["amp_backend"], spec["plant"])
        except BaseException as exc:  # noqa: BLE001 - reported to the host, which raises it
            self.conn.send(("error", type(exc).__name__, str(exc), _pickled(exc)))
            return
        self.opened, self.daq, self.amplifier = opened, opened.daq, opened.amplifier
        self.faults = opened.faults
        self._tune_clock()
        amp = self.amplifier
        self.conn.send(("ok", {"gains_v_per_v": np.asarray(amp.gain_v_per_v, float).tolist(),
                               "limits_v": np.asarray(amp.limits_v, float).tolist(),
                               "channels": list(amp.channels),
                               "log_format": getattr(amp, "log_format", None),
                               "traffic_logging": _traffic_logging(amp),
                               "daq_type": type(self.daq).__name__,
                               "amplifier_type": type(amp).__name__}))

    def _tune_clock(self, period_s: float | None = None) -> None:
        """Under SCHED_FIFO, let the simulated clock sleep up to a short margin before each
        tick (at most 40 % of a period): spinning through whole periods would use the core
        beyond the kernel's RT budget (95 %) and get the worker throttled for 50 ms."""
        if self.scheduling.get("policy") == "SCHED_FIFO" and hasattr(self.daq, "sleep_margin_s"):
            margin = FIFO_SLEEP_MARGIN_S
            if period_s:
                margin = min(margin, 0.4 * period_s)
            self.daq.sleep_margin_s = margin

    def call(self, path: str, args: tuple, kwargs: dict) -> None:
        """Call ``daq.X`` or ``amplifier.X`` (a dotted path below them); reply its value."""
        try:
            head, _, rest = path.partition(".")
            if head not in ("daq", "amplifier") or not rest:
                raise ValueError(f"a driver call names daq.<...> or amplifier.<...>, got {path!r}")
            target: Any = getattr(self, head)
            if target is None:
                raise DriverError(f"the worker holds no {head} (it is lent per run)")
            *parents, last = rest.split(".")
            for name in parents:
                target = getattr(target, name)
            value = getattr(target, last)
            if callable(value):
                value = value(*args, **kwargs)
            self.conn.send(("ok", _plain(value)))
        except BaseException as exc:  # noqa: BLE001 - reported to the host
            self.conn.send(("error", type(exc).__name__, str(exc), _pickled(exc)))

    def run(self, spec: dict) -> None:
        """One run; replies ``("done", info)`` (completed, stopped, tripped or failed)."""
        info: dict[str, Any] = {"status": "completed", "done": 0, "events": [],
                                "late_samples": 0, "stop_errors": []}
        ring = None
        try:
            if spec.get("drivers") is not None:  # the simulator, lent for this run
                self.daq, self.amplifier, self.faults = pickle.loads(spec["drivers"])
                self.handover = True
                self._tune_clock()
            ring = self.ring = SampleRing.attach(*spec["ring"])
            ring.header[ringmod.STATE] = ringmod.RUNNING
            self._run_actuators = tuple(spec["actuators"])
            if spec.get("controller") is not None:  # cloudpickled by the host
                spec["plan"].controller = pickle.loads(spec["controller"])
            if spec["kind"] == "loop":
                self._loop(spec, ring, info)
            else:
                self._block(spec, ring, info)
            reason = {"completed": 1, "tripped": 2, "stopped": 3}.get(info["status"], 4)
            info["stop_errors"] = self.safe_stop(reason)
        except Terminated:
            info["stop_errors"] = self.safe_stop(5)
            info.update(status="failed", error="the worker got SIGTERM")
            self._reply_done(info, ring)
            raise
        except HostGone:
            self.safe_stop(6)
            raise
        except BaseException as exc:  # noqa: BLE001 - the host raises it
            info["stop_errors"] = self.safe_stop(4)
            info.update(status="failed", error=f"{type(exc).__name__}: {exc}",
                        traceback=traceback.format_exc(), exception=_pickled(exc))
        self._reply_done(info, ring)

    def _reply_done(self, info: dict, ring: SampleRing | None) -> None:
        if self.handover and self.daq is not None:
            info["drivers"] = pickle.dumps((self.daq, self.amplifier, self.faults))
            self.daq = self.amplifier = self.faults = None
            self.handover = False
        if ring is not None:
            ring.close()
        self.ring = None
        try:
            self.conn.send(("done", info))
        except OSError:
            raise HostGone() from None

    # -- the loops -----------------------------------------------------------------------------
    def _start(self, timing: Timing, inputs: dict, outputs: dict) -> tuple[Any, Any]:
        reader, writer = self.daq.configure(timing, inputs, outputs)
        self.amplifier.enable()
        status = self.amplifier.status()
        if not status.ok:
            raise Tripped("amplifier_fault", f"amplifier reports {status.faults} at enable", 0)
        reader.clear_over_range()
        self.daq.start()
        return reader, writer

    def _between_blocks(self, tl: TickLoop | None, info: dict) -> bool:
        """Host alive? Commands? Returns False to stop the run."""
        if not self.host_alive():
            raise HostGone()
        try:
            while self.conn.poll():
                msg = self.conn.recv()
                if msg[0] == "stop":
                    info["status"] = "stopped"
                    return False
                if msg[0] == "switch" and tl is not None:
                    tl.schedule(int(msg[1]), msg[2])
                elif msg[0] == "excite" and tl is not None:
                    tl.set_excitation(int(msg[1]), np.asarray(msg[2], dtype=float))
        except (EOFError, OSError):
            raise HostGone() from None
        return True

    def _loop(self, spec: dict, ring: SampleRing, info: dict) -> None:
        plan: LoopPlan = spec["plan"]
        scaling: Scaling = spec["scaling"]
        n_s, n_a = len(scaling.inv_vpu), len(scaling.low)
        rows = ring.rows
        S, C = rows[:, :n_s], rows[:, n_s:n_s + n_a]
        L, M = rows[:, n_s + n_a], rows[:, n_s + n_a + 1]
        safety = Safety(self.amplifier, spec["actuators"], self.faults)
        ctl = plan.controller
        if ctl is not None:
            ctl.reset()
            if plan.switch_k is None or plan.switch_k > 0:
                ctl.switch_off()
        timing = Timing(TimingMode.SINGLE_POINT, plan.sample_rate_hz, None, spec["paced"])
        self._tune_clock(1.0 / plan.sample_rate_hz)
        n, block, cap = plan.n_samples, plan.block, ring.capacity
        done = 0
        gc.collect()
        gc.freeze()
        gc.disable()
        tl = None
        try:
            reader, writer = self._start(timing, spec["inputs"], spec["outputs"])
            tl = TickLoop(plan, scaling, safety, reader, writer, S, C, L, M)
            tl.start_clock(self.daq.clock_start_s or time.perf_counter())
            info["t_start_perf"] = tl.t0
            while done < n:
                stop = min(n, done + block)
                if stop - ring.read_count > cap:
                    raise OverflowError(
                        f"the host fell {done - ring.read_count} samples behind, more than the "
                        f"ring holds ({cap / plan.sample_rate_hz:.1f} s); the run was stopped")
                try:
                    tl.run_block(done, stop, done % cap)
                except Tripped as trip:
                    done = trip.tick + 1
                    ring.publish(done)
                    self._trip(trip, reader, info)
                    return
                except BaseException:
                    done = tl.done
                    ring.publish(done)  # the host gets every complete row
                    raise
                done = stop
                ring.publish(done)
                if not self._between_blocks(tl, info):
                    break
            info["late_samples"] = int(self.daq.late_samples)
        finally:
            info["stop_errors"] = self.safe_stop(_reason(info))
            gc.enable()
            gc.unfreeze()
            info["done"] = done
            if tl is not None:
                st = tl.stats
                info.update(compute_total_s=st.compute_total_s, compute_max_s=st.compute_max_s,
                            overruns=st.overruns, events=st.events)
            if ctl is not None:
                ctl.switch_off()

    def _trip(self, trip: Tripped, reader: Any, info: dict) -> None:
        """Outputs to zero first, then word the failure (names, the driver's fault report)."""
        info["stop_errors"] = self.safe_stop()
        try:
            found = Safety(self.amplifier, self._run_actuators, self.faults).check(
                reader, lambda: None)
        except Exception:  # noqa: BLE001 - the generic words below still say it tripped
            found = None
        kind, message = found or (trip.kind, trip.message)
        info.update(status="tripped", trip_kind=kind, trip_message=message, trip_tick=trip.tick)

    def _block(self, spec: dict, ring: SampleRing, info: dict) -> None:
        """A block acquisition: the commands (already clamped) go out ahead, blocks come in."""
        rate = float(spec["sample_rate_hz"])
        commands: np.ndarray = spec["commands"]
        scaling: Scaling = spec["scaling"]
        n, block, cap = commands.shape[0], int(spec["block"]), ring.capacity
        n_s, n_a = len(scaling.inv_vpu), len(scaling.low)
        rows = ring.rows
        scratch = np.empty((block, n_s))
        daq_v = commands * scaling.inv_gain
        period = 1.0 / rate
        timing = Timing(TimingMode.CONTINUOUS, rate, max(block, int(rate)), spec["paced"])
        safety = Safety(self.amplifier, spec["actuators"], self.faults)
        done = 0
        gc.collect()
        gc.freeze()
        gc.disable()
        try:
            reader, writer = self._start(timing, spec["inputs"], spec["outputs"])
            t0 = self.daq.clock_start_s or time.perf_counter()
            info["t_start_perf"] = t0
            writer.write(daq_v[:block])
            while done < n:
                stop = min(n, done + block)
                if stop - ring.read_count > cap:
                    raise OverflowError(
                        f"the host fell {done - ring.read_count} samples behind, more than the "
                        f"ring holds ({cap / rate:.1f} s); the run was stopped")
                ahead = min(n, stop + block)
                if stop < ahead:
                    writer.write(daq_v[stop:ahead])
                m = stop - done
                reader.read_into(scratch[:m])
                late = time.perf_counter() - (t0 + (stop - 1) * period)
                a = done % cap
                rows[a:a + m, :n_s] = scratch[:m] * scaling.inv_vpu
                rows[a:a + m, n_s:n_s + n_a] = commands[done:stop]
                rows[a:a + m, n_s + n_a] = late
                rows[a:a + m, n_s + n_a + 1] = 0.0
                done = stop
                ring.publish(done)
                found = safety.check(reader, self.safe_stop)
                if found is not None:
                    info["stop_errors"] = self.safe_stop()
                    info.update(status="tripped", trip_kind=found[0], trip_message=found[1],
                                trip_tick=done - 1)
                    return
                if not self._between_blocks(None, info):
                    break
            info["late_samples"] = int(self.daq.late_samples)
        finally:
            info["stop_errors"] = self.safe_stop(_reason(info))
            gc.enable()
            gc.unfreeze()
            info["done"] = done


def _reason(info: dict) -> int:
    """The REASON word for the way a run is ending (called in a ``finally``)."""
    exc = sys.exc_info()[1]
    if exc is None:
        return {"completed": 1, "tripped": 2, "stopped": 3}.get(info.get("status", ""), 4)
    if isinstance(exc, Terminated):
        return 5
    if isinstance(exc, HostGone):
        return 6
    return 4


def _traffic_logging(amp: Any) -> bool:
    from drivers.base import TrafficLogging

    return isinstance(amp, TrafficLogging)


def _plain(value: Any) -> Any:
    """A value the host can unpickle without the worker's objects (paths as text)."""
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value


def _pickled(exc: BaseException) -> bytes:
    from labrig.errors import ConfigError

    if isinstance(exc, ConfigError):  # its __init__ takes the parts, not the text
        try:
            return pickle.dumps(("ConfigError", exc.path, exc.key, exc.expected, exc.got))
        except Exception:  # noqa: BLE001 - an unpicklable value: the text below
            return b""
    try:
        return pickle.dumps(exc)
    except Exception:  # noqa: BLE001 - an unpicklable error travels as text only
        return b""


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``python -m labrig.realtime.worker FD [--priority P] [--cpus 1]``."""
    argv = sys.argv[1:] if argv is None else argv
    fd = int(argv[0])
    opts = dict(zip(argv[1::2], argv[2::2], strict=False))
    ppid = os.getppid()
    for entry in reversed(os.environ.get("LABRIG_WORKER_PATH", "").split(os.pathsep)):
        if entry and entry not in sys.path:  # the host's import path, as spawn passes it
            sys.path.insert(0, entry)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _on_sigterm)
    if opts.get("--pdeathsig", "1") == "1":
        set_parent_death_signal(signal.SIGTERM)
    conn = Connection(fd)
    worker = Worker(conn, ppid)
    if os.getppid() != ppid or ppid == 1:
        return 3
    cpus = [int(c) for c in opts["--cpus"].split(",")] if opts.get("--cpus") else None
    worker.scheduling = make_realtime(int(opts.get("--priority", "50")), cpus)
    worker.scheduling["pid"] = os.getpid()
    try:
        conn.send(("ready", worker.scheduling))
        worker.serve()
    except (HostGone, Terminated):
        worker.safe_stop()
        worker.close_drivers()
        sys.stdout.flush()
        os._exit(2)  # at once: the interpreter's teardown is no part of the fail-safe
    finally:
        worker.safe_stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
