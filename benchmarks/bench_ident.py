"""Benchmark: a 14th-order two-input model of a beam-like structure from 100,000 samples.

Seven lightly damped modes (8-440 Hz) sampled at 5 kHz, two actuators, one sensor with white noise
of 1 % of its RMS; a random-phase multisine (2-600 Hz) on each actuator, and a second record with
new phases for validation. Times and validation fits (x0 estimated on the validation record, as
MATLAB's ``compare``) of

- labrig: ``initial_estimate`` (subspace, decimations 1/2/4/8) and ``pem`` (both focuses);
- the anchor: ``nfoursid``'s N4SID on the same data and horizon, measured in the same run.

Run: ``python benchmarks/bench_ident.py [n_samples]``. Not collected by pytest. The BLAS runs
on one thread unless ``OPENBLAS_NUM_THREADS`` is set: the work is tall, skinny products and
factorisations plus compiled first-order recursions, which threads barely help, and threaded
OpenBLAS calls are many times slower on a busy machine.
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # must precede importing numpy
os.environ.setdefault("OMP_NUM_THREADS", "1")

import control  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from nfoursid.nfoursid import NFourSID  # noqa: E402

from labrig.ident import (  # noqa: E402
    IdData,
    initial_estimate,
    modal_statespace,
    multisine,
    n4sid,
    pem,
)
from labrig.ident.validation import compare  # noqa: E402

FS = 5000.0
FREQS_HZ = np.array([8.2, 47.5, 95.0, 131.0, 212.0, 268.0, 440.0])
DAMPING = np.array([0.012, 0.008, 0.010, 0.006, 0.009, 0.007, 0.010])
ACT1 = np.array([1.0, -0.8, 0.6, 0.5, -0.7, 0.4, 0.5])
ACT2 = np.array([0.7, 0.9, -0.5, 0.8, 0.6, -0.6, 0.4])


def plant() -> control.StateSpace:
    w = 2 * np.pi * FREQS_HZ
    csys = modal_statespace(FREQS_HZ, DAMPING, np.stack([ACT1, ACT2], axis=1) * w[:, None],
                            0.02 * w[None, :], feedthrough=[[0.05, 0.02]],
                            inputs=["act1", "act2"], outputs=["sensor"])
    return control.c2d(csys, 1 / FS)


def record(sys: control.StateSpace, seed: int, n: int) -> IdData:
    x = multisine(5000, FS, (2.0, 600.0), amplitude_v=1.0, n_channels=2, seed=seed,
                  n_periods=int(np.ceil(n / 5000)))
    u = x.values[:n]
    y = control.forced_response(sys, U=u.T).outputs.reshape(n, 1)
    y = y + 0.01 * y.std() * np.random.default_rng(seed + 100).normal(size=y.shape)
    return IdData(u, y, 1 / FS, ["act1", "act2"], ["sensor"])


def timed(fn):
    """(result, wall time s, CPU time s of this process): on a shared machine the wall time
    includes waiting for a core, the CPU time does not."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def freq_error_percent(model) -> float:
    modes = [m.frequency_hz for m in model.modal_table()]
    if len(modes) < FREQS_HZ.size:
        return float("nan")
    f = np.array([min(modes, key=lambda m, t=t: abs(m - t)) for t in FREQS_HZ])
    return float(100 * np.max(np.abs(f / FREQS_HZ - 1)))


def anchor_n4sid(data: IdData, horizon: int) -> control.StateSpace:
    frame = pd.DataFrame(np.hstack([data.u, data.y]), columns=["act1", "act2", "sensor"])
    ref = NFourSID(frame, output_columns=["sensor"], input_columns=["act1", "act2"],
                   num_block_rows=horizon)
    ref.subspace_identification()
    ss, _ = ref.system_identification(rank=14)
    return control.ss(ss.a, ss.b, ss.c, ss.d, 1 / FS)


