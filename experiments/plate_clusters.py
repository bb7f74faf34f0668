"""Actuator clusters on the plate: the lab's four concepts against 25 independent patches, and the
best grouping into k units (k = 2..12) by the same controllability measure.

The measure (``labrig.clusters``, where it is derived): each unit drives its patches with one
voltage, scaled so that every unit spends the same actuation effort as one independent patch
(``1 / sqrt(n_c)`` per patch). Per mode r, the modal controllability ``c_r`` is the mode's block of
the controllability gramian (Lyapunov equation of the FEM plant with the grouped inputs) and its
Hankel singular value in modal coordinates is ``sqrt(c_r o_r)`` (Gawronski 2004, sec. 4.3). A
grouping scores ``mean_r c_r(G) / c_r(full)`` over the first ``N_MODES`` modes: 1 for the full set,
never more (grouping projects the 25 inputs onto fewer directions). For comparison the table also
gives the ratio with every patch at the unit's full voltage ("same voltage"), which spends ``n_c``
times the effort and can exceed 1.

Sections of ``main``: the plant (FEM from the calibration's ``[plant.*]`` tables), the concepts
(exact gramians, per-mode bars, the exact Hankel singular values of each grouped system), the
search (k-means-equivalent score, Hartigan moves from k-means++ seeds and from the best split of
the k - 1 result; see ``labrig.clusters``), the conclusion (computed from the numbers), figures.

Figures in the run folder: ``concepts_map.png`` (which patch belongs to which unit),
``controllability_per_mode.png`` (bars per mode and concept, % of the full set),
``search.png`` (score against k, the concepts marked), ``best_groupings.png`` (the best grouping
found for each k).

Run: ``labrig run plate-clusters [--rig plate] [--out runs] [--live save] [--quick]``.
"""

from __future__ import annotations

import argparse
import sys
import time
import tomllib
from pathlib import Path

import control
import numpy as np
import rerun as rr

from labrig import clusters as cl
from labrig.calibration import find_calibration, load_calibration
from labrig.experiment import CalibrationOnly, Experiment, add_run_arguments
from labrig.models import hankel_singular_values, plant_from_calibration

