"""Identify the beam: multisines on Act1 and Act2, a 14th-order PEM model, checked on a new record.

What the 14 states hold, and why. The data determine what an order-14 model can hold. The
multisine excites ``--band`` (3-600 Hz), where the beam has five bending modes (10, 52, 126, 271
and 457 Hz on the shipped FEM beam): 10 states. The readings pass the sensor's front end, a
first-order high-pass (0.41 Hz on the beam: 10 MOhm buffer and the 38.7 nF patch), which is known
from the calibration; it is removed rather than identified: the actuator records are filtered by
the same high-pass (its bilinear discretisation, from rest at the first sample, as the physical
filter started), so the record relates high-passed patch volts to the readings, i.e. the
structure alone (``y = G F u = G (F u)``; see ``IdData.prefilter``). The modes above the band are
not excited near their resonances, yet they shape the response inside it: the next ones (735 and
981 Hz) are too close for a constant feedthrough to stand for them (at 600 Hz the 735 Hz mode
responds three times its static value). The remaining 4 states are this residual dynamics: two
residual modes that start above the band (``pem(..., band_hz=...)``), whose frequencies and
residues are fitted and whose damping is held (the data say nothing about a damping away from
its resonance). They are not modes the data resolve: the modal table lists the in-band modes
only, the residual states are reported and stored apart. Without them (order 10 + feedthrough)
the residuals are far from white; a wider band instead (7 modes to 1100 Hz) leaves the 1287 Hz
mode as an unmodelled tail. The sample rate stays 5 kHz (the control loop's), so the model is
used at the loop's rate without resampling. Means are not removed: the sensor is AC-coupled
and the multisine zero-mean, and subtracting a record's mean while the slow transients decay
adds a step no model produces.

1. Excitation: a random-phase multisine with minimised crest factor (labrig.ident.multisine) on
   each actuator, independent phases per actuator, flat over ``--band``, peak ``--amplitude``
   volts at the patch (20 V), checked against the calibration's ``limits_v`` before anything is
   sent; ``--periods`` periods of ``--period`` seconds (6 x 1 s). A second record with new
   phases (``--validation-periods``, 4) is the validation data. Both records are prefiltered
   (front end), then the first period of each is dropped (transient; x0 is estimated anyway).
2. Identification: ``labrig.ident.pem`` of order ``--order`` (14) in innovations form, started
   from the best subspace estimate (PO-MOESP at several decimations) reduced to its in-band modes
   plus residual modes above the band, refined by Levenberg-Marquardt with the initial state
   estimated; ``--focus prediction`` (default) or ``simulation`` (output error).
3. Validation on the second record: fit % per output with x0 estimated (as MATLAB's compare),
   residual whiteness and input-independence tests at 99 %, and the model's frequency response
   against the Welch estimate from both records. The modal table (frequency, damping) is printed
   next to the simulated plant's modes (on hardware: of ``--reference``, a model file).
4. Stored in the run file: both records as acquired (streams ``sensors``/``actuators`` and
   ``validation_sensors``/``validation_actuators``), the model at ``/results/models/beam14``, the
   subspace start at ``/results/models/beam14_subspace``, and ``beam14_readings``: beam14 in
   series with the discrete front end (15 states, what the raw readings see); K, x0, the modal
   table (in-band modes), the residual dynamics, the front-end prefilter's coefficients, the
   singular values, the loss history, the fits and test statistics.

The stored model ``beam14``: discrete at the rig's sample rate (5 kHz), inputs ``act1``, ``act2``
(volts at the patches), output ``sensor`` (the open-circuit patch voltage in the reading's unit,
V): the structure WITHOUT the sensor's front end (attribute ``front_end = "removed"``). It is
therefore the right simulator plant: a calibration uses it with ``[plant] source = "file"``,
``model = "<run.h5>:/results/models/beam14"`` (or the file written by ``--model-file``), and the
rig adds the front end as for any plant. For control design the front end multiplies the loop
by ``F`` (at 80 Hz: gain 0.99997, phase +0.29 degrees).

Run: ``labrig run beam-identify [--rig beam] [--backend sim] [--out runs] [--order 14]
[--focus prediction] [--model-file beam14.h5]``.
"""

from __future__ import annotations

import argparse
import secrets
import sys
import time
from pathlib import Path

import control
import numpy as np

from labrig.errors import LabrigError
from labrig.experiment import Experiment, add_run_arguments
from labrig.ident import IdData, modal_table, multisine, pem
from labrig.ident.validation import compare, frequency_check, residual_test
from labrig.modelfile import load_statespace, save_statespace
from labrig.progress import Progress
from labrig.rig import Rig, sensor_front_end

