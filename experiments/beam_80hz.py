"""80 Hz disturbance rejection on the beam: a sine on Act2, the H-infinity controller on at 11.5 s.

The lab's main experiment, as it is run on the real beam:

1. Act2 (the outboard patch) plays an 80 Hz sine of ``--amplitude`` volts for ``--duration``
   seconds (20 s), faded in over ``--fade-in`` seconds so that the start does not ring the
   lightly damped modes. 80 Hz lies between the second (52 Hz) and third (126 Hz) bending modes.
2. The control loop runs in hardware-timed single-point mode at the rig's rate through the driver
   layer (:func:`labrig.loop.run_loop`): read the sensor, step the discrete controller, write Act1,
   every tick, with one sample of latency. The controller is off until ``--switch-on`` seconds
   (11.5 s), then switched on without a bump: it starts from rest and its output is blended in
   over 50 ms (:class:`labrig.controllers.StateSpaceController`). It does not track the sensor
   while off: its lightly damped 80 Hz resonator (the internal model of the sine) would build up
   the open-loop response times the resonator's gain, a command far beyond Act1's limits at the
   switch-on. The loop records a ``controller_on`` event at that time.
3. The 80 Hz amplitude of the sensor voltage is measured by lock-in over whole periods
   (:func:`labrig.analysis.amplitude_at`) before the switch-on (from ``--settle`` seconds after the
   fade-in to the switch-on) and after it (from ``--settle`` seconds after the switch-on to the
   end), and the reduction is reported in % and dB (:func:`labrig.analysis.reduction`), with the
   peak Act1 voltage against its limits and the clamp counts. The lab reached 80 % on the real
   beam; the design aims higher.
4. The sensitivity ``|S|`` of the loop is measured from the same record
   (:func:`measured_sensitivity`): away from the 80 Hz line the sensor noise is the only
   excitation and the closed loop passes it as ``S n``, so the ratio of the sensor's spectra
   with the controller on and off (fractional-octave bands) is ``|S|``; its largest value (the
   design keeps it at most 2, +6 dB) is reported next to the design's prediction. Bands average
   over the modes' narrow peaks, so a peak narrower than a band shows only partly; on the
   simulator the exact peak of ``|S|`` on its own linear plant is reported too
   (:func:`simulator_sensitivity`).

On the simulator the plant is the calibration's ``[plant]`` (``source = "fem"``: the piezo beam
FEM with modes the identified design model lacks, sensor noise, 16-bit quantisation, amplifier
limits and one sample of loop latency), never the identified model itself, so spillover shows.

The controller comes from the newest ``beam-design`` run in ``--out`` (or ``--controller``: a run
folder, a run file, or ``file.h5:/results/controllers/K5``). ``--all`` first runs
``beam-identify`` and ``beam-design`` into the same ``--out`` folder, so a fresh checkout needs
one command; ``--seed N`` seeds both (identify's excitation, design's starts), so the chain
repeats exactly. Figure: ``beam_80hz.png`` in the run folder (sensor voltage over time with the
switch-on and the two lock-in windows marked; Act1 and Act2 voltages below; measured ``|S|``).

Run: ``labrig run beam-80hz [--all] [--controller PATH] [--rig beam] [--out runs] [--paced]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from labrig import analysis
from labrig.controllers import StateSpaceController
from labrig.errors import LabrigError
from labrig.experiment import Experiment, add_run_arguments
from labrig.live import ExperimentView
from labrig.loop import run_loop
from labrig.modelfile import load_statespace
from labrig.progress import Progress
from labrig.rig import Rig
from labrig.store import newest_run, open_run

# --- parameters ---------------------------------------------------------------------------------
FREQUENCY_HZ = 80.0     # the disturbance, between the 2nd and 3rd bending modes
AMPLITUDE_V = 40.0      # peak Act2 voltage; inside Act2's -50..+150 V with a margin
DURATION_S = 20.0       # the whole test, as in the lab
SWITCH_ON_S = 11.5      # controller switched on here, as in the lab
SETTLE_S = 2.0          # margin after the fade-in and after the switch-on before each lock-in
FADE_IN_S = 0.5         # raised-cosine fade-in of the disturbance
TARGET_PERCENT = 80.0   # what the lab reached on the real beam
CONTROL_ACTUATOR = "act1"
DISTURBANCE_ACTUATOR = "act2"
SENSOR = "sensor"
CONTROLLER_NAME = "K5"  # name of the controller in a beam-design run


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="labrig run beam-80hz",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--controller", default=None,
                        help="beam-design run folder, run file, or file.h5:/group of a discrete "
                             "controller (default: the newest beam-design run in --out)")
    parser.add_argument("--all", action="store_true",
                        help="run beam-identify and beam-design first (into --out), then the test")
    parser.add_argument("--rig", default="beam", help="rig name or calibration file (beam)")
    parser.add_argument("--backend", default=None, help="override the DAQ backend (e.g. sim)")
    add_run_arguments(parser)
    parser.add_argument("--paced", action="store_true",
                        help="follow the wall clock (default: as fast as the simulator runs)")
    parser.add_argument("--frequency", type=float, default=FREQUENCY_HZ,
                        help=f"disturbance frequency, Hz ({FREQUENCY_HZ:g})")
    parser.add_argument("--amplitude", type=float, default=AMPLITUDE_V,
                        help=f"disturbance amplitude on act2, V peak ({AMPLITUDE_V:g})")
    parser.add_argument("--duration", type=float, default=DURATION_S,
                        help=f"test length, s ({DURATION_S:g})")
    parser.add_argument("--switch-on", type=float, default=SWITCH_ON_S,
                        help=f"controller switch-on time, s ({SWITCH_ON_S:g})")
    parser.add_argument("--settle", type=float, default=SETTLE_S,
                        help=f"margin before each lock-in window, s ({SETTLE_S:g})")
    parser.add_argument("--fade-in", type=float, default=FADE_IN_S,
                        help=f"fade-in of the disturbance, s ({FADE_IN_S:g})")
    parser.add_argument("--seed", type=int, default=None,
                        help="with --all: seed of beam-identify's excitation and of beam-design's "
                             "starts, so the chain repeats exactly (default: identify draws one "
                             "and records it, design uses its own default)")
    parser.add_argument("--design-args", default="",
                        help="with --all: extra arguments for beam-design, one string")
    parser.add_argument("--identify-args", default="",
                        help="with --all: extra arguments for beam-identify, one string")
    args = parser.parse_args(argv)
    before_window = (args.fade_in + args.settle, args.switch_on)
    after_window = (args.switch_on + args.settle, args.duration)
    if not (args.frequency > 0 and args.amplitude > 0 and args.fade_in >= 0 and args.settle >= 0):
        parser.error("--frequency and --amplitude must be positive, --fade-in and --settle >= 0")
    for name, (t0, t1) in (("before", before_window), ("after", after_window)):
        if t1 - t0 < 10.0 / args.frequency:
            parser.error(f"the {name} window [{t0:g}, {t1:g}) s holds fewer than 10 periods of "
                         f"{args.frequency:g} Hz: check --duration, --switch-on, --settle and "
                         "--fade-in (fade-in + settle < switch-on, switch-on + settle < duration)")
    out = Path(args.out)

    if args.all:
        _run_chain(args, out)
    source = args.controller or _newest_run(out, "beam-design", "labrig run beam-design")
    controller_sys = load_controller(source)

    started = time.monotonic()
    with Rig.open(args.rig, backend=args.backend) as rig:
        rate = rig.sample_rate_hz
        if args.frequency >= rate / 2:
            parser.error(f"--frequency must stay below the Nyquist frequency {rate / 2:g} Hz")
        for name in (CONTROL_ACTUATOR, DISTURBANCE_ACTUATOR):
            if name not in rig.actuators:
                raise LabrigError(f"{rig.calibration_path}: rig {rig.name!r} has no actuator "
                                  f"{name!r} (beam-80hz needs {CONTROL_ACTUATOR} and "
                                  f"{DISTURBANCE_ACTUATOR})")
        low, high = rig.limits_v[rig.actuators.index(DISTURBANCE_ACTUATOR)]
        if not (low < -args.amplitude and args.amplitude < high):
            parser.error(f"--amplitude {args.amplitude:g} V leaves act2's limits_v "
                         f"[{low:g}, {high:g}] V of {rig.calibration_path}")
        plant_source = rig.calibration.plant.source if rig.plant is not None else "hardware"
        if plant_source == "placeholder":
            print(f"beam-80hz: WARNING: {rig.calibration_path} simulates the PLACEHOLDER plant "
                  "([plant] source = \"placeholder\"); set source = \"fem\" to test on the beam's "
                  "physics model", file=sys.stderr)
        n = int(round(args.duration * rate))
        t = np.arange(n) / rate
        disturbance = args.amplitude * fade_in(t, args.fade_in) * np.sin(
            2 * np.pi * args.frequency * t)
        controller = StateSpaceController(controller_sys, track_when_off=False)
        params = {"frequency_hz": args.frequency, "amplitude_v": args.amplitude,
                  "duration_s": args.duration, "switch_on_s": args.switch_on,
                  "settle_s": args.settle, "fade_in_s": args.fade_in, "paced": args.paced,
                  "controller": str(source), "controller_order": controller.order,
                  "plant_source": plant_source, "sample_rate_hz": rate,
                  "before_window_s": list(before_window), "after_window_s": list(after_window)}
        view = ExperimentView(f"{args.frequency:g} Hz test", sensor=SENSOR,
                              lockin_hz=args.frequency, actuator=CONTROL_ACTUATOR)
        with Experiment("beam-80hz", rig=rig, params=params, out=out, live=args.live,
                        live_options={"view": view}) as run:
            run.save_controller(CONTROLLER_NAME, controller_sys, source=str(source))
            res = run_loop(rig, controller, n_samples=n, sample_rate_hz=rate, paced=args.paced,
                           excitation={DISTURBANCE_ACTUATOR: disturbance},
                           switch_on_s=args.switch_on,
                           progress=Progress("beam-80hz: running", quiet=args.quiet))
            y = res.sensor(SENSOR)
            before, _ = analysis.amplitude_at(y, rate, args.frequency, *before_window)
            after, _ = analysis.amplitude_at(y, rate, args.frequency, *after_window)
            red = analysis.reduction(before, after)
            f_s, s_measured = measured_sensitivity(y, rate, before_window, after_window)
            j_max = int(np.argmax(s_measured))
            sim_s = simulator_sensitivity(rig, controller_sys, args.frequency)
            u1 = res.actuator(CONTROL_ACTUATOR)
            limits1 = rig.limits_v[rig.actuators.index(CONTROL_ACTUATOR)]
            peak_u1 = float(np.max(np.abs(u1)))
            run.metric("amplitude_before_v", before, "V")
            run.metric("amplitude_after_v", after, "V")
            run.metric("reduction_db", red.db, "dB")
            run.metric("peak_act1_v", peak_u1, "V")
            run.metric("act1_limits_v", np.asarray(limits1, dtype=float), "V")
            run.metric("peak_act2_v", float(np.max(np.abs(res.actuator(DISTURBANCE_ACTUATOR)))),
                       "V")
            for name, count in res.clamped.items():
                run.metric(f"clamped_{name}", count, "samples")
            run.metric("late_samples", res.late_samples, "samples")
            run.metric("overruns", res.overruns, "iterations")
            run.metric("compute_mean_us", res.compute_us_mean, "us")
            run.metric("compute_max_us", res.compute_us_max, "us")
            run.metric("measured_sensitivity_hz", f_s, "Hz")
            run.metric("measured_sensitivity", s_measured, "1")
            run.metric("measured_max_sensitivity", s_measured[j_max], "1")
            run.metric("measured_max_sensitivity_hz", f_s[j_max], "Hz")
            if sim_s is not None:
                run.metric("simulator_max_sensitivity", sim_s[1], "1")
                run.metric("simulator_max_sensitivity_hz", sim_s[0], "Hz")
                run.metric("simulator_predicted_reduction_percent", 100 * (1 - sim_s[2]), "%")
            predicted = _design_metric(source, "predicted_reduction_percent")
            predicted_max_s = _design_metric(source, "max_sensitivity")
            design_hz = _design_param(source, "frequency_hz")
            if predicted is not None:
                run.metric("predicted_reduction_percent", predicted, "%")
            if predicted_max_s is not None:
                run.metric("predicted_max_sensitivity", predicted_max_s, "1")
            run.headline("reduction_percent", red.percent, "%")
            figure = run.folder / "beam_80hz.png"
            _figure(figure, res, args, before_window, after_window, limits1, (f_s, s_measured))
            elapsed = time.monotonic() - started
            run.metric("wall_time_s", elapsed, "s")

    met = "met" if red.percent >= TARGET_PERCENT else "NOT met"
    print(f"beam-80hz: {args.frequency:g} Hz, {args.amplitude:g} V on {DISTURBANCE_ACTUATOR}, "
          f"controller {controller.order} states from {source}, on at {args.switch_on:g} s; "
          f"{args.duration:g} s at {rate:g} Hz ({n} ticks, plant: {plant_source}) in "
          f"{elapsed:.1f} s")
    print(f"  {SENSOR} {args.frequency:g} Hz amplitude: before {before:.5g} V "
          f"({before_window[0]:g}-{before_window[1]:g} s), after {after:.5g} V "
          f"({after_window[0]:g}-{after_window[1]:g} s)")
    predicted_text = "" if predicted is None else f"; the design predicted {predicted:.1f} %"
    if predicted is not None and design_hz is not None and design_hz != args.frequency:
        predicted_text += f" at its {design_hz:g} Hz"
    print(f"  reduction: {red.percent:.1f} % ({red.db:.1f} dB); target >= {TARGET_PERCENT:g} %: "
          f"{met}{predicted_text}")
    predicted_s_text = ("" if predicted_max_s is None
                        else f" (the design predicted max {predicted_max_s:.2f})")
    print(f"  sensitivity measured from the sensor noise (spectrum on / off, "
          f"{f_s[0]:.0f}-{f_s[-1]:.0f} Hz): max |S| = {s_measured[j_max]:.2f} "
          f"({20 * np.log10(s_measured[j_max]):+.1f} dB) at {f_s[j_max]:.0f} Hz"
          f"{predicted_s_text}")
    if sim_s is not None:
        print(f"  the simulator's linear plant (FEM and front end, ZOH, one sample of latency) "
              f"with this controller: max |S| = {sim_s[1]:.2f} at {sim_s[0]:.1f} Hz; "
              f"predicted reduction at {args.frequency:g} Hz {100 * (1 - sim_s[2]):.1f} %")
    print(f"  {CONTROL_ACTUATOR} peak {peak_u1:.2f} V within limits [{limits1[0]:g}, "
          f"{limits1[1]:g}] V; clamped samples: "
          + ", ".join(f"{k} {v}" for k, v in res.clamped.items()))
    print(f"  loop: {res.late_samples} late samples, {res.overruns} overruns, compute "
          f"{res.compute_us_mean:.1f} us mean / {res.compute_us_max:.0f} us max")
    print(f"  run file: {run.path}; figure: {figure}")
    return 0


def fade_in(t_s: np.ndarray, fade_s: float) -> np.ndarray:
    """Raised-cosine envelope rising from 0 to 1 over ``fade_s`` seconds, shape of ``t_s``.

    Example:
        >>> fade_in(np.array([0.0, 0.25, 0.5, 1.0]), 0.5).tolist()
        [0.0, 0.5, 1.0, 1.0]
    """
    t_s = np.asarray(t_s, dtype=float)
    if fade_s <= 0:
        return np.ones_like(t_s)
    x = np.clip(t_s / fade_s, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def measured_sensitivity(y: np.ndarray, rate_hz: float, before_s: tuple[float, float],
                         after_s: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The loop's sensitivity magnitude measured from the sensor record ``y`` (samples,): the
    amplitude ratio of its spectra with the controller on (``after_s`` window) and off
    (``before_s``), :func:`labrig.analysis.spectrum_ratio`. Away from the disturbance line the
    sensor noise is the only excitation, and the loop passes it as ``S n``. Returns band
    frequencies (Hz) and ``|S|``, shape (bands,) each.

    Example: ``f, s = measured_sensitivity(y, 5000.0, (2.5, 11.5), (13.5, 20.0))``.
    """
    parts = [y[int(round(t0 * rate_hz)):int(round(t1 * rate_hz))] for t0, t1 in (before_s, after_s)]
    segment_s = min(1.0, min(p.size for p in parts) / rate_hz / 4)
    return analysis.spectrum_ratio(*parts, rate_hz, segment_s=segment_s,
                                   band_hz=(max(2.0, 1.0 / segment_s), 0.45 * rate_hz))


