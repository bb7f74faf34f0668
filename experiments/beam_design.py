"""5th-order H-infinity controller for the beam's 80 Hz test, from the identified 14th-order model.

What it does, in order (each step is a section of ``main`` below):

1. The design model: the identified two-input model (act1, act2 -> sensor readings) of the
   newest ``beam-identify`` run in ``--out`` (or ``--model``: a run folder, run file or
   ``file.h5:/group``; from a run, ``beam14_readings``, which includes the sensor's front end,
   the 0.41 Hz high-pass the loop sees, when the run has it, else ``beam14``), made continuous
   by inverting its zero-order hold (:func:`labrig.ident.d2c`). The loop's latency (one sample,
   plus half a sample of the DAC's hold) is put in front of Act1 as a second-order Pade
   approximation, so the design sees it.
2. The generalised plant (:func:`labrig.synthesis.augmented_plant`), in the units of the test:

   - exogenous inputs: ``d_act2``, the Act2 disturbance, through the disturbance model ``Wd``
     (the test's 80 Hz sine of ``DISTURBANCE_V`` volts: a narrow band-pass, 1 at 80 Hz), and
     ``d_ref``, the zero reference, scaled by the open-loop 80 Hz sensor amplitude ``y0``;
   - performance output: the sensor's deviation from the reference, ``Wp (sensor - ref) / y0``;
   - control-effort output: ``Wu act1 / u_max`` (``u_max``: Act1's smaller limit magnitude);
   - measurement: the sensor (minus the zero reference); control: Act1, ``u = K(s) y`` added to
     the commands, as the loop applies it.

   Through the reference channel the closed loop is ``Wp S`` (S the sensitivity), so ``Wp`` is
   the inverse of the wanted sensitivity: ``1 / MAX_SENSITIVITY`` everywhere (``|S| <= 2``, a
   modulus margin of 0.5, so no band is amplified by more than 6 dB) plus a narrow peak of
   ``WP_PEAK`` at 80 Hz, ``WP_DAMPING`` wide (+-0.4 Hz): the rejection. Through the disturbance
   channel it is ``Wp S G2 Wd``, the 80 Hz sine itself, so at 80 Hz both channels ask for the
   rejection (``|S(80 Hz)| <= gamma / (sqrt(2) WP_PEAK)``). The bounds hold when the optimum
   ``gamma`` is at most 1, which the weights are chosen for: the disturbance is one line, so
   only a narrow notch is asked for. An earlier, wide peak (+-8 Hz at ``|S| <= 1/20``) was in
   conflict with ``|S| <= 2`` next to it (the notch's waterbed) and with the modes: gamma came
   out at 3.5, which relaxes every bound by that factor (|S| = 4 below 8 Hz, where the
   controller's static gain met the beam's static compliance in positive feedback), and the
   wide notch was shallow (87 %). ``Wu`` is a high-pass shelf, 1 below ``ROLLOFF_HZ[0]`` and
   100 above ``ROLLOFF_HZ[1]``: the control effort at 80 Hz only has to stay inside the voltage
   limit, while above 150 Hz the controller's gain must roll off. This protects the modes the
   model does not have, or has wrong (the simulator and the real beam have more), from
   spillover.
3. ``hinfstruct`` (:mod:`labrig.synthesis`) tunes a stable 5th-order state-space controller
   (:class:`~labrig.synthesis.StateSpaceBlock` with ``stable=True``: it runs while off and is
   safe to switch) from a resonant controller at 80 Hz (:func:`resonant_start`, the block's
   deterministic start; the internal model of the sine) and ``--starts`` random ones, in
   parallel, the best kept; the time axis is scaled by the 80 Hz angular frequency first
   (``s' = s / w0``) so the controller's coefficients are of order one. The optimizer's
   stabilisation phase only has to reach a stable loop (``STAB_MARGIN``): its default target, a
   spectral abscissa of -0.1 w0 = -50 rad/s, is out of reach for any controller (the beam's
   modes have 1 % damping, -0.6 rad/s at 10 Hz), and chasing it for the whole iteration budget
   left the H-infinity phase in poorer minima (gamma 1.2 instead of 0.65 on the same model)
   and took most of the time. BFGS alone (no gradient-sampling refinement, which halves the
   time) reaches gamma 0.73-0.76 on the models tried, against 0.72 with it, and the same
   99.9 % at 80 Hz (``--gradient-sampling`` turns it on). The full-order optimum of the same plant
   (:func:`labrig.synthesis.hinfsyn_reference`) is printed next to it (``--no-reference``
   skips it).
4. Discretisation for the loop rate by the bilinear (Tustin) transform prewarped at 80 Hz, so the
   controller's gain and phase are exact at the disturbance frequency; then the predicted
   closed loop of the discrete controller with the discrete identified model and the one-sample
   delay: stability, ``|S|`` at 80 Hz (the predicted reduction), the largest ``|S|``, and the
   Act1 amplitude the test will need.
5. Stored in the run file: the discrete controller at ``/results/controllers/K5`` (what
   ``beam-80hz`` loads), the continuous one at ``K5_continuous``, the generalised plant, the
   weights, gammas and predictions as metrics; figure ``beam_design.png`` (Bode magnitude of the
   plant, controller and loop gain; sensitivity against ``1 / Wp``).

Run: ``labrig run beam-design [--model RUN|FILE] [--out runs] [--starts 1] [--seed 0]
[--no-reference] [--rig beam]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import control
import numpy as np

from labrig.calibration import find_calibration, load_calibration
from labrig.errors import LabrigError
from labrig.experiment import CalibrationOnly, Experiment, add_run_arguments
from labrig.ident import d2c
from labrig.modelfile import load_statespace
from labrig.store import newest_run, open_run
from labrig.synthesis import (
    Options,
    StateSpaceBlock,
    augmented_plant,
    hinfnorm,
    hinfstruct,
    hinfsyn_reference,
    lft,
    weight,
)

# --- parameters ---------------------------------------------------------------------------------
FREQUENCY_HZ = 80.0          # the disturbance, between the 2nd (52 Hz) and 3rd (126 Hz) modes
DISTURBANCE_V = 40.0         # Act2 amplitude of the 80 Hz test (beam-80hz --amplitude)
ORDER = 5                    # controller order, as in the lab
WP_PEAK = 30.0               # Wp at 80 Hz: |S(80 Hz)| <= 1/(30 sqrt 2) at gamma = 1 (97.6 %)
WP_DAMPING = 0.005           # width of Wp's peak (damping of its band-pass): +-0.4 Hz at -3 dB
MAX_SENSITIVITY = 2.0        # Wp away from 80 Hz is 1/2: |S| <= 2 (6 dB) at gamma = 1
WD_DAMPING = 0.01            # the disturbance model's band-pass: a sine, +-0.8 Hz at -3 dB
ROLLOFF_HZ = (150.0, 1500.0)  # Wu: 1 below 150 Hz, rising 40 dB/decade to 100 above 1.5 kHz
LATENCY_SAMPLES = 1.5        # one sample of loop latency + half a sample of zero-order hold
START_LOOP_GAIN = 5.0        # first start: loop gain -5 at 80 Hz, |S| = 1/6 (resonant_start)
START_DAMPING = 0.02         # first start: damping of the 80 Hz resonator
START_ROLLOFF_HZ = 400.0     # first start: corner of its third-order roll-off
ROLLOFF_SPREAD = (0.8, 1.0, 1.25)  # its three poles at these multiples of START_ROLLOFF_HZ
STARTS = 1                   # random starts, besides the resonant start (2 starts: 2 cores)
MAX_ITERATIONS = 60          # per start and phase (about 1.5 s of CPU each here)
STAB_MARGIN = 1e-4           # stabilisation phase target, in units of w0: stable is enough
GRADIENT_SAMPLING = False    # BFGS alone; --gradient-sampling refines (twice the time)
SEED = 0
MODEL_NAME = "beam14"        # the identified model's name in a beam-identify run
READINGS_MODEL_NAME = "beam14_readings"  # the same with the sensor's front end (newer runs)
CONTROL, DISTURBANCE, SENSOR = "act1", "act2", "sensor"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="labrig run beam-design",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=None,
                        help="beam-identify run folder, run file, or file.h5:/group of the "
                             "identified model (default: the newest beam-identify run in --out)")
    parser.add_argument("--rig", default="beam",
                        help="rig name or calibration file: loop rate and Act1 limits (beam)")
    add_run_arguments(parser)
    parser.add_argument("--starts", type=int, default=STARTS,
                        help=f"random starts of hinfstruct ({STARTS})")
    parser.add_argument("--max-iterations", type=int, default=MAX_ITERATIONS,
                        help=f"iterations per start and phase ({MAX_ITERATIONS})")
    parser.add_argument("--workers", type=int, default=None,
                        help="processes for the starts (default: all cores)")
    parser.add_argument("--seed", type=int, default=SEED, help=f"seed of the starts ({SEED})")
    parser.add_argument("--gradient-sampling", action="store_true", default=GRADIENT_SAMPLING,
                        help="refine each start by gradient sampling after BFGS (about twice "
                             "the design time, gamma a few %% lower)")
    parser.add_argument("--no-reference", action="store_true",
                        help="skip the full-order reference level")
    args = parser.parse_args(argv)
    if args.starts < 0 or args.max_iterations < 1:
        parser.error("need --starts >= 0 and --max-iterations >= 1")
    started = time.monotonic()
    out = Path(args.out)
    source = args.model or newest_run(out, "beam-identify")
    if source is None:
        raise LabrigError(f"no completed beam-identify run in {out}/: run 'labrig run "
                          f"beam-identify --out {out}' first (or give --model)")
    identified = load_model(source)
    cal = load_calibration(find_calibration(args.rig))
    rate = cal.sample_rate_hz
    act1 = cal.actuators.get(CONTROL)
    if act1 is None:
        raise LabrigError(f"{cal.path}: rig {cal.name!r} has no actuator {CONTROL!r}")
    u_max = float(min(abs(act1.limits_v[0]), abs(act1.limits_v[1])))
    params = {"model": str(source), "frequency_hz": FREQUENCY_HZ, "disturbance_v": DISTURBANCE_V,
              "order": ORDER, "wp_peak": WP_PEAK, "wp_damping": WP_DAMPING,
              "max_sensitivity": MAX_SENSITIVITY, "wd_damping": WD_DAMPING,
              "rolloff_hz": list(ROLLOFF_HZ), "latency_samples": LATENCY_SAMPLES,
              "u_max_v": u_max, "sample_rate_hz": rate, "starts": args.starts,
              "max_iterations": args.max_iterations,
              "gradient_sampling": args.gradient_sampling, "discretisation": "tustin, prewarped at "
              f"{FREQUENCY_HZ:g} Hz"}
    record = CalibrationOnly(cal.name, str(cal.path), cal.text, [])

    with Experiment("beam-design", rig=record, params=params, out=out, live=args.live,
                    seeds={"starts": args.seed}) as run:
        # --- 1. the design model ---------------------------------------------------------------
        G = continuous_model(identified, source)
        w0 = 2 * np.pi * FREQUENCY_HZ
        g80 = np.asarray(G(1j * w0)).reshape(1, -1)
        y0 = float(abs(g80[0, G.input_labels.index(DISTURBANCE)])) * DISTURBANCE_V

        # --- 2. weights and the generalised plant ----------------------------------------------
        design = DesignWeights(w0, y0, u_max, 1.0 / rate)
        P = design.generalised_plant(G)
        run.save_model("generalised_plant", P, w0_rad_s=w0)

        # --- 3. hinfstruct (time axis scaled by w0), and the full-order reference ---------------
        Ps = time_scaled(P, w0)
        block = ResonantBlock(time_scaled(resonant_start(G, design), w0))
        t_syn = time.monotonic()
        result = hinfstruct(Ps, block, nmeas=1, ncon=1, starts=args.starts, seed=args.seed,
                            workers=args.workers,
                            options=Options(max_iterations=args.max_iterations,
                                            stab_margin=STAB_MARGIN,
                                            gradient_sampling=args.gradient_sampling))
        synthesis_s = time.monotonic() - t_syn
        K = time_scaled(result.controller, 1.0 / w0)
        K = control.ss(K.A, K.B, K.C, K.D, inputs=[SENSOR], outputs=[CONTROL])
        gamma_open = float(hinfnorm(lft(Ps, control.ss([], [], [], [[0.0]]), 1, 1))[0])
        gamma_ref = reference_level(Ps) if not args.no_reference else float("nan")

        # --- 4. discretisation and the predicted closed loop ------------------------------------
        Kd = control.c2d(K, 1.0 / rate, "tustin", prewarp_frequency=w0)
        Kd = control.ss(Kd.A, Kd.B, Kd.C, Kd.D, Kd.dt, inputs=[SENSOR], outputs=[CONTROL])
        pred = predict(identified, G, Kd, rate, FREQUENCY_HZ)

        # --- 5. results --------------------------------------------------------------------------
        run.save_controller("K5", Kd, method="hinfstruct", discretisation="tustin",
                            prewarp_hz=FREQUENCY_HZ, gamma=result.gamma,
                            predicted_reduction_percent=pred.reduction_percent)
        run.save_controller("K5_continuous", K, method="hinfstruct", gamma=result.gamma)
        run.metric("gamma", result.gamma, "1")
        run.metric("gamma_open_loop", gamma_open, "1")
        run.metric("gamma_full_order", gamma_ref, "1")
        run.metric("synthesis_time_s", synthesis_s, "s")
        run.metric("starts_gamma", np.array([s.gamma for s in result.info]), "1")
        run.metric("predicted_sensitivity_80hz", pred.sensitivity_80, "1")
        run.metric("predicted_reduction_db", 20 * np.log10(pred.sensitivity_80), "dB")
        run.metric("max_sensitivity", pred.max_sensitivity, "1")
        run.metric("max_sensitivity_hz", pred.max_sensitivity_hz, "Hz")
        run.metric("closed_loop_spectral_radius", pred.spectral_radius, "1")
        run.metric("predicted_act1_amplitude_v", pred.act1_amplitude_per_v * DISTURBANCE_V, "V")
        run.metric("y0_v", y0, "V")
        run.headline("predicted_reduction_percent", pred.reduction_percent, "%")
        figure = run.folder / "beam_design.png"
        _figure(figure, G, K, Kd, design, rate)
        elapsed = time.monotonic() - started
        run.metric("wall_time_s", elapsed, "s")

    ratio = result.gamma / gamma_ref if np.isfinite(gamma_ref) and gamma_ref > 0 else np.nan
    print(f"beam-design: {ORDER}th-order H-infinity controller from {source} "
          f"({identified.nstates} states); {elapsed:.1f} s (hinfstruct {synthesis_s:.1f} s, "
          f"{len(result.info)} starts)")
    print(f"  weights: Wp {WP_PEAK:g} at {FREQUENCY_HZ:g} Hz +-{WP_DAMPING * FREQUENCY_HZ:.2g} Hz "
          f"(|S| <= {1 / (np.sqrt(2) * WP_PEAK):.3g} there with the disturbance channel), "
          f"1/{MAX_SENSITIVITY:g} elsewhere (|S| <= {MAX_SENSITIVITY:g}); Wd band-pass at "
          f"{FREQUENCY_HZ:g} Hz x {DISTURBANCE_V:g} V; Wu 1 -> 100 over "
          f"{ROLLOFF_HZ[0]:g}-{ROLLOFF_HZ[1]:g} Hz per {u_max:g} V; latency "
          f"{LATENCY_SAMPLES:g} samples (Pade)")
    if args.no_reference:
        reference_text = "full-order reference skipped"
    elif np.isfinite(gamma_ref):
        reference_text = f"full-order reference {gamma_ref:.4g}, ratio {ratio:.3f}"
    else:
        reference_text = "full-order reference: its solver failed on this plant"
    print(f"  gamma {result.gamma:.4g} (open loop {gamma_open:.4g}, {reference_text}); starts: "
          + ", ".join(f"{s.gamma:.4g}" for s in result.info))
    if result.gamma > 1:
        print(f"  WARNING: gamma > 1: the weights are not met, |S| <= {MAX_SENSITIVITY:g} is not "
              f"guaranteed (|S| <= {MAX_SENSITIVITY * result.gamma:.3g} on the design model)")
    if ratio < 1:
        print("  note: the 5th-order gamma is below the full-order reference's verified gamma, so "
              "the reference solver did not reach the full-order optimum on this plant; the "
              "optimum lies at or below the 5th-order gamma")
    print("  controller poles (Hz): "
          + ", ".join(t for t in map(_pole_text, np.linalg.eigvals(np.asarray(K.A))) if t))
    print(f"  discretised: Tustin prewarped at {FREQUENCY_HZ:g} Hz, {rate:g} Hz; closed loop with "
          f"the identified model and one sample of latency: spectral radius "
          f"{pred.spectral_radius:.6f} ({'stable' if pred.spectral_radius < 1 else 'UNSTABLE'})")
    print(f"  predicted sensitivity at {FREQUENCY_HZ:g} Hz: |S| = {pred.sensitivity_80:.4f} "
          f"({pred.reduction_percent:.1f} % reduction, {20 * np.log10(pred.sensitivity_80):.1f} "
          f"dB); max |S| = {pred.max_sensitivity:.2f} at {pred.max_sensitivity_hz:.1f} Hz")
    print(f"  predicted act1 amplitude for {DISTURBANCE_V:g} V on act2: "
          f"{pred.act1_amplitude_per_v * DISTURBANCE_V:.2f} V (limit {u_max:g} V)")
    print(f"  controller: {run.path}:/results/controllers/K5; figure: {figure}")
    return 0


class DesignWeights:
    """The weights of the design and the generalised plant built from them.

    ``w0_rad_s``: the disturbance frequency; ``y0_v``: the open-loop 80 Hz sensor amplitude in
    the test; ``u_max_v``: Act1's voltage scale; ``dt_s``: the loop's sample period (for the
    latency). Example: ``DesignWeights(2 * np.pi * 80, 0.14, 50.0, 2e-4).generalised_plant(G)``.
    """

    def __init__(self, w0_rad_s: float, y0_v: float, u_max_v: float, dt_s: float):
        self.w0 = w0_rad_s
        self.y0 = y0_v
        self.u_max = u_max_v
        self.dt = dt_s

    def band_pass(self, damping: float) -> control.TransferFunction:
        """``2 z w0 s / (s^2 + 2 z w0 s + w0^2)``: 1 at ``w0``, falling 20 dB/decade each side."""
        return control.tf([2 * damping * self.w0, 0.0], [1.0, 2 * damping * self.w0, self.w0**2])

    @property
    def Wp(self) -> control.StateSpace:
        """Performance weight on the sensor deviation (1/V, scaled by ``1 / y0``)."""
        floor = 1.0 / MAX_SENSITIVITY
        return control.ss((floor + (WP_PEAK - floor) * self.band_pass(WP_DAMPING)) / self.y0)

    @property
    def Wd(self) -> control.StateSpace:
        """Disturbance model: the Act2 sine of ``DISTURBANCE_V`` volts around 80 Hz."""
        return control.ss(DISTURBANCE_V * self.band_pass(WD_DAMPING))

    @property
    def Wu(self) -> control.StateSpace:
        """Control-effort weight: ``1 / u_max`` below ``ROLLOFF_HZ[0]``, 100 times that above
        ``ROLLOFF_HZ[1]`` (two real zeros, two real poles)."""
        w1, w2 = (2 * np.pi * f for f in ROLLOFF_HZ)
        return weight((w2 / w1) ** 2 / self.u_max, [w1, w1], [w2, w2])

    @property
    def latency(self) -> control.StateSpace:
        """Second-order Pade approximation of ``LATENCY_SAMPLES`` sample periods of delay."""
        return control.ss(control.tf(*control.pade(LATENCY_SAMPLES * self.dt, 2)))

    def generalised_plant(self, G: control.StateSpace) -> control.StateSpace:
        """P with inputs ``[d_act2, d_ref, act1]`` and outputs ``[z_deviation, z_act1, sensor]``.

        ``G``: continuous (act1, act2) -> sensor. The extended plant fed to
        :func:`labrig.synthesis.augmented_plant` has inputs act1 (through the latency), act2
        (through ``Wd``) and ref (times ``y0``), and outputs deviation = sensor - ref (weighted
        by ``Wp``) and the measured sensor - ref.
        """
        i1, i2 = G.input_labels.index(CONTROL), G.input_labels.index(DISTURBANCE)
        B, D = np.asarray(G.B)[:, [i1, i2]], np.asarray(G.D)[:, [i1, i2]]
        sensor = control.ss(G.A, B, G.C, D) * control.append(self.latency, self.Wd)
        # outputs [deviation; sensor - ref], both = sensor(act1, act2) - y0 ref
        parts = control.append(sensor, control.ss([], [], [], [[-self.y0]]))
        sums = control.ss([], [], [], [[1.0, 1.0], [1.0, 1.0]])
        both = sums * parts
        ext = control.ss(both.A, both.B, both.C, both.D, inputs=[CONTROL, DISTURBANCE, "ref"],
                         outputs=["deviation", SENSOR])
        aug = augmented_plant(ext, controls=[CONTROL], measurements=[SENSOR],
                              performance={"deviation": self.Wp},
                              disturbances=[DISTURBANCE, "ref"],
                              control_penalty={CONTROL: self.Wu})
        return aug.P


class ResonantBlock(StateSpaceBlock):
    """The 5th-order tunable state-space block whose deterministic start (``default_params``) is
    the resonant controller ``start`` (time-scaled), instead of the zero controller.

    Example: ``ResonantBlock(time_scaled(resonant_start(G, design), w0)).n_params`` is 11."""

    def __init__(self, start: control.StateSpace):
        super().__init__(ORDER, 1, 1, pole_range_rad_s=(0.2, 5.0), stable=True)
        self._start = self.pack(**dict(zip("ABCD", _matrices(start), strict=True)))

    def default_params(self) -> np.ndarray:
        """The resonant controller's parameters."""
        return self._start.copy()