ACTUATORS = ("act1", "act2")
SENSOR = "sensor"
ORDER = 14
PERIOD_S = 1.0          # 1 Hz frequency resolution
PERIODS = 6             # estimation record; the first is dropped
VALIDATION_PERIODS = 4  # validation record; the first is dropped
AMPLITUDE_V = 20.0      # peak patch voltage, well inside -50..+150 V
BAND_HZ = (3.0, 600.0)  # covers the bending modes below 500 Hz (docs/physics.md)
MODEL_MAPS = ("act1, act2 (V at the patches) -> sensor (open-circuit patch voltage, reading "
              "units), sensor front end removed")
READINGS_MAPS = "act1, act2 (V at the patches) -> sensor readings, sensor front end included"


def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="labrig run beam-identify",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--rig", default="beam", help="rig name or calibration file (beam)")
    parser.add_argument("--backend", default=None, help="override the DAQ backend (e.g. sim)")
    add_run_arguments(parser)
    parser.add_argument("--order", type=int, default=ORDER, help=f"model order ({ORDER})")
    parser.add_argument("--focus", default="prediction", choices=("prediction", "simulation"),
                        help="PEM criterion (prediction)")
    parser.add_argument("--period", type=float, default=PERIOD_S,
                        help=f"multisine period, s ({PERIOD_S:g})")
    parser.add_argument("--periods", type=int, default=PERIODS,
                        help=f"estimation periods, the first dropped ({PERIODS})")
    parser.add_argument("--validation-periods", type=int, default=VALIDATION_PERIODS,
                        help=f"validation periods, the first dropped ({VALIDATION_PERIODS})")
    parser.add_argument("--amplitude", type=float, default=AMPLITUDE_V,
                        help=f"peak patch voltage of each multisine, V ({AMPLITUDE_V:g})")
    parser.add_argument("--band", type=float, nargs=2, default=BAND_HZ, metavar=("LOW", "HIGH"),
                        help=f"excited band, Hz ({BAND_HZ[0]:g} {BAND_HZ[1]:g})")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of the estimation phases (validation: seed + 1); random if "
                             "omitted, recorded in the run file either way")
    parser.add_argument("--model-file", default=None,
                        help="also write the model to this HDF5 model file")
    parser.add_argument("--reference", default=None,
                        help="model whose modes the table compares with (default: the "
                             "simulated plant)")
    args = parser.parse_args(argv)
    if args.order < 2 or args.period <= 0 or args.periods < 2 or args.validation_periods < 2:
        parser.error("need --order >= 2, --period > 0, --periods >= 2, --validation-periods >= 2")
    if not (0 <= args.band[0] < args.band[1]) or args.amplitude <= 0:
        parser.error("need 0 <= LOW < HIGH for --band and a positive --amplitude")
    return args


def reference_modes(plant, band_hz: tuple[float, float]) -> np.ndarray:
    """Natural frequencies (Hz) of the oscillatory modes of ``plant`` inside ``band_hz``."""
    f = np.array([m.frequency_hz for m in modal_table(plant) if m.damping_ratio < 1.0])
    return f[(f >= band_hz[0]) & (f <= band_hz[1])]


