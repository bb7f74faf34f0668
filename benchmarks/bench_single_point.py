"""Single-point loop on the simulated beam: read one sample -> 5th-order controller -> write one.

Per-iteration cost (wall time, and CPU time of this process) of ``labrig.loop.run_loop`` (the
simulated DAQ tick with power stage, plant, noise and converters; the rig's scaling, clamping and
block logging; the controller) against the anchor measured in the same run: a bare numpy
state-space step of the same 5th-order controller (``x = A x + B y; u = C x + D y`` with
``np.dot``) in a Python loop. Target: under 20 us an iteration (a 10 kHz loop with 5x headroom).
Run: ``python benchmarks/bench_single_point.py``.
"""

from __future__ import annotations

import argparse
import time
import timeit

import control
import numpy as np

from labrig.controllers import StateSpaceController
from labrig.loop import run_loop
from labrig.rig import Rig

TARGET_US = 20.0


def controller(rate_hz: float) -> control.StateSpace:
    rng = np.random.default_rng(5)
    sys = control.drss(5, 1, 1)
    while np.max(np.abs(np.linalg.eigvals(sys.A))) > 0.99:
        sys = control.drss(5, 1, 1)
    return control.ss(sys.A, sys.B, 1e-3 * sys.C * rng.uniform(0.5, 1.0), 0.0, 1 / rate_hz,
                      inputs=["sensor"], outputs=["act1"])


def bare_step(sys: control.StateSpace, n: int) -> float:
    a, b, c, d = (np.asarray(m, dtype=float) for m in (sys.A, sys.B, sys.C, sys.D))
    x = np.zeros(a.shape[0])
    y = np.zeros(1)
    start, start_cpu = time.perf_counter(), time.process_time()
    for _ in range(n):
        u = np.dot(c, x) + np.dot(d, y)
        x = np.dot(a, x) + np.dot(b, y)
        y[0] = u[0]
    return (time.perf_counter() - start) / n, (time.process_time() - start_cpu) / n


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--iterations", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    n = args.iterations
    with Rig.open("beam", backend="sim") as rig:
        sys = controller(rig.sample_rate_hz)
        best, compute, best_cpu = np.inf, np.inf, np.inf
        for _ in range(args.repeats):
            ctl = StateSpaceController(sys, ramp_s=0.0)
            start, start_cpu = time.perf_counter(), time.process_time()
            res = run_loop(rig, ctl, n_samples=n, excitation={"act2": np.full(n, 5.0)})
            wall = (time.perf_counter() - start) / n
            best_cpu = min(best_cpu, (time.process_time() - start_cpu) / n)
            if wall < best:
                best, compute = wall, res.compute_us_mean
    anchors = [bare_step(sys, n) for _ in range(args.repeats)]
    anchor = min(w for w, _ in anchors)
    anchor_cpu = min(c for _, c in anchors)
    ctl = StateSpaceController(sys, ramp_s=0.0)
    y = np.zeros(1)
    step_s = min(timeit.repeat(lambda: ctl.step(y), number=n, repeat=args.repeats)) / n
    print(f"simulated beam at {rig.sample_rate_hz:g} Hz, {n} iterations, 5th-order controller")
    print(f"anchor: bare numpy state-space step: {anchor * 1e6:.2f} us/iteration "
          f"({anchor_cpu * 1e6:.2f} us of CPU)")
    print(f"StateSpaceController.step alone: {step_s * 1e6:.2f} us ({step_s / anchor:.2f} of the "
          "anchor)")
    print(f"run_loop: {best * 1e6:.2f} us/iteration in all ({compute:.2f} us from the sample's "
          f"arrival to the write); ratio to target {best * 1e6 / TARGET_US:.2f} "
          f"(below 1 meets it), to anchor {best / anchor:.2f}")
    print(f"run_loop CPU time: {best_cpu * 1e6:.2f} us/iteration; ratio to target "
          f"{best_cpu * 1e6 / TARGET_US:.2f}, to anchor {best_cpu / anchor_cpu:.2f} (CPU time does "
          "not count the time other processes hold the cores)")
    print(f"a paced loop at 10 kHz would leave {100e-6 / best:.1f}x headroom")
    with Rig.open("plate", backend="sim") as plate:
        rate = plate.sample_rate_hz
        gain = -0.5 * np.eye(25)
        local = control.ss([], [], [], gain, 1 / rate, inputs=list(plate.sensors),
                           outputs=list(plate.actuators))
        m = n // 5
        start = time.perf_counter()
        run_loop(plate, StateSpaceController(local, ramp_s=0.0), n_samples=m)
        plate_us = (time.perf_counter() - start) / m * 1e6
    print(f"plate, 25 sensors -> 25 x 25 static controller -> 25 actuators: {plate_us:.2f} us/"
          f"iteration ({1e6 / rate / plate_us:.0f}x headroom at the plate's {rate:g} Hz)")


if __name__ == "__main__":
    main()