def resonant_start(G: control.StateSpace, design: DesignWeights) -> control.StateSpace:
    """The deterministic first start of the optimizer: a resonant controller at 80 Hz.

    ``K0(s) = (a s + b) / (s^2 + 2 z w0 s + w0^2) / prod_i (s / (c_i wr) + 1)`` (order 5): a
    lightly damped resonator (the internal model of the sine, Francis & Wonham 1976, "The
    internal model principle of control theory") times a third-order roll-off near
    ``START_ROLLOFF_HZ``; ``a`` and ``b`` make the loop gain at 80 Hz, latency included, equal to
    ``-START_LOOP_GAIN``, so that ``S(80 Hz) = 1 / (1 + START_LOOP_GAIN)`` with the Nyquist circle
    of the resonance on the side away from the critical point +1 of the positive-feedback loop.
    """
    w0, z = design.w0, START_DAMPING
    i1 = G.input_labels.index(CONTROL)
    g1 = complex(np.asarray(G(1j * w0)).reshape(1, -1)[0, i1])
    wr = 2 * np.pi * START_ROLLOFF_HZ
    rolloff = np.prod([1.0 / (1j * w0 / (c * wr) + 1.0) for c in ROLLOFF_SPREAD])
    latency = complex(np.asarray(design.latency(1j * w0)).ravel()[0])
    wanted = -START_LOOP_GAIN / (g1 * latency * rolloff)   # K0(j w0)
    numerator = wanted * 2j * z * w0**2                   # a j w0 + b at s = j w0
    a, b = numerator.imag / w0, numerator.real
    resonator = control.tf([a, b], [1.0, 2 * z * w0, w0**2])
    lowpass = control.tf([1.0], [1.0])
    for c in ROLLOFF_SPREAD:  # distinct: a triple real pole has no parallel form
        lowpass = lowpass * control.tf([1.0], [1.0 / (c * wr), 1.0])
    return control.ss(resonator * lowpass)


