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
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import control
import numpy as np

from drivers import registry
from drivers.base import ChannelSpec, DriverError, Fault, Timing, TimingMode
from labrig.calibration import Calibration, Sensor, find_calibration, load_calibration
from labrig.errors import ConfigError, LabrigError, SafetyError

DEFAULT_BLOCK_S = 0.1
#: Amplifier backends that take an ``on_fault`` hook in their context (called once, from the
#: driver's own thread, with the event that ended the run).
FAULT_HOOK_BACKENDS = ("canamp",)


def fault_names(fault: Fault) -> str:
    """The flags of a fault as words: ``"output trip + over-current"``.

    Example:
        >>> fault_names(Fault.OUTPUT_TRIP | Fault.OVER_CURRENT)
        'output trip + over-current'
    """
    words = [f.name.lower().replace("_", " ").replace("over ", "over-")
             for f in Fault if f and f in Fault(fault)]
    return " + ".join(words) or "no fault"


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
    """What one acquisition returned. ``sensors`` (shape ``(n, sensors)``) in the sensors' units,
    ``actuators`` (shape ``(n, actuators)``) in volts at the patches as commanded after clamping;
    ``t0_s`` is the rig's clock at the first sample."""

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


def _load_backend(name: str, cal: Calibration, key: str) -> Any:
    try:
        return registry.get(name)
    except KeyError:
        known = ", ".join(registry.available())
        raise ConfigError(cal.path, key, f"one of the known backends ({known})", name) from None
    except ImportError as exc:
        raise ConfigError(cal.path, key, "a backend whose module can be imported",
                          f"{name}: {exc}") from None