def labrig_rows(est: IdData, val: IdData, horizon: int):
    sub, t_sub, c_sub = timed(lambda: n4sid(est, 14, horizon=horizon))
    init, t_init, c_init = timed(lambda: initial_estimate(est, 14, horizon=horizon))
    oe, t_oe, c_oe = timed(lambda: pem(est, 14, focus="simulation", init=init))
    pe, t_pe, c_pe = timed(lambda: pem(est, 14, focus="prediction", init=init))
    nan = float("nan")
    return [
        ("labrig n4sid (full rate)", t_sub, c_sub, compare(sub, val).fit_percent[0], nan),
        ("labrig initial_estimate", t_init, c_init, compare(init, val).fit_percent[0], nan),
        ("labrig pem simulation", t_init + t_oe, c_init + c_oe, compare(oe, val).fit_percent[0],
         freq_error_percent(oe)),
        ("labrig pem prediction", t_init + t_pe, c_init + c_pe, compare(pe, val).fit_percent[0],
         freq_error_percent(pe)),
    ], (oe.n_iterations, pe.n_iterations)


def table(title: str, rows, t_ref: float, fit_ref: float) -> None:
    print(title)
    if not np.isfinite(fit_ref):
        print("  (the anchor's model is unstable: its simulated output diverges, fit -inf)")
    print(f"  {'method':28s} {'time s':>8s} {'cpu s':>7s} {'x anchor':>9s} {'fit %':>8s} "
          f"{'fit - anchor':>13s} {'max |df| %':>11s}")
    for name, t, c, fit, df in rows:
        print(f"  {name:28s} {t:8.2f} {c:7.2f} {t / t_ref:9.2f} {fit:8.3f} {fit - fit_ref:13.3f} "
              f"{df:11.4f}")


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 100_000
    n_small = min(n, 10_000)
    horizon = 30
    truth = plant()
    est, val = record(truth, 1, n), record(truth, 2, 20_000)
    print(f"beam-like plant: 14 states, 2 inputs, 1 output, sampled at {FS:g} Hz; horizon "
          f"{horizon}; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; "
          f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    print(f"true model's validation fit (noise floor): {compare(truth, val).fit_percent[0]:.3f} %")

    try:
        ref_sys, t_ref, _ = timed(lambda: anchor_n4sid(est, horizon))
        fit_ref = compare(ref_sys, val).fit_percent[0]
    except MemoryError as exc:
        print(f"nfoursid at {n} samples: MemoryError ({exc}); its full SVD of the "
              f"{horizon} x {n} projection allocates an {n} x {n} matrix")
        ref_sys, t_ref, fit_ref = None, float("nan"), float("nan")
    est_small = est[:n_small]
    ref_small, t_ref_small, c_ref_small = timed(lambda: anchor_n4sid(est_small, horizon))
    fit_ref_small = compare(ref_small, val).fit_percent[0]

    rows_small, _ = labrig_rows(est_small, val, horizon)
    table(f"{n_small} estimation samples (anchor nfoursid N4SID: {t_ref_small:.2f} s, cpu "
          f"{c_ref_small:.2f} s, fit {fit_ref_small:.3f} %)", rows_small, t_ref_small,
          fit_ref_small)
    rows, iterations = labrig_rows(est, val, horizon)
    if ref_sys is not None:
        table(f"{n} estimation samples (anchor nfoursid N4SID: {t_ref:.2f} s, fit {fit_ref:.3f} %)",
              rows, t_ref, fit_ref)
    else:
        table(f"{n} estimation samples (anchor: nfoursid at {n_small} samples, time ratio "
              f"against {t_ref_small:.2f} s)", rows, t_ref_small, fit_ref_small)
    print(f"pem iterations at {n}: simulation {iterations[0]}, prediction {iterations[1]} "
          f"(after its output-error stage)")
    print(f"14th-order two-input PEM model (prediction focus) from {n} samples: "
          f"{rows[-1][1]:.1f} s wall, {rows[-1][2]:.1f} s CPU (target < 30 s on two cores); load "
          f"average now {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
