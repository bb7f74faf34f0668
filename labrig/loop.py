"""The single-point control loop: read one sample -> controller -> write one sample, per tick.

``run_loop(rig, controller, duration_s)`` runs the DAQ in hardware-timed single-point mode (on the
simulator: as fast as possible, or ``paced=True`` to the wall clock). Each iteration reads every
sensor (in the sensors' units), feeds the controller the sensors it names, adds its outputs to the
open-loop ``excitation`` of the actuators it names, clamps the command to the calibration's limits
(counted, reported as ``"clamp"`` events) and writes it. The command computed from sample ``k``
reaches the patches at tick ``k + 1``: one sample of latency, which a design must include.

Every ``block_s`` seconds the block of readings and commands goes to the rig's sinks (streams
``"sensors"`` and ``"actuators"``) and safety is checked (sensor over-range, amplifier fault: the
run stops with :class:`labrig.errors.SafetyError`). On every way out (end, exception, Ctrl-C) the
outputs are zeroed and the amplifiers disabled.

Counted: ``late_samples`` (ticks the loop missed, from the DAQ) and ``overruns`` (iterations whose
compute time, from the sample's arrival to the write, exceeded one sample period).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from drivers.base import TimingMode
from labrig.controllers import Controller

if TYPE_CHECKING:
    from labrig.rig import Rig

DEFAULT_BLOCK_S = 0.01
SCALAR_CHANNELS = 8


@dataclass
class LoopResult:
    """What a loop run returned. ``sensors`` ``(n, sensors)`` in the sensors' units; ``actuators``
    ``(n, actuators)``: the command (V at the patches, after clamping) computed at tick ``k``."""

    sample_rate_hz: float
    t0_s: float
    sensors: np.ndarray
    actuators: np.ndarray
    sensor_names: tuple[str, ...]
    actuator_names: tuple[str, ...]
    sensor_units: tuple[str, ...]
    late_samples: int = 0
    overruns: int = 0
    clamped: dict[str, int] = field(default_factory=dict)
    compute_us_mean: float = 0.0
    compute_us_max: float = 0.0
    switch_on_s: float | None = None
    streams: tuple[str, str] = ("sensors", "actuators")

    @property
    def n_samples(self) -> int:
        """Number of iterations run."""
        return self.sensors.shape[0]

    @property
    def t_s(self) -> np.ndarray:
        """Sample times on the rig's clock (s), shape ``(n,)``."""
        return self.t0_s + np.arange(self.n_samples) / self.sample_rate_hz

    def sensor(self, name: str) -> np.ndarray:
        """One sensor's samples, shape ``(n,)``."""
        return self.sensors[:, self.sensor_names.index(name)]

    def actuator(self, name: str) -> np.ndarray:
        """One actuator's commands, shape ``(n,)``."""
        return self.actuators[:, self.actuator_names.index(name)]