def _matrices(sys: control.StateSpace) -> tuple[np.ndarray, ...]:
    return tuple(np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))


def time_scaled(sys: control.StateSpace, w0: float) -> control.StateSpace:
    """``sys`` on the time axis ``s' = s / w0`` (``A / w0``, ``B / w0``; C, D, names kept): the same
    frequency response, read at ``w / w0``; ``time_scaled(sys, 1 / w0)`` undoes it."""
    return control.ss(np.asarray(sys.A) / w0, np.asarray(sys.B) / w0, sys.C, sys.D,
                      inputs=list(sys.input_labels), outputs=list(sys.output_labels))


def continuous_model(model: control.StateSpace, source: object) -> control.StateSpace:
    """The identified model in continuous time (ZOH inverted), inputs act1, act2, output sensor."""
    for name in (CONTROL, DISTURBANCE):
        if name not in model.input_labels:
            raise LabrigError(f"{source}: the model's inputs {list(model.input_labels)} lack "
                              f"{name!r}")
    if SENSOR not in model.output_labels:
        raise LabrigError(f"{source}: the model's outputs {list(model.output_labels)} lack "
                          f"{SENSOR!r}")
    if model.isdtime(strict=True):
        try:
            model = d2c(model)
        except ValueError as exc:
            raise LabrigError(f"{source}: the identified model has no continuous equivalent "
                              f"({exc})") from None
    k = model.output_labels.index(SENSOR)
    return control.ss(model.A, model.B, np.asarray(model.C)[[k]], np.asarray(model.D)[[k]],
                      inputs=list(model.input_labels), outputs=[SENSOR])


