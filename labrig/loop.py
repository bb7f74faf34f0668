"""The single-point control loop: read one sample -> controller -> write one sample, per tick.

``run_loop(rig, controller, duration_s)`` runs the DAQ in hardware-timed single-point mode (on the
simulator: as fast as possible, or ``paced=True`` to the wall clock). Each tick reads every sensor
(in the sensors' units), feeds the controller the sensors it names, adds its outputs to the
open-loop ``excitation`` of the actuators it names, clamps the command to the calibration's limits
(the rig's :class:`~labrig.realtime.ticks.Scaling`; counted, reported as ``"clamp"`` events) and
writes it. The command computed from sample ``k`` reaches the patches at tick ``k + 1``: one sample
of latency, which a design must include.

Where the ticks run: a paced or hardware-timed loop runs in the rig's real-time worker process
(:mod:`labrig.realtime`), which checks safety (sensor over-range, amplifier fault) after every
tick and measures every tick's lateness; the blocks reach the rig's sinks through a shared-memory
ring. A fast simulator loop runs in this process, with the same tick code. A rig opened with
``engine="inprocess"`` runs every loop here (the design before the worker).

Every ``block_s`` seconds the block of readings and commands goes to the rig's sinks (streams
``"sensors"`` and ``"actuators"``). On every way out (end, safety trip, exception, Ctrl-C,
SIGTERM) the outputs are zeroed and the amplifiers disabled.

Counted: ``late_samples`` (ticks the loop missed, from the DAQ), ``overruns`` (iterations whose
compute time, from the sample's arrival to the write, exceeded one sample period) and, for a
paced or hardware-timed loop, the per-tick ``lateness`` (:class:`~labrig.realtime.ticks.Lateness`,
stored in the run file).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

import numpy as np

from drivers.base import TimingMode
from labrig.controllers import Controller
from labrig.realtime.ticks import LoopPlan, TickLoop, Tripped, lateness_stats, mask_counts
from labrig.rig import Acquisition

if TYPE_CHECKING:
    from labrig.rig import Rig

DEFAULT_BLOCK_S = 0.01

#: The result of a loop: the same type as an acquisition's.
LoopResult = Acquisition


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
    on_start: Callable[[Any], None] | None = None,
) -> Acquisition:
    """Run ``controller`` on ``rig`` for ``duration_s`` seconds (or ``n_samples`` ticks).

    Parameters
    ----------
    rig : Rig
        The opened rig.
    controller : Controller or None
        ``None`` for an open-loop single-point run. It must be picklable when the loop runs in
        the worker (:class:`labrig.controllers.StateSpaceController` is).
    duration_s : float, optional
        Seconds of ticks (or give ``n_samples``).
    sample_rate_hz : float, optional
        Defaults to the rig's rate; must match a discrete controller's ``dt``.
    paced : bool
        Follow the wall clock on the simulator (hardware always does).
    excitation : dict or array, optional
        Open-loop patch voltages added to the commands (``{actuator: (n,) array}`` or
        ``(n, actuators)``).
    switch_on_s : float or None
        When the controller is switched on (bumpless; ``None`` keeps it off, ``0`` runs it from
        the first tick); it is reset to rest at the start and switched off before that.
    block_s : float
        Seconds per block sent to the sinks (and between the worker's command checks).
    progress : callable, optional
        ``progress(done, total)`` after each block.
    on_start : callable, optional
        Called with the :class:`labrig.realtime.host.WorkerRun` once a worker loop started
        (commands at ticks: ``switch``, ``excite``, ``stop``); not called in-process.

    Returns
    -------
    Acquisition
        (``LoopResult``) the readings, the commands, the counts and the lateness.

    Raises
    ------
    ValueError
        A bad argument or a controller whose rate or channel names do not fit the rig.
    labrig.errors.SafetyError
        A sensor over-range or an amplifier fault stopped the run.

    Examples
    --------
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
    sens_idx = act_idx = None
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
        sens_idx = np.array([rig.sensors.index(n) for n in controller.inputs], dtype=int)
        act_idx = np.array([rig.actuators.index(n) for n in controller.outputs], dtype=int)
    excite = None if excitation is None else rig.excitation_array(excitation, n_samples)
    block = max(1, min(n_samples, int(round(block_s * rate))))
    switch_k = None if switch_on_s is None else int(round(switch_on_s * rate))
    on_worker = rig.uses_worker(paced)
    plan = LoopPlan(n_samples, rate, block, controller, excite, switch_k, sens_idx, act_idx,
                    measure_lateness=paced or rig.backend != "sim" or on_worker)
    t0 = rig.time_s
    stream_names = rig.open_streams(rate, t0, streams)
    if on_worker:
        return _on_worker(rig, plan, paced, t0, stream_names, progress, on_start)
    return _in_process(rig, plan, paced, t0, stream_names, progress)


def _finish(rig: Rig, plan: LoopPlan, t0: float, sensors: np.ndarray, commands: np.ndarray,
            late: int, overruns: int, compute_total_s: float, compute_max_s: float,
            masks: np.ndarray, lateness: np.ndarray | None, streams: tuple[str, str],
            worker: dict[str, Any] | None) -> Acquisition:
    rate = plan.sample_rate_hz
    if late:
        rig.event("late_samples", f"{late} ticks were missed by the loop", rig.time_s)
    if overruns:
        rig.event("overruns", f"{overruns} iterations took longer than one sample period",
                  rig.time_s)
    stats = None
    if lateness is not None:
        stats = lateness_stats(lateness, 1.0 / rate)
        rig.record_timing(streams[0], stats, worker)
    n = max(1, sensors.shape[0])
    counts = mask_counts(masks, len(rig.actuators))
    return Acquisition(
        rate, t0, sensors, commands, tuple(rig.sensors), tuple(rig.actuators),
        tuple(rig.sensor_units), {a: int(c) for a, c in zip(rig.actuators, counts, strict=True)},
        late, streams, overruns, compute_total_s / n * 1e6, compute_max_s * 1e6,
        None if plan.switch_k is None else t0 + plan.switch_k / rate, stats, worker, lateness)


def _on_worker(rig: Rig, plan: LoopPlan, paced: bool, t0: float, streams: tuple[str, str],
               progress: Callable[[int, int], None] | None,
               on_start: Callable[[Any], None] | None) -> Acquisition:
    sensors, commands, lateness, masks, info = rig.run_on_worker(
        {"kind": "loop", "plan": plan, "paced": paced, "block": plan.block},
        plan.n_samples, plan.sample_rate_hz, t0, streams, progress, on_start)
    rig.worker_outcome(info, t0, plan.sample_rate_hz)
    return _finish(rig, plan, t0, sensors, commands, int(info.get("late_samples", 0)),
                   int(info.get("overruns", 0)), float(info.get("compute_total_s", 0.0)),
                   float(info.get("compute_max_s", 0.0)), masks, lateness, streams,
                   info["worker"])


def _in_process(rig: Rig, plan: LoopPlan, paced: bool, t0: float, streams: tuple[str, str],
                progress: Callable[[int, int], None] | None) -> Acquisition:
    n_samples, rate, block = plan.n_samples, plan.sample_rate_hz, plan.block
    n_s, n_a = len(rig.sensors), len(rig.actuators)
    sensors = np.empty((n_samples, n_s))
    commands = np.empty((n_samples, n_a))
    masks = np.zeros(n_samples)
    lateness = np.zeros(n_samples) if plan.measure_lateness else None
    controller = plan.controller
    if controller is not None:
        controller.reset()
        if plan.switch_k is None or plan.switch_k > 0:
            controller.switch_off()
    reader, writer = rig.start(TimingMode.SINGLE_POINT, rate, paced=paced)
    tl = TickLoop(plan, rig.scaling, rig.safety, reader, writer, sensors, commands,
                  lateness if lateness is not None else np.zeros(0), masks)
    tl.start_clock(rig.daq.clock_start_s or time.perf_counter())
    done = 0
    k_block = 0
    reported = 0
    try:
        while done < n_samples:
            stop = min(n_samples, done + block)
            try:
                tl.run_block(done, stop, done)
            except Tripped as trip:
                done = trip.tick + 1
                rig.time_s = t0 + done / rate
                rig.check_safety(reader, rig.time_s)
                rig._trip(trip.kind, trip.message, rig.time_s)
            except BaseException:
                done = tl.done
                raise
            done = stop
            for k, kind, message in tl.stats.events[reported:]:
                rig.event(kind, message, t0 + k / rate)
            reported = len(tl.stats.events)
            rig.time_s = t0 + done / rate
            rig.write_streams(streams, sensors[k_block:done], commands[k_block:done])
            block_masks = masks[k_block:done]
            if block_masks.any():
                rig.report_clamps(mask_counts(block_masks, n_a), t0 + k_block / rate)
            k_block = done
            rig.check_safety(reader, rig.time_s)
            if progress is not None:
                progress(done, n_samples)
        late = int(rig.daq.late_samples)
    finally:
        rig.time_s = t0 + done / rate
        for k, kind, message in tl.stats.events[reported:]:
            rig.event(kind, message, t0 + k / rate)
        try:
            rig.safe_stop()
        finally:
            if k_block < done:  # the samples of an interrupted block still reach the sinks
                rig.write_streams(streams, sensors[k_block:done], commands[k_block:done])
        if controller is not None:
            controller.switch_off()
    st = tl.stats
    return _finish(rig, plan, t0, sensors, commands, late, st.overruns, st.compute_total_s,
                   st.compute_max_s, masks, lateness, streams, None)
