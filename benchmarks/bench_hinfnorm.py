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

# one BLAS thread unless the caller says otherwise (NOTES.md's AB13DD figures are single-threaded,
# and threaded small BLAS calls are erratic on a busy machine); must precede importing numpy
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import control  # noqa: E402
import numpy as np  # noqa: E402
import scipy.linalg  # noqa: E402

from labrig.synthesis.hinfnorm import hinfnorm  # noqa: E402


def modal_system(n_states: int, n_io: int, rng: np.random.Generator) -> control.StateSpace:
    """Real modal form: blocks [[0, 1], [-w^2, -2 z w]], velocity inputs, strain-like outputs."""
    k = n_states // 2
    wn = np.sort(rng.uniform(50.0, 5000.0, k))
    z = rng.uniform(0.001, 0.02, k)
    A = np.zeros((2 * k, 2 * k))
    for i in range(k):
        A[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = [[0.0, 1.0], [-wn[i] ** 2, -2 * z[i] * wn[i]]]
    B = np.zeros((2 * k, n_io))
    B[1::2] = rng.standard_normal((k, n_io))
    C = np.zeros((n_io, 2 * k))
    C[:, 0::2] = rng.standard_normal((n_io, k)) * wn[None, :] ** 2 / wn.mean()
    return control.ss(A, B, C, np.zeros((n_io, n_io)))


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


def beam_closed_loop(rng: np.random.Generator) -> control.StateSpace:
    """The beam design's kind of closed loop (27 states, 2 x 2; the regression case of a Schur
    route that took 0.2 s per norm): a 7-mode plant in a random basis, a 2nd-order Pade delay,
    band-pass weights at 80 Hz, a control weight with a double pole at 1.5 kHz (nearly defective
    A), a 5th-order resonant controller, time axis scaled by ``w0 = 2 pi 80``."""
    w0 = 2.0 * math.pi * 80.0
    wn = 2.0 * math.pi * np.array([18.0, 52.0, 126.0, 250.0, 420.0, 630.0, 900.0])
    zeta = rng.uniform(0.005, 0.02, wn.size)
    A = scipy.linalg.block_diag(*[np.array([[0.0, 1.0], [-w * w, -2.0 * z * w]])
                                  for w, z in zip(wn, zeta, strict=True)])
    B = np.zeros((2 * wn.size, 2))
    B[1::2] = rng.standard_normal((wn.size, 2)) * wn[:, None]
    C = np.zeros((1, 2 * wn.size))
    C[0, 0::2] = rng.standard_normal(wn.size) * wn
    T = np.eye(A.shape[0]) + 0.3 * rng.standard_normal(A.shape) / math.sqrt(A.shape[0])
    Ti = np.linalg.inv(T)
    G = control.ss(Ti @ A @ T, Ti @ B, C @ T, np.zeros((1, 2)), inputs=["u1", "d2"],
                   outputs=["y"])
    s = control.tf("s")
    delay = control.ss(control.tf(*control.pade(1.5 / 5000.0, 2)), inputs=["u"], outputs=["u1"])
    Wd = control.ss(40.0 * 0.02 * w0 * s / (s**2 + 0.02 * w0 * s + w0**2), inputs=["d"],
                    outputs=["d2"])
    Wp = control.ss(0.5 * (s**2 + 0.2 * w0 * s + w0**2) / (s**2 + 0.005 * w0 * s + w0**2),
                    inputs=["e"], outputs=["z1"])
    wa, wb, wr = 2.0 * math.pi * 150.0, 2.0 * math.pi * 1500.0, 2.0 * math.pi * 400.0
    Wu = control.ss(((s / wa + 1) / (s / wb + 1)) ** 2 / 50.0, inputs=["u"], outputs=["z2"])
    K = control.ss(-0.002 * w0 * s / (s**2 + 0.04 * w0 * s + w0**2) / (s / wr + 1) ** 3,
                   inputs=["e"], outputs=["u"])
    err = control.summing_junction(inputs=["y", "-r"], output="e")
    cl = control.interconnect([G, delay, Wd, Wp, Wu, K, err], inplist=["d", "r"],
                              outlist=["z1", "z2"])
    return control.ss(np.asarray(cl.A) / w0, np.asarray(cl.B) / w0, cl.C, cl.D)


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
        cases.append((f"modal n={n} 25x25", modal_system(n, 25, rng)))
    for n in (100, 200):
        cases.append((f"modal n={n} 25x25 dt=1e-4", control.c2d(modal_system(n, 25, rng), 1e-4)))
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
