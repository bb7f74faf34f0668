"""Plate FEM: vectorised assembly plus the 40 lowest modes, against plain eigsh as the anchor.

Run: ``python benchmarks/bench_models_plate.py [--elements 36]``. Prints the DOF count, the times of
assembly, of ``labrig.models.lowest_modes`` (sensor condensation included) and of the anchor
``scipy.sparse.linalg.eigsh(K, 40, M, sigma=0)`` on the same matrices, and their ratios. The target
is assembly + 40 modes under 10 s on two cores with at least 5,000 DOF.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse.linalg as spla

from labrig.models import condense_sensors, lowest_modes, plate


def _best(fn, repeat: int) -> tuple[float, object]:
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--elements", type=int, default=36, help="elements per side (default 36)")
    parser.add_argument("--modes", type=int, default=40)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()

    t_asm, model = _best(lambda: plate(n_x=args.elements, n_y=args.elements), args.repeat)
    s = model.structure
    t_cond, cond = _best(lambda: condense_sensors(s), args.repeat)
    K, M = cond.K, s.M
    t_modes, (omega, _) = _best(lambda: lowest_modes(K, M, args.modes), args.repeat)
    t_anchor, (lam, _) = _best(lambda: spla.eigsh(K, args.modes, M, sigma=0), args.repeat)
    ref = np.sqrt(np.sort(lam))
    total = t_asm + t_cond + t_modes
    print(f"plate FEM: {s.n_dof} DOF, {K.nnz} nonzeros in K, {len(s.actuators)} actuators, "
          f"{len(s.sensors)} sensors")
    print(f"assembly (elements, patches, BCs)   {t_asm:8.3f} s")
    print(f"sensor condensation                 {t_cond:8.3f} s")
    print(f"lowest_modes, {args.modes} modes              {t_modes:8.3f} s")
    print(f"anchor eigsh(K, {args.modes}, M, sigma=0)      {t_anchor:8.3f} s")
    print(f"total assembly + modes              {total:8.3f} s   (target < 10 s)")
    print(f"ratio lowest_modes / anchor         {t_modes / t_anchor:8.2f}")
    print(f"ratio (assembly + modes) / anchor   {total / t_anchor:8.2f}")
    print(f"max relative frequency difference   {np.max(np.abs(omega / ref - 1)):8.1e}")
    print(f"f1..f4 = {np.round(omega[:4] / (2 * np.pi), 3)} Hz, f{args.modes} = "
          f"{omega[-1] / (2 * np.pi):.1f} Hz")


if __name__ == "__main__":
    main()