# --- parameters ---------------------------------------------------------------------------------
N_MODES = 6                   # the first modes the measure covers (3.6 .. 63 Hz on the lab plate)
K_VALUES = range(2, 13)       # numbers of units searched
STARTS = 60                   # k-means++ starts per k (plus the split of the k - 1 result)
SEED = 20240612               # seed of the starts (recorded in the run file)
GRID = (5, 5)                 # patch rows x columns, numbered row by row from the clamp
CLOSE = 0.90                  # "close to the full set": at least this score
QUICK_MESH = 12               # --quick: elements per side
QUICK_MODES = 12              # --quick: modes of the plant model
QUICK_STARTS = 10             # --quick: starts per k


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="labrig run plate-clusters",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--rig", default="plate",
                        help="rig name or calibration file whose [plant.*] tables describe the "
                             "plate (plate)")
    add_run_arguments(parser)
    parser.add_argument("--modes", type=int, default=N_MODES,
                        help=f"modes covered by the measure ({N_MODES})")
    parser.add_argument("--starts", type=int, default=None,
                        help=f"k-means++ starts per k ({STARTS}; --quick: {QUICK_STARTS})")
    parser.add_argument("--quick", action="store_true",
                        help=f"coarse mesh ({QUICK_MESH} x {QUICK_MESH}), {QUICK_MODES} modes, "
                             f"{QUICK_STARTS} starts, for tests")
    args = parser.parse_args(argv)
    started = time.monotonic()
    starts = args.starts if args.starts is not None else (QUICK_STARTS if args.quick else STARTS)
    if starts < 1:
        parser.error("--starts must be at least 1")

    cal = load_calibration(find_calibration(args.rig))
    with open(cal.path, "rb") as f:
        plant_table = dict(tomllib.load(f).get("plant", {}))
    structure = dict(plant_table.get("structure") or {})
    if structure.get("kind") != "plate":
        parser.error(f"{cal.path}: [plant.structure] kind must be \"plate\", got "
                     f"{structure.get('kind')!r}")
    reduction = dict(plant_table.get("reduction") or {})
    if args.quick:
        structure.update(n_x=QUICK_MESH, n_y=QUICK_MESH)
        reduction.update(n_modes=QUICK_MODES)
    plant_table.update(structure=structure, reduction=reduction)
    n_patches = GRID[0] * GRID[1]
    params = {"n_modes": args.modes, "k_values": list(K_VALUES), "starts": starts,
              "concepts": {k: [list(c) for c in v] for k, v in cl.LAB_CONCEPTS.items()},
              "structure": structure, "reduction": reduction, "close_threshold": CLOSE,
              "quick": args.quick}
    record = CalibrationOnly(cal.name, str(cal.path), cal.text, [])

    with Experiment("plate-clusters", rig=record, params=params, out=args.out, live=args.live,
                    seeds={"search": SEED}) as run:
        # --- the plant: the FEM of the calibration, all 25 actuators and 25 sensors --------------
        plant = plant_from_calibration(plant_table, cal.path)
        if args.modes > plant.nstates // 2:
            parser.error(f"--modes {args.modes} exceeds the model's {plant.nstates // 2} modes")
        run.save_model("plate_fem", plant)

        # --- the concepts against the full set (exact gramians) -------------------------------
        full = [(j,) for j in range(1, n_patches + 1)]
        names = ["full set", *cl.LAB_CONCEPTS]
        groupings = {"full set": full, **cl.LAB_CONCEPTS}
        results = {n: cl.cluster_controllability(plant, g, args.modes, n_patches)
                   for n, g in groupings.items()}
        freqs = results["full set"].frequencies_hz
        ratio = np.array([results[n].ratio for n in names])
        same = np.array([results[n].ratio_same_voltage for n in names])
        hsv = np.array([results[n].hsv for n in names])
        units = np.array([results[n].n_units for n in names])
        exact_hsv = np.array([_grouped_hsv(plant, groupings[n], n_patches)[:2 * args.modes]
                              for n in names])
        dominance = float(np.max((exact_hsv[1:] - exact_hsv[0]) / exact_hsv[0]))
        meta = {"rows": names, "modes_hz": freqs}
        run.save_array("concept_ratio", ratio, unit="1", columns="modes", **meta,
                       description="c_r(G) / c_r(full), equal effort per unit")
        run.save_array("concept_ratio_same_voltage", same, unit="1", columns="modes", **meta,
                       description="the same ratio with every patch at the unit's voltage")
        run.save_array("concept_hsv", hsv, unit="V/V", columns="modes", **meta,
                       description="modal Hankel singular values sqrt(c_r o_r)")
        run.save_array("concept_hsv_exact", exact_hsv, unit="V/V", rows=names,
                       description=f"the {2 * args.modes} largest Hankel singular values of "
                                   "each grouped system (balanced realisation)")
        run.save_array("concept_units", units, unit="units", rows=names)
        run.metric("hsv_dominance_violation", dominance, "1")
        for n in names:
            run.metric(f"score_{_key(n)}", results[n].score, "1")
            run.metric(f"worst_mode_{_key(n)}", float(results[n].ratio.min()), "1")

        # --- the search for the best grouping into k units -----------------------------------
        x = cl.patch_vectors(plant, args.modes, n_patches)
        t_search = time.monotonic()
        found = cl.search_groupings(x, K_VALUES, starts=starts, seed=run.seeds["search"])
        search_s = time.monotonic() - t_search
        ks = np.array(sorted(found))
        approx = np.array([found[k].score for k in ks])
        exact = [cl.cluster_controllability(plant, found[k].clusters, args.modes, n_patches)
                 for k in ks]
        exact_score = np.array([e.score for e in exact])
        worst = np.array([e.ratio.min() for e in exact])
        run.save_array("search", np.column_stack([ks, approx, exact_score, worst]),
                       columns=["k", "score_approx", "score_exact", "worst_mode_ratio"],
                       description="best grouping found per number of units")
        run.save_array("search_labels", np.array([found[k].labels for k in ks]), rows=ks,
                       description="unit (0-based) of each patch 1..25 in the best grouping")
        run.save_array("search_mode_ratio", np.array([e.ratio for e in exact]), rows=ks,
                       modes_hz=freqs, unit="1")
        run.metric("search_time", search_s, "s")
        for k, s in zip(ks, exact_score, strict=True):
            run.metric(f"best_score_k{k}", float(s), "1")

        # --- the conclusion, from the numbers -------------------------------------------------
        conclusion = _conclusion(names, results, found, exact_score, ks, freqs)
        for line in conclusion:
            run.event("conclusion", line)
        best_concept = max(cl.LAB_CONCEPTS, key=lambda n: results[n].score)
        run.headline(f"score_{_key(best_concept)}", results[best_concept].score, "1")
        if run.live_sink is not None:
            _log_rerun(run.live_sink.recording, names, groupings, ratio, found, n_patches)

        # --- figures ----------------------------------------------------------------------------
        figures = [
            _figure_maps(run.folder / "concepts_map.png",
                         {n: groupings[n] for n in cl.LAB_CONCEPTS},
                         {n: results[n].score for n in cl.LAB_CONCEPTS}),
            _figure_bars(run.folder / "controllability_per_mode.png", names, ratio, freqs),
            _figure_search(run.folder / "search.png", ks, exact_score, worst,
                           {n: results[n] for n in cl.LAB_CONCEPTS}),
            _figure_maps(run.folder / "best_groupings.png",
                         {f"k = {k}": found[k].clusters for k in ks},
                         {f"k = {k}": float(s) for k, s in zip(ks, exact_score, strict=True)}),
        ]
        elapsed = time.monotonic() - started
        run.metric("run_time", elapsed, "s")

    print(f"plate-clusters: modal controllability of modes 1-{args.modes} "
          f"({', '.join(f'{f:.1f}' for f in freqs)} Hz), % of 25 independent patches "
          "(equal effort per unit)")
    header = "".join(f"{f'm{r + 1}':>6}" for r in range(args.modes))
    print(f"  {'grouping':<10}{'units':>6}{header}{'mean':>7}{'same-V mean':>13}")
    for i, n in enumerate(names):
        row = "".join(f"{100 * v:6.1f}" for v in ratio[i])
        print(f"  {n:<10}{units[i]:>6}{row}{100 * ratio[i].mean():7.1f}"
              f"{100 * same[i].mean():13.1f}")
    print(f"  best grouping found per k (score %, worst mode %; search {search_s:.1f} s):")
    for k, s, w in zip(ks, exact_score, worst, strict=True):
        print(f"    k = {k:2d}: {100 * s:5.1f}  {100 * w:5.1f}  {found[k].clusters}")
    for line in conclusion:
        print(f"  {line}")
    print(f"  run {run.id}: {run.path} ({elapsed:.1f} s); figures: "
          + ", ".join(p.name for p in figures))
    return 0


