"""Benchmark of hinfstruct on the COMPleib static output feedback problems of tests/data/compleib.

For each problem, with the default number of starts and the default executor (all cores):
gamma against the reference static-feedback value and the full-order level of the README, the
wall time, and the time as a multiple of an anchor measured in the same run: one SLICOT AB13DD
evaluation (``control.linfnorm``) of the problem's open-loop T_zw, repeated 1000 times. Prints the
median time per problem against the 5 s target.

Run: ``python benchmarks/bench_hinfstruct.py [PROBLEM ...]``.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import control
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _compleib import load_compleib  # noqa: E402

from labrig.synthesis import StaticGain, hinfstruct  # noqa: E402
from labrig.synthesis.optimizer import DEFAULT_STARTS  # noqa: E402

REFERENCE = {  # static K gamma, full-order gamma (tests/data/compleib/README.md)
    "AC2": (0.111489, 0.11149), "AC3": (3.43976, 2.9675), "AC4": (0.935467, 0.55845),
    "AC7": (0.0650907, 0.03787), "AC8": (2.00501, 1.6165), "HE1": (0.153856, 0.07362),
    "HE3": (0.807564, 0.79897), "REA1": (0.868958, 0.86172), "REA2": (1.14594, 1.1341),
    "DIS2": (1.02243, 0.94741), "DIS4": (0.737946, 0.73146), "EB2": (2.0201, 1.7676),
}


def anchor_s(P: control.StateSpace, ny: int, nu: int, repeats: int = 1000) -> float:
    """Time of ``repeats`` AB13DD evaluations of the open loop w -> z (stable or not)."""
    T = control.ss(P.A - 0.0, P.B[:, :-nu], P.C[:-ny, :], P.D[:-ny, :-nu])
    shift = max(0.0, float(np.max(np.linalg.eigvals(T.A).real))) + 1.0
    T = control.ss(T.A - shift * np.eye(T.nstates), T.B, T.C, T.D)
    t0 = time.perf_counter()
    for _ in range(repeats):
        control.linfnorm(T)
    return time.perf_counter() - t0


def main(names: list[str]) -> None:
    print(f"hinfstruct, static output feedback, {DEFAULT_STARTS} random starts + default start")
    print(
        f"{'problem':8s} {'gamma':>10s} {'reference':>10s} {'ratio':>7s} {'full':>9s} "
        f"{'time s':>8s} {'anchor s':>9s} {'time/anchor':>11s}"
    )
    times = []
    for name in names:
        P, ny, nu = load_compleib(name)
        ref, full = REFERENCE[name]
        anchor = anchor_s(P, ny, nu)
        t0 = time.perf_counter()
        res = hinfstruct(P, StaticGain(nu, ny), ny, nu, seed=0)
        elapsed = time.perf_counter() - t0
        times.append(elapsed)
        print(
            f"{name:8s} {res.gamma:10.6g} {ref:10.6g} {res.gamma / ref:7.4f} {full:9.5g} "
            f"{elapsed:8.2f} {anchor:9.3f} {elapsed / anchor:11.1f}",
            flush=True,
        )
    print(f"median time per problem: {statistics.median(times):.2f} s (target: under 5 s)")


if __name__ == "__main__":
    main(sys.argv[1:] or list(REFERENCE))