def simulator_sensitivity(rig: Rig, controller: object,
                          frequency_hz: float) -> tuple[float, float, float] | None:
    """``(peak_hz, max |S|, |S(frequency_hz)|)``: the peak of the sensitivity of the loop on the
    simulator's own linear plant (``rig.measured_plant``: the FEM with the sensor front end),
    sampled as the loop runs it (zero-order hold, one sample of latency), and its value at the
    test frequency (``1 - |S|`` is the reduction that plant predicts there, since the Act2
    disturbance reaches the sensor as ``S G2 d``); ``None`` on hardware. Example:
    ``simulator_sensitivity(rig, K, 80.0)`` gives ``(9.7, 1.76, 0.0002)``."""
    plant = rig.measured_plant
    if plant is None:
        return None
    rate = 1.0 / float(controller.dt)
    f = np.geomspace(0.05, 0.49 * rate, 8000)
    s = np.abs(analysis.loop_sensitivity(plant, controller, f, latency_samples=1))
    j = int(np.argmax(s))
    at = np.abs(analysis.loop_sensitivity(plant, controller, np.array([frequency_hz]),
                                          latency_samples=1))[0]
    return float(f[j]), float(s[j]), float(at)


def load_controller(source: str | Path) -> object:
    """The discrete controller named by ``source``: a beam-design run folder or run file (its
    ``/results/controllers/K5``), or a ``file.h5:/group`` reference / model file."""
    text = str(source)
    path = Path(text)
    if path.is_dir():
        path = path / "run.h5"
    if ":" not in text.replace("\\", "/").split("/")[-1] and path.suffix == ".h5":
        if not path.is_file():
            raise LabrigError(f"--controller: {path} does not exist")
        try:
            run = open_run(path)
        except LabrigError:  # not a run file: a model file with the controller at its root
            return load_statespace(path)
        with run:
            controllers = run.results.controllers
            if CONTROLLER_NAME in controllers:
                return controllers[CONTROLLER_NAME]
            if len(controllers) == 1:
                return next(iter(controllers.values()))
            raise LabrigError(f"--controller: {path} holds no controller {CONTROLLER_NAME!r} "
                              f"(controllers: {sorted(controllers) or 'none'}); is it a "
                              "beam-design run?")
    return load_statespace(text)


