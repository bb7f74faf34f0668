"""Benchmark: tuning the lab's four plate laws as ``labrig run plate-controllers`` does.

Plant and design are the experiment's (``experiments/plate_controllers.py``): the plate FEM of
``calibrations/plate.toml`` reduced to ``DESIGN_MODES`` modes, sampled at the rig's 2 kHz with the
zero-order hold and one sample of latency, the generalised plant with ``Wp = 512 (s+1)^3/(s+8)^3``
on the centre sensor sen13, the disturbance on act07, the effort penalty and the sensor noise;
each law is the Tustin discretisation of ``u_i = -p_i s/(s+fc_i) y_i`` (decentralized) or
``u_i = -s/(s+fc_i) (p1_i y_i + p2_i sum_{j in E(i)} y_j)`` (distributed), uniform or relaxed,
under the hard requirement that the sampled loop's modulus margin is at least
``MODULUS_MARGIN``; starts as in the experiment (uniform laws: default start / the decentralized
uniform optimum; relaxed laws: default start and the uniform optimum, in parallel).

Prints, per law: tuned parameters, gamma, gamma over the open-loop norm, the modulus margin
reached, wall and CPU time (this process and its workers), and the wall time as a multiple of an
anchor measured in the same run: 20 SLICOT AB13DD evaluations (``control.linfnorm``) of the
open-loop ``w -> z`` of the same sampled plant (one BLAS thread, as in the design). Run:
``python benchmarks/bench_plate_designs.py [workers]`` (default 2).
"""

from __future__ import annotations

import importlib.util
import resource
import sys
import time
import tomllib
from pathlib import Path

import control
import numpy as np

from labrig.calibration import find_calibration, load_calibration
from labrig.models import plant_from_calibration
from labrig.sampled import latency_plant, modulus_margin_plant
from labrig.synthesis import augmented_plant, hinfstruct, lft, performance_weight

ROOT = Path(__file__).resolve().parents[1]
ANCHOR_REPEATS = 20


def _experiment():
    spec = importlib.util.spec_from_file_location(
        "plate_controllers", ROOT / "experiments" / "plate_controllers.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _cpu_s() -> float:
    own = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main(workers: int) -> None:
    pc = _experiment()
    cal = load_calibration(find_calibration("plate"))
    with open(cal.path, "rb") as f:
        plant_table = dict(tomllib.load(f).get("plant", {}))
    dt = 1.0 / cal.sample_rate_hz
    table = dict(plant_table, reduction=dict(plant_table.get("reduction") or {},
                                             n_modes=pc.DESIGN_MODES))
    t0 = time.perf_counter()
    G = plant_from_calibration(table, cal.path)
    G = control.ss(G.A, G.B, G.C, G.D, inputs=pc.ACTUATORS, outputs=pc.SENSORS)
    Gz = latency_plant(G, dt)
    aug = augmented_plant(Gz, pc.ACTUATORS, pc.SENSORS,
                          {pc.CENTRE: control.c2d(performance_weight(), dt, "tustin")},
                          disturbances=[pc.DISTURBANCE],
                          control_penalty={a: pc.RHO for a in pc.ACTUATORS}, noise=pc.NOISE_V)
    P, nmeas, ncon = aug.P, aug.nmeas, aug.ncon
    margin_plant = modulus_margin_plant(Gz, pc.MODULUS_MARGIN)
    print(f"plate design model: {G.nstates} states ({pc.DESIGN_MODES} modes), sampled at "
          f"{1 / dt:g} Hz; generalised plant {P.nstates} states "
          f"({time.perf_counter() - t0:.1f} s to build)")
    zero = control.ss(np.zeros((0, 0)), np.zeros((0, nmeas)), np.zeros((ncon, 0)),
                      np.zeros((ncon, nmeas)), dt)
    open_loop = lft(P, zero, nmeas, ncon)
    structures = pc._structures(dt)
    results: dict = {}
    with pc.one_blas_thread():  # as the experiment runs (the anchor too)
        gamma_ol = pc._norm(open_loop)
        t0 = time.perf_counter()
        for _ in range(ANCHOR_REPEATS):
            control.linfnorm(open_loop)
        anchor = time.perf_counter() - t0
        print(f"open-loop gamma {gamma_ol:.5g}; anchor ({ANCHOR_REPEATS} x AB13DD on w -> z): "
              f"{anchor:.3f} s; {workers} worker processes")
        print(f"{'law':24s} {'params':>6s} {'gamma':>9s} {'/open':>7s} {'margin':>7s} "
              f"{'wall s':>7s} {'CPU s':>7s} {'wall/anchor':>11s}")
        total_wall, cpu0 = time.perf_counter(), _cpu_s()
        for name in pc.LAWS:
            initial, default = pc._starts(name, results)
            t0, c0 = time.perf_counter(), _cpu_s()
            res = hinfstruct(P, structures[name], nmeas, ncon, starts=pc.STARTS, seed=20240612,
                             initial=initial, default_start=default, workers=workers,
                             options=pc.design_options(), constraint=margin_plant)
            results[name] = res
            wall, cpu = time.perf_counter() - t0, _cpu_s() - c0
            margin = pc.MODULUS_MARGIN / res.constraint_norm
            print(f"{name:24s} {structures[name].n_params:6d} {res.gamma:9.5g} "
                  f"{res.gamma / gamma_ol:7.4f} {margin:7.3f} {wall:7.1f} {cpu:7.1f} "
                  f"{wall / anchor:11.1f}", flush=True)
    wall = time.perf_counter() - total_wall
    print(f"all four laws: {wall:.1f} s wall, {_cpu_s() - cpu0:.1f} s CPU "
          f"({wall / anchor:.1f} anchors)")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
