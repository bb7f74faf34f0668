"""Modal test of the plate: orthogonal multisines on all 25 actuators, pLSCF + LSFD, MAC vs FEM.

What it does, in order (each step is a section of ``main``):

1. Excitation: one crest-factor-minimised multisine over ``--band`` (1.5-150 Hz), rotated per
   actuator and block by the 25 x 25 DFT matrix (``labrig.modal.orthogonal_multisine``;
   Pintelon and Schoukens 2012, "System Identification: A Frequency Domain Approach", sec. 3.7):
   25 blocks, every actuator driven in every block at ``--amplitude`` volts peak, checked
   against the calibration's ``limits_v``. Each block is ``--periods`` periods of ``--period``
   seconds, the first ``--transient`` left for the transients to decay (the first mode, 3.6 Hz at
   1 % damping, decays with a time constant of 4.4 s). The blocks run back to back in ONE
   acquisition at ``--rate`` (500 Hz: the band's top is below Nyquist / 1.6), recorded in the
   run file's ``sensors`` and ``actuators`` streams.
2. FRF matrix 25 x 25 at every excited line (``labrig.modal.frf_periodic``): periods averaged,
   ``G = Y U^+`` per line, the variance of each entry from the spread of the periods.
3. Modes (``labrig.modal.identify_modes``): poly-reference LSCF (PolyMAX) at orders 1 ..
   ``--orders``, stabilisation diagram, automatic selection of the stable poles (clustering),
   LSFD residues constrained to rank one with the participation factors: frequencies, damping
   ratios, complex mode shapes over the 25 sensors and participation over the 25 actuators.
4. Comparison with the nominal FEM of the calibration (``[plant.*]`` tables through
   ``labrig.models.model_from_calibration``; the simulator's truth is never read): modes paired by
   MAC, frequency and damping errors.

Stored in the run file: the streams; ``/results/arrays/modal_*`` (the
:class:`labrig.modal.ModalResult`, read back by ``labrig.modal.read_modal_result(run_file)``),
``fem_modes_*`` (the FEM's modes over the same sensors), ``frf*`` (the FRF matrix with its
variance; ``labrig.modal.read_frf``), ``modal_vs_fem`` (the pairing table), ``stabilisation``
(order, frequency, damping, status of every pole) and metrics (headline: modes identified).
Figures in the run folder: ``stabilisation.png`` (poles over the mode indicator), ``mac.png``
(MAC test vs FEM), ``frf.png`` (measured and synthesised FRFs at the centre). Mode shapes are
logged to the run's Rerun recording on the plate: the identified shapes over the sensor grid at
``/plate/modal/mode_<k>`` and the FEM's on its mesh at ``/plate/fem_modes/mode_<k>``.

The beam works too (2 actuators, 1 sensor: frequencies and damping, shapes of one point):
``labrig run plate-modal --rig beam --rate 2000 --band 3 600 --period 2 --periods 8 --transient 5
--orders 40`` (two references give two poles per order, hence the higher orders) finds the five
modes 10-457 Hz within 0.005 % of the FEM.

Run: ``labrig run plate-modal [--rig plate] [--backend sim] [--out runs] [--quick]``.
"""

from __future__ import annotations

import argparse
import secrets
import sys
import time
from pathlib import Path

import numpy as np

from labrig.errors import ConfigError, LabrigError
from labrig.experiment import Experiment, add_run_arguments
from labrig.modal import (
    FrequencyResponse,
    ModalAnalysis,
    ModalResult,
    compare_modes,
    frf_periodic,
    identify_modes,
    mac_figure,
    nominal_fem_modes,
    orthogonal_multisine,
)
from labrig.rig import Rig