def _newest_run(out: Path, experiment: str, command: str) -> Path:
    path = newest_run(out, experiment)
    if path is None:
        raise LabrigError(f"no completed {experiment} run in {out}/: run '{command} --out {out}' "
                          f"first, or 'labrig run beam-80hz --all' for identify -> design -> test")
    return path


def _run_chain(args: argparse.Namespace, out: Path) -> None:
    """beam-identify, then beam-design on its model, into ``out`` (``--all``)."""
    from labrig.commands.run import run_experiment

    common = ["--rig", args.rig, "--out", str(out), "--live", args.live]
    common += ["--quiet"] * args.quiet
    if args.backend:
        common += ["--backend", args.backend]
    seed = [] if args.seed is None else ["--seed", str(args.seed)]
    code = run_experiment("beam-identify", common + seed + args.identify_args.split())
    if code:
        raise LabrigError(f"beam-identify ended with exit code {code}; beam-80hz --all stopped")
    identified = _newest_run(out, "beam-identify", "labrig run beam-identify")
    code = run_experiment("beam-design", ["--model", str(identified), "--out", str(out),
                                          "--live", args.live, "--rig", args.rig]
                          + ["--quiet"] * args.quiet
                          + seed + args.design_args.split())
    if code:
        raise LabrigError(f"beam-design ended with exit code {code}; beam-80hz --all stopped")


