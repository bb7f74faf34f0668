"""A rig opened from its calibration file: channels by logical name, volts at the patches, safety.

``Rig.open("beam")`` validates ``calibrations/beam.toml``, opens the DAQ and amplifier backends it
names (or the simulator, ``backend="sim"``), and gives:

- channels by logical name (``rig.actuators``, ``rig.sensors``), commands in volts at the patches
  (the amplifier gain is divided out before the DAQ), readings in the sensors' units (the front
  end's pass-band gain and the sensitivity are divided out);
- safety: every command is clamped to the calibration's ``limits_v`` (counted, and reported to the
  sinks as a ``"clamp"`` event); a sensor over-range or an amplifier fault stops the run with the
  outputs at zero and raises :class:`labrig.errors.SafetyError`; leaving the ``with`` block, by any
  path, zeroes the outputs and disables the amplifiers;
- every acquired block goes to every sink of ``rig.sinks`` (streams ``"sensors"`` and
  ``"actuators"``);
- runs: :class:`labrig.experiment.Experiment` calls :meth:`Rig.begin_run` when a run starts (a
  fresh clock, stream names, counters and events; the CAN bus traffic log next to the run file
  when the amplifier asks for one) and :meth:`Rig.end_run` when it ends.
"""

from __future__ import annotations

import math
import os
import pickle
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import control
import numpy as np

from drivers.base import Amplifier, Daq, DriverError, Timing, TimingMode, TrafficLogging
from labrig.calibration import Calibration, Sensor, find_calibration, load_calibration
from labrig.errors import ConfigError, LabrigError, SafetyError
from labrig.realtime.opening import (
    FAULT_HOOK_BACKENDS,
    channel_specs,
    load_backend,
    needs_plant,
    open_drivers,
)
from labrig.realtime.ticks import (
    Lateness,
    Safety,
    Scaling,
    fault_names,
    lateness_stats,
    mask_counts,
)
from labrig.sink import Sink, TimingSink

if TYPE_CHECKING:
    from labrig.realtime.host import WorkerClient

DEFAULT_BLOCK_S = 0.1
ENGINES = ("auto", "inprocess", "worker")
ENGINE_ENV = "LABRIG_ENGINE"

__all__ = ["Acquisition", "DEFAULT_BLOCK_S", "ENGINES", "FAULT_HOOK_BACKENDS", "Rig",
           "fault_names", "rig_plant", "sensor_front_end"]


def sensor_front_end(sensor: Sensor) -> control.StateSpace:
    """The sensor's front end as a continuous model: open-circuit patch volts (times the
    sensitivity) in, DAQ volts out; ``g tau s / (tau s + 1)`` with the front end's gain ``g``.

    Example:
        >>> from labrig.calibration import FrontEnd
        >>> s = Sensor("s", "ai0", (-10.0, 10.0), FrontEnd("voltage", 50e-9, 1e6))
        >>> round(abs(complex(sensor_front_end(s)(2j * np.pi * 3.183))), 3)
        0.707
    """
    fe = sensor.front_end
    tau = fe.time_constant_s
    g = fe.gain_v_per_v * sensor.sensitivity_v_per_unit
    return control.ss([[-1.0 / tau]], [[1.0 / tau]], [[-g]], [[g]],
                      inputs=[sensor.name], outputs=[sensor.name])


def _series_front_ends(plant: control.StateSpace, sensors: Sequence[Sensor],
                       normalise: bool) -> control.StateSpace:
    """``plant`` followed by each sensor's front end (divided by its pass-band gain if
    ``normalise``); names are kept."""
    blocks = []
    for s in sensors:
        fe = sensor_front_end(s)
        if normalise:
            fe = fe * (1.0 / s.volts_per_unit)
        if plant.dt:
            fe = control.c2d(fe, plant.dt, "zoh")
        blocks.append(fe)
    fe_all = control.append(*blocks)
    out = control.series(plant, fe_all)
    return control.ss(out.A, out.B, out.C, out.D, plant.dt, inputs=plant.input_labels,
                      outputs=plant.output_labels, name=plant.name)