def front_end_filter(sensor, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(numerator, denominator) in ``z^-1`` of the sensor's front end, normalised to its pass-band
    gain (readings are divided by it), discretised by the bilinear map: the readings are samples
    of the continuous front end driven by the continuous patch response, not a held signal, and
    on the beam the bilinear map matches the continuous high-pass to 3e-5 over 3-600 Hz, where
    the step-invariant (ZOH) map is off by 3e-4, which the residual tests then see.

    Example:
        >>> from labrig.calibration import FrontEnd, Sensor
        >>> fe = FrontEnd("buffer", patch_capacitance_f=38.7e-9, input_impedance_ohm=1e7,
        ...               buffer_gain_v_per_v=0.1)
        >>> s = Sensor("s", "ai0", (-10.0, 10.0), fe)
        >>> b, a = front_end_filter(s, 5000.0)
        >>> [round(float(c), 6) for c in (*b, *a)]
        [0.999742, -0.999742, 1.0, -0.999483]
    """
    fe = sensor_front_end(sensor) * (1.0 / sensor.volts_per_unit)
    tf = control.ss2tf(control.c2d(fe, 1.0 / rate_hz, "tustin"))
    return np.ravel(tf.num[0][0]), np.ravel(tf.den[0][0])


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    seed = args.seed if args.seed is not None else secrets.randbits(31)
    seeds = {"estimation": seed, "validation": seed + 1}
    started = time.monotonic()
    with Rig.open(args.rig, backend=args.backend) as rig:
        for name in (*ACTUATORS, SENSOR):
            if name not in rig.actuators + rig.sensors:
                raise LabrigError(f"{rig.calibration_path}: rig {rig.name!r} has no channel "
                                  f"{name!r} (beam-identify needs act1, act2 and sensor)")
        rate = rig.sample_rate_hz
        if args.band[1] >= rate / 2:
            raise LabrigError(f"--band must stay below the Nyquist frequency {rate / 2:g} Hz")
        period = int(round(args.period * rate))
        limits = rig.limits_v[[rig.actuators.index(a) for a in ACTUATORS]]

        def excitation(which: str, n_periods: int):
            return multisine(period, rate, tuple(args.band), amplitude_v=args.amplitude,
                             n_channels=len(ACTUATORS), n_periods=n_periods, seed=seeds[which],
                             limits_v=limits)

        b_fe, a_fe = front_end_filter(rig.calibration.sensors[SENSOR], rate)
        x_est = excitation("estimation", args.periods)
        x_val = excitation("validation", args.validation_periods)
        reference = load_statespace(args.reference) if args.reference else rig.plant
        plant_source = rig.calibration.plant.source if rig.plant is not None else "hardware"
        params = {"order": args.order, "focus": args.focus, "period_s": args.period,
                  "periods": args.periods, "validation_periods": args.validation_periods,
                  "amplitude_v": args.amplitude, "band_hz": list(args.band),
                  "sample_rate_hz": rate, "plant_source": plant_source,
                  "crest_factor": x_est.crest_factor().tolist()}
        with Experiment("beam-identify", rig=rig, params=params, out=args.out, live=args.live,
                        seeds=seeds) as run:
            records = []
            for x, streams in ((x_est, ("sensors", "actuators")),
                               (x_val, ("validation_sensors", "validation_actuators"))):
                acq = rig.acquire(n_samples=x.n_samples, streams=streams,
                                  progress=Progress("beam-identify: acquiring", quiet=args.quiet),
                                  excitation={a: x.values[:, i] for i, a in enumerate(ACTUATORS)})
                u = np.stack([acq.actuator(a) for a in ACTUATORS], axis=1)
                data = IdData(u, acq.sensor(SENSOR), 1.0 / rate, ACTUATORS, [SENSOR],
                              units={SENSOR: acq.sensor_units[acq.sensor_names.index(SENSOR)]})
                records.append(data.prefilter(b_fe, a_fe, outputs=False)[period:])
            est, val = records
            run.event("identification", f"pem order {args.order}, focus {args.focus}, band "
                      f"{args.band[0]:g}-{args.band[1]:g} Hz, sensor front end removed")
            res = pem(est, args.order, focus=args.focus, band_hz=tuple(args.band))
            fit = compare(res, val)
            fit_start = compare(res.initial, val)
            rt = residual_test(res, val)
            both = IdData(np.vstack([est.u, val.u]), np.vstack([est.y, val.y]), est.dt,
                          ACTUATORS, [SENSOR])
            fc = frequency_check(res, both, nperseg=period, noverlap=0, window="boxcar")
            frf_error = fc.relative_error(tuple(args.band), min_coherence=0.9)

            name = f"beam{args.order}"
            contract = {"maps": MODEL_MAPS, "front_end": "removed",
                        "band_hz": list(args.band)}
            ref = run.save_model(name, res.sys, method="pem", focus=args.focus,
                                 validation_fit_percent=float(fit.fit_percent[0]),
                                 residual_states=res.residual_states.tolist(), **contract)
            run.save_model(f"{name}_subspace", res.initial.sys, method="subspace PO-MOESP",
                           horizon=list(res.initial.horizon), **contract)
            run.save_model(f"{name}_readings", with_front_end(res.sys, b_fe, a_fe),
                           method="pem model in series with the sensor front end",
                           maps=READINGS_MAPS, front_end="included")
            modes, residual = res.modal_table(), res.residual_modes()
            run.save_array("modal_table", np.array([[m.frequency_hz, m.damping_ratio]
                                                    for m in modes]),
                           columns=["frequency_hz", "damping_ratio"],
                           note=f"modes inside the excited band {args.band[0]:g}-"
                                f"{args.band[1]:g} Hz")
            run.save_array("residual_dynamics", np.array([[m.frequency_hz, m.damping_ratio]
                                                          for m in residual]).reshape(-1, 2),
                           columns=["frequency_hz", "damping_ratio"],
                           note="poles of the residual states: the in-band effect of the modes "
                                "above the band, not identified modes (damping held)")
            run.save_array("front_end_numerator", b_fe, note="prefilter of the actuator records "
                           "(z^-1 coefficients): the sensor front end, bilinear, unit gain")
            run.save_array("front_end_denominator", a_fe)
            run.save_array("innovations_gain", res.K, unit="state per V")
            run.save_array("initial_state", res.x0)
            run.save_array("singular_values", res.initial.singular_values)
            run.save_array("loss_history", np.array(res.loss_history))
            run.save_array("frf_frequencies_hz", fc.frequencies_hz, unit="Hz")
            run.save_array("frf_model", np.abs(fc.model), unit="V/V")
            run.save_array("frf_welch", np.abs(fc.estimate), unit="V/V")
            run.metric("subspace_fit_percent", float(fit_start.fit_percent[0]), "%")
            run.metric("whiteness_statistic", float(rt.whiteness_statistic[0]), "1")
            run.metric("whiteness_threshold", rt.whiteness_threshold, "1")
            run.metric("independence_statistic", rt.independence_statistic[0], "1")
            run.metric("independence_threshold", rt.independence_threshold, "1")
            run.metric("residual_tests_passed", int(rt.passed), "1")
            run.metric("frf_median_relative_error", frf_error[0], "1")
            run.metric("pem_iterations", res.n_iterations, "1")
            run.headline("validation_fit_percent", float(fit.fit_percent[0]), "%")
            if args.model_file:
                save_statespace(args.model_file, res.sys, method="pem", focus=args.focus,
                                source_run=str(run.path),
                                residual_states=res.residual_states.tolist(), **contract)
            elapsed = time.monotonic() - started
            run.metric("wall_time_s", elapsed, "s")

    expected = reference_modes(reference, tuple(args.band)) if reference is not None else None
    print(f"beam-identify: order {args.order}, focus {args.focus}; multisine "
          f"{args.band[0]:g}-{args.band[1]:g} Hz, {args.amplitude:g} V peak on act1 and act2 "
          f"(crest factors {', '.join(f'{c:.2f}' for c in x_est.crest_factor())}); "
          f"{args.periods} + {args.validation_periods} periods of {args.period:g} s at {rate:g} Hz "
          f"(plant: {plant_source}); {elapsed:.1f} s")
    independence = ", ".join(f"{q:.1f}" for q in rt.independence_statistic[0])
    print(f"  validation fit: {fit.fit_percent[0]:.2f} % (subspace start "
          f"{fit_start.fit_percent[0]:.2f} %); residual tests at 99 %: "
          f"{'passed' if rt.passed else 'FAILED'} (whiteness {rt.whiteness_statistic[0]:.1f} / "
          f"{rt.whiteness_threshold:.1f}, inputs {independence} / "
          f"{rt.independence_threshold:.1f}); FRF vs Welch: median error "
          f"{', '.join(f'{100 * e:.1f} %' for e in frf_error[0])}")
    print(f"  {'mode':>4}  {'frequency Hz':>12}  {'damping %':>9}  {'reference Hz':>12}  "
          f"{'error %':>8}")
    for i, m in enumerate(modes, 1):
        row = f"  {i:>4}  {m.frequency_hz:12.3f}  {100 * m.damping_ratio:9.3f}"
        if expected is not None and expected.size and m.damping_ratio < 1.0:
            j = int(np.argmin(np.abs(expected - m.frequency_hz)))
            err = 100 * (m.frequency_hz - expected[j]) / expected[j]
            if abs(err) < 5.0:  # farther away it is another mode (or one outside the band)
                row += f"  {expected[j]:12.3f}  {err:8.3f}"
        print(row)
    if residual:
        print(f"  residual dynamics of the modes above {args.band[1]:g} Hz (states "
              f"{', '.join(str(i) for i in res.residual_states)}; not identified modes): poles at "
              f"{', '.join(f'{m.frequency_hz:.0f}' for m in residual)} Hz")
    print(f"  model: {ref} ({MODEL_MAPS})")
    if args.model_file:
        print(f"  model file: {Path(args.model_file).resolve()}")
    print(f"  calibration: [plant] source = \"file\", model = \"{ref}\"")
    return 0


def with_front_end(sys: control.StateSpace, numerator: np.ndarray,
                   denominator: np.ndarray) -> control.StateSpace:
    """``sys`` (one output) followed by the discrete front end ``numerator / denominator``; names
    kept. Example: ``with_front_end(model, *front_end_filter(sensor, 5000.0))``."""
    fe = control.ss(control.tf(numerator, denominator, sys.dt))
    out = control.series(sys, fe)
    return control.ss(out.A, out.B, out.C, out.D, sys.dt, inputs=list(sys.input_labels),
                      outputs=list(sys.output_labels))


if __name__ == "__main__":
    sys.exit(main())