def _key(name: str) -> str:
    return name.lower().replace(". ", "").replace(" ", "_")


def _grouped_hsv(plant: control.StateSpace, grouping: cl.Grouping, n_patches: int) -> np.ndarray:
    """Exact Hankel singular values of the plant driven through the equal-effort map S_G."""
    S = cl.incidence(grouping, n_patches)
    B = np.asarray(plant.B, float)[:, :n_patches] @ S
    return hankel_singular_values(control.ss(plant.A, B, plant.C, np.zeros((plant.noutputs,
                                                                            S.shape[1]))))


def _conclusion(names: list[str], results: dict, found: dict, exact_score: np.ndarray,
                ks: np.ndarray, freqs: np.ndarray) -> list[str]:
    """Sentences stating what the numbers show."""
    lines = []
    concepts = [n for n in names if n != "full set"]
    ranked = sorted(concepts, key=lambda n: results[n].score, reverse=True)
    by_k = dict(zip(ks.tolist(), exact_score.tolist(), strict=True))
    for n in ranked:
        r = results[n]
        worst = int(np.argmin(r.ratio))
        best_k = by_k.get(r.n_units)
        gap = (f"; the best {r.n_units}-unit grouping found reaches {100 * best_k:.1f} %"
               if best_k is not None else "")
        lines.append(f"{n} ({r.n_units} units): {100 * r.score:.1f} % of the full set on "
                     f"average, weakest mode {worst + 1} ({freqs[worst]:.1f} Hz) at "
                     f"{100 * r.ratio[worst]:.1f} %{gap}.")
    top = ranked[0]
    lines.append(f"Closest to the full set among the lab's concepts: {top} "
                 f"({results[top].n_units} units instead of 25, {100 * results[top].score:.1f} "
                 f"%); ranking: {' > '.join(ranked)}.")
    same = results[top].ratio_same_voltage.mean()
    lines.append(f"Without the equal-effort scaling (every patch of a unit at the unit's voltage) "
                 f"{top} would reach {100 * same:.1f} % of the full set, because its units add "
                 f"the strain of up to {max(len(c) for c in cl.LAB_CONCEPTS[top])} patches at "
                 f"as many times the effort; at equal effort it is "
                 f"{'close to' if results[top].score >= CLOSE else 'below'} the full set "
                 f"({100 * CLOSE:.0f} % threshold).")
    zeros = [n for n in concepts if results[n].ratio.min() < 0.01]
    if zeros:
        lines.append("Modes practically lost (< 1 %): " + "; ".join(
            f"{n}: " + ", ".join(f"mode {r + 1}" for r in np.flatnonzero(results[n].ratio < 0.01))
            for n in zeros) + " (units that strain them with opposite signs cancel).")
    reach = [int(k) for k, s in zip(ks, exact_score, strict=True) if s >= CLOSE]
    lines.append(f"Search: {100 * exact_score[0]:.1f} % with k = {ks[0]} units rising to "
                 f"{100 * exact_score[-1]:.1f} % with k = {ks[-1]}; "
                 + (f"{100 * CLOSE:.0f} % is first reached with k = {reach[0]}."
                    if reach else f"{100 * CLOSE:.0f} % is not reached up to k = {ks[-1]}."))
    return lines


