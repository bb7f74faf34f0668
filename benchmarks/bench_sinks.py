"""Cost of recording a run: HDF5 run file plus live Rerun streaming of 50 channels at 10 kHz.

Prints, for a simulated run of ``DURATION_S`` seconds delivered in blocks of ``BLOCK_S`` (as the
rig does), the wall time spent inside the sinks' calls as a fraction of the run's duration
(target <= 10 %), the CPU time of the calling thread and of the whole process (the sinks' own
threads: the run file's compressor, Rerun's encoder), the sizes of the run file and of the
recording, and the run-file writer's rate against a bare h5py append loop writing the same
blocks into the same kind of dataset (chunked, gzip + shuffle), measured in the same run (target
ratio >= 0.5). Each figure is the median of ``REPEATS`` repetitions.

    python benchmarks/bench_sinks.py
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from labrig.live import RerunSink
from labrig.store import RunWriter

SAMPLE_RATE_HZ = 10_000.0
SENSORS = [f"sen{i:02d}" for i in range(1, 26)]
ACTUATORS = [f"act{i:02d}" for i in range(1, 26)]
DURATION_S = 10.0
BLOCK_S = 0.05
REPEATS = 3


def make_blocks() -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Sensor and actuator blocks like the plate's: modal sines plus 16-bit-quantised noise."""
    rng = np.random.default_rng(1)
    n = int(DURATION_S * SAMPLE_RATE_HZ)
    t = np.arange(n) / SAMPLE_RATE_HZ
    modes = np.stack([np.sin(2 * np.pi * f * t) for f in (3.589, 10.533, 22.293, 31.01, 80.0)])
    lsb = 20.0 / 2**16
    y = rng.uniform(0.01, 0.5, (25, 5)) @ modes
    y = np.round((y.T + 0.002 * rng.standard_normal((n, 25))) / lsb) * lsb
    u = np.round((40.0 * np.sin(2 * np.pi * 80.0 * t)[:, None]
                  * rng.uniform(0.0, 1.0, 25)) / 0.01) * 0.01
    step = int(BLOCK_S * SAMPLE_RATE_HZ)
    return ([y[k : k + step] for k in range(0, n, step)],
            [u[k : k + step] for k in range(0, n, step)])


def feed(sinks: list, sensors: list[np.ndarray], actuators: list[np.ndarray]
         ) -> tuple[float, float, float]:
    """(wall seconds, CPU seconds of this thread, CPU seconds of the process) spent in the sinks'
    calls for the whole run, closing included. The thread's CPU is what the calls cost the
    acquiring thread when the machine is shared; the process's CPU adds the sinks' own threads
    (the run file's compressor, Rerun's encoder and file writer)."""
    wall0, cpu0, proc0 = time.perf_counter(), time.thread_time(), time.process_time()
    for sink in sinks:
        sink.open_stream("sensors", SENSORS, ["V"] * 25, SAMPLE_RATE_HZ)
        sink.open_stream("actuators", ACTUATORS, ["V"] * 25, SAMPLE_RATE_HZ)
    for k, (y, u) in enumerate(zip(sensors, actuators, strict=True)):
        for sink in sinks:
            sink.write_block("sensors", y)
            sink.write_block("actuators", u)
            if k % 40 == 0:
                sink.event(k * BLOCK_S, "checkpoint", f"block {k}")
    for sink in sinks:
        sink.close()
    return (time.perf_counter() - wall0, time.thread_time() - cpu0,
            time.process_time() - proc0)


def bare_h5py(path: Path, sensors: list[np.ndarray], actuators: list[np.ndarray],
              chunk_rows: int) -> float:
    """The anchor: resize + write per block into gzip+shuffle chunked datasets, one flush.
    Returns (wall seconds, CPU seconds of this thread, CPU seconds of the process)."""
    wall0, cpu0, proc0 = time.perf_counter(), time.thread_time(), time.process_time()
    with h5py.File(path, "w", libver="latest") as f:
        datasets = [f.create_dataset(name, shape=(0, 25), maxshape=(None, 25), dtype="<f8",
                                     chunks=(chunk_rows, 25), compression="gzip",
                                     compression_opts=4, shuffle=True)
                    for name in ("sensors", "actuators")]
        for y, u in zip(sensors, actuators, strict=True):
            for dataset, block in zip(datasets, (y, u), strict=True):
                n = dataset.shape[0]
                dataset.resize((n + block.shape[0], 25))
                dataset[n:] = block
        f.flush()
    return (time.perf_counter() - wall0, time.thread_time() - cpu0,
            time.process_time() - proc0)


def main() -> None:
    sensors, actuators = make_blocks()
    samples = 2 * sum(b.size for b in sensors)
    runs: dict[str, list[tuple[float, float, float]]] = {
        "both": [], "hdf5": [], "rerun": [], "bare": []}
    with tempfile.TemporaryDirectory() as folder:
        base = Path(folder)
        feed([RerunSink(base / "warm.rrd")], sensors[:20], actuators[:20])  # imports, caches
        for r in range(REPEATS):
            runs["hdf5"].append(feed([RunWriter(base / f"w{r}.h5")], sensors, actuators))
            with h5py.File(base / f"w{r}.h5", "r") as f:
                chunk_rows = f["streams/sensors/data"].chunks[0]
            runs["bare"].append(bare_h5py(base / f"b{r}.h5", sensors, actuators, chunk_rows))
            runs["rerun"].append(feed([RerunSink(base / f"r{r}.rrd")], sensors, actuators))
            both = [RunWriter(base / f"x{r}.h5"), RerunSink(base / f"x{r}.rrd")]
            runs["both"].append(feed(both, sensors, actuators))
        sizes = {"run file": (base / "x0.h5").stat().st_size,
                 "recording": (base / "x0.rrd").stat().st_size}
    wall, cpu, proc = ({k: statistics.median(m[i] for m in v) for k, v in runs.items()}
                       for i in range(3))
    print(f"run: 50 channels (25 sensors + 25 actuators) at {SAMPLE_RATE_HZ:g} Hz, "
          f"{DURATION_S:g} s in blocks of {BLOCK_S * 1e3:g} ms; median of {REPEATS}; "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    for key, label in (("both", "HDF5 run file + Rerun (save)"), ("hdf5", "HDF5 run file alone"),
                       ("rerun", "Rerun alone")):
        print(f"  {label:<29} wall {wall[key]:.3f} s = {wall[key] / DURATION_S:.1%} of the "
              f"run's duration; CPU of the calling thread {cpu[key]:.3f} s = "
              f"{cpu[key] / DURATION_S:.1%}, of the process {proc[key]:.3f} s = "
              f"{proc[key] / DURATION_S:.1%}")
    print("  target: sinks <= 10 % of the run's duration (wall on an idle machine; on a "
          "loaded one the calling thread's CPU)")
    print(f"  sizes for {DURATION_S:g} s: run file {sizes['run file'] / 1e6:.1f} MB (full rate), "
          f"recording {sizes['recording'] / 1e6:.1f} MB (display envelope, spectra)")
    for measure, table in (("wall", wall), ("thread CPU", cpu), ("process CPU", proc)):
        writer, bare = samples / table["hdf5"], samples / table["bare"]
        print(f"  HDF5 rate ({measure}): RunWriter {writer / 1e6:.2f} M samples/s, bare h5py "
              f"append loop {bare / 1e6:.2f} M samples/s -> ratio {writer / bare:.2f} "
              f"(target >= 0.5)")


if __name__ == "__main__":
    main()