@dataclass
class Acquisition:
    """What an acquisition or a control loop returned (one type for both; ``LoopResult`` in
    :mod:`labrig.loop` is this class).

    ``sensors`` (shape ``(n, sensors)``) in the sensors' units; ``actuators`` (shape
    ``(n, actuators)``) in volts at the patches as commanded after clamping (in a loop: the
    command computed at tick ``k``); ``t0_s`` is the rig's clock at the first sample.
    ``late_samples``: samples the DAQ counted late; ``overruns``, ``compute_us_mean`` and
    ``compute_us_max``: a loop's iterations longer than a period and its compute time (from the
    sample's arrival to the write); ``switch_on_s``: when a loop's controller was switched on;
    ``lateness``: per-tick lateness (:class:`labrig.realtime.ticks.Lateness`) of a paced or
    hardware-timed run, else ``None``, and ``lateness_s`` the tick by tick values (s);
    ``worker``: the real-time worker's scheduling when the run ran there, else ``None``.
    """

    sample_rate_hz: float
    t0_s: float
    sensors: np.ndarray
    actuators: np.ndarray
    sensor_names: tuple[str, ...]
    actuator_names: tuple[str, ...]
    sensor_units: tuple[str, ...]
    clamped: dict[str, int] = field(default_factory=dict)
    late_samples: int = 0
    streams: tuple[str, str] = ("sensors", "actuators")
    overruns: int = 0
    compute_us_mean: float = 0.0
    compute_us_max: float = 0.0
    switch_on_s: float | None = None
    lateness: Lateness | None = None
    worker: dict[str, Any] | None = None
    lateness_s: np.ndarray | None = None

    @property
    def n_samples(self) -> int:
        """Number of samples (ticks) run."""
        return self.sensors.shape[0]

    @property
    def t_s(self) -> np.ndarray:
        """Sample times (s), shape ``(n,)``."""
        return self.t0_s + np.arange(self.sensors.shape[0]) / self.sample_rate_hz

    def sensor(self, name: str) -> np.ndarray:
        """One sensor's samples, shape ``(n,)``."""
        return self.sensors[:, self.sensor_names.index(name)]

    def actuator(self, name: str) -> np.ndarray:
        """One actuator's commanded patch voltage, shape ``(n,)``."""
        return self.actuators[:, self.actuator_names.index(name)]

    def summary(self) -> list[dict[str, Any]]:
        """Per channel: name, kind, unit, mean, rms, min, max (and clamped count, actuators)."""
        rows = []
        for kind, names, units, data in (
            ("sensor", self.sensor_names, self.sensor_units, self.sensors),
            ("actuator", self.actuator_names, ("V",) * len(self.actuator_names), self.actuators),
        ):
            for j, name in enumerate(names):
                col = data[:, j]
                rows.append({
                    "name": name, "kind": kind, "unit": units[j],
                    "mean": float(col.mean()) if col.size else math.nan,
                    "rms": float(np.sqrt(np.mean(col**2))) if col.size else math.nan,
                    "min": float(col.min()) if col.size else math.nan,
                    "max": float(col.max()) if col.size else math.nan,
                    "clamped": self.clamped.get(name, 0) if kind == "actuator" else None,
                })
        return rows


def _matrices(plant: control.StateSpace | None) -> dict[str, Any] | None:
    """A plant as plain matrices (what the worker's simulated DAQ takes)."""
    if plant is None:
        return None
    return {"a": np.asarray(plant.A), "b": np.asarray(plant.B), "c": np.asarray(plant.C),
            "d": np.asarray(plant.D), "dt": float(plant.dt or 0.0)}