def _log_rerun(rec: rr.RecordingStream, names: list[str], groupings: dict, ratio: np.ndarray,
               found: dict, n_patches: int) -> None:
    """Unit maps as segmentation images and the per-mode ratios as bar charts."""
    for i, n in enumerate(names):
        key = _key(n)
        rec.log(f"clusters/concepts/{key}/units",
                rr.SegmentationImage(_unit_map(groupings[n], n_patches)), static=True)
        rec.log(f"clusters/concepts/{key}/ratio_percent", rr.BarChart(100 * ratio[i]),
                static=True)
    for k, res in found.items():
        rec.log(f"clusters/search/k{k:02d}/units",
                rr.SegmentationImage(_unit_map(res.clusters, n_patches)), static=True)


def _unit_map(grouping: cl.Grouping, n_patches: int) -> np.ndarray:
    """(rows, columns) uint8 map, 0 = no unit, c = unit c; row 0 at the clamp."""
    m = np.zeros(n_patches, dtype=np.uint8)
    for c, members in enumerate(grouping):
        m[np.array(members) - 1] = c + 1
    return m.reshape(GRID)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _figure_maps(path: Path, groupings: dict, scores: dict) -> Path:
    plt = _pyplot()
    n = len(groupings)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(2.9 * cols, 3.1 * rows), squeeze=False)
    cmap = plt.get_cmap("tab20")
    for ax, (name, grouping) in zip(axes.ravel(), groupings.items(), strict=False):
        units = _unit_map(grouping, GRID[0] * GRID[1])
        img = np.ones(GRID + (3,))
        for c in range(1, units.max() + 1):
            img[units == c] = cmap((c - 1) % 20)[:3]
        ax.imshow(img, origin="lower")
        for j in range(GRID[0] * GRID[1]):
            r, c = divmod(j, GRID[1])
            ax.text(c, r, f"{j + 1}\n{'u' + str(units[r, c]) if units[r, c] else '-'}",
                    ha="center", va="center", fontsize=6)
        ax.set_title(f"{name}: {100 * scores[name]:.1f} %", fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    fig.suptitle("patches by unit (row 1 at the clamp, bottom); title: score, % of the full set",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _figure_bars(path: Path, names: list[str], ratio: np.ndarray, freqs: np.ndarray) -> Path:
    plt = _pyplot()
    m = ratio.shape[1]
    fig, ax = plt.subplots(figsize=(9, 4))
    width = 0.8 / len(names)
    for i, n in enumerate(names):
        ax.bar(np.arange(m) + (i - (len(names) - 1) / 2) * width, 100 * ratio[i], width,
               label=n)
    ax.set_xticks(np.arange(m), [f"mode {r + 1}\n{f:.1f} Hz" for r, f in enumerate(freqs)])
    ax.set_ylabel("modal controllability, % of the full set")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8, ncols=5, loc="upper center", bbox_to_anchor=(0.5, 1.13))
    ax.grid(True, axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _figure_search(path: Path, ks: np.ndarray, score: np.ndarray, worst: np.ndarray,
                   concepts: dict) -> Path:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(ks, 100 * score, "o-", label="best grouping found: mean over modes")
    ax.plot(ks, 100 * worst, "s--", ms=4, label="best grouping found: weakest mode")
    for name, r in concepts.items():
        ax.plot(r.n_units, 100 * r.score, "*", ms=11, label=f"{name} ({r.n_units} units)")
    ax.axhline(100, color="k", lw=0.8)
    ax.text(ks[0], 101, "25 independent patches", fontsize=8)
    ax.set_xlabel("number of units k")
    ax.set_ylabel("modal controllability, % of the full set")
    ax.set_ylim(0, 108)
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


if __name__ == "__main__":
    sys.exit(main())
