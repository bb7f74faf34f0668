"""Plate FEM through the ANSYS Harwell-Boeing route, reduced, first modes against the lab's.

What it does, in order (each step is a section of ``main`` below):

1. Build the plate FEM from the calibration's ``[plant.structure]``, ``[plant.patches]``,
   ``[plant.material]`` tables (Bogner-Fox-Schmit plate elements with the 25 + 25 piezo patches,
   ``labrig.models``).
2. Export it as ANSYS ``HBMAT`` would (Harwell-Boeing stiffness and mass, ``.mapping``, electrode
   table) into the run folder, and import those files again: everything after this step uses the
   re-imported model, as it would use a model coming from ANSYS. The round trip is checked (natural
   frequencies and the reduced model's frequency response of both routes).
3. Reduce it: modal truncation to ``[plant.reduction] n_modes`` modes with the static correction
   (residual flexibility in D), then balanced truncation (Moore 1981, "Principal component analysis
   in linear systems") to ``BALANCED_ORDER`` states, with the
   Enns/Glover bound ``||G - G_r||_inf <= 2 sum(tail Hankel singular values)`` checked against the
   computed error norm (Glover 1984, "All optimal Hankel-norm approximations of linear
   multivariable systems and their L-infinity error bounds").
4. Report the first modes against the lab's 3.589 / 10.533 / 22.293 / 31.01 Hz (error in %), and
   log the mode shapes to Rerun as coloured 3-D meshes (``/plate/modes/mode_<k>``, a ``mode``
   timeline pages through them).

Figures in the run folder: ``frequencies.png`` (FEM vs lab), ``mode_shapes.png`` (the first
modes, deflection colour-coded, patch outlines), ``reduction.png`` (Hankel singular values and the
centre channel sen13/act13 of the modal and balanced models).

Run: ``labrig run plate-model [--rig plate] [--out runs] [--live save] [--quick]``.
"""

from __future__ import annotations

import argparse
import sys
import time
import tomllib
from pathlib import Path

import control
import numpy as np

from labrig import analysis
from labrig.calibration import find_calibration, load_calibration
from labrig.experiment import CalibrationOnly, Experiment, add_run_arguments
from labrig.models import (
    balanced_realization,
    export_ansys,
    import_ansys,
    log_plate_modes,
    model_from_calibration,
)