def _design_value(source: str | Path, read: Callable[[Any], Any]) -> float | None:
    """``read(run)`` as a float when ``source`` is a beam-design run (folder or run file), else
    ``None`` (a controller given as a model file has no design record)."""
    path = Path(str(source))
    path = path / "run.h5" if path.is_dir() else path
    if path.suffix != ".h5" or not path.is_file():
        return None
    try:
        with open_run(path) as run:
            value = read(run)
    except LabrigError:
        return None
    return None if value is None else float(value)


def _design_metric(source: str | Path, name: str) -> float | None:
    """A scalar metric of the design (e.g. the predicted reduction)."""
    return _design_value(source, lambda run: getattr(run.results.metrics.get(name), "value", None))


def _design_param(source: str | Path, name: str) -> float | None:
    """A numeric parameter of the design (e.g. its ``frequency_hz``)."""
    return _design_value(source, lambda run: run.metadata.get("parameters", {}).get(name))


def _figure(path: Path, res: object, args: argparse.Namespace, before: tuple[float, float],
            after: tuple[float, float], limits: np.ndarray,
            sensitivity: tuple[np.ndarray, np.ndarray]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = res.t_s
    fig = plt.figure(figsize=(10, 8.5))
    grid = fig.add_gridspec(3, 1, height_ratios=[2, 1, 1.2])
    ax1 = fig.add_subplot(grid[0])
    ax2 = fig.add_subplot(grid[1], sharex=ax1)
    ax3 = fig.add_subplot(grid[2])
    ax1.plot(t, res.sensor(SENSOR), lw=0.4, color="C0")
    for ax in (ax1, ax2):
        ax.axvline(args.switch_on, color="C3", lw=1.2)
    ax1.axvspan(*before, color="0.85", zorder=0, label="lock-in windows")
    ax1.axvspan(*after, color="0.85", zorder=0)
    ax1.text(args.switch_on, ax1.get_ylim()[1], " controller on", color="C3", va="top")
    ax1.set_ylabel(f"{SENSOR} (V)")
    ax1.set_title(f"Beam, {args.frequency:g} Hz disturbance of {args.amplitude:g} V on "
                  f"{DISTURBANCE_ACTUATOR}")
    ax1.legend(loc="lower left")
    ax2.plot(t, res.actuator(DISTURBANCE_ACTUATOR), lw=0.4, color="0.6",
             label=f"{DISTURBANCE_ACTUATOR} (disturbance)")
    ax2.plot(t, res.actuator(CONTROL_ACTUATOR), lw=0.5, color="C1",
             label=f"{CONTROL_ACTUATOR} (control)")
    ax2.set_ylabel("patch voltage (V)")
    ax2.set_xlabel("time (s)")
    ax2.set_title(f"{CONTROL_ACTUATOR} limits [{limits[0]:g}, {limits[1]:g}] V", fontsize=9)
    ax2.legend(loc="lower left", fontsize=8)
    f_s, s_measured = sensitivity
    ax3.semilogx(f_s, 20 * np.log10(s_measured), marker=".", color="C0",
                 label="|S| measured: sensor spectrum on / off")
    ax3.axhline(20 * np.log10(2.0), color="C3", lw=0.8, ls="--", label="+6 dB")
    ax3.axvline(args.frequency, color="0.5", lw=0.8)
    ax3.set_xlabel("frequency (Hz)")
    ax3.set_ylabel("|S| (dB)")
    ax3.legend(loc="lower right", fontsize=8)
    for ax in (ax1, ax2, ax3):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