def reference_level(Ps: control.StateSpace) -> float:
    """The full-order optimal level of the (time-scaled) generalised plant, verified.

    ``hinfsyn_reference`` is given the plant with ``D22 = 0``: the loop transformation
    ``K = K0 (1 + D22 K0)^-1`` maps its controllers one to one onto those of the plant with
    ``D22``, with the same closed loops, so the level is the same.
    """
    D = np.array(Ps.D, dtype=float)
    D[-1, -1] = 0.0
    try:
        return float(hinfsyn_reference(control.ss(Ps.A, Ps.B, Ps.C, D), nmeas=1, ncon=1).gamma)
    except (ValueError, np.linalg.LinAlgError):
        return float("nan")


@dataclass
class Prediction:
    """The designed loop on the identified model: ``|S|`` at the disturbance frequency and its
    peak, the closed loop's spectral radius, Act1's amplitude per volt of the Act2 sine."""

    sensitivity_80: float
    max_sensitivity: float
    max_sensitivity_hz: float
    spectral_radius: float
    act1_amplitude_per_v: float

    @property
    def reduction_percent(self) -> float:
        return 100.0 * (1.0 - self.sensitivity_80)


def predict(identified: control.StateSpace, G: control.StateSpace, Kd: control.StateSpace,
            rate_hz: float, f_hz: float) -> Prediction:
    """The discrete loop ``u[k+1] = K y[k]`` with the identified model sampled at ``rate_hz``.

    With the loop's positive feedback ``u = K y`` and one sample of latency, ``L(z) = z^-1 G1 K``,
    ``S = 1 / (1 - L)`` (the ratio of closed- to open-loop sensor response to Act2) and
    ``act1 = z^-1 K S G2`` per volt on Act2.
    """
    dt = 1.0 / rate_hz
    if identified.isdtime(strict=True) and np.isclose(identified.dt, dt):
        Gz = identified
    else:
        Gz = control.c2d(G, dt, "zoh")
    i1, i2 = Gz.input_labels.index(CONTROL), Gz.input_labels.index(DISTURBANCE)
    k = Gz.output_labels.index(SENSOR)
    g1 = control.ss(Gz.A, np.asarray(Gz.B)[:, [i1]], np.asarray(Gz.C)[[k]],
                    np.asarray(Gz.D)[[k]][:, [i1]], dt)
    delay = control.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt)
    loop = delay * g1
    closed = control.feedback(loop, control.ss(Kd.A, Kd.B, Kd.C, Kd.D, dt), sign=1)
    radius = float(np.max(np.abs(np.linalg.eigvals(np.asarray(closed.A)))))
    f = np.unique(np.concatenate([np.geomspace(0.05, 0.49 * rate_hz, 8000), [f_hz]]))
    zf = np.exp(2j * np.pi * f * dt)
    H = control.frequency_response(Gz, 2 * np.pi * f, squeeze=False).complex
    kf = control.frequency_response(Kd, 2 * np.pi * f, squeeze=False).complex[0, 0]
    S = 1.0 / (1.0 - H[k, i1] * kf / zf)
    i80 = int(np.argmin(np.abs(f - f_hz)))
    u_per_v = abs(kf[i80] * S[i80] * H[k, i2][i80] / zf[i80])
    j = int(np.argmax(np.abs(S)))
    return Prediction(float(abs(S[i80])), float(abs(S[j])), float(f[j]), radius, float(u_per_v))


