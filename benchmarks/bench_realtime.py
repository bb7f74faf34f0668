"""Late ticks and lateness of paced loops: the real-time worker against the in-process loop.

For each case, the same paced single-point loop runs twice in this run: with the rig opened
``engine="inprocess"`` (the anchor: ticks in the experiment script's process, the design before
the worker) and with the default engine (ticks in the real-time worker). Both run inside an
:class:`labrig.experiment.Experiment` with the default live sink (``live="save"``: the Rerun
recording) and the HDF5 run file, with the host busy: a thread of this script does numpy work
(eigenvalues of 300 x 300 matrices and a Python-level reduction, back to back) for the whole run,
and the progress callback stalls the host once for 500 ms. The anchor runs 1000 ticks
(``--anchor-ticks``): with the busy thread each of its ticks waits tens of milliseconds for the
interpreter, so a whole run would take many minutes. Cases:

- beam, 5 kHz, 100,000 ticks (20 s): target <= 0.01 % late (10 ticks), p99 lateness < half a
  period;
- plate, 25 sensors and 25 actuators at 2 kHz (decentralised gains): the same targets;
- beam at 10 kHz: reported.

Lateness of a tick: the instant its command was written minus the tick's instant; late: beyond
one period. Also measured: the worker's start (launch to first answer), the fail-safe latency
when the host is SIGKILLed (outputs zeroed, from the host's exit as the worker saw it), and with
``--main-job`` the wall time of ``labrig run beam-80hz --all`` on this branch against
``--main`` (a checkout of main; target <= 1.10). Load averages are printed next to every figure.

    python benchmarks/bench_realtime.py [--seconds 20] [--cases beam5k,plate2k,beam10k]
                                        [--main-job --main /work/main]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

import control
import numpy as np

from labrig.controllers import StateSpaceController
from labrig.experiment import Experiment
from labrig.loop import run_loop
from labrig.rig import Rig

REPO = Path(__file__).resolve().parents[1]
TARGET_LATE_FRACTION = 1e-4


def load() -> str:
    return "load " + "/".join(f"{x:.1f}" for x in os.getloadavg())


class BusyHost:
    """A thread of numpy work (what an analysis in the experiment script does)."""

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._work, daemon=True)
        self.rounds = 0

    def _work(self) -> None:
        rng = np.random.default_rng(1)
        while not self._stop.is_set():
            a = rng.standard_normal((300, 300))
            np.linalg.eigvals(a)
            sum(float(v) for v in a[0])  # a Python-level part that holds the interpreter
            self.rounds += 1

    def __enter__(self) -> BusyHost:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def controller_for(rig: Rig) -> StateSpaceController:
    """Decentralised velocity-like feedback: each actuator from its own (or the first) sensor."""
    rate = rig.sample_rate_hz
    n_a, n_s = len(rig.actuators), len(rig.sensors)
    d = np.zeros((n_a, n_s))
    for i in range(n_a):
        d[i, min(i, n_s - 1)] = -0.05
    sys_ = control.ss([], [], [], d, 1 / rate, inputs=list(rig.sensors),
                      outputs=list(rig.actuators))
    return StateSpaceController(sys_, ramp_s=0.0)


def one_run(rig_name: str, engine: str, seconds: float, rate: float | None,
            out: Path) -> dict:
    with Rig.open(rig_name, engine=engine) as rig:
        rate = rate or rig.sample_rate_hz
        if engine != "inprocess":
            rig.worker().wait_ready()
        n = int(seconds * rate)
        k = controller_for(rig)
        if rate != rig.sample_rate_hz:
            k = StateSpaceController(control.ss([], [], [], k.sys.D, 1 / rate,
                                                inputs=list(rig.sensors),
                                                outputs=list(rig.actuators)), ramp_s=0.0)
        drive = {rig.actuators[-1]: 5.0 * np.sin(2 * np.pi * 80.0 * np.arange(n) / rate)}
        stalled = []

        def progress(done: int, total: int) -> None:
            if not stalled and done >= total // 2:
                stalled.append(done)
                time.sleep(0.5)  # the host stalls once (a slow disk, a viewer, an import)

        with BusyHost() as busy, Experiment(f"bench-{rig_name}", rig=rig, out=out,
                                            live="save") as _run:
            started = time.perf_counter()
            res = run_loop(rig, k, n_samples=n, sample_rate_hz=rate, paced=True,
                           excitation=drive, progress=progress)
            wall = time.perf_counter() - started
    lat = res.lateness
    return {"engine": engine, "ticks": lat.ticks, "late": lat.late, "p50_us": lat.p50_s * 1e6,
            "p99_us": lat.p99_s * 1e6, "max_us": lat.max_s * 1e6, "period_us": lat.period_s * 1e6,
            "wall_s": wall, "busy_rounds": busy.rounds, "daq_late": res.late_samples,
            "worker": res.worker or {}, "load": load()}


def show(case: str, row: dict) -> None:
    pct = 100.0 * row["late"] / row["ticks"]
    print(f"  {case:8} {row['engine']:9} {row['late']:6d} of {row['ticks']} late "
          f"({pct:7.3f} %)  p50 {row['p50_us']:7.0f} us  p99 {row['p99_us']:8.0f} us  "
          f"max {row['max_us']:9.0f} us  (period {row['period_us']:.0f} us; wall "
          f"{row['wall_s']:.1f} s; busy rounds {row['busy_rounds']}; {row['load']})", flush=True)


HOST = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from labrig.loop import run_loop
    from labrig.rig import Rig
    rig = Rig.open("beam")
    n = int(60 * rig.sample_rate_hz)
    def started(run):
        print(json.dumps({"worker": run.client.pid, "ring": run.ring.name,
                          "capacity": run.ring.capacity, "width": run.ring.width}), flush=True)
    run_loop(rig, None, n_samples=n, paced=True, on_start=started)
    """
)


