"""Plate controller comparison: four structured H-infinity laws on the 25 collocated patch pairs,
against the open loop and the full-order bound, then run in closed loop on the (simulated) rig.

The laws (``labrig.synthesis``), node i = patch i, neighbours of the 5 x 5 grid:

- decentralized uniform:  ``u_i = -p s/(s+fc) y_i``, one (p, fc) for all 25 nodes (2 parameters);
- decentralized relaxed:  ``(p_i, fc_i)`` per node (50);
- distributed uniform:    ``u_i = -s/(s+fc) (p1 y_i + p2 sum_{j in E(i)} y_j)`` (3);
- distributed relaxed:    ``(p1_i, p2_i, fc_i)`` per node (75).

Each is tuned by ``hinfstruct`` (nonsmooth BFGS with gradient sampling, the HIFOO approach) on
the generalised plant below. Starts: a relaxed law from its uniform optimum (a point of the
relaxed parameter space, so it can only improve on it) and, in parallel, from the default (zero
gains), which ended lower for both relaxed laws; the distributed uniform law from the
decentralized uniform one with ``p2 = 0`` (its default start reaches the same optimum at twice
the cost). With two workers the decentralized relaxed and the distributed uniform designs run
at the same time (three starts on the two processes).

The design is done in discrete time, on the loop the rig runs: ``labrig.loop`` reads the sensors
at sample k, computes the command and writes it at tick k + 1 (one sample of latency), the DAQ
holds it (zero-order hold), and each law runs as its Tustin discretisation at the loop rate
(``labrig.synthesis.structures.Sampled``, the same map as ``control.c2d(K, dt, "tustin")``). So
the optimizer's stability test is the sampled loop's, and the tuned laws are stable there by
construction (an earlier design on a continuous plant with a Pade approximation of the latency
gave a relaxed law with a sampled spectral radius of 1.00006: the approximation is exact only well
below Nyquist, and each sensor sees its own actuator through the static strain coupling
``D_ii ~ 0.19 V/V``, so with a sample of delay a high-frequency loop gain ``p D_ii`` near 1 is
just what the continuous design could not see).

Generalised plant ``P`` (inputs ``[w; u]``, outputs ``[z; y]``, sampling period ``1/rate``),
``labrig.synthesis.augmented_plant`` on the sampled design model ``G_z``:

- ``G``: the plate FEM of the calibration (``[plant.*]`` tables), its first ``DESIGN_MODES`` modes
  with the static correction; the simulated rig runs the same FEM with all of its modes
  (``[plant.reduction] n_modes``), so the higher modes are spillover the design does not see (the
  sampled loop is also checked with the rig's own model, and a law unstable there is not run);
- ``G_z``: G with the exact zero-order hold at the loop rate and one sample of delay on every
  input;
- ``w``: the disturbance voltage on patch ``DISTURBANCE`` (added to that patch's command, as the
  rig's excitation is) and sensor noise ``NOISE_V`` times a unit signal on each of the 25 sensors
  (it bounds the controller's gain where the plant has nothing to control, and makes the
  full-order problem regular);
- ``z``: ``Wp y_13`` with the lab's ``Wp = 512 (s+1)^3/(s+8)^3`` (Tustin at the loop rate; about
  430 over the plate's modes, 1 at DC) on the centre sensor, and ``RHO u_i`` on each of the 25
  commands: the effort penalty that keeps the voltages for the reference pulse well inside the
  rig's +-50 V swing (limits -50..150 V); its value was chosen by checking the table's peak
  voltage;
- ``y``: the 25 sensors; ``u``: the 25 actuators.

Stable is not enough: minimising gamma alone drives the high-frequency loop gain ``p_i D_ii`` of
some relaxed nodes towards 1, where the sampled loop is stable with no margin (modulus margin
1e-4 for the relaxed decentralized law). Every law is therefore tuned under the hard requirement
that the sampled loop's modulus margin ``1 / ||(I - G_z K_z)^-1||_inf`` is at least
``MODULUS_MARGIN`` (``hinfstruct(..., constraint=...)``: 0.5, i.e. ``||S|| <= 2``, which gives at
least 6 dB of gain margin and 29 degrees of phase margin in every loop).

The full-order bound (``hinfsyn_reference``, its ``bound``: no controller of any order does
better) is computed on the continuous plant that the bilinear transform maps onto ``P``: that map
preserves the H-infinity norm of every closed loop, so the optimal levels are the same, and the
bound's controller is checked on ``P`` itself after the inverse map.

The table's numbers all come from the sampled loop of the design model (the linear prediction
of what the rig does): gamma, the damping and frequency of the closed-loop modes (``s = log(z) /
dt``), the Bode magnitude, and the reference pulse: ``PULSE_V`` volts for ``PULSE_SAMPLES``
samples on ``DISTURBANCE``. Each law's sampled loop is also given its spectral radius and its
modulus margin ``1 / ||(I - G_z K_z)^-1||_inf`` (the smallest distance of the return difference
to singularity over the unit circle), with the design model and with the rig's model. The rig
part runs the same pulse with each law through ``labrig.loop`` in single-point mode at the rig's
rate and compares the centre sensor's RMS reduction, measured against predicted (by the design
model, and by the rig's own model where the simulator has one; both through the sampled loop,
with the noise floor measured at rest). The simulated rig runs the FEM: a calibration whose
``[plant] source`` is the placeholder is run with ``source = "fem"`` instead (recorded; the
placeholder is no model of the plate).

Each open-loop mode is paired with a closed-loop pole by ``labrig.analysis.match_modes`` (pole
distance in the s-plane); a mode with no closed-loop pole within half its ``|s|`` is nan in the
damping and frequency-shift tables.

Figures in the run folder: ``bode_centre.png`` (|sen13 / disturbance| for all laws),
``impulse.png`` (centre response and peak command for the reference pulse), ``damping.png``
(damping and frequency shift of the first ten modes), ``rig.png`` (measured against predicted
centre sensor on the rig).

Run: ``labrig run plate-controllers [--rig plate] [--out runs] [--live save] [--quick]``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import control
import numpy as np

from labrig import analysis
from labrig.blas import one_blas_thread
from labrig.calibration import find_calibration, load_calibration
from labrig.controllers import StateSpaceController
from labrig.experiment import Experiment, add_run_arguments
from labrig.loop import run_loop
from labrig.models import plant_from_calibration
from labrig.rig import Rig
from labrig.sampled import (
    latency_plant,
    loop_noise_rms,
    loop_stability,
    modulus_margin_plant,
    simulate_loop,
)
from labrig.synthesis import (
    Decentralized,
    Distributed,
    LocalBlock,
    Options,
    augmented_plant,
    grid_graph,
    hinfnorm,
    hinfstruct,
    hinfsyn_reference,
    lft,
    performance_weight,
)
from labrig.synthesis.lft import bilinear_continuous
from labrig.synthesis.structures import Sampled

# --- parameters ---------------------------------------------------------------------------------
DESIGN_MODES = 10             # modes of the design model (3.6 .. 112 Hz); the rig has more
DISTURBANCE = "act07"         # the patch where the disturbance (and the reference pulse) enters
CENTRE = "sen13"              # the performance sensor, centre patch 13
RHO = 0.01                    # effort penalty per command (1/V): z_u = RHO u
NOISE_V = 1.0e-3              # sensor-noise weight (V per unit w), about twice the rig's noise
FC_RANGE_RAD_S = (10.0, 2000.0)  # corner frequencies of the random starts
STARTS = 0                    # random starts per law (besides the default and the warm start)
MAX_ITERATIONS = 120          # BFGS iterations per start
WORKERS = 2                   # processes for the starts of one law (two cores)
PULSE_V = 30.0                # reference pulse on DISTURBANCE: volts ...
PULSE_SAMPLES = 10            # ... for this many samples (5 ms at 2 kHz)
SETTLE_S = 30.0               # time simulated for the impulse metrics (1 % settling)
RIG_S = 4.0                   # length of each closed-loop run on the rig (s)
N_TABLE_MODES = 10            # modes in the damping and frequency-shift table
MODULUS_MARGIN = 0.5          # required 1/||S||_inf of the sampled loop (||S|| <= 2, 6 dB)
QUICK = {"design_modes": 3, "starts": 0, "max_iterations": 4, "settle_s": 5.0, "rig_s": 0.5,
         "sim_modes": 6, "mesh": 12, "workers": 1, "gradient_sampling": False}

LAWS = ("decentralized_uniform", "decentralized_relaxed", "distributed_uniform",
        "distributed_relaxed")
ACTUATORS = [f"act{k:02d}" for k in range(1, 26)]
SENSORS = [f"sen{k:02d}" for k in range(1, 26)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="labrig run plate-controllers",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--rig", default="plate", help="rig name or calibration file (plate)")
    parser.add_argument("--backend", default=None, help="override the DAQ backend (e.g. sim)")
    add_run_arguments(parser)
    parser.add_argument("--starts", type=int, default=None,
                        help=f"random starts per law ({STARTS})")
    parser.add_argument("--workers", type=int, default=WORKERS,  # --quick: 1
                        help=f"processes for the starts of one law ({WORKERS}; 1: in this "
                             "process)")
    parser.add_argument("--quick", action="store_true",
                        help="small models, few iterations, short runs: for tests")
    args = parser.parse_args(argv)
    started = time.monotonic()
    q = QUICK if args.quick else {}
    design_modes = q.get("design_modes", DESIGN_MODES)
    starts = args.starts if args.starts is not None else q.get("starts", STARTS)
    max_iterations = q.get("max_iterations", MAX_ITERATIONS)
    settle_s = q.get("settle_s", SETTLE_S)
    rig_s = q.get("rig_s", RIG_S)
    workers = q.get("workers", args.workers)

    cal = load_calibration(find_calibration(args.rig))
    with open(cal.path, "rb") as f:
        plant_table = dict(tomllib.load(f).get("plant", {}))
    structure = dict(plant_table.get("structure") or {})
    if structure.get("kind") != "plate":
        parser.error(f"{cal.path}: [plant.structure] kind must be \"plate\", got "
                     f"{structure.get('kind')!r}")
    if args.quick:
        structure.update(n_x=q["mesh"], n_y=q["mesh"])
    sim_text, sim_note = _simulator_calibration(cal, args, q)

    stack = contextlib.ExitStack()
    rig_path: str | Path = args.rig
    if sim_text is not None:  # the run file records this text as the rig's calibration
        rig_path = Path(stack.enter_context(tempfile.TemporaryDirectory())) / Path(cal.path).name
        rig_path.write_text(sim_text)
    rig = stack.enter_context(Rig.open(rig_path, backend=args.backend))
    rate = rig.sample_rate_hz
    dt = 1.0 / rate
    params = {"design_modes": design_modes, "disturbance": DISTURBANCE, "centre": CENTRE,
              "rho_per_v": RHO, "noise_v": NOISE_V, "latency_samples": 1,
              "modulus_margin": MODULUS_MARGIN,
              "fc_range_rad_s": list(FC_RANGE_RAD_S), "starts": starts,
              "max_iterations": max_iterations, "pulse_v": PULSE_V,
              "pulse_samples": PULSE_SAMPLES, "settle_s": settle_s, "rig_s": rig_s,
              "structure": structure, "simulator": sim_note, "quick": args.quick,
              "calibration_source": str(cal.path)}

    with stack, one_blas_thread(), Experiment(
            "plate-controllers", rig=rig, params=params, out=args.out, live=args.live,
            seeds={"hinfstruct": 20240612}) as run:
        if sim_note:
            run.event("simulator", sim_note)
        # --- the design model and the generalised plant ---------------------------------------
        table = dict(plant_table, structure=structure,
                     reduction=dict(plant_table.get("reduction") or {}, n_modes=design_modes))
        G = plant_from_calibration(table, cal.path)
        G = control.ss(G.A, G.B, G.C, G.D, inputs=ACTUATORS, outputs=SENSORS)
        Gz = latency_plant(G, dt)
        Wp = control.c2d(performance_weight(), dt, "tustin")
        aug = augmented_plant(Gz, ACTUATORS, SENSORS, {CENTRE: Wp},
                              disturbances=[DISTURBANCE],
                              control_penalty={a: RHO for a in ACTUATORS}, noise=NOISE_V)
        P, nmeas, ncon = aug.P, aug.nmeas, aug.ncon
        margin_plant = modulus_margin_plant(Gz, MODULUS_MARGIN)
        run.save_model("design_plant", G, modes=design_modes)
        run.save_model("generalised_plant", P, nmeas=nmeas, ncon=ncon)
        zero = control.ss(np.zeros((0, 0)), np.zeros((0, nmeas)), np.zeros((ncon, 0)),
                          np.zeros((ncon, nmeas)), dt)
        gamma_open = _norm(lft(P, zero, nmeas, ncon))

        # --- the full-order bound ---------------------------------------------------------------
        try:
            bound, bound_tol, gamma_ref, ref_note = _full_order_reference(P, nmeas, ncon)
        except Exception as exc:  # noqa: BLE001 - the table says why the bound is missing
            bound = bound_tol = gamma_ref = float("nan")
            ref_note = f"not computed: {type(exc).__name__}: {exc}"
        run.event("full_order_reference", f"bound = {bound:.6g}, its controller's gamma = "
                                          f"{gamma_ref:.6g} ({ref_note})")

        # --- structured H-infinity synthesis of the four laws ---------------------------------
        options = design_options(max_iterations, q.get("gradient_sampling", True))
        structures = _structures(dt)
        results = {}
        synth_s = {}

        def design(name: str, executor=None) -> None:
            initial, default = _starts(name, results)
            t0 = time.monotonic()
            res = hinfstruct(P, structures[name], nmeas, ncon, starts=starts,
                             seed=run.seeds["hinfstruct"], initial=initial,
                             default_start=default, workers=workers, executor=executor,
                             options=options, constraint=margin_plant)
            synth_s[name] = time.monotonic() - t0
            results[name] = res

        # dependencies: both relaxed laws and the distributed uniform law start from laws tuned
        # before; the decentralized relaxed and the distributed uniform law are independent, so
        # their three starts share the worker processes
        synth_started = time.monotonic()
        if workers > 1:
            with concurrent.futures.ProcessPoolExecutor(max_workers=workers) as pool, \
                    concurrent.futures.ThreadPoolExecutor(max_workers=2) as threads:
                design("decentralized_uniform", pool)
                pair = [threads.submit(design, n, pool)
                        for n in ("decentralized_relaxed", "distributed_uniform")]
                for future in pair:
                    future.result()
                design("distributed_relaxed", pool)
        else:
            for name in LAWS:
                design(name)
        synth_wall = time.monotonic() - synth_started
        for name in LAWS:
            res = results[name]
            K = _labelled(structures[name].continuous(res.params))
            run.save_controller(name, K, gamma=res.gamma, n_params=structures[name].n_params,
                                synthesis_s=synth_s[name], values=_values_text(res),
                                sampled_as=f"tustin at {rate:g} Hz",
                                modulus_margin=MODULUS_MARGIN / res.constraint_norm,
                                starts="; ".join(
                                    f"{i.origin}: gamma {i.gamma:.6g}, {i.iterations}, "
                                    f"{i.time_s:.1f} s, {i.status}" for i in res.info))
            run.save_controller(f"{name}_sampled", _labelled(res.controller), gamma=res.gamma,
                                description="the law as the loop runs it (Tustin)")
            run.event("synthesis", f"{name}: gamma = {res.gamma:.6g} in {synth_s[name]:.1f} s")

        # --- linear analysis of the sampled loops: modes, Bode, reference pulse ----------------
        laws = {name: _labelled(r.controller) for name, r in results.items()}  # as the loop runs
        rows = ["open_loop", *LAWS]
        open_modes = analysis.modal_table(G)[:N_TABLE_MODES]
        n_modes = len(open_modes)
        damping = np.zeros((len(rows), n_modes))
        freq = np.zeros((len(rows), n_modes))
        for i, name in enumerate(rows):
            loop = Gz if name == "open_loop" else analysis.closed_loop(Gz, laws[name])
            # the delay states' poles at z = 0 have no finite s = log(z) / dt
            with np.errstate(divide="ignore", invalid="ignore"):
                pairs = analysis.match_modes(open_modes, analysis.modal_table(loop))
            damping[i] = [p.damping for p in pairs]  # nan: no closed-loop pole near the mode
            freq[i] = [p.frequency_hz for p in pairs]
        shift = 100.0 * (freq - freq[0]) / freq[0]
        n_settle = int(round(settle_s * rate))
        pulse = np.zeros((n_settle, len(ACTUATORS)))
        pulse[:PULSE_SAMPLES, ACTUATORS.index(DISTURBANCE)] = PULSE_V
        predicted = {}
        for name in rows:
            predicted[name] = simulate_loop(Gz, laws.get(name), pulse)
        t_settle = np.arange(n_settle) * dt
        centre = SENSORS.index(CENTRE)
        metrics = {}
        for name in rows:
            y, u = predicted[name]
            imp = analysis.impulse_metrics(t_settle, y[:, centre])
            metrics[name] = (imp.peak, imp.settling_time_s, float(np.max(np.abs(u))))
        gammas = np.array([gamma_open] + [results[n].gamma for n in LAWS])
        # no law can beat the full-order bound (up to the solver's tolerance)
        below_bound = [n for n in LAWS if results[n].gamma < bound * (1 - bound_tol)]
        if below_bound:
            run.event("below_full_order_bound", f"{', '.join(below_bound)} below the full-order "
                                                f"bound {bound:.6g} ({ref_note})")
        n_params = np.array([0] + [structures[n].n_params for n in LAWS])

        # --- the laws on the rig, closed loop through labrig.loop ------------------------------
        n_rig = int(round(rig_s * rate))
        excitation = pulse[:n_rig] if n_rig <= n_settle else np.vstack(
            [pulse, np.zeros((n_rig - n_settle, len(ACTUATORS)))])
        truth = rig.measured_plant  # the simulator's own model (None on hardware)
        Gz_rig = None if truth is None else latency_plant(
            control.ss(truth.A, truth.B, truth.C, truth.D, inputs=list(truth.input_labels),
                       outputs=list(truth.output_labels)), dt)
        measured_rms, predicted_rms, rig_model_rms, clamps, late = {}, {}, {}, {}, {}
        # the noise floor of the readings, measured at rest: the prediction adds its response
        _rest(rig)
        quiet = run_loop(rig, None, n_samples=int(round(0.5 * rate)))
        noise_rms = quiet.sensors.std(axis=0)
        run.save_array("noise_rms", noise_rms, unit="V", rows=SENSORS,
                       description="sensor noise at rest (0.5 s, open loop)")
        rig_traces = {}
        # stability and modulus margin of the sampled loops, with the design model and with the
        # rig's model (its spillover modes): a law unstable with either is never applied
        stability = {name: loop_stability(Gz, laws.get(name)) for name in rows}
        stability_rig = {name: (loop_stability(Gz_rig, laws.get(name)) if Gz_rig is not None
                                else (float("nan"), float("nan"))) for name in rows}
        radius = {name: max(stability[name][0], np.nan_to_num(stability_rig[name][0]))
                  for name in rows}
        for name in LAWS:
            run.event("sampled_loop", f"{name}: spectral radius {stability[name][0]:.6f} "
                                      f"(rig model {stability_rig[name][0]:.6f}), modulus margin "
                                      f"{stability[name][1]:.3f} (rig model "
                                      f"{stability_rig[name][1]:.3f})")
        for name in rows:
            if radius[name] >= 1.0:
                run.event("unstable_sampled", f"{name}: spectral radius {radius[name]:.6f} of "
                                              "the sampled loop; not run on the rig")
                measured_rms[name] = predicted_rms[name] = rig_model_rms[name] = float("nan")
                clamps[name], late[name] = 0, 0
                continue
            _rest(rig)
            run.event("rig_run", f"{name}: {PULSE_V:g} V pulse on {DISTURBANCE}, {rig_s:g} s")
            Kz = laws.get(name)
            ctl = None if Kz is None else StateSpaceController(Kz, ramp_s=0.0)
            res_loop = run_loop(rig, ctl, n_samples=n_rig, excitation=excitation,
                                switch_on_s=None if ctl is None else 0.0)
            y_meas = res_loop.sensor(CENTRE)
            y_pred = simulate_loop(Gz, Kz, excitation)[0][:, centre]
            measured_rms[name] = analysis.rms(y_meas)
            predicted_rms[name] = float(np.hypot(analysis.rms(y_pred),
                                                 loop_noise_rms(Gz, Kz, noise_rms, centre)))
            y_rig = np.full_like(y_meas, np.nan)
            if Gz_rig is None:
                rig_model_rms[name] = float("nan")
            else:
                y_rig = simulate_loop(Gz_rig, Kz, excitation)[0][:, centre]
                rig_model_rms[name] = float(np.hypot(analysis.rms(y_rig),
                                                     loop_noise_rms(Gz_rig, Kz, noise_rms, centre)))
            clamps[name] = int(sum(res_loop.clamped.values()))
            late[name] = res_loop.late_samples
            rig_traces[name] = (y_meas, y_pred, y_rig, float(np.max(np.abs(res_loop.actuators[
                PULSE_SAMPLES + 1:]))) if n_rig > PULSE_SAMPLES + 1 else 0.0)

        # --- results into the run file ----------------------------------------------------------
        summary = np.array([[gammas[i], gammas[i] / bound, n_params[i], *metrics[n],
                             measured_rms[n], predicted_rms[n], rig_model_rms[n],
                             *stability[n], *stability_rig[n]]
                            for i, n in enumerate(rows)])
        columns = ["gamma", "gamma_over_bound", "n_params", "centre_peak_v", "settling_1pct_s",
                   "peak_command_v", "rig_rms_measured_v", "rig_rms_predicted_v",
                   "rig_rms_rig_model_v", "sampled_spectral_radius", "modulus_margin",
                   "sampled_spectral_radius_rig_model", "modulus_margin_rig_model"]
        run.save_array("law_table", summary, rows=rows, columns=columns,
                       description=f"per law: closed-loop gamma (and over the full-order bound), "
                                   f"tuned parameters, reference pulse ({PULSE_V:g} V x "
                                   f"{PULSE_SAMPLES} samples on {DISTURBANCE}) metrics at "
                                   f"{CENTRE}, rig RMS of {CENTRE}, sampled-loop spectral radius "
                                   f"and modulus margin (design model, rig model)")
        run.save_array("damping_ratio", damping, rows=rows, unit="1",
                       open_loop_hz=[m.frequency_hz for m in open_modes])
        run.save_array("mode_frequency", freq, rows=rows, unit="Hz")
        run.save_array("frequency_shift", shift, rows=rows, unit="%")
        run.metric("gamma_open_loop", gamma_open, "1")
        run.metric("gamma_full_order", bound, "1")
        run.metric("gamma_full_order_tolerance", bound_tol, "1")
        run.metric("gamma_full_order_controller", gamma_ref, "1")
        reductions = {}
        for n in LAWS:
            key = n
            run.metric(f"gamma_{key}", results[n].gamma, "1")
            run.metric(f"synthesis_time_{key}", synth_s[n], "s")
            run.metric(f"sampled_spectral_radius_{key}", stability[n][0], "1")
            run.metric(f"sampled_spectral_radius_rig_model_{key}", stability_rig[n][0], "1")
            run.metric(f"modulus_margin_{key}", stability[n][1], "1")
            run.metric(f"modulus_margin_rig_model_{key}", stability_rig[n][1], "1")
            red_meas, red_pred, red_rig = (100.0 * (1.0 - rms[n] / rms["open_loop"])
                                           for rms in (measured_rms, predicted_rms,
                                                       rig_model_rms))
            reductions[n] = (red_meas, red_pred, red_rig)
            run.metric(f"rig_rms_reduction_measured_{key}", red_meas, "%")
            run.metric(f"rig_rms_reduction_predicted_{key}", red_pred, "%")
            run.metric(f"rig_rms_reduction_rig_model_{key}", red_rig, "%")
            run.metric(f"rig_clamped_samples_{key}", clamps[n], "samples")
            run.metric(f"peak_command_{key}", metrics[n][2], "V")
        ran = [n for n in LAWS if radius[n] < 1.0] or list(LAWS)
        best = min(ran, key=lambda n: results[n].gamma)
        run.headline(f"rig_rms_reduction_measured_{best}", reductions[best][0], "%")
        if run.live_sink is not None:
            _log_rerun(run.live_sink.recording, rows, damping, shift, gammas)

        # --- figures ----------------------------------------------------------------------------
        figures = [
            _figure_bode(run.folder / "bode_centre.png", Gz, laws),
            _figure_impulse(run.folder / "impulse.png", t_settle, predicted, centre),
            _figure_modes(run.folder / "damping.png", rows, open_modes, damping, shift),
            _figure_rig(run.folder / "rig.png", rig_traces, rate),
        ]
        elapsed = time.monotonic() - started
        run.metric("run_time", elapsed, "s")
        run.metric("synthesis_time", synth_wall, "s")

    print(f"plate-controllers: sampled design at {rate:g} Hz (zero-order hold, one sample of "
          f"latency, Tustin laws) on {design_modes} modes; w = {DISTURBANCE} disturbance + sensor "
          f"noise {NOISE_V:g} V; z = Wp {CENTRE}, {RHO:g} u")
    print(f"  full-order bound: {bound:.5g} (its controller: gamma {gamma_ref:.5g}; {ref_note})")
    if below_bound:
        print(f"  WARNING: {', '.join(below_bound)} below the full-order bound: the bound's solver "
              "missed the optimum")
    print(f"  {'law':<22}{'gamma':>8}{'/bound':>7}{'params':>7}{'peak':>9}{'settle s':>9}"
          f"{'u max V':>8}{'|z| design/rig':>19}{'margin':>7}"
          f"{'rig RMS red. % meas/design/rig-model':>37}{'time s':>8}")
    for i, n in enumerate(rows):
        red = (f"{reductions[n][0]:12.1f} /{reductions[n][1]:6.1f} /{reductions[n][2]:6.1f}"
               if n in reductions else f"{'-':>26}")
        if radius[n] >= 1.0:
            red = "unstable sampled loop: not run"
        margin = f"{stability[n][1]:7.3f}" if np.isfinite(stability[n][1]) else f"{'-':>7}"
        print(f"  {n:<22}{gammas[i]:8.4g}{gammas[i] / bound:7.3f}{n_params[i]:7d}"
              f"{1e3 * metrics[n][0]:7.2f}mV{metrics[n][1]:9.2f}{metrics[n][2]:8.2f}"
              f"{stability[n][0]:10.6f}/{stability_rig[n][0]:8.6f}{margin}{red:>37}"
              f"{synth_s.get(n, 0.0):8.1f}")
    print("  tuned values (fc in rad/s; relaxed laws: range over the 25 nodes):")
    for n in LAWS:
        print(f"    {n:<22}{_values_text(results[n], summary=True)}")
    print(f"  damping % of modes 1-{n_modes} (open loop -> laws):")
    for i, n in enumerate(rows):
        print(f"    {n:<22}" + " ".join(f"{100 * z:5.2f}" for z in damping[i]))
    print("  frequency shift % per mode:")
    for i, n in enumerate(rows[1:], 1):
        print(f"    {n:<22}" + " ".join(f"{s:+5.1f}" for s in shift[i]))
    print(f"  rig: {rig_s:g} s per law at {rate:g} Hz, clamped samples "
          + ", ".join(f"{n}: {clamps[n]}" for n in rows) + "; late samples "
          + str(sum(late.values())))
    print(f"  run {run.id}: {run.path} ({elapsed:.1f} s; synthesis "
          f"{synth_wall:.1f} s); figures: " + ", ".join(p.name for p in figures))
    return 0


def _simulator_calibration(cal, args, q: dict) -> tuple[str | None, str]:
    """The calibration text the simulated rig should run, when it differs from the file: the
    placeholder plant is replaced by the FEM (``source = "fem"``); in --quick mode the FEM is
    coarser. ``(None, "")`` when the file is used as it is (hardware, or a FEM/file plant)."""
    simulated = (args.backend or cal.daq.backend) == "sim"
    if not simulated:
        return None, ""
    text = cal.text
    notes = []
    if cal.plant.source == "placeholder":
        lines = text.splitlines()
        section = ""
        for k, line in enumerate(lines):
            stripped = line.strip()
            if stripped.startswith("["):
                section = stripped
            if section == "[plant]" and stripped.startswith("source"):
                lines[k] = 'source = "fem"  # plate-controllers: the FEM instead of the placeholder'
        text = "\n".join(lines) + "\n"
        notes.append("the simulated rig runs the FEM ([plant] source = \"fem\") instead of the "
                     "placeholder")
    if q:
        text = text.replace("n_x = 24", f"n_x = {q['mesh']}").replace("n_y = 24",
                                                                      f"n_y = {q['mesh']}")
        text = text.replace("n_modes = 20", f"n_modes = {q['sim_modes']}")
        notes.append(f"--quick: FEM mesh {q['mesh']} x {q['mesh']}, {q['sim_modes']} modes")
    if text == cal.text:
        return None, ""
    return text, "; ".join(notes)


def _full_order_reference(P: control.StateSpace, nmeas: int,
                          ncon: int) -> tuple[float, float, float, str]:
    """The optimal full-order level of the sampled plant P: ``(bound, bound_tol, gamma, note)``.

    ``hinfsyn_reference`` runs on the continuous plant ``P_c`` whose Tustin discretisation is P
    (``bilinear_continuous``). The bilinear map takes the closed loop of ``P_c`` with any
    controller ``K_c`` onto the closed loop of P with ``c2d(K_c, "tustin")`` and maps the
    imaginary axis onto the unit circle, so every closed-loop norm and hence the optimal level is
    the same. ``bound`` is the reference's optimal level (no controller does better, up to the
    relative ``bound_tol``); ``gamma`` is the norm of its controller, mapped back, on P
    itself."""
    Pc = bilinear_continuous(P)
    ref = hinfsyn_reference(Pc, nmeas, ncon)
    Kz = control.c2d(ref.controller, P.dt, "tustin")
    gamma = _norm(lft(P, Kz, nmeas, ncon))
    return float(ref.bound), float(ref.bound_tol), gamma, (
        f"{ref.method} on the bilinear continuous equivalent, order {ref.controller.nstates}, "
        "controller verified on the sampled plant")


def _norm(sys: control.StateSpace) -> float:
    """H-infinity norm of a sampled system (``labrig.synthesis.hinfnorm``)."""
    return float(hinfnorm(sys)[0])


def _labelled(K: control.StateSpace) -> control.StateSpace:
    return control.ss(K.A, K.B, K.C, K.D, K.dt, inputs=SENSORS, outputs=ACTUATORS)


def _values_text(res, summary: bool = False) -> str:
    """The tuned physical values of a law (``p``, ``p1``, ``p2``, ``fc`` in rad/s), as text: every
    value, or with ``summary`` a relaxed law's per-node values as their range ``min..max``."""
    parts = []
    for key, value in res.values().items():
        v = np.atleast_1d(np.asarray(value, dtype=float))
        if v.size == 1:
            parts.append(f"{key} {v[0]:.4g}" if summary else f"{key} = {v[0]:.6g}")
        elif summary:
            parts.append(f"{key} {v.min():.4g}..{v.max():.4g}")
        else:
            parts.append(f"{key} = [{', '.join(f'{x:.6g}' for x in v)}]")
    return (", " if summary else "; ").join(parts)