class Rig:
    """An opened rig. Use :meth:`Rig.open`; attributes:

    ``calibration``, ``name``, ``backend`` (the DAQ backend's name), ``actuators`` and ``sensors``
    (logical names in column order), ``sensor_units``, ``sample_rate_hz`` (default rate),
    ``gains_v_per_v`` (shape ``(actuators,)``), ``limits_v`` (shape ``(actuators, 2)``, V at the
    patches), ``sensor_volts_per_unit`` (shape ``(sensors,)``), ``scaling`` (the three as a
    :class:`labrig.realtime.ticks.Scaling`, which also clamps), ``plant`` (the simulated plant in
    calibrated units, or ``None`` on hardware), ``daq``, ``amplifier``, ``sinks`` (a list),
    ``engine`` (where runs keep time, see :meth:`open`), ``time_s`` (the rig's clock: seconds of
    samples run since opening, or since the experiment set it), ``clamped_samples`` (commands
    clamped so far), ``events`` (every ``(t, kind, message)``); the last three, and the stream
    names, start again at each :meth:`begin_run`.

    Example:
        >>> with Rig.open("beam") as rig:
        ...     acq = rig.acquire(0.1, excitation={"act2": np.full(500, 10.0)})
        >>> acq.sensors.shape, float(acq.actuator("act2").max())
        ((500, 1), 10.0)
    """

    def __init__(self, calibration: Calibration, daq: Daq, amplifier: Amplifier, backend: str,
                 plant: control.StateSpace | None, amplifier_faults: deque | None = None, *,
                 engine: str = "inprocess", worker: WorkerClient | None = None,
                 realtime: dict[str, Any] | None = None):
        cal = calibration
        self.calibration = cal
        self.name = cal.name
        self.backend = backend
        self.actuators = tuple(cal.actuators)
        self.sensors = tuple(cal.sensors)
        self.sensor_units = tuple(s.unit for s in cal.sensors.values())
        self.sample_rate_hz = cal.sample_rate_hz
        self.gains_v_per_v = np.array([a.gain_v_per_v for a in cal.actuators.values()])
        self.limits_v = np.array([a.limits_v for a in cal.actuators.values()])
        self.sensor_volts_per_unit = np.array([s.volts_per_unit for s in cal.sensors.values()])
        self.scaling = Scaling(self.sensor_volts_per_unit, self.gains_v_per_v, self.limits_v)
        self.plant = plant
        self.daq = daq
        self.amplifier = amplifier
        self.sinks: list[Sink] = []
        self.time_s = 0.0
        self.clamped_samples = 0
        self.events: list[tuple[float, str, str]] = []
        self.engine = engine
        self._inputs, self._outputs = channel_specs(cal)
        self._stream_names: set[str] = set()
        self._closed = False
        # Fault events the amplifier's own thread reported through its on_fault hook (deque
        # append and popleft are thread-safe); recorded and acted on from the rig's thread.
        self._amplifier_faults: deque | None = amplifier_faults
        self._traffic_log: Path | None = None
        self._worker = worker
        self._realtime = dict(realtime or {})

    # -- opening -------------------------------------------------------------------------------
    @classmethod
    def open(cls, path_or_name: str | os.PathLike, backend: str | None = None, *,
             engine: str | None = None, priority: int = 50,
             cpus: list[int] | None = None) -> Rig:
        """Open the rig of a calibration file or rig name (``"beam"`` finds ``beam.toml`` in
        ``$LABRIG_CALIBRATIONS`` or the repository's ``calibrations/``).

        Parameters
        ----------
        path_or_name : str or path
            Calibration file or rig name.
        backend : str, optional
            Overrides the calibration's DAQ backend; ``"sim"`` simulates the whole rig (DAQ and
            amplifier), any other name keeps the calibration's amplifier backend.
        engine : {"auto", "inprocess", "worker"}, optional
            Where runs keep time (default ``$LABRIG_ENGINE``, else ``"auto"``). ``"worker"``: the
            drivers are opened in a real-time worker process (:mod:`labrig.realtime`) and every
            run goes through it; ``"inprocess"``: everything in this process (the design before
            the worker, kept as the benchmark's anchor); ``"auto"``: ``"worker"`` when a part
            is hardware or a CAN amplifier, and for a simulated rig: fast runs in this process,
            paced runs in the worker (the simulator is lent to it for the run).
        priority : int
            The worker's ``SCHED_FIFO`` priority (0: none, nice -10 instead).
        cpus : list of int, optional
            CPUs the worker runs on (default: any).

        Returns
        -------
        Rig

        Raises
        ------
        ConfigError
            A bad calibration, backend or engine name.
        """
        engine = engine or os.environ.get(ENGINE_ENV) or "auto"
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
        cal = load_calibration(find_calibration(path_or_name))
        daq_name = backend or cal.daq.backend
        amp_name = "sim" if backend == "sim" else cal.amplifier.backend
        load_backend(amp_name, cal, "amplifier.backend")
        plant = rig_plant(cal) if needs_plant(cal, daq_name) else None
        daq_plant = (None if plant is None else
                     _series_front_ends(plant, list(cal.sensors.values()), False))
        if engine == "auto":
            engine = "lend" if daq_name == "sim" and amp_name == "sim" else "worker"
        realtime = {"priority": priority, "cpus": cpus}
        if engine == "worker":
            from labrig.realtime.host import WorkerAmplifier, WorkerClient, WorkerDaq

            client = WorkerClient(priority, cpus)
            try:
                info = client.open_drivers({"calibration_path": str(cal.path),
                                            "daq_backend": daq_name, "amp_backend": amp_name,
                                            "plant": _matrices(daq_plant)})
            except BaseException:
                client.close()
                raise
            return cls(cal, WorkerDaq(client, info), WorkerAmplifier(client, info), daq_name,
                       plant, None, engine="worker", worker=client, realtime=realtime)
        opened = open_drivers(cal, daq_name, amp_name, daq_plant)
        return cls(cal, opened.daq, opened.amplifier, daq_name, plant, opened.faults,
                   engine=engine, realtime=realtime)

    @property
    def calibration_path(self) -> str:
        """The calibration file's path (recorded in run files)."""
        return str(self.calibration.path)

    @property
    def calibration_text(self) -> str:
        """The calibration file verbatim."""
        return self.calibration.text

    # -- the real-time worker ------------------------------------------------------------------
    def uses_worker(self, paced: bool) -> bool:
        """Whether a run (``paced`` or not) goes through the real-time worker."""
        return self.engine == "worker" or (self.engine == "lend" and paced)

    def worker(self) -> WorkerClient:
        """The rig's real-time worker, started on first use (``engine="auto"`` on the
        simulator); call it early to overlap its start with other work."""
        if self._closed:
            raise LabrigError(f"rig {self.name!r} is closed")
        if self.engine == "inprocess":
            raise LabrigError(f"rig {self.name!r} was opened with engine='inprocess'")
        if self._worker is None or not self._worker.alive:
            if self.engine == "worker" and self._worker is not None:
                raise LabrigError(f"rig {self.name!r}: its real-time worker has died; open the "
                                  "rig again")
            from labrig.realtime.host import WorkerClient

            self._worker = WorkerClient(self._realtime.get("priority", 50),
                                        self._realtime.get("cpus"))
        return self._worker

    def run_on_worker(self, spec: dict[str, Any], n: int, rate: float, t0: float,
                      streams: tuple[str, str], progress: Callable[[int, int], None] | None,
                      on_start: Callable[[Any], None] | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Run ``spec`` (a worker run: ``"loop"`` or ``"block"``) and drain it into the sinks.

        Returns ``(sensors, commands, lateness_s, clamp_masks, info)`` of the samples received.
        Every row the worker published reaches the sinks, also when the run ends by a trip,
        Ctrl-C, SIGTERM, an error or the worker's death (then raised: :class:`SafetyError`,
        :class:`KeyboardInterrupt`, the worker's error, ``WorkerDied``). ``on_start`` gets the
        :class:`labrig.realtime.host.WorkerRun` (commands at ticks) once it started.
        """
        from labrig.realtime.host import STOP_TIMEOUT_S, ignore_sigint_while, ring_capacity
        from labrig.realtime.ring import SampleRing

        client = self.worker()
        n_s, n_a = len(self.sensors), len(self.actuators)
        width = n_s + n_a + 2
        ring = SampleRing.create(ring_capacity(n, int(spec["block"]), rate), width)
        rows = np.empty((n, width))
        sensors = np.empty((n, n_s))
        commands = np.empty((n, n_a))
        spec = dict(spec, inputs=self._inputs, outputs=self._outputs, scaling=self.scaling,
                    actuators=self.actuators, sample_rate_hz=rate)
        if self.engine == "lend":
            spec["drivers"] = pickle.dumps((self.daq, self.amplifier, self._amplifier_faults))
        received = 0

        def on_rows(a: int, b: int) -> None:
            nonlocal received
            sensors[a:b] = rows[a:b, :n_s]
            commands[a:b] = rows[a:b, n_s:n_s + n_a]
            received = b
            self.time_s = t0 + b / rate
            self.write_streams(streams, sensors[a:b], commands[a:b])
            masks = rows[a:b, -1]
            if masks.any():
                self.report_clamps(mask_counts(masks, n_a), t0 + a / rate)
            if progress is not None:
                progress(b, n)

        run = None
        try:
            run = client.start_run(spec, ring)
            if on_start is not None:
                on_start(run)
            while not run.drain(rows, 0.01, on_rows):
                pass
        except BaseException:
            if run is not None and not run.finished and client.alive:
                run.stop()

                def finish() -> None:
                    deadline = time.monotonic() + STOP_TIMEOUT_S
                    quiet = _quietly(on_rows)
                    try:
                        while not run.drain(rows, 0.01, quiet):
                            if time.monotonic() > deadline:
                                client.process.kill()
                                break
                    except LabrigError:
                        pass

                ignore_sigint_while(finish)
            raise
        finally:
            ring.close()
            ring.unlink()
            info = run.info if run is not None and run.info is not None else {}
            if "drivers" in info:
                self.daq, self.amplifier, self._amplifier_faults = pickle.loads(info["drivers"])
            self.time_s = t0 + received / rate
        info["worker"] = dict(client.scheduling)
        return (sensors[:received], commands[:received], rows[:received, -2].copy(),
                rows[:received, -1].copy(), info)

    def worker_outcome(self, info: dict[str, Any], t0: float, rate: float) -> None:
        """Record what the worker reported (events at their ticks) and raise what ended the
        run: a trip as :class:`SafetyError`, an error as it was raised in the worker."""
        for k, kind, message in info.get("events", ()):
            self.event(kind, message, t0 + k / rate)
        if hasattr(self.daq, "last_late_samples"):
            self.daq.last_late_samples = int(info.get("late_samples", 0))
        status = info.get("status")
        if status == "tripped":
            t = t0 + (int(info["trip_tick"]) + 1) / rate
            message = info["trip_message"]
            self.event(info["trip_kind"], message + "; outputs zeroed, amplifier disabled", t)
            raise SafetyError(f"rig {self.name!r}: {message} at t = {t:.4f} s; the run was "
                              "stopped with the outputs at zero and the amplifier disabled")
        if status == "failed":
            from labrig.realtime.host import _worker_error

            blob = info.get("exception", b"")
            raise _worker_error(("error", "error", info.get("error", ""), blob))
        if info.get("stop_errors"):
            raise LabrigError(f"rig {self.name!r}: while stopping safely: "
                              f"{info['stop_errors'][0]}")

    # -- runs ----------------------------------------------------------------------------------
    def begin_run(self, run_path: str | os.PathLike | None = None) -> None:
        """Start a new run (``labrig.experiment.Experiment`` calls it): the clock back to 0, the
        stream names free again (the run's streams are ``sensors`` and ``actuators``), the clamp
        counter and the event list emptied. With ``run_path`` (the run file) and an amplifier
        that logs its bus traffic (:class:`drivers.base.TrafficLogging`) and whose settings ask
        for a log (``log_format``, e.g. ``[amplifier.canamp] log = "blf"``), the CAN bus
        traffic is logged next to the run file until :meth:`end_run`.

        Example:
            >>> with Rig.open("beam") as rig:
            ...     _ = rig.acquire(0.01)
            ...     rig.begin_run()
            ...     rig.time_s, rig.open_streams(5000.0, 0.0)
            (0.0, ('sensors', 'actuators'))
        """
        if self._closed:
            raise LabrigError(f"rig {self.name!r} is closed")
        amp = self.amplifier
        if self._traffic_log is not None and isinstance(amp, TrafficLogging):
            self._traffic_log = None  # a run begun by hand and never ended
            amp.stop_traffic_log()
        self._stream_names.clear()
        self.time_s = 0.0
        self.clamped_samples = 0
        self.events = []
        fmt = amp.log_format if isinstance(amp, TrafficLogging) else None
        if run_path is not None and fmt:
            self._traffic_log = Path(amp.log_traffic(run_path, fmt))

    def end_run(self) -> Path | None:
        """End the run begun by :meth:`begin_run`: record an amplifier fault reported since the
        last safety check, stop the traffic log and record its file name as a
        ``"can_traffic_log"`` event. Returns the log's path (``None`` without a log). Runs after
        the outputs were zeroed, so the log holds the final disable; never raises for the log.

        Example:
            >>> with Rig.open("beam") as rig:  # the simulated amplifier keeps no CAN log
            ...     rig.begin_run(); rig.end_run() is None
            True
        """
        for message in self.safety.take_fault_messages():
            self.event("amplifier_fault", message + " (after the run's last safety check)")
        path, self._traffic_log = self._traffic_log, None
        amp = self.amplifier
        if path is None or not isinstance(amp, TrafficLogging):
            return None
        error = ""
        try:
            amp.stop_traffic_log()
        except Exception as exc:  # the run file still has to say where the log is
            error = f"; stopping it failed: {type(exc).__name__}: {exc}"
        log = amp.last_traffic_log
        frames = getattr(log, "frames", None) if getattr(log, "path", None) == path else None
        count = "" if frames is None else f", {frames} frames"
        failed = getattr(log, "error", None)
        if failed is not None:
            error += f"; the writer failed: {failed}"
        self.event("can_traffic_log", f"CAN bus traffic of the run in {path.name} "
                                      f"({path.suffix.lstrip('.')}{count}){error}")
        return path

    # -- model ---------------------------------------------------------------------------------
    @property
    def measured_plant(self) -> control.StateSpace | None:
        """The simulated plant as the readings see it: ``plant`` followed by each sensor's front
        end divided by its pass-band gain (so readings and model share units), or ``None``."""
        if self.plant is None:
            return None
        return _series_front_ends(self.plant, list(self.calibration.sensors.values()), True)

    # -- events, sinks -------------------------------------------------------------------------
    def event(self, kind: str, message: str = "", t: float | None = None) -> None:
        """Record an event at rig time ``t`` (default: now on the rig's clock) in every sink."""
        t = self.time_s if t is None else t
        self.events.append((t, kind, message))
        for sink in self.sinks:
            sink.event(t, kind, message)

    def open_streams(self, sample_rate_hz: float, t0_s: float,
                     names: tuple[str, str] = ("sensors", "actuators")) -> tuple[str, str]:
        """Declare the sensor and actuator streams in every sink; a name already used by this rig
        gets a suffix (``sensors_2``). Returns the names used."""
        used = []
        for base in names:
            name, k = base, 1
            while name in self._stream_names:
                k += 1
                name = f"{base}_{k}"
            self._stream_names.add(name)
            used.append(name)
        for sink in self.sinks:
            sink.open_stream(used[0], self.sensors, self.sensor_units, sample_rate_hz, t0_s)
            sink.open_stream(used[1], self.actuators, ("V",) * len(self.actuators),
                             sample_rate_hz, t0_s)
        return used[0], used[1]

    def write_streams(self, streams: tuple[str, str], sensors: np.ndarray,
                      actuators: np.ndarray) -> None:
        """Send one block of readings and commands to every sink."""
        for sink in self.sinks:
            sink.write_block(streams[0], sensors)
            sink.write_block(streams[1], actuators)

    def record_timing(self, stream: str, lateness: Lateness,
                      worker: Mapping[str, Any] | None) -> None:
        """Give a run's per-tick lateness (and the worker's scheduling) to every sink that keeps
        it (:class:`labrig.sink.TimingSink`: the run file)."""
        for sink in self.sinks:
            if isinstance(sink, TimingSink):
                sink.timing(stream, lateness.as_dict(), lateness.counts, lateness.edges_s,
                            dict(worker or {}))

    # -- safety --------------------------------------------------------------------------------
    @property
    def safety(self) -> Safety:
        """The safety checks on this rig's amplifier (and its fault hook's reports)."""
        return Safety(self.amplifier, self.actuators, self._amplifier_faults)

    def clamp(self, commands_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clamp patch voltages (shape ``(n, actuators)`` or ``(actuators,)``) to ``limits_v``;
        returns the clamped copy and the number of clamped values per actuator."""
        return self.scaling.clamp(commands_v)

    def report_clamps(self, counts: np.ndarray, t: float | None = None) -> None:
        """Count clamped values and emit one ``"clamp"`` event naming the actuators."""
        total = int(np.sum(counts))
        if total == 0:
            return
        self.clamped_samples += total
        which = ", ".join(f"{self.actuators[i]} x{int(c)}" for i, c in enumerate(counts) if c)
        self.event("clamp", f"commands clamped to the calibration's limits_v: {which}", t)

    def check_safety(self, reader: Any, t: float | None = None) -> None:
        """Stop the run (outputs zero, amplifiers off) and raise SafetyError on an over-range or
        an amplifier fault (in its status, or reported by its ``on_fault`` hook)."""
        found = self.safety.check(reader, self.safe_stop)
        if found is not None:
            self._trip(found[0], found[1], t)

    def _trip(self, kind: str, message: str, t: float | None) -> None:
        self.safe_stop()
        self.event(kind, message + "; outputs zeroed, amplifier disabled", t)
        when = self.time_s if t is None else t
        raise SafetyError(f"rig {self.name!r}: {message} at t = {when:.4f} s; the run was "
                          "stopped with the outputs at zero and the amplifier disabled")

    def safe_stop(self) -> None:
        """Drive every output to 0 V, stop the clock and disable the amplifiers (idempotent)."""
        errors = []
        for action in (self.daq.stop, self.amplifier.disable):
            try:
                action()
            except Exception as exc:  # keep going: the other action must still run
                errors.append(exc)
        if errors:
            raise LabrigError(f"rig {self.name!r}: while stopping safely: {errors[0]}")

    # -- running -------------------------------------------------------------------------------
    def start(self, mode: TimingMode, sample_rate_hz: float | None = None, *,
              paced: bool = False, samples_per_channel: int | None = None) -> tuple[Any, Any]:
        """Configure the DAQ for ``mode`` with every channel, enable the amplifier, start the
        clock, in this process. Returns the driver's ``(reader, writer)`` (DAQ volts, in the
        rig's column order). Callers end with :meth:`safe_stop`; :meth:`acquire` and
        ``labrig.loop`` do both. Not available when the drivers live in the worker."""
        if self._closed:
            raise LabrigError(f"rig {self.name!r} is closed")
        if self.engine == "worker":
            raise LabrigError(f"rig {self.name!r}: its drivers are open in the real-time "
                              "worker; run through Rig.acquire or labrig.loop.run_loop")
        rate = float(sample_rate_hz or self.sample_rate_hz)
        timing = Timing(mode, rate, samples_per_channel, paced)
        try:
            reader, writer = self.daq.configure(timing, self._inputs, self._outputs)
            self.amplifier.enable()
            status = self.amplifier.status()
            if not status.ok:
                self._trip("amplifier_fault", f"amplifier reports {status.faults} at enable", None)
            reader.clear_over_range()
            self.daq.start()
        except DriverError as exc:
            self.safe_stop()
            for message in self.safety.take_fault_messages():
                self.event("amplifier_fault", message)
            raise LabrigError(f"rig {self.name!r}: {exc}") from exc
        except BaseException:
            self.safe_stop()
            raise
        return reader, writer

    def excitation_array(self, excitation: Mapping[str, np.ndarray] | np.ndarray | None,
                         n: int) -> np.ndarray:
        """Patch voltages ``(n, actuators)`` from a dict ``{actuator: (n,) array}`` (missing
        actuators at 0 V) or an ``(n, actuators)`` array."""
        out = np.zeros((n, len(self.actuators)))
        if excitation is None:
            return out
        if isinstance(excitation, Mapping):
            for name, values in excitation.items():
                if name not in self.actuators:
                    raise ValueError(f"excitation: {name!r} is not an actuator of rig "
                                     f"{self.name!r} ({', '.join(self.actuators)})")
                values = np.asarray(values, dtype=float).reshape(-1)
                if values.shape[0] != n:
                    raise ValueError(f"excitation[{name!r}] has {values.shape[0]} samples, "
                                     f"expected {n}")
                out[:, self.actuators.index(name)] = values
        else:
            arr = np.asarray(excitation, dtype=float)
            if arr.shape != out.shape:
                raise ValueError(f"excitation must have shape {out.shape}, got {arr.shape}")
            out[:] = arr
        if not np.all(np.isfinite(out)):
            raise ValueError("excitation must be finite")
        return out

    def acquire(
        self,
        duration_s: float | None = None,
        *,
        excitation: Mapping[str, np.ndarray] | np.ndarray | None = None,
        n_samples: int | None = None,
        sample_rate_hz: float | None = None,
        paced: bool = False,
        block_s: float = DEFAULT_BLOCK_S,
        progress: Callable[[int, int], None] | None = None,
        streams: tuple[str, str] = ("sensors", "actuators"),
    ) -> Acquisition:
        """Drive ``excitation`` (V at the patches, clamped to ``limits_v``) and record every sensor
        for ``duration_s`` seconds (or ``n_samples``) in block mode; outputs zeroed at the end.

        Blocks of ``block_s`` seconds go to the sinks; safety is checked after each block.
        ``progress(done, total)`` is called after each block. A paced run (and every run of a
        rig whose drivers live in the worker) runs in the real-time worker. See the class
        example.
        """
        rate = float(sample_rate_hz or self.sample_rate_hz)
        if n_samples is None:
            if duration_s is None or not duration_s > 0:
                raise ValueError(f"duration_s must be a positive number of seconds, got "
                                 f"{duration_s!r}")
            n_samples = int(round(duration_s * rate))
        if n_samples <= 0:
            raise ValueError(f"n_samples must be positive, got {n_samples}")
        if self._closed:
            raise LabrigError(f"rig {self.name!r} is closed")
        commands, counts = self.clamp(self.excitation_array(excitation, n_samples))
        block = max(1, min(n_samples, int(round(block_s * rate))))
        t0 = self.time_s
        stream_names = self.open_streams(rate, t0, streams)
        if counts.any():
            self.report_clamps(counts, t0)
        clamped = {a: int(c) for a, c in zip(self.actuators, counts, strict=True)}
        if self.uses_worker(paced):
            sensors, sent, lateness, _, info = self.run_on_worker(
                {"kind": "block", "commands": commands, "block": block, "paced": paced},
                n_samples, rate, t0, stream_names, progress)
            self.worker_outcome(info, t0, rate)
            late = int(info.get("late_samples", 0))
            if late:
                self.event("late_samples", f"{late} samples were read late", self.time_s)
            stats = lateness_stats(lateness, 1.0 / rate, max(block, int(rate)) / rate)
            self.record_timing(stream_names[0], stats, info["worker"])
            return Acquisition(rate, t0, sensors, sent, self.sensors, self.actuators,
                               self.sensor_units, clamped, late, stream_names,
                               lateness=stats, worker=info["worker"], lateness_s=lateness)
        sensors = np.empty((n_samples, len(self.sensors)))
        scale = 1.0 / self.sensor_volts_per_unit
        daq_v = commands / self.gains_v_per_v
        reader, writer = self.start(TimingMode.CONTINUOUS, rate, paced=paced,
                                    samples_per_channel=max(block, int(rate)))
        measure = paced or self.backend != "sim"
        lateness = np.zeros(n_samples) if measure else None
        t_clock = self.daq.clock_start_s or time.perf_counter()
        done = 0
        try:
            writer.write(daq_v[:block])
            while done < n_samples:
                stop = min(n_samples, done + block)
                ahead = min(n_samples, stop + block)
                if stop < ahead:
                    writer.write(daq_v[stop:ahead])
                reader.read_into(sensors[done:stop])
                if lateness is not None:
                    lateness[done:stop] = time.perf_counter() - (t_clock + (stop - 1) / rate)
                sensors[done:stop] *= scale
                self.write_streams(stream_names, sensors[done:stop], commands[done:stop])
                done = stop
                self.time_s = t0 + done / rate
                self.check_safety(reader, self.time_s)
                if progress is not None:
                    progress(done, n_samples)
            late = int(self.daq.late_samples)
        finally:
            self.time_s = t0 + done / rate
            self.safe_stop()
        if late:
            self.event("late_samples", f"{late} samples were read late", self.time_s)
        stats = None
        if lateness is not None:
            stats = lateness_stats(lateness, 1.0 / rate, max(block, int(rate)) / rate)
            self.record_timing(stream_names[0], stats, None)
        return Acquisition(rate, t0, sensors, commands, self.sensors, self.actuators,
                           self.sensor_units, clamped, late, stream_names, lateness=stats,
                           lateness_s=lateness)

    # -- closing -------------------------------------------------------------------------------
    def close(self) -> None:
        """Zero the outputs, disable the amplifiers and release the devices (idempotent); stop
        the real-time worker."""
        if self._closed:
            return
        self._closed = True
        try:
            if self.engine == "worker":
                if self._worker is not None:
                    self._worker.close()
                return
            try:
                self.safe_stop()
            finally:
                for part in (self.amplifier, self.daq):
                    part.close()
        finally:
            if self._worker is not None:
                self._worker.close()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"<Rig {self.name!r} backend={self.backend!r} engine={self.engine!r} "
                f"actuators={list(self.actuators)} sensors={list(self.sensors)}>")


def _quietly(fn: Callable[[int, int], None]) -> Callable[[int, int], None]:
    """``fn`` with its errors swallowed (the last rows of a run already ending on an error)."""
    def call(a: int, b: int) -> None:
        try:
            fn(a, b)
        except Exception:  # noqa: BLE001 - the first error is the one raised
            pass
    return call


def rig_plant(cal: Calibration) -> control.StateSpace:
    """The simulator's plant for a calibration (``[plant] source``), in calibrated units, with
    inputs reordered to the actuators (then any force inputs) and outputs to the sensors."""
    src = cal.plant
    if src.source == "placeholder":
        from labrig.placeholder import placeholder_plant

        model = placeholder_plant(cal.name, cal.path)
        key = "plant.source"
    elif src.source == "file":
        from labrig.modelfile import load_statespace

        model = load_statespace(cal.resolve(src.model))
        key = "plant.model"
    else:
        try:
            from labrig.models import plant_from_calibration
        except ImportError as exc:
            raise ConfigError(cal.path, "plant.source", "a source whose code is installed "
                              f"(labrig.models: {exc})", "fem") from None
        model = plant_from_calibration(src.table, cal.path)
        key = "plant"
    if not isinstance(model, control.StateSpace):
        raise ConfigError(cal.path, key, "a control.StateSpace model", type(model).__name__)
    return _reorder(cal, model, key)


def _reorder(cal: Calibration, model: control.StateSpace, key: str) -> control.StateSpace:
    inputs, outputs = list(model.input_labels), list(model.output_labels)
    missing_in = [a for a in cal.actuators if a not in inputs]
    missing_out = [s for s in cal.sensors if s not in outputs]
    if missing_in or missing_out:
        raise ConfigError(cal.path, key, f"a model with inputs {', '.join(cal.actuators)} and "
                          f"outputs {', '.join(cal.sensors)}",
                          {"inputs": inputs, "outputs": outputs})
    order_in = [inputs.index(a) for a in cal.actuators]
    order_in += [i for i in range(len(inputs)) if i not in order_in]
    order_out = [outputs.index(s) for s in cal.sensors]
    if model.dt and not math.isclose(1.0 / model.dt, cal.sample_rate_hz, rel_tol=1e-9):
        raise ConfigError(cal.path, key, f"a continuous model or one sampled at "
                          f"{cal.sample_rate_hz:g} Hz ([rig] sample_rate_hz)", f"dt = {model.dt}")
    return control.ss(model.A, model.B[:, order_in], model.C[order_out],
                      model.D[np.ix_(order_out, order_in)], model.dt,
                      inputs=[inputs[i] for i in order_in],
                      outputs=[outputs[i] for i in order_out], name=cal.name)
