"""What keeps time in a run: scaling and clamping, per-tick safety, the tick loop, lateness.

Shared by the in-process loop (:func:`labrig.loop.run_loop` with ``engine="inprocess"``, the fast
simulator) and the real-time worker (:mod:`labrig.realtime.worker`), so both run the same code on
every tick:

- :class:`Scaling`: DAQ volts -> sensor units, patch volts -> DAQ volts, clamping to the
  calibration's ``limits_v`` (a bit mask per tick says which actuators were clamped);
- :class:`Safety`: sensor over-range and amplifier faults, checked after every tick in
  single-point mode (a cheap flag) and in full (names, messages) when one trips;
- :class:`TickLoop`: read -> scale -> controller -> excitation -> clamp -> write, per tick,
  writing each tick's sensors, commands, lateness and clamp mask into rows the caller owns (the
  result arrays, or the shared-memory ring);
- :func:`lateness_stats`: the histogram, p50 / p99 / max and late count of the lateness.

Lateness of tick ``k``: the instant its command was written minus the tick's instant on the DAQ
clock, ``t0 + k / rate``. The tick is *late* when that exceeds one period: its command missed the
next tick. In a block acquisition, each sample's lateness is that of its block: the read's return
minus the instant of the block's last sample, late beyond the output buffer's length.

This module imports numpy and ``drivers.base`` only (the worker starts fast).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.base import Amplifier, AnalogInput, AnalogOutput, Fault

SCALAR_CHANNELS = 8
#: Histogram bin edges of the lateness, in periods: fine below one period, coarse beyond.
LATENESS_EDGES_PERIODS = np.concatenate([np.linspace(0.0, 1.0, 41), [1.25, 1.5, 2.0, 3.0, 5.0,
                                                                    10.0, 100.0, 1e6]])


def fault_names(fault: Fault) -> str:
    """The flags of a fault as words: ``"output trip + over-current"``.

    Examples
    --------
    >>> fault_names(Fault.OUTPUT_TRIP | Fault.OVER_CURRENT)
    'output trip + over-current'
    """
    words = [f.name.lower().replace("_", " ").replace("over ", "over-")
             for f in Fault if f and f in Fault(fault)]
    return " + ".join(words) or "no fault"


class Scaling:
    """A rig's channel scaling and clamping, as plain arrays (picklable, numpy only).

    Parameters
    ----------
    sensor_volts_per_unit : array, shape ``(sensors,)``
        DAQ volts per sensor unit (front-end gain times sensitivity).
    gains_v_per_v : array, shape ``(actuators,)``
        Amplifier gains, V at the patch per V at the DAQ output.
    limits_v : array, shape ``(actuators, 2)``
        ``[low, high]`` patch voltage of each actuator (V).

    Examples
    --------
    >>> sc = Scaling([0.1], [20.0, 20.0], [[-50.0, 150.0], [-50.0, 150.0]])
    >>> c = np.array([200.0, 10.0]); sc.clamp_sample(c), c.tolist()
    (1, [150.0, 10.0])
    """

    def __init__(self, sensor_volts_per_unit: Sequence[float], gains_v_per_v: Sequence[float],
                 limits_v: Sequence[Sequence[float]]) -> None:
        self.sensor_volts_per_unit = np.asarray(sensor_volts_per_unit, dtype=float)
        self.gains_v_per_v = np.asarray(gains_v_per_v, dtype=float)
        self.limits_v = np.asarray(limits_v, dtype=float).reshape(-1, 2)
        self.inv_vpu = 1.0 / self.sensor_volts_per_unit
        self.inv_gain = 1.0 / self.gains_v_per_v
        self.low = np.ascontiguousarray(self.limits_v[:, 0])
        self.high = np.ascontiguousarray(self.limits_v[:, 1])
        self.low_list = self.low.tolist()
        self.high_list = self.high.tolist()
        # Plain float clamping beats numpy calls on tiny arrays.
        self.few = len(self.low_list) <= SCALAR_CHANNELS

    def clamp(self, commands_v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Clamp patch voltages (shape ``(n, actuators)`` or ``(actuators,)``) to ``limits_v``;
        returns the clamped copy and the number of clamped values per actuator."""
        commands_v = np.asarray(commands_v, dtype=float)
        out = np.clip(commands_v, self.low, self.high)
        if np.array_equal(out, commands_v):  # the usual case, and much cheaper than counting
            return out, np.zeros(len(self.low), dtype=int)
        changed = out != commands_v
        counts = np.count_nonzero(changed, axis=0) if out.ndim == 2 else changed.astype(int)
        return out, np.atleast_1d(counts)

    def clamp_sample(self, c: np.ndarray) -> int:
        """Clamp one command ``c`` (shape ``(actuators,)``, V at the patches) in place; returns
        the bit mask of the clamped actuators (bit ``i``: actuator ``i``; 0 when none was)."""
        wanted = c.tolist()
        if self.few:
            kept = [lo if v < lo else hi if v > hi else v
                    for v, lo, hi in zip(wanted, self.low_list, self.high_list, strict=True)]
            if kept == wanted:
                return 0
            c[:] = kept
        else:
            np.minimum(c, self.high, out=c)
            np.maximum(c, self.low, out=c)
            kept = c.tolist()
            if kept == wanted:
                return 0
        mask = 0
        for i, (a, b) in enumerate(zip(kept, wanted, strict=True)):
            if a != b:
                mask |= 1 << i
        return mask


