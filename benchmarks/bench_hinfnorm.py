"""Benchmark: labrig.synthesis.hinfnorm against SLICOT AB13DD (control.linfnorm).

Run on demand: ``python benchmarks/bench_hinfnorm.py [--repeat N] [--tol TOL] [--match TEXT]
[--cpu]`` (``--cpu``: CPU time of the process instead of wall time, for a busy machine). For each
system it prints the best and the median of N timings of both (interleaved, so that a change of
machine load affects both), the ratios ``t(ab13dd) / t(hinfnorm)`` of the best and of the medians,
and the signed relative difference of gamma (hinfnorm's value is always attained at its peak
frequency, so a positive difference means AB13DD is low; for discrete systems the difference to
AB13DD on the Tustin equivalent is printed too). The systems
are lightly damped structures in real modal form (damping 0.1-2 %, modes between 50 and 5000
rad/s, 25 inputs and 25 outputs with comparable resonance heights, as for the plate), their
discretisation at 10 kHz, small random systems of the size of COMPleib closed loops, and a closed
loop like the beam design's (27 states, nearly defective ``A``: the Schur route). The BLAS runs on
one thread unless ``OPENBLAS_NUM_THREADS`` is set (hinfnorm runs its own work on one thread
anyway; ``OPENBLAS_NUM_THREADS=2`` lets AB13DD use two).
"""

from __future__ import annotations

import argparse
import math
import os
import time

# one BLAS thread unless the caller says otherwise (the AB13DD figures of docs/dependencies.md are
# single-threaded, and threaded small BLAS calls are erratic on a busy machine); before numpy
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import control  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402

from labrig.synthesis.hinfnorm import hinfnorm  # noqa: E402
from labrig.synthesis.testsystems import beam_closed_loop, modal_system  # noqa: E402


def random_system(n: int, p: int, m: int, rng: np.random.Generator) -> control.StateSpace:
    """Random stable system (poles with 0.5-100 % damping) in a random basis, with D."""
    blocks = []
    while sum(b.shape[0] for b in blocks) < n:
        if sum(b.shape[0] for b in blocks) + 1 < n and rng.random() < 0.7:
            wn, zz = 10 ** rng.uniform(-1, 1.5), 10 ** rng.uniform(-2.3, 0)
            wd = wn * math.sqrt(1 - zz * zz)
            blocks.append(np.array([[-zz * wn, wd], [-wd, -zz * wn]]))
        else:
            blocks.append(np.array([[-(10 ** rng.uniform(-1, 1.5))]]))
    T = np.eye(n) + 0.4 * rng.standard_normal((n, n)) / math.sqrt(n)
    A = T @ scipy.linalg.block_diag(*blocks) @ np.linalg.inv(T)
    return control.ss(A, rng.standard_normal((n, m)), rng.standard_normal((p, n)),
                      rng.standard_normal((p, m)))


def tustin_equivalent(sys: control.StateSpace) -> control.StateSpace:
    """``G_c(s) = G_d((1 + s) / (1 - s))``: same H-infinity norm, continuous time."""
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    M = np.linalg.inv(A + np.eye(n))
    return control.ss(M @ (A - np.eye(n)), math.sqrt(2) * M @ B, math.sqrt(2) * C @ M,
                      D - C @ M @ B)


def timed(fn, clock) -> tuple[float, object]:
    t0 = clock()
    out = fn()
    return clock() - t0, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5,
                        help="timings per system of 100 states or more (20x that below)")
    parser.add_argument("--tol", type=float, default=1e-8, help="relative tolerance of both")
    parser.add_argument("--match", default="", help="only the systems whose name contains this")
    parser.add_argument("--cpu", action="store_true",
                        help="CPU time of this process instead of wall time (on a busy machine: "
                             "without the time other processes take; both run on one thread)")
    args = parser.parse_args()
    clock = time.process_time if args.cpu else time.perf_counter
    rng = np.random.default_rng(2026)
    cases = []
    for n in (50, 100, 200, 400):
        cases.append((f"modal n={n} 25x25", modal_system(n, 25, 25, rng)))
    for n in (100, 200):
        discrete = control.c2d(modal_system(n, 25, 25, rng), 1e-4)
        cases.append((f"modal n={n} 25x25 dt=1e-4", discrete))
    for n, p, m in ((4, 2, 2), (10, 2, 2), (10, 4, 3), (30, 3, 3)):
        cases.append((f"random n={n} {p}x{m}", random_system(n, p, m, rng)))
    cases.append(("beam closed loop n=27 2x2", beam_closed_loop(rng)))

    print(f"BLAS threads: OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}; "
          f"{'CPU' if args.cpu else 'wall'} times in ms, best and median of the interleaved runs")
    print(f"{'system':28s} {'ab13dd best/med':>16s} {'hinfnorm best/med':>18s} {'ratio':>6s} "
          f"{'(med)':>6s} {'rel. diff gamma':>16s} {'vs Tustin ref':>14s}")
    for name, sys in cases:
        if args.match not in name:
            continue
        reps = args.repeat if sys.nstates >= 100 else 20 * args.repeat
        t_ref, t_new = [], []
        for _ in range(reps):  # interleaved
            t, ref = timed(lambda sys=sys: control.linfnorm(sys, args.tol), clock)
            t_ref.append(t)
            t, new = timed(lambda sys=sys: hinfnorm(sys, tol=args.tol), clock)
            t_new.append(t)
        g_ref, g_new = float(ref[0]), float(new[0])
        tustin = ""
        if sys.isdtime():
            # AB13DD on the Tustin equivalent: the tighter reference for |z| close to 1
            g_t = float(control.linfnorm(tustin_equivalent(sys), 1e-12)[0])
            tustin = f"{(g_new - g_t) / g_t:14.1e}"
        b_ref, b_new = min(t_ref), min(t_new)
        m_ref, m_new = float(np.median(t_ref)), float(np.median(t_new))
        print(f"{name:28s} {1e3 * b_ref:7.2f}/{1e3 * m_ref:8.2f} {1e3 * b_new:8.2f}/"
              f"{1e3 * m_new:9.2f} {b_ref / b_new:6.2f} {m_ref / m_new:6.2f} "
              f"{(g_new - g_ref) / g_ref:16.1e} {tustin:>14s}")


if __name__ == "__main__":
    main()