# --- parameters ---------------------------------------------------------------------------------
LAB_FREQUENCIES_HZ = (3.589, 10.533, 22.293, 31.01)  # the lab's measured first four modes
N_MODES_TABLE = 10          # modes listed in the table (the first four have a lab value)
N_MODES_VIEW = 6            # mode shapes logged to Rerun and drawn in mode_shapes.png
CENTRE = ("act13", "sen13")  # the centre patch's actuator and collocated sensor
BODE_BAND_HZ = (1.0, 300.0)  # band of the Bode figure and of the round-trip check
BALANCED_ORDER = 20         # balanced truncation keeps this many states (as many as 10 modes)
QUICK_MESH = 12             # --quick: elements per side (the patch edges add mesh lines anyway)
QUICK_MODES = 12            # --quick: modes kept by the modal truncation
QUICK_ORDER = 12            # --quick: states kept by the balanced truncation


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="labrig run plate-model",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--rig", default="plate",
                        help="rig name or calibration file whose [plant.*] tables describe the "
                             "plate (plate)")
    add_run_arguments(parser)
    parser.add_argument("--quick", action="store_true",
                        help=f"coarse mesh ({QUICK_MESH} x {QUICK_MESH}) and {QUICK_MODES} modes, "
                             "for tests")
    args = parser.parse_args(argv)
    started = time.monotonic()

    cal = load_calibration(find_calibration(args.rig))
    with open(cal.path, "rb") as f:
        plant_table = tomllib.load(f).get("plant", {})
    structure_table = dict(plant_table.get("structure") or {})
    if structure_table.get("kind") != "plate":
        parser.error(f"{cal.path}: [plant.structure] kind must be \"plate\" for this experiment, "
                     f"got {structure_table.get('kind')!r}")
    if args.quick:
        structure_table.update(n_x=QUICK_MESH, n_y=QUICK_MESH)
    reduction_table = dict(plant_table.get("reduction") or {})
    n_modes = QUICK_MODES if args.quick else int(reduction_table.get("n_modes", 20))
    static = bool(reduction_table.get("static_correction", True))
    params = {"structure": structure_table, "n_modes": n_modes, "static_correction": static,
              "lab_frequencies_hz": list(LAB_FREQUENCIES_HZ),
              "balanced_order": QUICK_ORDER if args.quick else BALANCED_ORDER,
              "quick": args.quick}
    record = CalibrationOnly(cal.name, str(cal.path), cal.text, [])

    with Experiment("plate-model", rig=record, params=params, out=args.out,
                    live=args.live) as run:
        # --- 1. the FEM from the calibration ---------------------------------------------------
        table = dict(plant_table, structure=structure_table)
        native = model_from_calibration(table, cal.path)
        native.n_frequencies = max(N_MODES_TABLE, n_modes)
        run.event("fem_built", f"{native.structure.n_dof} DOFs, "
                               f"{len(native.structure.actuators)} actuators")

        # --- 2. ANSYS Harwell-Boeing export and re-import -------------------------------------
        ansys_dir = run.folder / "ansys"
        ansys_dir.mkdir()
        files = export_ansys(native.structure, ansys_dir, "plate")
        imported = import_ansys(*files, n_frequencies=native.n_frequencies,
                                damping_ratio=native.damping_ratio)
        run.event("ansys_roundtrip", ", ".join(p.name for p in files))
        f_native = native.frequencies_hz
        f_fem = imported.frequencies_hz
        roundtrip_freq = float(np.max(np.abs(f_fem - f_native) / f_native))

        # --- 3. reduction: modal truncation, then balanced truncation --------------------------
        modal = imported.state_space(n_modes, static_correction=static)
        modal_native = native.state_space(n_modes, static_correction=static)
        f_check = np.geomspace(*BODE_BAND_HZ, 400)
        g_imp = _response(modal, f_check)
        g_nat = _response(modal_native, f_check)
        roundtrip_frf = float(np.max(np.abs(g_imp - g_nat)) / np.max(np.abs(g_nat)))
        # Balanced truncation needs a strictly proper part (the static correction stays in D).
        strictly = control.ss(modal.A, modal.B, modal.C, np.zeros_like(modal.D))
        _, hsv = balanced_realization(strictly)
        order = min(params["balanced_order"], hsv.size)
        bal, _ = balanced_realization(strictly, order=order)
        balanced = control.ss(bal.A, bal.B, bal.C, modal.D, inputs=modal.input_labels,
                              outputs=modal.output_labels)
        bound = 2.0 * float(np.sum(hsv[order:]))
        error_norm = float(control.linfnorm(control.ss(modal) - control.ss(balanced))[0])
        run.save_model("plate_modal", modal, n_modes=n_modes, static_correction=static,
                       source="ANSYS Harwell-Boeing re-import")
        run.save_model("plate_balanced", balanced, order=order)
        run.save_array("hankel_singular_values", hsv, unit="V/V",
                       description="Hankel singular values of the modal model (without D)")

        # --- 4. modes against the lab's, mode shapes to Rerun ----------------------------------
        n_table = min(N_MODES_TABLE, f_fem.size)
        table_rows = _mode_table(f_fem[:n_table], modal)
        lab = np.full(n_table, np.nan)
        lab[:len(LAB_FREQUENCIES_HZ)] = LAB_FREQUENCIES_HZ
        errors = 100.0 * (f_fem[:n_table] - lab) / lab
        run.save_array("mode_table", np.column_stack([np.arange(1, n_table + 1), f_fem[:n_table],
                                                      lab, errors, table_rows]),
                       columns=["mode", "fem_hz", "lab_hz", "error_percent", "damping_ratio"],
                       description="FEM modes (ANSYS re-import) against the lab's; NaN: no lab "
                                   "value")
        n_lab = len(LAB_FREQUENCIES_HZ)
        worst = float(np.max(np.abs(errors[:n_lab])))
        for k in range(n_lab):
            run.metric(f"mode{k + 1}_error", float(errors[k]), "%")
        run.metric("frequencies_fem", f_fem[:n_table], "Hz")
        run.metric("roundtrip_frequency_rel_diff", roundtrip_freq, "1")
        run.metric("roundtrip_frf_rel_diff", roundtrip_frf, "1")
        run.metric("balanced_order", order, "states")
        run.metric("balanced_error_hinf", error_norm, "V/V")
        run.metric("balanced_error_bound", bound, "V/V")
        run.metric("n_dof", native.structure.n_dof, "DOFs")
        run.headline("max_error_first4", worst, "%")
        if run.live_sink is not None:
            log_plate_modes(native, run.live_sink.recording, n_modes=N_MODES_VIEW,
                            entity="plate/modes")
            run.event("mode_shapes", f"{N_MODES_VIEW} mode shapes logged at /plate/modes")

        # --- figures ----------------------------------------------------------------------------
        figures = [
            _figure_frequencies(run.folder / "frequencies.png", f_fem[:n_table], lab),
            _figure_mode_shapes(run.folder / "mode_shapes.png", native, N_MODES_VIEW),
            _figure_reduction(run.folder / "reduction.png", hsv, order, modal, balanced),
        ]
        elapsed = time.monotonic() - started
        run.metric("run_time", elapsed, "s")

    print(f"plate-model: {native.structure.n_dof} DOFs, ANSYS files in {ansys_dir}")
    print(f"  round trip: frequencies within {roundtrip_freq:.1e}, reduced FRF within "
          f"{roundtrip_frf:.1e} (relative)")
    print(f"  reduction: {n_modes} modes ({modal.nstates} states, static correction "
          f"{'on' if static else 'off'}); balanced order {order}: ||G - Gr||inf = "
          f"{error_norm:.3g} <= bound {bound:.3g} V/V")
    print(f"  {'mode':>4}  {'FEM Hz':>9}  {'lab Hz':>8}  {'error %':>8}")
    for k in range(n_table):
        lab_text = f"{lab[k]:8.3f}" if np.isfinite(lab[k]) else f"{'-':>8}"
        err_text = f"{errors[k]:8.2f}" if np.isfinite(errors[k]) else f"{'-':>8}"
        print(f"  {k + 1:>4}  {f_fem[k]:9.3f}  {lab_text}  {err_text}")
    print(f"  largest error of the first four modes: {worst:.2f} %")
    print(f"  run {run.id}: {run.path} ({elapsed:.1f} s); figures: "
          + ", ".join(p.name for p in figures))
    return 0