def mask_counts(masks: np.ndarray, n_actuators: int) -> np.ndarray:
    """Clamped samples per actuator from per-tick clamp bit masks (shape ``(n,)``).

    Examples
    --------
    >>> mask_counts(np.array([0.0, 1.0, 3.0, 2.0]), 2).tolist()
    [2, 2]
    """
    m = np.asarray(masks).astype(np.int64)
    nz = m[m != 0]
    if nz.size == 0:
        return np.zeros(n_actuators, dtype=np.int64)
    return np.array([np.count_nonzero(nz & (1 << i)) for i in range(n_actuators)],
                    dtype=np.int64)


class Tripped(Exception):  # noqa: N818 - a signal inside the loop, not an error class for users
    """Raised inside the tick loop when a safety check fails (``kind``, ``message``, tick)."""

    def __init__(self, kind: str, message: str, tick: int) -> None:
        super().__init__(message)
        self.kind, self.message, self.tick = kind, message, tick


class Safety:
    """The safety checks of a run on an opened DAQ reader and amplifier.

    ``faults`` is the deque an amplifier's ``on_fault`` hook appends to (``None`` when the
    backend takes no hook): its events are worded by :meth:`take_fault_messages`.

    Examples
    --------
    >>> from drivers.sim.power import PowerStage
    >>> from drivers.sim.amplifier import SimAmplifier
    >>> stage = PowerStage(["ao0"]); amp = SimAmplifier(stage, ["act1"])
    >>> safety = Safety(amp, ("act1",), None)
    >>> stage.inject_fault(Fault.OVER_CURRENT); safety.fault_now()
    True
    """

    def __init__(self, amplifier: Amplifier, actuators: Sequence[str],
                 faults: deque | None) -> None:
        self.amplifier = amplifier
        self.actuators = tuple(actuators)
        self.faults = faults
        #: The per-tick amplifier check: the hook's deque when there is one (its driver supervises
        #: the amplifier in its own thread), else the backend's ``fault_pending``.
        self.fault_now: Callable[[], Any] = (faults.__len__ if faults is not None
                                             else amplifier.fault_pending)

    def take_fault_messages(self) -> list[str]:
        """Sentences for the fault events the amplifier reported since the last call."""
        messages = []
        while self.faults:
            ev = self.faults.popleft()
            where = "the whole amplifier" if ev.channel is None else f"channel {ev.channel}"
            ack = ("the amplifier acknowledged the disable" if ev.disable_acknowledged else
                   "the disable was not acknowledged: the amplifier's watchdog turns it off")
            messages.append(f"amplifier fault {fault_names(ev.fault)} on {where}: "
                            f"{ev.message}; {ack}")
        return messages

    def check(self, reader: AnalogInput, stop: Callable[[], None]) -> tuple[str, str] | None:
        """The full check: ``(kind, message)`` of the first failure, or ``None``. ``stop`` is
        called (outputs zero, amplifier off) before a faulted amplifier's report is read,
        since a driver reports its fault once its fail-safe disable is done."""
        over = np.asarray(reader.over_range, dtype=bool)
        if over.any():
            names = [reader.channels[i] for i in np.flatnonzero(over)]
            return "over_range", f"sensor over-range on {', '.join(names)}"
        messages = self.take_fault_messages() if self.faults else []
        if messages:
            return "amplifier_fault", "; ".join(messages)
        status = self.amplifier.status()
        if not status.ok:
            if self.faults is not None:
                stop()
                messages = self.take_fault_messages()
                if messages:
                    return "amplifier_fault", "; ".join(messages)
            bad = [f"{self.actuators[i]}: {f!r}" for i, f in enumerate(status.faults) if f]
            return "amplifier_fault", f"amplifier fault ({'; '.join(bad)})"
        return None