def load_model(source: str | Path) -> control.StateSpace:
    """The identified model named by ``source``: a beam-identify run folder or run file, or a
    ``file.h5:/group`` reference / model file.

    From a run, the model of what the loop sees: ``beam14_readings`` (patch volts to the sensor
    readings, the sensor's front end included) when the run stores it, else ``beam14`` (older
    runs identified the readings directly, front end included). Example:
    ``load_model("runs/20261212T074545Z-b59bbc")``.
    """
    text = str(source)
    path = Path(text)
    if path.is_dir():
        path = path / "run.h5"
    if path.suffix == ".h5" and path.is_file():
        try:
            run = open_run(path)
        except LabrigError:
            return load_statespace(path)
        with run:
            models = run.results.models
        for name in (READINGS_MODEL_NAME, MODEL_NAME):
            if name in models:
                return models[name]
        raise LabrigError(f"--model: {path} holds no model {MODEL_NAME!r} (models: "
                          f"{sorted(models) or 'none'}); is it a beam-identify run?")
    if path.suffix == ".h5" and ":" not in path.name:
        raise LabrigError(f"--model: {path} does not exist")
    return load_statespace(text)


def _pole_text(p: complex) -> str:
    f = abs(p) / (2 * np.pi)
    if abs(p.imag) < 1e-9 * max(1.0, abs(p)):
        return f"{f:.1f} (real)"
    if p.imag < 0:
        return ""
    return f"{f:.1f} (zeta {-p.real / abs(p):.3f})"