def _response(sys_: control.StateSpace, f_hz: np.ndarray) -> np.ndarray:
    """Complex frequency response (outputs, inputs, frequencies)."""
    return np.asarray(control.frequency_response(sys_, 2 * np.pi * f_hz, squeeze=False).complex)


def _mode_table(f_hz: np.ndarray, modal: control.StateSpace) -> np.ndarray:
    """Damping ratio of the reduced model's mode nearest each frequency."""
    modes = analysis.modal_table(modal)
    fm = np.array([m.frequency_hz for m in modes])
    return np.array([modes[int(np.argmin(np.abs(fm - f)))].damping for f in f_hz])


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure_frequencies(path: Path, f_fem: np.ndarray, lab: np.ndarray) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.8))
    k = np.arange(1, f_fem.size + 1)
    ax.bar(k - 0.2, f_fem, 0.4, label="FEM (ANSYS re-import)")
    has = np.isfinite(lab)
    ax.bar(k[has] + 0.2, lab[has], 0.4, label="lab")
    for kk, f, fl in zip(k[has], f_fem[has], lab[has], strict=True):
        ax.annotate(f"{100 * (f - fl) / fl:+.1f} %", (kk, max(f, fl)), ha="center",
                    va="bottom", fontsize=8)
    ax.set_xlabel("mode")
    ax.set_ylabel("natural frequency (Hz)")
    ax.set_xticks(k)
    ax.legend()
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _figure_mode_shapes(path: Path, model, n_modes: int) -> Path:
    plt = _pyplot()
    freqs, phi = model.mode_shapes(n_modes)
    w = model.deflection(phi)
    nx, ny = model.x_lines_m.size, model.y_lines_m.size
    cols = 3
    rows = int(np.ceil(n_modes / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 3.2 * rows), squeeze=False)
    for k, ax in enumerate(axes.ravel()):
        if k >= n_modes:
            ax.axis("off")
            continue
        shape = (w[:, k] / np.max(np.abs(w[:, k]))).reshape(ny, nx)
        ax.pcolormesh(model.x_lines_m, model.y_lines_m, shape, cmap="RdBu_r", vmin=-1, vmax=1,
                      shading="gouraud")
        for p in model.patches:
            if p.face == "top":
                x0, x1, y0, y1 = p.bounds
                ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "k-", lw=0.5)
        ax.set_title(f"mode {k + 1}: {freqs[k]:.2f} Hz", fontsize=9)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("plate modes (clamped edge at the bottom; red/blue: deflection sign)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _figure_reduction(path: Path, hsv: np.ndarray, order: int, modal: control.StateSpace,
                      balanced: control.StateSpace) -> Path:
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.8))
    ax1.semilogy(np.arange(1, hsv.size + 1), hsv, "o-", ms=3)
    ax1.axvline(order + 0.5, color="r", ls="--", lw=0.8, label=f"balanced order {order}")
    ax1.set_xlabel("index")
    ax1.set_ylabel("Hankel singular value (V/V)")
    ax1.legend()
    ax1.grid(True, which="both", alpha=0.3)
    f = np.geomspace(*BODE_BAND_HZ, 800)
    act, sen = CENTRE
    for model, label, style in ((modal, f"modal, {modal.nstates} states", "-"),
                                (balanced, f"balanced, {balanced.nstates} states", "--")):
        mag, _ = analysis.bode_data(model, f, input=act, output=sen)
        ax2.semilogx(f, mag, style, label=label)
    ax2.set_xlabel("frequency (Hz)")
    ax2.set_ylabel(f"|{sen} / {act}| (dB, V/V)")
    ax2.legend()
    ax2.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


if __name__ == "__main__":
    sys.exit(main())