@dataclass
class LoopPlan:
    """Everything a single-point run needs before it starts (picklable: it goes to the worker).

    ``excitation``: patch volts ``(n, actuators)`` added to the commands (``None``: zero);
    ``switch_k``: the tick the controller is switched on (``None``: never); ``sens_idx`` and
    ``act_idx``: the controller's sensors and actuators as column indices.
    """

    n_samples: int
    sample_rate_hz: float
    block: int
    controller: Any = None
    excitation: np.ndarray | None = None
    switch_k: int | None = None
    sens_idx: np.ndarray | None = None
    act_idx: np.ndarray | None = None
    measure_lateness: bool = True


@dataclass
class TickStats:
    """What the tick loop counted: compute time (from the sample's arrival to the write) and
    overruns (ticks whose compute time exceeded one period)."""

    compute_total_s: float = 0.0
    compute_max_s: float = 0.0
    overruns: int = 0
    events: list[tuple[int, str, str]] = field(default_factory=list)


class TickLoop:
    """The single-point tick loop of one run.

    Parameters
    ----------
    plan : LoopPlan
        The run.
    scaling : Scaling
        The rig's scaling and clamping.
    safety : Safety
        The per-tick checks.
    reader, writer : AnalogInput, AnalogOutput
        The DAQ's single-point reader and writer (started).
    sensors, commands : arrays, shape ``(rows, sensors)`` and ``(rows, actuators)``
        Where tick ``k`` writes its readings (sensor units) and commands (V at the patches).
    lateness, masks : arrays, shape ``(rows,)``
        Where tick ``k`` writes its lateness (s) and clamp bit mask.

    :meth:`run_block` runs ticks ``k0 .. k1 - 1`` into rows ``row0 ..``; the caller decides
    where rows live (the whole run in-process, a ring slot in the worker).

    Examples
    --------
    See :func:`labrig.loop.run_loop`.
    """

    def __init__(self, plan: LoopPlan, scaling: Scaling, safety: Safety, reader: AnalogInput,
                 writer: AnalogOutput, sensors: np.ndarray, commands: np.ndarray,
                 lateness: np.ndarray, masks: np.ndarray) -> None:
        self.plan = plan
        self.scaling = scaling
        self.safety = safety
        self.reader, self.writer = reader, writer
        self.sensors, self.commands, self.lateness, self.masks = sensors, commands, lateness, masks
        self.stats = TickStats()
        self.done = 0
        self.period_s = 1.0 / plan.sample_rate_hz
        self.t0 = 0.0
        n_a = len(scaling.low)
        self._daq_cmd = np.zeros(n_a)
        ctl = plan.controller
        n_s = len(scaling.inv_vpu)
        if ctl is not None:
            sens = np.arange(n_s) if plan.sens_idx is None else np.asarray(plan.sens_idx)
            act = np.arange(n_a) if plan.act_idx is None else np.asarray(plan.act_idx)
            self._sens_idx, self._act_idx = sens, act
            self._sens_all = np.array_equal(sens, np.arange(n_s))
            self._act_all = np.array_equal(act, np.arange(n_a))
            self._y_ctl = np.zeros(len(sens))
        self._excite = (plan.excitation if plan.excitation is not None
                        else np.zeros((plan.n_samples, n_a)))
        self._open_loop_zero = plan.excitation is None
        # Ticks at which something is applied (controller on/off), sorted; -1: none left.
        self._schedule: list[tuple[int, str]] = []
        if ctl is not None and plan.switch_k is not None:
            self._schedule.append((plan.switch_k, "on"))
        self._next_k = self._schedule[0][0] if self._schedule else -1

    def start_clock(self, t0: float) -> None:
        """Set tick 0's instant (``time.perf_counter`` s)."""
        self.t0 = t0

    def schedule(self, k: int, action: str) -> None:
        """Switch the controller ``"on"`` or ``"off"`` at tick ``k`` (a past tick: the next)."""
        self._schedule.append((k, action))
        self._schedule.sort(key=lambda item: item[0])
        self._next_k = self._schedule[0][0]

    def set_excitation(self, k: int, values: np.ndarray) -> int:
        """Replace the excitation from tick ``k`` on with ``values`` (``(m, actuators)``, cut at
        the run's end); returns the first tick changed (``k``, or later if ``k`` has passed)."""
        self._excite = np.array(self._excite, copy=True) if self._open_loop_zero else self._excite
        self._open_loop_zero = False
        end = min(self.plan.n_samples, k + values.shape[0])
        if end > k:
            self._excite[k:end] = values[:end - k]
        return k

    def _apply(self, k: int) -> None:
        ctl = self.plan.controller
        while self._schedule and self._schedule[0][0] <= k:
            _, action = self._schedule.pop(0)
            if ctl is None:
                continue
            if action == "on":
                ctl.switch_on()
                self.stats.events.append((k, "controller_on", "controller switched on (bumpless)"))
            else:
                ctl.switch_off()
                self.stats.events.append((k, "controller_off", "controller switched off"))
        self._next_k = self._schedule[0][0] if self._schedule else -1

    def run_block(self, k0: int, k1: int, row0: int) -> None:
        """Run ticks ``k0 .. k1 - 1`` into rows ``row0 .. row0 + k1 - k0 - 1``; raises
        :class:`Tripped` on a failed safety check (the tick's row is written). Afterwards, by
        any way out, :attr:`done` is the number of ticks whose rows are complete."""
        read, write = self.reader.read_sample, self.writer.write_sample
        over_seen, fault_now = self.reader.over_range_seen, self.safety.fault_now
        sc = self.scaling
        inv_vpu, inv_gain = sc.inv_vpu, sc.inv_gain
        few, low_list, high_list, low, high = sc.few, sc.low_list, sc.high_list, sc.low, sc.high
        S, C, L, M = self.sensors, self.commands, self.lateness, self.masks
        excite, daq_cmd = self._excite, self._daq_cmd
        ctl = self.plan.controller
        if ctl is not None:
            step = ctl.step
            sens_all, act_all = self._sens_all, self._act_all
            sens_idx, act_idx, y_ctl = self._sens_idx, self._act_idx, self._y_ctl
        open_loop_zero = self._open_loop_zero
        measure = self.plan.measure_lateness
        period, t0 = self.period_s, self.t0
        perf = time.perf_counter
        stats = self.stats
        compute_total, compute_max, overruns = (stats.compute_total_s, stats.compute_max_s,
                                                stats.overruns)
        shift = k0 - row0
        M[row0:row0 + (k1 - k0)] = 0.0  # rows may be reused (the ring): only clamps are written
        next_k = self._next_k
        k = k0
        completed = False
        try:
            for k in range(k0, k1):
                if k == next_k:
                    self._apply(k)
                    next_k = self._next_k
                raw = read()
                started = perf()
                i = k - shift
                y = S[i]
                np.multiply(raw, inv_vpu, out=y)
                c = C[i]
                if ctl is None:
                    c[:] = excite[k]
                else:
                    if sens_all:
                        u = step(y)
                    else:
                        np.take(y, sens_idx, out=y_ctl)
                        u = step(y_ctl)
                    if act_all:
                        if open_loop_zero:
                            c[:] = u
                        else:
                            np.add(excite[k], u, out=c)
                    else:
                        c[:] = excite[k]
                        c[act_idx] += u
                wanted = c.tolist()
                if few:
                    kept = [lo if v < lo else hi if v > hi else v
                            for v, lo, hi in zip(wanted, low_list, high_list, strict=True)]
                    if kept != wanted:
                        c[:] = kept
                        M[i] = _mask(kept, wanted)
                else:
                    np.minimum(c, high, out=c)
                    np.maximum(c, low, out=c)
                    kept = c.tolist()
                    if kept != wanted:
                        M[i] = _mask(kept, wanted)
                np.multiply(c, inv_gain, out=daq_cmd)
                write(daq_cmd)
                now = perf()
                spent = now - started
                compute_total += spent
                if spent > compute_max:
                    compute_max = spent
                if spent > period:
                    overruns += 1
                if measure:
                    L[i] = now - (t0 + k * period)
                if over_seen():
                    raise Tripped("over_range", "sensor over-range", k)
                if fault_now():
                    raise Tripped("amplifier_fault", "amplifier fault", k)
            completed = True
        finally:
            #: Ticks whose rows are complete: all of them, or those before the one that raised
            #: (a safety trip completes its tick's row first).
            self.done = k1 if completed else k
            stats.compute_total_s, stats.compute_max_s, stats.overruns = (
                compute_total, compute_max, overruns)