RATE_HZ = 500.0
PERIOD_S = 5.0          # 0.2 Hz resolution
PERIODS = 6             # per block: TRANSIENT dropped, the rest averaged
TRANSIENT = 4           # 20 s: the 3.6 Hz mode's transient decays by exp(-20 / 4.4) = 1 %
AMPLITUDE_V = 20.0      # peak patch voltage of every actuator
BAND_HZ = (1.5, 150.0)  # the first 12 plate modes (3.6 .. 144 Hz) and a margin
ORDERS = 16
N_MODES = 10            # modes the comparison reports
QUICK = {"period": 2.0, "periods": 4, "transient": 2, "orders": 12}
CENTRE = ("act13", "sen13")


def parse(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="labrig run plate-modal",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--rig", default="plate", help="rig name or calibration file (plate)")
    parser.add_argument("--backend", default=None, help="override the DAQ backend (e.g. sim)")
    add_run_arguments(parser)
    parser.add_argument("--rate", type=float, default=RATE_HZ,
                        help=f"sample rate of the test, Hz ({RATE_HZ:g})")
    parser.add_argument("--period", type=float, default=PERIOD_S,
                        help=f"multisine period, s ({PERIOD_S:g}; resolution 1 / period)")
    parser.add_argument("--periods", type=int, default=PERIODS,
                        help=f"periods per block, the transient ones included ({PERIODS})")
    parser.add_argument("--transient", type=int, default=TRANSIENT,
                        help=f"periods per block dropped for the transient ({TRANSIENT})")
    parser.add_argument("--amplitude", type=float, default=AMPLITUDE_V,
                        help=f"peak patch voltage of every actuator, V ({AMPLITUDE_V:g})")
    parser.add_argument("--band", type=float, nargs=2, default=BAND_HZ, metavar=("LOW", "HIGH"),
                        help=f"excited and fitted band, Hz ({BAND_HZ[0]:g} {BAND_HZ[1]:g})")
    parser.add_argument("--orders", type=int, default=ORDERS,
                        help=f"highest pLSCF order of the stabilisation diagram ({ORDERS})")
    parser.add_argument("--modes", type=int, default=N_MODES,
                        help=f"modes the comparison with the FEM reports ({N_MODES})")
    parser.add_argument("--seed", type=int, default=None,
                        help="seed of the multisine phases (random if omitted, recorded)")
    parser.add_argument("--quick", action="store_true",
                        help=f"short test for checks: period {QUICK['period']:g} s, "
                             f"{QUICK['periods']} periods ({QUICK['transient']} transient) per "
                             f"block, orders up to {QUICK['orders']}")
    args = parser.parse_args(argv)
    if args.quick:
        args.period, args.periods = QUICK["period"], QUICK["periods"]
        args.transient, args.orders = QUICK["transient"], QUICK["orders"]
    if args.period <= 0 or args.rate <= 0 or args.amplitude <= 0:
        parser.error("need --period, --rate and --amplitude > 0")
    if args.transient < 0 or args.periods < args.transient + 2:
        parser.error("need --transient >= 0 and --periods >= --transient + 2 (two periods "
                     "averaged give the noise variance)")
    if not 0 < args.band[0] < args.band[1] or args.band[1] > args.rate / 2 / 1.25:
        parser.error(f"need 0 < LOW < HIGH <= Nyquist / 1.25 = {args.rate / 2 / 1.25:g} Hz for "
                     f"--band")
    if args.orders < 2 or args.modes < 1:
        parser.error("need --orders >= 2 and --modes >= 1")
    return args


def fem_reference(rig: Rig):
    """``(PlateModel, modes over the rig's channels)`` of the calibration's nominal FEM (never
    the simulator's truth), or ``(None, None)`` when the calibration has no FEM plate."""
    try:
        model, modes = nominal_fem_modes(rig.calibration.path, sensors=rig.sensors,
                                         actuators=rig.actuators)
    except ConfigError as exc:
        print(f"plate-modal: no FEM to compare with ({exc})", file=sys.stderr)
        return None, None
    return model, modes


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    seed = args.seed if args.seed is not None else secrets.randbits(31)
    started = time.monotonic()
    with Rig.open(args.rig, backend=args.backend) as rig:
        if len(rig.actuators) < 2 or len(rig.sensors) < 1:
            raise LabrigError(f"{rig.calibration_path}: rig {rig.name!r} has "
                              f"{len(rig.actuators)} actuators and {len(rig.sensors)} sensors; "
                              f"plate-modal needs a MIMO rig (the plate: 25 and 25)")
        rate = float(args.rate)
        period = int(round(args.period * rate))
        design = orthogonal_multisine(rig.actuators, period, rate, tuple(args.band),
                                      amplitude_v=args.amplitude, n_periods=args.periods,
                                      n_transient=args.transient, seed=seed,
                                      limits_v=rig.limits_v)
        model, fem = fem_reference(rig)
        plant_source = rig.calibration.plant.source if rig.plant is not None else "hardware"
        params = {"sample_rate_hz": rate, "period_s": period / rate, "periods": args.periods,
                  "transient_periods": args.transient, "amplitude_v": args.amplitude,
                  "band_hz": list(args.band), "orders": args.orders, "modes": args.modes,
                  "blocks": design.n_experiments, "matrix": "dft",
                  "lines": int(design.lines.size), "duration_s": design.duration_s,
                  "plant_source": plant_source, "quick": args.quick,
                  "crest_factor_max": float(design.crest_factors().max())}
        print(f"plate-modal: {design.n_experiments} blocks x {args.periods} periods x "
              f"{period / rate:g} s at {rate:g} Hz = {design.duration_s:g} s of test, "
              f"{design.lines.size} lines in {args.band[0]:g}-{args.band[1]:g} Hz",
              file=sys.stderr)
        with Experiment("plate-modal", rig=rig, params=params, out=args.out, live=args.live,
                        seeds={"multisine": seed}) as run:
            # --- 1. the test ------------------------------------------------------------------
            acq = rig.acquire(n_samples=design.n_samples, excitation=design.values(),
                              sample_rate_hz=rate, progress=_progress)
            print(file=sys.stderr)
            acquired = time.monotonic()
            # --- 2. FRF matrix ----------------------------------------------------------------
            frf = frf_periodic(acq.actuators, acq.sensors, design,
                               output_names=acq.sensor_names)
            frf_done = time.monotonic()
            run.event("frf", f"{frf.n_outputs} x {frf.n_inputs} FRF at {frf.n_frequencies} lines, "
                             f"{frf.n_averages} periods averaged")
            # --- 3. modes ---------------------------------------------------------------------
            analysis = identify_modes(frf, orders=range(1, args.orders + 1))
            modes = analysis.modes
            done = time.monotonic()
            run.event("modes", ", ".join(f"{f:.2f} Hz" for f in modes.frequencies_hz))
            # --- 4. against the FEM, results, figures -----------------------------------------
            comparison = compare_modes(modes, fem) if fem is not None else None
            _record(run, frf, analysis, fem, comparison, args, acquired - started,
                    frf_done - acquired, done - frf_done)
            figures = [analysis.figure(str(run.folder / "stabilisation.png"),
                                       title=f"pLSCF stabilisation diagram, {frf.n_outputs} x "
                                             f"{frf.n_inputs} FRFs")]
            if fem is not None:
                figures.append(str(mac_figure(run.folder / "mac.png", modes,
                                              fem.select(range(min(fem.n_modes,
                                                                   modes.n_modes + 2))),
                                              labels=("test", "nominal FEM"))))
            figures.append(_frf_figure(run.folder / "frf.png", frf, analysis))
            if run.live_sink is not None and len(rig.sensors) >= 4:
                _log_shapes(run, modes, model, rig.sensors)

    print(f"plate-modal: {design.n_experiments} blocks of {args.periods} x {period / rate:g} s, "
          f"{args.amplitude:g} V peak on every actuator (crest factor <= "
          f"{params['crest_factor_max']:.2f}); acquisition {acquired - started:.1f} s, FRF "
          f"{frf_done - acquired:.1f} s, modes {done - frf_done:.1f} s (plant: {plant_source})")
    print(f"  {modes.n_modes} modes, LSFD misfit {100 * analysis.fit.relative_error:.2f} %")
    print(f"  {'mode':>4}  {'test Hz':>9}  {'damping %':>9}  {'FEM Hz':>9}  {'error %':>8}  "
          f"{'MAC':>5}")
    paired = {} if comparison is None else {int(i): k for k, i in
                                            enumerate(comparison.pairs[:, 0])}
    for i in range(modes.n_modes):
        row = (f"  {i + 1:>4}  {modes.frequencies_hz[i]:9.3f}  "
               f"{100 * modes.damping_ratios[i]:9.3f}")
        if i in paired:
            k = paired[i]
            j = comparison.pairs[k, 1]
            row += (f"  {fem.frequencies_hz[j]:9.3f}  {comparison.frequency_error_percent[k]:8.2f}"
                    f"  {comparison.paired_mac[k]:5.3f}")
        print(row)
    print(f"  run {run.id}: {run.path}")
    print(f"  figures: {', '.join(Path(p).name for p in figures)}")
    return 0


def _record(run: Experiment, frf: FrequencyResponse, analysis: ModalAnalysis,
            fem: ModalResult | None, comparison, args: argparse.Namespace, t_acq: float,
            t_frf: float, t_modes: float) -> None:
    modes = analysis.modes
    modes.save(run, "modal", band_hz=list(args.band), orders=args.orders,
               lsfd_relative_error=analysis.fit.relative_error,
               cluster_counts=analysis.selection.counts.tolist(),
               frequency_spread_hz=analysis.selection.frequency_spread_hz.tolist(),
               damping_spread=analysis.selection.damping_spread.tolist())
    frf.save(run, "frf")
    # columns order, frequency_hz, damping_ratio, status (0 new, 1 frequency, 2 + damping,
    # 3 + vector, 4 stable); no attributes on a large array (see FrequencyResponse.save)
    run.save_array("stabilisation", analysis.diagram.rows())
    run.save_array("extra_poles_hz", np.abs(analysis.extra_poles) / (2 * np.pi), unit="Hz",
                   description="frequency-stable poles not selected, used as extra LSFD terms")
    if fem is not None and comparison is not None:
        fem.save(run, "fem_modes")
        run.save_array("modal_vs_fem", comparison.table(modes, fem),
                       columns=["test_hz", "fem_hz", "frequency_error_percent", "test_damping",
                                "fem_damping", "damping_error_percent", "mac"],
                       units=["Hz", "Hz", "%", "1", "1", "%", "1"])
        first = comparison.pairs[:, 1] < args.modes
        if first.any():
            run.metric("max_abs_frequency_error_vs_fem",
                       float(np.max(np.abs(comparison.frequency_error_percent[first]))), "%")
            run.metric("min_mac_vs_fem", float(np.min(comparison.paired_mac[first])), "1")
        run.metric("fem_modes_paired", int(np.sum(first)), "1")
    run.metric("lsfd_relative_error", analysis.fit.relative_error, "1")
    run.metric("acquisition_time", t_acq, "s")
    run.metric("frf_time", t_frf, "s")
    run.metric("modal_time", t_modes, "s")
    run.headline("modes_identified", modes.n_modes, "1")


def _frf_figure(path: Path, frf: FrequencyResponse, analysis: ModalAnalysis) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    act, sen = CENTRE if CENTRE[0] in frf.inputs and CENTRE[1] in frf.outputs else (
        frf.inputs[0], frf.outputs[0])
    cross = (frf.inputs[0], frf.outputs[-1])
    synth = analysis.fit.synthesise(frf.frequencies_hz)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for ax, (a, s) in zip(axes, ((act, sen), cross), strict=True):
        i, o = frf.inputs.index(a), frf.outputs.index(s)
        f = frf.frequencies_hz
        ax.semilogy(f, np.abs(frf.values[o, i]), lw=0.9, label=f"measured {s} / {a}")
        ax.semilogy(f, np.abs(synth[o, i]), "--", lw=0.9, label="pLSCF + LSFD model")
        if frf.variance is not None:
            ax.semilogy(f, np.sqrt(frf.variance[o, i]), lw=0.6, color="0.5",
                        label="standard deviation of the estimate")
        for fm in analysis.modes.frequencies_hz:
            ax.axvline(fm, color="tab:red", lw=0.5, alpha=0.5)
        ax.set_ylabel("|FRF| (V/V)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    axes[-1].set_xlabel("frequency (Hz); red: identified modes")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return str(path)


def _log_shapes(run: Experiment, modes: ModalResult, model, sensors: tuple[str, ...]) -> None:
    """Identified shapes on the sensor grid (a surface through the patch centres) and the FEM's
    on its mesh, to the run's Rerun recording."""
    import rerun as rr

    from labrig.models import PlateModel, log_plate_modes

    rec = run.live_sink.recording
    if isinstance(model, PlateModel):
        log_plate_modes(model, rec, n_modes=min(modes.n_modes, 12), entity="plate/fem_modes")
        centres = {p.name: (p.x_center_m, p.y_center_m) for p in model.patches}
    else:
        side = int(np.ceil(np.sqrt(len(sensors))))
        centres = {s: (k % side, k // side) for k, s in enumerate(sensors)}
    xy = np.array([centres[s] for s in sensors], dtype=float)
    xs, ys = np.unique(xy[:, 0]), np.unique(xy[:, 1])
    if xs.size * ys.size != len(sensors):
        return
    ix = np.searchsorted(xs, xy[:, 0])
    iy = np.searchsorted(ys, xy[:, 1])
    node = iy * xs.size + ix                                   # grid node of each sensor
    j, i = np.meshgrid(np.arange(ys.size - 1), np.arange(xs.size - 1), indexing="ij")
    n0 = (j * xs.size + i).ravel()
    tri = np.concatenate([np.column_stack([n0, n0 + 1, n0 + xs.size + 1]),
                          np.column_stack([n0, n0 + xs.size + 1, n0 + xs.size])])
    grid_xy = np.column_stack([np.tile(xs, ys.size), np.repeat(ys, xs.size)])
    height = 0.1 * float(max(xs.max() - xs.min(), ys.max() - ys.min(), 1e-9))
    for k in range(modes.n_modes):
        w = np.zeros(xs.size * ys.size)
        w[node] = np.real(modes.shapes[:, k])                 # largest entry is 1, real
        colours = np.column_stack([np.where(w > 0, 1.0, 1.0 + w), 1.0 - np.abs(w),
                                   np.where(w < 0, 1.0, 1.0 - w), np.ones_like(w)])
        rec.set_time("mode", sequence=k + 1)
        rec.log(f"plate/modal/mode_{k + 1}",
                rr.Mesh3D(vertex_positions=np.column_stack([grid_xy, height * w]),
                          triangle_indices=tri,
                          vertex_colors=(np.clip(colours, 0, 1) * 255).astype(np.uint8)))
        rec.log("plate/modal/label",
                rr.TextDocument(f"test mode {k + 1}: {modes.frequencies_hz[k]:.3f} Hz, "
                                f"{100 * modes.damping_ratios[k]:.2f} %"))
    run.event("mode_shapes", f"{modes.n_modes} identified shapes at /plate/modal")


def _progress(done: int, total: int) -> None:
    percent = 100 * done // total
    if percent != getattr(_progress, "last", None):
        _progress.last = percent
        print(f"\rplate-modal: acquiring {percent:3d}%", end="", file=sys.stderr, flush=True)


if __name__ == "__main__":
    sys.exit(main())