def run_loop(
    rig: Rig,
    controller: Controller | None,
    duration_s: float | None = None,
    *,
    n_samples: int | None = None,
    sample_rate_hz: float | None = None,
    paced: bool = False,
    excitation: Mapping[str, np.ndarray] | np.ndarray | None = None,
    switch_on_s: float | None = 0.0,
    block_s: float = DEFAULT_BLOCK_S,
    progress: Callable[[int, int], None] | None = None,
    streams: tuple[str, str] = ("sensors", "actuators"),
) -> LoopResult:
    """Run ``controller`` on ``rig`` for ``duration_s`` seconds (or ``n_samples`` ticks).

    ``sample_rate_hz`` defaults to the rig's rate and must match a discrete controller's ``dt``.
    ``excitation``: open-loop patch voltages added to the commands (``{actuator: (n,) array}`` or
    ``(n, actuators)``). ``switch_on_s``: when the controller is switched on (bumpless; ``None``
    keeps it off, ``0`` runs it from the first tick); it is reset to rest at the start and switched
    off before that. ``controller`` may be ``None`` for an open-loop single-point run.

    Example:
        >>> import control
        >>> from labrig.rig import Rig
        >>> from labrig.controllers import StateSpaceController
        >>> k = StateSpaceController(control.ss([], [], [], [[-0.5]], 1 / 5000,
        ...                          inputs=["sensor"], outputs=["act1"]))
        >>> with Rig.open("beam") as rig:
        ...     res = run_loop(rig, k, 0.02, excitation={"act2": np.full(100, 20.0)})
        >>> res.n_samples, res.late_samples
        (100, 0)
    """
    rate = float(sample_rate_hz or rig.sample_rate_hz)
    if n_samples is None:
        if duration_s is None or not duration_s > 0:
            raise ValueError(f"duration_s must be a positive number of seconds, got {duration_s!r}")
        n_samples = int(round(duration_s * rate))
    if n_samples <= 0:
        raise ValueError(f"n_samples must be positive, got {n_samples}")
    if controller is not None:
        dt = getattr(controller, "dt_s", None)
        if dt is not None and abs(dt * rate - 1.0) > 1e-9:
            raise ValueError(f"controller: sampled at {1.0 / dt:g} Hz but the loop runs at "
                             f"{rate:g} Hz (sample_rate_hz)")
        for kind, names, known in (("inputs", controller.inputs, rig.sensors),
                                   ("outputs", controller.outputs, rig.actuators)):
            unknown = [n for n in names if n not in known]
            if unknown:
                raise ValueError(f"controller: {kind} {unknown} are not channels of rig "
                                 f"{rig.name!r} ({', '.join(known)})")
    excite = rig.excitation_array(excitation, n_samples)
    n_s, n_a = len(rig.sensors), len(rig.actuators)
    sensors = np.empty((n_samples, n_s))
    commands = np.empty((n_samples, n_a))
    block = max(1, min(n_samples, int(round(block_s * rate))))
    switch_k = None if switch_on_s is None else int(round(switch_on_s * rate))

    if controller is not None:
        sens_idx = np.array([rig.sensors.index(n) for n in controller.inputs], dtype=int)
        act_idx = np.array([rig.actuators.index(n) for n in controller.outputs], dtype=int)
        sens_all = np.array_equal(sens_idx, np.arange(n_s))
        act_all = np.array_equal(act_idx, np.arange(n_a))
        y_ctl = np.zeros(len(sens_idx))
        controller.reset()
        if switch_k is None or switch_k > 0:
            controller.switch_off()
    inv_vpu = 1.0 / rig.sensor_volts_per_unit
    inv_gain = 1.0 / rig.gains_v_per_v
    low = np.ascontiguousarray(rig.limits_v[:, 0])
    high = np.ascontiguousarray(rig.limits_v[:, 1])
    daq_cmd = np.zeros(n_a)
    few = n_a <= SCALAR_CHANNELS  # plain float clamping beats numpy calls on tiny arrays
    low_list, high_list = low.tolist(), high.tolist()
    open_loop_zero = excitation is None
    clamp_counts = np.zeros(n_a, dtype=np.int64)
    block_clamps = np.zeros(n_a, dtype=np.int64)

    t0 = rig.time_s
    stream_names = rig.open_streams(rate, t0, streams)
    compute_total = 0.0
    compute_max = 0.0
    overruns = 0
    period = 1.0 / rate
    perf = time.perf_counter
    reader, writer = rig.start(TimingMode.SINGLE_POINT, rate, paced=paced)
    done = 0
    k_block = 0
    try:
        read, write = reader.read_sample, writer.write_sample
        for k in range(n_samples):
            if k == switch_k and controller is not None:
                controller.switch_on()
                rig.event("controller_on", "controller switched on (bumpless)", t0 + k / rate)
            raw = read()
            started = perf()
            y = sensors[k]
            np.multiply(raw, inv_vpu, out=y)
            c = commands[k]
            if controller is None:
                c[:] = excite[k]
            else:
                if sens_all:
                    u = controller.step(y)
                else:
                    np.take(y, sens_idx, out=y_ctl)
                    u = controller.step(y_ctl)
                if act_all:
                    if open_loop_zero:
                        c[:] = u
                    else:
                        np.add(excite[k], u, out=c)
                else:
                    c[:] = excite[k]
                    c[act_idx] += u
            if few:
                wanted = c.tolist()
                kept = [lo if v < lo else hi if v > hi else v
                        for v, lo, hi in zip(wanted, low_list, high_list, strict=True)]
                if kept != wanted:
                    c[:] = kept
                    block_clamps += c != np.array(wanted)
            else:
                wanted = c.tolist()
                np.minimum(c, high, out=c)
                np.maximum(c, low, out=c)
                if c.tolist() != wanted:
                    block_clamps += c != np.array(wanted)
            np.multiply(c, inv_gain, out=daq_cmd)
            write(daq_cmd)
            spent = perf() - started
            compute_total += spent
            if spent > compute_max:
                compute_max = spent
            if spent > period:
                overruns += 1
            done = k + 1
            if done - k_block == block or done == n_samples:
                rig.time_s = t0 + done / rate
                t_block = t0 + k_block / rate
                rig.write_streams(stream_names, sensors[k_block:done], commands[k_block:done])
                k_block = done
                if block_clamps.any():
                    rig.report_clamps(block_clamps, t_block)
                    clamp_counts += block_clamps
                    block_clamps[:] = 0
                rig.check_safety(reader, rig.time_s)
                if progress is not None:
                    progress(done, n_samples)
        late = int(rig.daq.late_samples)
    finally:
        rig.time_s = t0 + done / rate
        try:
            rig.safe_stop()
        finally:
            if k_block < done:  # the samples of an interrupted block still reach the sinks
                rig.write_streams(stream_names, sensors[k_block:done], commands[k_block:done])
        if controller is not None:
            controller.switch_off()
    if late:
        rig.event("late_samples", f"{late} ticks were missed by the loop", rig.time_s)
    if overruns:
        rig.event("overruns", f"{overruns} iterations took longer than one sample period",
                  rig.time_s)
    return LoopResult(
        rate, t0, sensors, commands, tuple(rig.sensors), tuple(rig.actuators),
        tuple(rig.sensor_units), late, overruns,
        {a: int(c) for a, c in zip(rig.actuators, clamp_counts, strict=True)},
        compute_total / n_samples * 1e6, compute_max * 1e6,
        None if switch_k is None else t0 + switch_k / rate, stream_names)