class Rig:
    """An opened rig. Use :meth:`Rig.open`; attributes:

    ``calibration``, ``name``, ``backend`` (the DAQ backend's name), ``actuators`` and ``sensors``
    (logical names in column order), ``sensor_units``, ``sample_rate_hz`` (default rate),
    ``gains_v_per_v`` (shape ``(actuators,)``), ``limits_v`` (shape ``(actuators, 2)``, V at the
    patches), ``sensor_volts_per_unit`` (shape ``(sensors,)``), ``plant`` (the simulated plant in
    calibrated units, or ``None`` on hardware), ``daq``, ``amplifier``, ``sinks`` (a list),
    ``time_s`` (the rig's clock: seconds of samples run since opening, or since the experiment set
    it), ``clamped_samples`` (commands clamped so far), ``events`` (every ``(t, kind, message)``);
    the last three, and the stream names, start again at each :meth:`begin_run`.

    Example:
        >>> with Rig.open("beam") as rig:
        ...     acq = rig.acquire(0.1, excitation={"act2": np.full(500, 10.0)})
        >>> acq.sensors.shape, float(acq.actuator("act2").max())
        ((500, 1), 10.0)
    """

    def __init__(self, calibration: Calibration, daq: Any, amplifier: Any, backend: str,
                 plant: control.StateSpace | None, amplifier_faults: deque | None = None):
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
        self.plant = plant
        self.daq = daq
        self.amplifier = amplifier
        self.sinks: list[Any] = []
        self.time_s = 0.0
        self.clamped_samples = 0
        self.events: list[tuple[float, str, str]] = []
        self._inputs = {s.name: ChannelSpec(s.daq_channel, s.daq_range_v)
                        for s in cal.sensors.values()}
        self._outputs = {a.name: ChannelSpec(a.daq_channel, a.daq_range_v)
                         for a in cal.actuators.values()}
        self._stream_names: set[str] = set()
        self._closed = False
        # Fault events the amplifier's own thread reported through its on_fault hook (deque
        # append and popleft are thread-safe); recorded and acted on from the rig's thread.
        self._amplifier_faults: deque | None = amplifier_faults
        self._traffic_log: Path | None = None

    # -- opening -------------------------------------------------------------------------------
    @classmethod
    def open(cls, path_or_name: str | os.PathLike, backend: str | None = None) -> Rig:
        """Open the rig of a calibration file or rig name (``"beam"`` finds ``beam.toml`` in
        ``$LABRIG_CALIBRATIONS`` or the repository's ``calibrations/``).

        ``backend`` overrides the calibration's DAQ backend; ``"sim"`` simulates the whole rig
        (DAQ and amplifier), any other name keeps the calibration's amplifier backend.
        """
        cal = load_calibration(find_calibration(path_or_name))
        daq_name = backend or cal.daq.backend
        amp_name = "sim" if backend == "sim" else cal.amplifier.backend
        daq_backend = _load_backend(daq_name, cal, "daq.backend")
        amp_backend = _load_backend(amp_name, cal, "amplifier.backend")
        for part, mod, attr in (("daq", daq_backend, "open_daq"),
                                ("amplifier", amp_backend, "open_amplifier")):
            if not callable(getattr(mod, attr, None)):
                raise ConfigError(cal.path, f"{part}.backend", f"a backend providing {attr}()",
                                  daq_name if part == "daq" else amp_name)
        context: dict[str, Any] = {
            "ai_channels": [s.daq_channel for s in cal.sensors.values()],
            "ao_channels": [a.daq_channel for a in cal.actuators.values()],
            "calibration_path": cal.path,
        }
        plant = None
        if daq_name == "sim" or getattr(daq_backend, "NEEDS_PLANT", False):
            plant = rig_plant(cal)
            context["plant"] = _series_front_ends(plant, list(cal.sensors.values()), False)
        daq = _open_part(cal, "daq", daq_name, daq_backend.open_daq, cal.daq.table(daq_name),
                         context)
        amp_context: dict[str, Any] = {
            "daq": daq, "channels": list(cal.actuators),
            "gains_v_per_v": [a.gain_v_per_v for a in cal.actuators.values()],
            "limits_v": [list(a.limits_v) for a in cal.actuators.values()],
            "calibration_path": cal.path}
        faults: deque | None = None
        if amp_name in FAULT_HOOK_BACKENDS:
            faults = deque()
            amp_context["on_fault"] = faults.append
        try:
            amp = _open_part(cal, "amplifier", amp_name, amp_backend.open_amplifier,
                             cal.amplifier.table(amp_name), amp_context)
        except BaseException:
            daq.close()
            raise
        rig = cls(cal, daq, amp, daq_name, plant, faults)
        try:
            rig._check_amplifier_setup()
        except BaseException:
            rig.close()
            raise
        return rig

    def _check_amplifier_setup(self) -> None:
        amp = self.amplifier
        gains = np.asarray(amp.gain_v_per_v, dtype=float)
        for i, name in enumerate(self.actuators):
            if not np.isclose(gains[i], self.gains_v_per_v[i], rtol=1e-9):
                raise ConfigError(self.calibration.path, f"actuators.{name}.gain_v_per_v",
                                  f"the amplifier's gain ({gains[i]:g} V/V)",
                                  float(self.gains_v_per_v[i]))
        amp.set_limits(self.limits_v)
        amp.disable()

    @property
    def calibration_path(self) -> str:
        """The calibration file's path (recorded in run files)."""
        return str(self.calibration.path)

    @property
    def calibration_text(self) -> str:
        """The calibration file verbatim."""
        return self.calibration.text

    # -- runs ----------------------------------------------------------------------------------
    def begin_run(self, run_path: str | os.PathLike | None = None) -> None:
        """Start a new run (``labrig.experiment.Experiment`` calls it): the clock back to 0, the
        stream names free again (the run's streams are ``sensors`` and ``actuators``), the clamp
        counter and the event list emptied. With ``run_path`` (the run file) and an amplifier
        whose settings ask for a traffic log (``log_format``, e.g. ``[amplifier.canamp] log =
        "blf"``), the CAN bus traffic is logged next to the run file until :meth:`end_run`.

        Example:
            >>> with Rig.open("beam") as rig:
            ...     _ = rig.acquire(0.01)
            ...     rig.begin_run()
            ...     rig.time_s, rig.open_streams(5000.0, 0.0)
            (0.0, ('sensors', 'actuators'))
        """
        if self._closed:
            raise LabrigError(f"rig {self.name!r} is closed")
        if self._traffic_log is not None:  # a run begun by hand and never ended
            self._traffic_log = None
            self.amplifier.stop_traffic_log()
        self._stream_names.clear()
        self.time_s = 0.0
        self.clamped_samples = 0
        self.events = []
        fmt = getattr(self.amplifier, "log_format", None)
        if run_path is not None and fmt:
            self._traffic_log = Path(self.amplifier.log_traffic(run_path, fmt))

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
        for message in self._take_amplifier_faults():
            self.event("amplifier_fault", message + " (after the run's last safety check)")
        path, self._traffic_log = self._traffic_log, None
        if path is None:
            return None
        error = ""
        try:
            self.amplifier.stop_traffic_log()
        except Exception as exc:  # the run file still has to say where the log is
            error = f"; stopping it failed: {type(exc).__name__}: {exc}"
        log = getattr(self.amplifier, "last_traffic_log", None)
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

    # -- safety --------------------------------------------------------------------------------
    def clamp(self, commands_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clamp patch voltages (shape ``(n, actuators)`` or ``(actuators,)``) to ``limits_v``;
        returns the clamped copy and the number of clamped values per actuator."""
        commands_v = np.asarray(commands_v, dtype=float)
        out = np.clip(commands_v, self.limits_v[:, 0], self.limits_v[:, 1])
        if np.array_equal(out, commands_v):  # the usual case, and much cheaper than counting
            return out, np.zeros(len(self.actuators), dtype=int)
        changed = out != commands_v
        counts = np.count_nonzero(changed, axis=0) if out.ndim == 2 else changed.astype(int)
        return out, np.atleast_1d(counts)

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
        over = np.asarray(reader.over_range, dtype=bool)
        if over.any():
            names = [reader.channels[i] for i in np.flatnonzero(over)]
            self._trip("over_range", f"sensor over-range on {', '.join(names)}", t)
        self._trip_on_reported_faults(t)
        status = self.amplifier.status()
        if not status.ok:
            if self._amplifier_faults is not None:
                # The driver reports the fault once its fail-safe disable is done; a faulted
                # amplifier's disable() waits for that, so the report names what happened.
                self.safe_stop()
                self._trip_on_reported_faults(t)
            bad = [f"{self.actuators[i]}: {f!r}" for i, f in enumerate(status.faults) if f]
            self._trip("amplifier_fault", f"amplifier fault ({'; '.join(bad)})", t)

    def _take_amplifier_faults(self) -> list[str]:
        """Sentences for the fault events the amplifier reported since the last call."""
        messages = []
        while self._amplifier_faults:
            ev = self._amplifier_faults.popleft()
            where = "the whole amplifier" if ev.channel is None else f"channel {ev.channel}"
            ack = ("the amplifier acknowledged the disable" if ev.disable_acknowledged else
                   "the disable was not acknowledged: the amplifier's watchdog turns it off")
            messages.append(f"amplifier fault {fault_names(ev.fault)} on {where}: "
                            f"{ev.message}; {ack}")
        return messages

    def _trip_on_reported_faults(self, t: float | None) -> None:
        messages = self._take_amplifier_faults() if self._amplifier_faults else []
        if messages:
            self._trip("amplifier_fault", "; ".join(messages), t)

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
        clock. Returns the driver's ``(reader, writer)`` (DAQ volts, in the rig's column order).
        Callers end with :meth:`safe_stop`; :meth:`acquire` and ``labrig.loop`` do both."""
        if self._closed:
            raise LabrigError(f"rig {self.name!r} is closed")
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
            for message in self._take_amplifier_faults():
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
        ``progress(done, total)`` is called after each block. See the class example.
        """
        rate = float(sample_rate_hz or self.sample_rate_hz)
        if n_samples is None:
            if duration_s is None or not duration_s > 0:
                raise ValueError(f"duration_s must be a positive number of seconds, got "
                                 f"{duration_s!r}")
            n_samples = int(round(duration_s * rate))
        if n_samples <= 0:
            raise ValueError(f"n_samples must be positive, got {n_samples}")
        commands, counts = self.clamp(self.excitation_array(excitation, n_samples))
        block = max(1, min(n_samples, int(round(block_s * rate))))
        t0 = self.time_s
        stream_names = self.open_streams(rate, t0, streams)
        if counts.any():
            self.report_clamps(counts, t0)
        sensors = np.empty((n_samples, len(self.sensors)))
        scale = 1.0 / self.sensor_volts_per_unit
        daq_v = commands / self.gains_v_per_v
        reader, writer = self.start(TimingMode.CONTINUOUS, rate, paced=paced,
                                    samples_per_channel=max(block, int(rate)))
        done = 0
        try:
            writer.write(daq_v[:block])
            while done < n_samples:
                stop = min(n_samples, done + block)
                ahead = min(n_samples, stop + block)
                if stop < ahead:
                    writer.write(daq_v[stop:ahead])
                reader.read_into(sensors[done:stop])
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
        return Acquisition(rate, t0, sensors, commands, self.sensors, self.actuators,
                           self.sensor_units,
                           {a: int(c) for a, c in zip(self.actuators, counts, strict=True)},
                           late, stream_names)

    # -- closing -------------------------------------------------------------------------------
    def close(self) -> None:
        """Zero the outputs, disable the amplifiers and release the devices (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.safe_stop()
        finally:
            for part in (self.amplifier, self.daq):
                part.close()

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return (f"<Rig {self.name!r} backend={self.backend!r} actuators={list(self.actuators)} "
                f"sensors={list(self.sensors)}>")


def _open_part(cal: Calibration, part: str, name: str, opener: Callable, settings: dict,
               context: dict) -> Any:
    try:
        return opener(settings, **context)
    except (ValueError, TypeError) as exc:
        raise ConfigError(cal.path, f"{part}.{name}", f"settings the {name!r} backend accepts",
                          str(exc)) from None
    except DriverError as exc:
        raise LabrigError(f"{cal.path}: the {part} backend {name!r} could not open: {exc}") \
            from None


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
