"""Start-up time of the ``labrig`` command against ``python -c "import numpy, h5py"``.

Prints, for ``labrig --help``, ``labrig runs FOLDER`` (a folder holding one small run) and
``labrig rigs``, the median wall time of a fresh process over ``--repeats`` launches and its ratio
to the anchor, a bare ``python -c "import numpy, h5py"`` measured in the same run, interleaved
with the commands so that a change of the machine's load hits both alike (targets: ``--help`` and
``runs`` at most 1.5x, ``rigs`` at most 3x). Warm: the files are in the page cache (one untimed
launch first). Cold (``--cold``, needs root): the page cache is dropped
(``echo 3 > /proc/sys/vm/drop_caches``) before every launch, anchor and command alike.

Then the launch of ``labrig acquire beam --duration 30 --paced`` to its first sample flushed to
the run file (target under 2.5 s), measured from this process by polling the run folder and
reading the live file with labrig's SWMR reader (:func:`labrig.store.read_run`), printed beside
the anchor's time and the time to import what the command imports
(``import labrig.commands.acquire, drivers.sim``) in the same run; the acquisition is then
stopped by SIGTERM (a clean abort: the run ends as "aborted"). The load average is printed next
to every figure.

    python benchmarks/bench_startup.py [--repeats 7] [--cold] [--acquire-repeats 3]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PYTHON = sys.executable
LABRIG = str(Path(sys.executable).with_name("labrig"))
ANCHOR = [PYTHON, "-c", "import numpy, h5py"]
DROP_CACHES = Path("/proc/sys/vm/drop_caches")


def load() -> str:
    return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def can_drop_caches() -> bool:
    return os.geteuid() == 0 and os.access(DROP_CACHES, os.W_OK)


def drop_caches() -> None:
    os.sync()
    DROP_CACHES.write_text("3\n")


def launch_s(argv: list[str], cold: bool, env: dict[str, str]) -> float:
    """Wall time of one process from launch to exit (output discarded); it must succeed."""
    if cold:
        drop_caches()
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t0


def make_runs_folder(folder: Path) -> None:
    """One small completed run, so ``labrig runs`` reads a real run file."""
    import numpy as np

    from labrig.store import RunWriter

    with RunWriter(folder / "r1" / "run.h5", {"experiment": "bench", "run_id": "r1"}) as w:
        w.open_stream("sensors", ["sensor"], ["V"], sample_rate_hz=1000.0)
        w.write_block("sensors", np.zeros((1000, 1)))


def startup(repeats: int, cold: bool, env: dict[str, str], runs: Path) -> None:
    commands = {
        "labrig --help": ([LABRIG, "--help"], 1.5),
        "labrig runs": ([LABRIG, "runs", str(runs)], 1.5),
        "labrig rigs": ([LABRIG, "rigs"], 3.0),
    }
    label = "cold" if cold else "warm"
    if not cold:
        for argv, _ in commands.values():
            launch_s(argv, False, env)
        launch_s(ANCHOR, False, env)
    print(f"{label} start-up, median of {repeats} launches "
          f"(anchor: python -c 'import numpy, h5py')")
    for name, (argv, target) in commands.items():
        anchor, times = [], []
        for _ in range(repeats):
            anchor.append(launch_s(ANCHOR, cold, env))
            times.append(launch_s(argv, cold, env))
        a, t = statistics.median(anchor), statistics.median(times)
        print(f"  {name:<14} {t:6.3f} s   anchor {a:6.3f} s   ratio {t / a:5.2f}x "
              f"(target <= {target:g}x)   {load()}")


def first_flush(env: dict[str, str], timeout_s: float = 180.0) -> tuple[float, float]:
    """(s to the run file's appearance, s to its first flushed sample) for one paced acquisition
    launched now; the acquisition is interrupted once the sample is seen."""
    from labrig.errors import LabrigError
    from labrig.store import read_run

    def n_samples(run) -> int:
        stream = run.streams.get("sensors")
        return 0 if stream is None else stream.shape[0]

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        proc = subprocess.Popen([LABRIG, "acquire", "beam", "--duration", "30", "--paced",
                                 "--quiet", "--out", out], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        appeared = None
        try:
            while True:
                now = time.perf_counter() - t0
                if now > timeout_s:
                    raise RuntimeError(f"no flushed sample within {timeout_s:g} s")
                if proc.poll() is not None:
                    raise RuntimeError("labrig acquire ended before a sample was flushed: "
                                       + proc.stderr.read().decode(errors="replace"))
                files = list(Path(out).glob("*/run.h5"))
                if files:
                    appeared = appeared or now
                    try:
                        if read_run(files[0], n_samples) > 0:
                            return appeared, time.perf_counter() - t0
                    except (LabrigError, OSError):
                        pass  # being laid out: poll again
                time.sleep(0.005)
        finally:
            proc.send_signal(signal.SIGTERM)  # a clean abort (SIGINT may be ignored in background)
            proc.wait(timeout=120)


def acquire(repeats: int, cold: bool, env: dict[str, str]) -> None:
    label = "cold" if cold else "warm"
    print(f"{label} launch of 'labrig acquire beam --duration 30 --paced' to its first flushed "
          "sample (target < 2.5 s)")
    imports = [PYTHON, "-c", "import labrig.commands.acquire, drivers.sim"]
    if not cold:
        first_flush(env)
    for _ in range(repeats):
        anchor = launch_s(ANCHOR, cold, env)
        imported = launch_s(imports, cold, env)
        if cold:
            drop_caches()
        appeared, flushed = first_flush(env)
        print(f"  first sample {flushed:6.3f} s (run file after {appeared:5.3f} s)   "
              f"import numpy, h5py {anchor:5.3f} s   import of acquire's modules "
              f"{imported:5.3f} s   {load()}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=7, help="launches per command (7)")
    parser.add_argument("--acquire-repeats", type=int, default=3,
                        help="paced acquisitions measured (3)")
    parser.add_argument("--cold", action="store_true",
                        help="also measure cold starts (drops the page cache; needs root)")
    args = parser.parse_args()
    env = dict(os.environ)
    if args.cold and not can_drop_caches():
        print("--cold: cannot write /proc/sys/vm/drop_caches (needs root); warm only")
        args.cold = False
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp) / "runs"
        make_runs_folder(runs)
        for cold in (False, True) if args.cold else (False,):
            startup(args.repeats, cold, env, runs)
            acquire(args.acquire_repeats, cold, env)
    return 0


if __name__ == "__main__":
    sys.exit(main())
