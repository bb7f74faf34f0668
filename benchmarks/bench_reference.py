"""Benchmark of the full-order H-infinity reference (``hinfsyn_reference``, ``lmi_bound``).

Run on demand: ``python benchmarks/bench_reference.py [--plate-modes N] [--sb10ad-plate]``.

1. COMPleib (tests/data/compleib): per problem the route taken, the bound and its tolerance, the
   verified gamma of the controller, the bound's relative difference to the README's full-order
   column, and the time; where SB10AD's rank conditions hold, SB10AD's optimal level and time
   (the anchor) and the time ratio.
2. Random regular plants (5 states, 3 w, 2 u, 3 z, 2 y): ``lmi_bound`` against SB10AD (relative
   difference of the level, time ratio).
3. The plate's design plant as plate-controllers builds it in continuous time: the FEM of
   calibrations/plate.toml with ``N`` modes (10), a first-order Pade approximation of 1.5 samples
   of latency at 2 kHz on every actuator, ``Wp = 512 (s+1)^3/(s+8)^3`` on sen13, an effort penalty
   0.01 / V on every command, sensor noise 1e-3 V, the disturbance on act07. Prints the bound,
   the verified gamma and the time, with as anchor one SLICOT AB13DD evaluation of the returned
   closed loop (``--sb10ad-plate`` also runs SB10AD, which takes minutes there).

The BLAS runs on one thread unless ``OPENBLAS_NUM_THREADS`` is set.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import tomllib
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import control  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from _compleib import load_compleib  # noqa: E402

from labrig.models import plant_from_calibration  # noqa: E402
from labrig.synthesis import (  # noqa: E402
    augmented_plant,
    hinfsyn_reference,
    lft,
    performance_weight,
)
from labrig.synthesis.lft import split_plant  # noqa: E402
from labrig.synthesis.lmi import lmi_bound  # noqa: E402
from labrig.synthesis.reference import _full_rank  # noqa: E402

FULL_ORDER = {  # tests/data/compleib/README.md, full-order column
    "AC2": 0.11149, "AC3": 2.9675, "AC4": 0.55845, "AC7": 0.03787, "AC8": 1.6165,
    "HE1": 0.07362, "HE3": 0.79897, "REA1": 0.86172, "REA2": 1.1341, "DIS2": 0.94741,
    "DIS4": 0.73146, "EB2": 1.7676,
}


def _timed(f, *args, **kwargs):
    t0 = time.perf_counter()
    out = f(*args, **kwargs)
    return out, time.perf_counter() - t0


def compleib() -> None:
    print("COMPleib: route, bound (tol), verified gamma, bound vs README, time; SB10AD anchor")
    for name, published in FULL_ORDER.items():
        P, ny, nu = load_compleib(name)
        ref, t_ref = _timed(hinfsyn_reference, P, ny, nu)
        line = (f"  {name:5s} {ref.method:7s} bound {ref.bound:.7g} ({ref.bound_tol:.1e}) "
                f"gamma {ref.gamma:.7g} vs README {ref.bound / published - 1:+.1e} "
                f"{t_ref:6.2f} s")
        p = split_plant(P, ny, nu)
        if _full_rank(p.D12, rows=False) and _full_rank(p.D21, rows=True):
            (_, _, g_sb, _), t_sb = _timed(control.hinfsyn, P, ny, nu)
            line += (f" | SB10AD {float(g_sb):.7g} ({ref.bound / float(g_sb) - 1:+.1e}) "
                     f"{t_sb:6.2f} s, ratio t(ref)/t(SB10AD) {t_ref / t_sb:.2f}")
        print(line, flush=True)


def random_regular(count: int = 5) -> None:
    print("random regular plants: lmi_bound against SB10AD")
    for seed in range(count):
        rng = np.random.default_rng(seed)
        n, nw, nu, nz, ny = 5, 3, 2, 3, 2
        A = rng.standard_normal((n, n))
        A -= (np.max(np.linalg.eigvals(A).real) + rng.uniform(-0.5, 0.5)) * np.eye(n)
        D = np.zeros((nz + ny, nw + nu))
        D[nz - nu : nz, nw:] = rng.uniform(0.5, 2.0) * np.eye(nu)
        D[nz:, nw - ny : nw] = rng.uniform(0.5, 2.0) * np.eye(ny)
        D[:nz, :nw] += 0.3 * rng.standard_normal((nz, nw))
        P = control.ss(A, rng.standard_normal((n, nw + nu)), rng.standard_normal((nz + ny, n)), D)
        (_, _, g_sb, _), t_sb = _timed(control.hinfsyn, P, ny, nu)
        lmi, t_lmi = _timed(lmi_bound, split_plant(P, ny, nu))
        print(f"  seed {seed}: SB10AD {float(g_sb):.8g} ({t_sb:.2f} s), LMI {lmi.gamma:.8g} "
              f"(tol {lmi.tol:.1e}, {t_lmi:.2f} s): rel {lmi.gamma / float(g_sb) - 1:+.1e}, "
              f"ratio t(LMI)/t(SB10AD) {t_lmi / t_sb:.2f}", flush=True)


def plate_plant(modes: int) -> tuple[control.StateSpace, int, int]:
    path = ROOT / "calibrations" / "plate.toml"
    table = tomllib.loads(path.read_text())["plant"]
    table = dict(table, reduction=dict(table.get("reduction") or {}, n_modes=modes))
    actuators = [f"act{k:02d}" for k in range(1, 26)]
    sensors = [f"sen{k:02d}" for k in range(1, 26)]
    G = plant_from_calibration(table, path)
    delay_s = 1.5 / 2000.0
    pade = control.ss(control.tf([-delay_s / 2, 1.0], [delay_s / 2, 1.0]))
    latency = control.append(*([pade] * 25))
    Gd = control.ss(G * latency)
    Gd = control.ss(Gd.A, Gd.B, Gd.C, Gd.D, inputs=actuators, outputs=sensors)
    aug = augmented_plant(Gd, actuators, sensors, {"sen13": performance_weight()},
                          disturbances=["act07"], control_penalty={a: 0.01 for a in actuators},
                          noise=1e-3)
    return aug.P, aug.nmeas, aug.ncon


def plate(modes: int, sb10ad: bool) -> None:
    P, ny, nu = plate_plant(modes)
    print(f"plate design plant: {modes} modes, {P.nstates} states, {P.ninputs} inputs, "
          f"{P.noutputs} outputs")
    ref, t_ref = _timed(hinfsyn_reference, P, ny, nu)
    closed = lft(P, ref.controller, ny, nu)
    (g_ab, _), t_ab = _timed(control.linfnorm, closed)
    print(f"  {ref.method}: bound {ref.bound:.7g} (tol {ref.bound_tol:.1e}), verified gamma "
          f"{ref.gamma:.7g} (AB13DD {float(g_ab):.7g}), {t_ref:.1f} s; anchor: one AB13DD of "
          f"the closed loop {t_ab:.2f} s, ratio {t_ref / t_ab:.1f}", flush=True)
    if sb10ad:
        D = np.array(P.D)
        D[-ny:, -nu:] = 0.0
        (_, _, g_sb, _), t_sb = _timed(control.hinfsyn, control.ss(P.A, P.B, P.C, D), ny, nu)
        print(f"  SB10AD: {float(g_sb):.7g} ({ref.bound / float(g_sb) - 1:+.1e}), {t_sb:.1f} s, "
              f"ratio t(ref)/t(SB10AD) {t_ref / t_sb:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--plate-modes", type=int, default=10)
    parser.add_argument("--sb10ad-plate", action="store_true")
    args = parser.parse_args()
    compleib()
    random_regular()
    plate(args.plate_modes, args.sb10ad_plate)


if __name__ == "__main__":
    main()