def _mask(kept: list[float], wanted: list[float]) -> float:
    mask = 0
    for j, (a, b) in enumerate(zip(kept, wanted, strict=True)):
        if a != b:
            mask |= 1 << j
    return float(mask)


@dataclass
class Lateness:
    """Per-tick lateness of a run (see the module docstring), as stored in the run file.

    ``period_s``: one tick; ``ticks``: ticks measured; ``late``: ticks later than
    ``late_after_s`` (one period in single-point mode; a block acquisition's output buffer);
    ``p50_s``, ``p99_s``, ``max_s``: percentiles and maximum (s); ``counts`` per bin of
    ``edges_s`` (s; the last bin holds everything beyond).
    """

    period_s: float
    ticks: int
    late: int
    p50_s: float
    p99_s: float
    max_s: float
    counts: np.ndarray
    edges_s: np.ndarray
    late_after_s: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """The scalars (for printing and run-file attributes)."""
        return {"period_s": self.period_s, "ticks": self.ticks, "late": self.late,
                "p50_s": self.p50_s, "p99_s": self.p99_s, "max_s": self.max_s,
                "late_after_s": self.late_after_s or self.period_s}

    def __str__(self) -> str:
        pct = 100.0 * self.late / self.ticks if self.ticks else 0.0
        return (f"{self.late} of {self.ticks} ticks late ({pct:.3f} %), lateness p50 "
                f"{self.p50_s * 1e6:.0f} us, p99 {self.p99_s * 1e6:.0f} us, max "
                f"{self.max_s * 1e6:.0f} us (period {self.period_s * 1e6:.0f} us)")


def lateness_stats(lateness_s: np.ndarray, period_s: float,
                   late_after_s: float | None = None) -> Lateness:
    """Histogram, percentiles and late count of per-tick lateness (s); a tick is late beyond
    ``late_after_s`` (default one period).

    Examples
    --------
    >>> st = lateness_stats(np.array([1e-5, 2e-5, 5e-4]), 2e-4)
    >>> st.late, round(st.max_s, 6), int(st.counts.sum())
    (1, 0.0005, 3)
    """
    x = np.asarray(lateness_s, dtype=float)
    edges = LATENESS_EDGES_PERIODS * period_s
    after = float(late_after_s or period_s)
    if x.size == 0:
        return Lateness(period_s, 0, 0, 0.0, 0.0, 0.0, np.zeros(len(edges) - 1, np.int64), edges,
                        after)
    counts, _ = np.histogram(np.clip(x, edges[0], edges[-1]), bins=edges)
    p50, p99 = np.percentile(x, [50.0, 99.0])
    return Lateness(period_s, int(x.size), int(np.count_nonzero(x > after)), float(p50),
                    float(p99), float(x.max()), counts.astype(np.int64), edges, after)
