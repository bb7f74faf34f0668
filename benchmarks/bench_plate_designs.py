"""Benchmark: tuning the lab's decentralized and distributed laws on the 5 x 5 plate.

Plant: the FEM plate of ``labrig.models.plate`` (default lab geometry, a 12 x 12 mesh, the lowest
8 modes, 1 % damping), inputs act01..act25 and a disturbance force ``f`` near the free corner,
outputs sen01..sen25. Design (as in the lab): the disturbance ``f`` is the exogenous input, the
performance output is ``Wp = 512 (s+1)^3/(s+8)^3`` on the centre sensor sen13, the 25 actuators are
the controls and the 25 sensors the measurements. Laws, ``k(s) = p s / (s + fc)``:

- decentralized uniform / relaxed: ``u_i = -p_i s/(s+fc_i) y_i``;
- distributed uniform / relaxed: ``u_i = -p_i1 k_i(s) y_i - sum_{j in E(i)} p_i2 k_i(s) y_j`` on
  the 4-neighbour grid.

Each relaxed design also starts from its tuned uniform law (``from_uniform``).

Prints the run time, gamma and its ratio to the open-loop norm for each law, and the time as a
multiple of an anchor measured in the same run: 100 SLICOT AB13DD evaluations of the open-loop
w -> z. Run: ``python benchmarks/bench_plate_designs.py [starts]`` (default 2 random starts).
"""

from __future__ import annotations

import sys
import time

import control

from labrig.models.plate import plate
from labrig.synthesis import (
    Decentralized,
    Distributed,
    LocalBlock,
    augmented_plant,
    grid_graph,
    hinfnorm,
    hinfstruct,
    performance_weight,
)


def main(starts: int) -> None:
    t0 = time.perf_counter()
    G = plate(n_x=12, n_y=12).state_space(8, forces={"f": (0.30, 0.34)})
    print(f"plate model: {G.nstates} states, {G.ninputs} inputs, {G.noutputs} outputs "
          f"({time.perf_counter() - t0:.1f} s to build)")
    actuators = [f"act{i:02d}" for i in range(1, 26)]
    sensors = [f"sen{i:02d}" for i in range(1, 26)]
    aug = augmented_plant(
        G, controls=actuators, measurements=sensors, disturbances=["f"],
        performance={"sen13": performance_weight()},
    )
    open_loop = aug.P[: aug.P.noutputs - aug.nmeas, : aug.P.ninputs - aug.ncon]
    gamma_ol = hinfnorm(open_loop)[0]
    t0 = time.perf_counter()
    for _ in range(100):
        control.linfnorm(open_loop)
    anchor = time.perf_counter() - t0
    fc = (5.0, 200.0)  # rad/s, around the first modes (3.6 .. 31 Hz)
    laws = {
        "decentralized uniform": Decentralized(LocalBlock(fc_range_rad_s=fc, gain_scale=0.1), 25),
        "decentralized relaxed": Decentralized(
            LocalBlock(fc_range_rad_s=fc, gain_scale=0.1), 25, uniform=False
        ),
        "distributed uniform": Distributed(
            grid_graph(5, 5), kernel=LocalBlock(fc_range_rad_s=fc, with_gain=False),
            gain_scale=0.1,
        ),
        "distributed relaxed": Distributed(
            grid_graph(5, 5), kernel=LocalBlock(fc_range_rad_s=fc, with_gain=False),
            gain_scale=0.1, uniform=False,
        ),
    }
    print(f"open-loop gamma {gamma_ol:.5g}; anchor (100 x AB13DD on w -> z): {anchor:.3f} s; "
          f"{starts} random starts + default start")
    print(f"{'law':24s} {'params':>6s} {'gamma':>10s} {'gamma/open':>10s} {'time s':>8s} "
          f"{'time/anchor':>11s}")
    uniform = {}
    for name, law in laws.items():
        kind = name.split()[0]
        # a relaxed design also starts from the tuned uniform law of the same kind
        initial = [law.from_uniform(uniform[kind])] if kind in uniform else None
        t0 = time.perf_counter()
        res = hinfstruct(aug.P, law, aug.nmeas, aug.ncon, starts=starts, seed=0, initial=initial)
        if law.uniform:
            uniform[kind] = res.params
        elapsed = time.perf_counter() - t0
        print(f"{name:24s} {law.n_params:6d} {res.gamma:10.5g} {res.gamma / gamma_ol:10.4f} "
              f"{elapsed:8.2f} {elapsed / anchor:11.1f}", flush=True)


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 2)