def design_options(max_iterations: int = MAX_ITERATIONS,
                   gradient_sampling: bool = True) -> Options:
    """The optimizer's settings for the plate laws."""
    return Options(max_iterations=max_iterations, gradient_sampling=gradient_sampling)


def _structures(dt: float) -> dict[str, Sampled]:
    """The four laws, each as the loop runs it (Tustin at the loop period ``dt``)."""
    block = LocalBlock(fc_range_rad_s=FC_RANGE_RAD_S)
    kernel = LocalBlock(fc_range_rad_s=FC_RANGE_RAD_S, with_gain=False)
    graph = grid_graph(5, 5)
    return {
        "decentralized_uniform": Sampled(Decentralized(block, 25, uniform=True), dt),
        "decentralized_relaxed": Sampled(Decentralized(block, 25, uniform=False), dt),
        "distributed_uniform": Sampled(Distributed(graph, kernel, uniform=True), dt),
        "distributed_relaxed": Sampled(Distributed(graph, kernel, uniform=False), dt),
    }


def _starts(name: str, results: dict) -> tuple[list[np.ndarray], bool]:
    """Starting points from the laws tuned before, and whether the default start (zero gains)
    runs too. A relaxed law starts from its uniform optimum (so it cannot end above it) and from
    the default, in parallel: the uniform optimum is often a poor basin for the relaxed law (the
    default start ended lower on both). The distributed uniform law starts from the
    decentralized uniform one (``p2 = 0``) only: its default start ends at the same optimum."""
    if name == "decentralized_relaxed":
        return [np.tile(results["decentralized_uniform"].params, 25)], True
    if name == "distributed_uniform":
        p, log_fc = results["decentralized_uniform"].params
        return [np.array([p, 0.0, log_fc])], False
    if name == "distributed_relaxed":
        return [np.tile(results["distributed_uniform"].params, 25)], True
    return [], True


