"""Benchmark: the plate's 25 x 25 MIMO FRF and its first 10 modes from the default modal test.

The records are those of ``labrig run plate-modal`` with its defaults: 25 orthogonal-multisine
blocks (DFT design) of 6 periods of 5 s at 500 Hz, 1.5-150 Hz, 20 V peak on every actuator, run
through the rig's simulator (``Rig.open("plate", backend="sim")``: ZOH plant, amplifier, sensor
noise 0.5 mV rms, 16-bit converters). Timed, with the load average beside every time:

- the acquisition (simulated; not part of the target: on the rig it takes the test's 750 s);
- labrig: ``frf_periodic`` (25 x 25 FRF, variance) + ``identify_modes`` (pLSCF orders 1-16,
  stabilisation, automatic selection, LSFD): the target is 60 s on two cores, the ratio printed;
- the anchor, sdypy-ema on the same FRF (its LSCF over all 625 entries, order 40; poles picked by
  its ``select_closest_poles`` at the nominal FEM's frequencies, as an engineer would start
  from the model; LSFD), measured in the same run.

Accuracy of both against the simulator's own plant (the truth this benchmark may read; the
experiment never does): frequency and damping errors and MAC of the first 10 modes.

Run: ``python benchmarks/bench_modal.py [--quick]``. Not collected by pytest. BLAS on one thread
unless ``OPENBLAS_NUM_THREADS`` is set (threaded OpenBLAS is many times slower on a busy machine).
"""

from __future__ import annotations

import os
import sys
import time
import warnings

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # must precede importing numpy
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import sdypy.EMA as sdypy_ema  # noqa: E402

from labrig.modal import (  # noqa: E402
    compare_modes,
    frf_periodic,
    identify_modes,
    mac,
    modal_from_statespace,
    nominal_fem_modes,
    orthogonal_multisine,
)
from labrig.rig import Rig  # noqa: E402

TARGET_S = 60.0
N_MODES = 10
DEFAULT = {"period_s": 5.0, "periods": 6, "transient": 4, "orders": 16}
QUICK = {"period_s": 2.0, "periods": 4, "transient": 2, "orders": 12}
RATE_HZ, BAND_HZ, AMPLITUDE_V = 500.0, (1.5, 150.0), 20.0


def load() -> str:
    return "load {:.1f} {:.1f} {:.1f}".format(*os.getloadavg())