def fail_safe_latency(repeats: int) -> list[tuple[float, float]]:
    """(ms from SIGKILL to the outputs zeroed, ms the host took to exit) per repetition."""
    from labrig.realtime import ring as ringmod
    from labrig.realtime.ring import SampleRing

    out = []
    for _ in range(repeats):
        child = subprocess.Popen([sys.executable, "-c", HOST], stdout=subprocess.PIPE, text=True,
                                 cwd=REPO)
        info = json.loads(child.stdout.readline())
        ring = SampleRing.attach(info["ring"], info["capacity"], info["width"])
        try:
            while ring.written < 5000:
                time.sleep(0.01)
            killed = time.monotonic_ns()
            child.send_signal(signal.SIGKILL)
            child.wait()
            exited = time.monotonic_ns()
            deadline = time.monotonic() + 5
            while ring.header[ringmod.STATE] == ringmod.RUNNING and time.monotonic() < deadline:
                time.sleep(0.001)
            out.append(((ring.header[ringmod.SAFE_NS] - killed) / 1e6,
                        (exited - killed) / 1e6))
        finally:
            ring.close()
    return out


def main_job(root: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(root), LABRIG_EXPERIMENTS=str(root / "experiments"),
               MPLBACKEND="Agg")
    with tempfile.TemporaryDirectory() as tmp:
        started = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import sys; from labrig.cli import main; "
                        "sys.exit(main())", "run", "beam-80hz", "--all", "--out", tmp,
                        "--live", "off"],
                       cwd=tmp, env=env, check=True, stdout=subprocess.DEVNULL)
        return time.perf_counter() - started


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="beam 5 kHz run (20 s)")
    parser.add_argument("--cases", default="beam5k,plate2k,beam10k")
    parser.add_argument("--anchor-ticks", type=int, default=1000,
                        help="ticks of the in-process anchor (1000)")
    parser.add_argument("--fail-safe", type=int, default=3, help="host-kill repetitions")
    parser.add_argument("--main-job", action="store_true")
    parser.add_argument("--main", default="/work/main", help="checkout of main (anchor)")
    args = parser.parse_args(argv)
    cases = {"beam5k": ("beam", None, args.seconds),
             "plate2k": ("plate", None, args.seconds / 2),
             "beam10k": ("beam", 10000.0, args.seconds / 2)}
    print(f"bench_realtime: paced loops with the live sink and a busy host ({load()})")
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases.split(","):
            rig_name, rate, seconds = cases[case]
            # The anchor runs fewer ticks: each of its ticks waits for the busy thread to hand
            # the interpreter back (tens of ms), and a whole run would take many minutes.
            rate_hz = rate or (5000.0 if rig_name == "beam" else 2000.0)
            rows = [one_run(rig_name, "inprocess", args.anchor_ticks / rate_hz, rate, Path(tmp)),
                    one_run(rig_name, "auto", seconds, rate, Path(tmp))]
            for row in rows:
                show(case, row)
            anchor, worker = rows
            frac = [row["late"] / row["ticks"] for row in rows]
            ratio = frac[1] / frac[0] if frac[0] else float("nan")
            ok = (worker["late"] <= TARGET_LATE_FRACTION * worker["ticks"]
                  and worker["p99_us"] < worker["period_us"] / 2)
            w = worker["worker"]
            print(f"  {case:8} worker/in-process ratio of late fractions {ratio:.5f}; "
                  f"p99 ratio {worker['p99_us'] / anchor['p99_us']:.3f}; target (<= 0.01 % "
                  f"late, p99 < period/2): {'met' if ok else 'NOT met'}; worker "
                  f"{w.get('policy')} prio {w.get('priority')}, start {w.get('start_s', 0):.2f} s",
                  flush=True)
    if args.fail_safe:
        got = fail_safe_latency(args.fail_safe)
        for zeroed, exited in got:
            print(f"  host SIGKILL: outputs zeroed {zeroed:.1f} ms after the kill (the host took "
                  f"{exited:.1f} ms to exit; {load()})")
    if args.main_job:
        branch = main_job(REPO)
        anchor = main_job(Path(args.main))
        print(f"  main job (labrig run beam-80hz --all): branch {branch:.1f} s, main "
              f"{anchor:.1f} s, ratio {branch / anchor:.3f} (target <= 1.10; {load()})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