def _figure(path: Path, G: control.StateSpace, K: control.StateSpace, Kd: control.StateSpace,
            design: DesignWeights, rate: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    f = np.geomspace(0.1, 0.49 * rate, 4000)
    w = 2 * np.pi * f
    dt = 1.0 / rate
    H = control.frequency_response(G, w, squeeze=False).complex
    g1 = H[0, G.input_labels.index(CONTROL)]
    g2 = H[0, G.input_labels.index(DISTURBANCE)]
    kd = control.frequency_response(Kd, w, squeeze=False).complex[0, 0]
    kc = control.frequency_response(K, w, squeeze=False).complex[0, 0]
    delay = np.exp(-1j * w * dt)
    loop = g1 * kd * delay
    S = 1.0 / (1.0 - loop)
    wp = control.frequency_response(design.Wp * design.y0, w, squeeze=False).complex[0, 0]

    def db(x: np.ndarray) -> np.ndarray:
        return 20 * np.log10(np.abs(x))

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    ax1.semilogx(f, db(g1), label=f"plant {SENSOR}/{CONTROL} (identified)")
    ax1.semilogx(f, db(g2), label=f"plant {SENSOR}/{DISTURBANCE} (identified)")
    ax1.semilogx(f, db(kd), label="controller K5 (discrete)")
    ax1.semilogx(f, db(kc), ls=":", color="C2", label="controller K5 (continuous)")
    ax1.semilogx(f, db(loop), label="loop gain G1 K z^-1")
    ax1.set_ylabel("magnitude (dB)")
    ax1.legend(fontsize=8)
    ax2.semilogx(f, db(S), label="sensitivity S (predicted)")
    ax2.semilogx(f, -db(wp), ls="--", color="0.4", label="1 / Wp (bound at gamma = 1)")
    ax2.axvline(FREQUENCY_HZ, color="C3", lw=0.8)
    ax2.set_ylabel("|S| (dB)")
    ax2.set_xlabel("frequency (Hz)")
    ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