def timed(fn):
    """(result, wall s, CPU s of this process)."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def sdypy_modes(frf, approx_hz):
    n_o, n_i, n_f = frf.values.shape
    # sdypy-ema wants lines k * df from 0; it pads the missing low lines itself with
    # np.arange(0, f[0], df), which for f[0] = 1.6, df = 0.2 gives 9 points, 1.6 twice, and
    # shifts every line by one bin: pad here on the exact grid instead
    f = frf.frequencies_hz
    df = float(f[1] - f[0])
    k0 = int(round(f[0] / df))
    freq = np.concatenate([np.arange(k0) * df, f])
    values = np.concatenate([np.zeros((n_o * n_i, k0), complex),
                             frf.values.reshape(n_o * n_i, n_f)], axis=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = sdypy_ema.Model(frf=values, freq=freq, lower=float(f[0]),
                                upper=float(f[-1]), pol_order_high=40,
                                frf_form="receptance")
        model.get_poles(show_progress=False)
        model.select_closest_poles(approx_hz, f_window=1)
        _, A = model.get_constants(whose_poles="own", FRF_ind="all")
    residues = A.reshape(n_o, n_i, -1)
    shapes = np.stack([np.linalg.svd(residues[:, :, r])[0][:, 0]
                       for r in range(residues.shape[2])], axis=1)
    return np.asarray(model.nat_freq), np.asarray(model.nat_xi), shapes


def main(argv: list[str]) -> int:
    cfg = QUICK if "--quick" in argv else DEFAULT
    rig = Rig.open("plate", backend="sim")
    try:
        period = int(round(cfg["period_s"] * RATE_HZ))
        design = orthogonal_multisine(rig.actuators, period, RATE_HZ, BAND_HZ,
                                      amplitude_v=AMPLITUDE_V, n_periods=cfg["periods"],
                                      n_transient=cfg["transient"], seed=1,
                                      limits_v=rig.limits_v)
        print(f"default test: {design.n_experiments} blocks x {cfg['periods']} x "
              f"{cfg['period_s']:g} s at {RATE_HZ:g} Hz = {design.duration_s:g} s, "
              f"{design.lines.size} lines {BAND_HZ[0]:g}-{BAND_HZ[1]:g} Hz")
        acq, t_acq, _ = timed(lambda: rig.acquire(n_samples=design.n_samples,
                                                  excitation=design.values(),
                                                  sample_rate_hz=RATE_HZ))
        print(f"acquisition (simulated, not in the target): {t_acq:.1f} s ({load()})")
        truth = modal_from_statespace(rig.plant).select(range(N_MODES))
        _, fem = nominal_fem_modes(rig.calibration.path, sensors=rig.sensors,
                                   actuators=rig.actuators)
    finally:
        rig.close()

    frf, t_frf, c_frf = timed(lambda: frf_periodic(acq.actuators, acq.sensors, design,
                                                   output_names=acq.sensor_names))
    analysis, t_id, c_id = timed(lambda: identify_modes(frf, orders=range(1, cfg["orders"] + 1)))
    total = t_frf + t_id
    print(f"labrig FRF 25 x 25: {t_frf:.2f} s (CPU {c_frf:.2f} s); modes: {t_id:.2f} s "
          f"(CPU {c_id:.2f} s); total {total:.2f} s = {total / TARGET_S:.3f} x the "
          f"{TARGET_S:g} s target ({load()})")
    (f_sd, z_sd, shapes_sd), t_sd, c_sd = timed(
        lambda: sdypy_modes(frf, fem.frequencies_hz[:N_MODES]))
    print(f"sdypy-ema on the same FRF: {t_sd:.2f} s (CPU {c_sd:.2f} s); labrig modes / sdypy-ema "
          f"= {t_id / t_sd:.2f} ({load()})")

    modes = analysis.modes
    c = compare_modes(modes, truth)
    by_ref = {int(r): k for k, r in enumerate(c.pairs[:, 1])}
    m_sd = np.diag(mac(shapes_sd, truth.shapes))
    print(f"\n{'mode':>4} {'truth Hz':>9} {'zeta %':>7} | {'labrig df %':>11} {'dzeta %':>8} "
          f"{'MAC':>6} | {'sdypy df %':>10} {'dzeta %':>8} {'MAC':>6}")
    worst = {"labrig": [0.0, 0.0], "sdypy": [0.0, 0.0]}
    for r in range(N_MODES):
        ft, zt = truth.frequencies_hz[r], truth.damping_ratios[r]
        row = f"{r + 1:>4} {ft:9.3f} {100 * zt:7.3f} | "
        if r in by_ref:
            k = by_ref[r]
            df, dz = c.frequency_error_percent[k], c.damping_error_percent[k]
            worst["labrig"] = [max(worst["labrig"][0], abs(df)), max(worst["labrig"][1], abs(dz))]
            row += f"{df:11.4f} {dz:8.2f} {c.paired_mac[k]:6.4f} | "
        else:
            worst["labrig"] = [np.inf, np.inf]
            row += f"{'missed':>11} {'':>8} {'':>6} | "
        df_sd = 100 * (f_sd[r] - ft) / ft
        dz_sd = 100 * (z_sd[r] - zt) / zt
        worst["sdypy"] = [max(worst["sdypy"][0], abs(df_sd)), max(worst["sdypy"][1], abs(dz_sd))]
        row += f"{df_sd:10.4f} {dz_sd:8.2f} {m_sd[r]:6.4f}"
        print(row)
    print(f"\nworst |frequency error| / |damping error| over the first {N_MODES} modes: labrig "
          f"{worst['labrig'][0]:.4f} % / {worst['labrig'][1]:.2f} %, sdypy-ema "
          f"{worst['sdypy'][0]:.4f} % / {worst['sdypy'][1]:.2f} %")
    print(f"labrig found {modes.n_modes} modes in the band, LSFD misfit "
          f"{100 * analysis.fit.relative_error:.2f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
