"""Open-loop streaming on the simulated beam rig: samples per second of wall time in block mode.

Target: at least 1e6 samples (ticks of the shared clock, every channel) per second of wall time.
Anchor, measured in the same run: one ``scipy.signal.lfilter`` pass of the plant's own transfer
function (act2 -> sensor, same order) over the same number of samples, the least any simulator of
this plant must do. Run: ``python benchmarks/bench_sim_streaming.py [--samples N]``.
"""

from __future__ import annotations

import argparse
import time

import control
import numpy as np
import scipy.signal

from labrig.rig import Rig

TARGET_SAMPLES_PER_S = 1e6


def best_of(repeats: int, func) -> tuple[float, float]:
    """Best wall time and best CPU time of this process (s) over ``repeats`` calls. On a shared
    machine the CPU time is the figure that does not depend on what else runs."""
    wall, cpu = np.inf, np.inf
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        func()
        wall = min(wall, time.perf_counter() - start)
        cpu = min(cpu, time.process_time() - start_cpu)
    return wall, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--samples", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    n = args.samples
    excitation = np.clip(10.0 * np.random.default_rng(0).standard_normal(n), -45, 45)

    with Rig.open("beam", backend="sim") as rig:
        rate = rig.sample_rate_hz
        g = control.c2d(rig.measured_plant, 1 / rate, "zoh")[0, 1]
        results = {}
        for block_s in (0.1, 1.0):
            wall = best_of(args.repeats, lambda b=block_s: rig.acquire(
                n_samples=n, excitation={"act2": excitation}, block_s=b))
            results[block_s] = wall
    num, den = control.tfdata(control.ss2tf(g))
    b, a = np.ravel(num[0][0]), np.ravel(den[0][0])
    anchor, anchor_cpu = best_of(args.repeats, lambda: scipy.signal.lfilter(b, a, excitation))

    channels = len(rig.sensors) + len(rig.actuators)
    print(f"simulated beam, {n} samples at {rate:g} Hz ({n / rate:g} s of rig time), "
          f"{g.nstates} plant states, noise and 16-bit converters on")
    print(f"anchor: scipy.signal.lfilter of the order-{len(a) - 1} plant transfer function: "
          f"{n / anchor / 1e6:.2f} M samples/s ({anchor * 1e3:.1f} ms wall, "
          f"{anchor_cpu * 1e3:.1f} ms CPU)")
    for block_s, (wall, cpu) in results.items():
        rate_sps = n / wall
        print(f"rig.acquire, blocks of {block_s:g} s: {rate_sps / 1e6:.2f} M samples/s of wall "
              f"time ({rate_sps * channels / 1e6:.2f} M channel-samples/s, {rate_sps / rate:.0f}x "
              f"real time), {n / cpu / 1e6:.2f} M per CPU second; ratio to target "
              f"{rate_sps / TARGET_SAMPLES_PER_S:.2f} (CPU: {n / cpu / TARGET_SAMPLES_PER_S:.2f}), "
              f"to anchor {anchor / wall:.3f} (CPU: {anchor_cpu / cpu:.3f})")


if __name__ == "__main__":
    main()