def _rest(rig: Rig) -> None:
    """Bring the plate to rest before a run: the simulator's plant state is reset; on hardware
    the outputs stay at zero for 30 s (five decay times of the first mode at 1 % damping)."""
    reset = getattr(rig.daq, "reset_state", None)
    if callable(reset):
        reset()
    else:
        rig.acquire(30.0)


def _log_rerun(rec, rows: list[str], damping: np.ndarray, shift: np.ndarray,
               gammas: np.ndarray) -> None:
    import rerun as rr

    for i, n in enumerate(rows):
        rec.log(f"plate_controllers/{n}/damping_percent", rr.BarChart(100 * damping[i]),
                static=True)
        rec.log(f"plate_controllers/{n}/frequency_shift_percent", rr.BarChart(shift[i]),
                static=True)
    rec.log("plate_controllers/gamma", rr.BarChart(gammas), static=True)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure_bode(path: Path, Gz: control.StateSpace, laws: dict) -> Path:
    plt = _pyplot()
    f = np.geomspace(1.0, 300.0, 1500)
    fig, ax = plt.subplots(figsize=(8, 4.2))
    mag, _ = analysis.bode_data(Gz, f, input=DISTURBANCE, output=CENTRE)
    ax.semilogx(f, mag, "k-", lw=1.2, label="open loop")
    for name, K in laws.items():
        mag, _ = analysis.bode_data(analysis.closed_loop(Gz, K), f, input=DISTURBANCE,
                                    output=CENTRE)
        ax.semilogx(f, mag, lw=1.0, label=name.replace("_", " "))
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel(f"|{CENTRE} / {DISTURBANCE}| (dB, V/V)")
    ax.set_title("centre channel, sampled loop (design model, zero-order hold, one sample of "
                 "latency)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _figure_impulse(path: Path, t: np.ndarray, predicted: dict, centre: int) -> Path:
    plt = _pyplot()
    fig, axes = plt.subplots(len(predicted), 1, figsize=(8, 1.6 * len(predicted) + 0.6),
                             sharex=True, squeeze=False)
    peak = max(np.max(np.abs(y[:, centre])) for y, _ in predicted.values())
    for ax, (name, (y, u)) in zip(axes[:, 0], predicted.items(), strict=True):
        ax.plot(t, 1e3 * y[:, centre], lw=0.7)
        ax.set_ylim(-1.1e3 * peak, 1.1e3 * peak)
        text = name.replace("_", " ")
        if name != "open_loop":
            text += f"  (max command {np.max(np.abs(u)):.1f} V)"
        ax.set_title(text, fontsize=8, loc="left")
        ax.set_ylabel(f"{CENTRE} (mV)", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1, 0].set_xlabel(f"time (s) after the {PULSE_V:g} V x {PULSE_SAMPLES}-sample pulse on "
                           f"{DISTURBANCE}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _figure_modes(path: Path, rows: list[str], modes: list, damping: np.ndarray,
                  shift: np.ndarray) -> Path:
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    m = damping.shape[1]
    width = 0.8 / len(rows)
    for i, n in enumerate(rows):
        x = np.arange(m) + (i - (len(rows) - 1) / 2) * width
        ax1.bar(x, 100 * damping[i], width, label=n.replace("_", " "))
        if i:
            ax2.bar(x, shift[i], width, label=n.replace("_", " "), color=f"C{i}")
        for k in np.flatnonzero(np.isnan(damping[i])):   # no closed-loop partner (match_modes)
            ax1.annotate("no partner", (x[k], 0.0), xycoords=("data", "axes fraction"),
                         rotation=90, ha="center", va="bottom", fontsize=6, color=f"C{i}")
    ax1.set_yscale("log")
    ax1.set_ylabel("damping ratio (%)")
    ax1.legend(fontsize=7, ncols=3)
    ax1.grid(True, axis="y", alpha=0.3)
    ax2.axhline(0, color="k", lw=0.8)
    ax2.set_ylabel("frequency shift (%)")
    ax2.set_xticks(np.arange(m), [f"{k + 1}\n{md.frequency_hz:.1f} Hz"
                                  for k, md in enumerate(modes)], fontsize=7)
    ax2.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _figure_rig(path: Path, traces: dict, rate: float) -> Path:
    plt = _pyplot()
    fig, axes = plt.subplots(len(traces), 1, figsize=(8, 1.6 * len(traces) + 0.6), sharex=True,
                             squeeze=False)
    for ax, (name, (meas, pred, rig_model, umax)) in zip(axes[:, 0], traces.items(),
                                                          strict=True):
        t = np.arange(meas.size) / rate
        ax.plot(t, 1e3 * meas, lw=0.7, label="measured (simulated rig)")
        ax.plot(t, 1e3 * rig_model, lw=0.7, label="prediction, rig model")
        ax.plot(t, 1e3 * pred, lw=0.7, ls="--", label="prediction, design model")
        ax.set_title(f"{name.replace('_', ' ')}" + (f"  (max command after the pulse "
                                                    f"{umax:.1f} V)" if umax else ""),
                     fontsize=8, loc="left")
        ax.set_ylabel(f"{CENTRE} (mV)", fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("time (s)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


if __name__ == "__main__":
    sys.exit(main())
