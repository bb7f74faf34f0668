"""Resonance frequencies of the beam from a periodic chirp on Act2, against the plant's modes.

Drives a logarithmic chirp (default 3 to 800 Hz, 20 V, period 10 s) repeated three times on the
disturbance actuator Act2 and records the sensor. The first period is dropped (transient), the
others are averaged, and the frequency response sensor/Act2 is the ratio of the DFTs of one period
of output and input: with a periodic input it has no leakage, at the bins ``k / period`` (Pintelon
& Schoukens 2012, "System Identification: A Frequency Domain Approach", sec. 2.4). Each resonance
is a peak of the magnitude narrower than 10 % of its frequency at -3 dB (a local maximum between
two anti-resonances is broad and is rejected); its frequency is refined by a parabola through the
log magnitude (Smith 2011, "Spectral Audio Signal Processing", quadratic interpolation of spectral
peaks) and its damping estimated from the half-power width. The table compares them with the
natural frequencies of the simulated plant (on hardware, of a model given by --model).

The run is recorded by :class:`labrig.experiment.Experiment` in ``<out>/<run id>/``: the parameters,
the streams, the resonance table (``/results/arrays/resonances``: measured Hz, damping ratio, model
Hz, error %), the FRF, the model's modes, metrics (headline: the number of modes found) and the
figure ``modes.png`` next to the run file.

Run: ``labrig run beam-modes [--period S] [--periods N] [--out runs] [--live save|spawn|serve|off]
[--figure copy.png]``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import numpy as np
import scipy.signal

from labrig.errors import LabrigError
from labrig.experiment import Experiment, add_run_arguments
from labrig.progress import Progress
from labrig.rig import Rig

#: The figure's file name in the run folder.
FIGURE = "modes.png"


def resonances(freq_hz: np.ndarray, frf: np.ndarray, band_hz: tuple[float, float],
               max_width: float = 0.1) -> list[tuple[float, float]]:
    """``(frequency_hz, damping_ratio)`` of each resonance peak of ``|frf|`` in ``band_hz``.

    A peak counts when it stands above the band's median magnitude and its -3 dB width is below
    ``max_width`` times its frequency; the frequency
    comes from a parabola through the log magnitude at the peak and its neighbours, the damping
    ratio from the half-power width (``zeta = width / (2 f)``).

    Example:
        >>> f = np.linspace(1, 100, 991)
        >>> h = 1 / (50.0**2 - f**2 + 2j * 0.01 * 50.0 * f)
        >>> [(round(fr, 1), round(z, 3)) for fr, z in resonances(f, h, (10, 90))]
        [(50.0, 0.01)]
    """
    mag_db = 20 * np.log10(np.abs(frf) + 1e-300)
    inside = np.flatnonzero((freq_hz >= band_hz[0]) & (freq_hz <= band_hz[1]))
    if inside.size < 3:
        return []
    lo, hi = inside[0], inside[-1] + 1
    idx, _ = scipy.signal.find_peaks(mag_db[lo:hi])
    floor_db = np.median(mag_db[lo:hi])
    df = freq_hz[1] - freq_hz[0]
    out = []
    for i in idx + lo:
        if mag_db[i] <= floor_db:  # noise inside an anti-resonance, not a mode
            continue
        level = mag_db[i] - 3.0
        left, right = i, i
        while left > 0 and mag_db[left] > level:
            left -= 1
        while right < len(mag_db) - 1 and mag_db[right] > level:
            right += 1
        width = _crossing(freq_hz, mag_db, right, level) - _crossing(freq_hz, mag_db, left, level)
        if width > max_width * freq_hz[i]:
            continue
        a, b, c = mag_db[i - 1], mag_db[i], mag_db[i + 1]
        curvature = a - 2 * b + c
        f_peak = freq_hz[i] + (0.5 * (a - c) / curvature * df if curvature else 0.0)
        out.append((float(f_peak), float(width / (2 * f_peak))))
    return out


def _crossing(freq_hz: np.ndarray, mag_db: np.ndarray, j: int, level: float) -> float:
    """Frequency where the magnitude crosses ``level`` between bin ``j`` and its inner neighbour."""
    k = j + 1 if mag_db[j + 1 if j + 1 < len(mag_db) else j] > mag_db[j] else j - 1
    if not 0 <= k < len(mag_db) or mag_db[k] == mag_db[j]:
        return float(freq_hz[j])
    frac = (level - mag_db[j]) / (mag_db[k] - mag_db[j])
    return float(freq_hz[j] + frac * (freq_hz[k] - freq_hz[j]))


def model_modes(plant, band_hz: tuple[float, float]) -> np.ndarray:
    """Natural frequencies (Hz) of the oscillatory poles of ``plant`` inside ``band_hz``."""
    poles = np.asarray(plant.poles())
    f = np.sort(np.abs(poles[poles.imag > 0]) / (2 * np.pi))
    return f[(f >= band_hz[0]) & (f <= band_hz[1])]


def periodic_frf(u: np.ndarray, y: np.ndarray, period: int, rate_hz: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """FRF ``Y/U`` of the average of all periods but the first; returns ``(freq_hz, frf)``."""
    n_periods = len(u) // period
    u_avg = u[period:n_periods * period].reshape(n_periods - 1, period).mean(axis=0)
    y_avg = y[period:n_periods * period].reshape(n_periods - 1, period).mean(axis=0)
    u_f, y_f = np.fft.rfft(u_avg), np.fft.rfft(y_avg)
    freq = np.fft.rfftfreq(period, 1 / rate_hz)
    return freq[1:], y_f[1:] / u_f[1:]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="labrig run beam-modes",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--rig", default="beam", help="rig name or calibration file (beam)")
    parser.add_argument("--backend", default=None, help="override the DAQ backend (e.g. sim)")
    parser.add_argument("--period", type=float, default=10.0,
                        help="chirp period, s (10; the frequency resolution is 1 / period)")
    parser.add_argument("--periods", type=int, default=3, help="periods, the first dropped (3)")
    parser.add_argument("--amplitude", type=float, default=20.0, help="chirp amplitude, V (20)")
    parser.add_argument("--f0", type=float, default=3.0, help="start frequency, Hz (3)")
    parser.add_argument("--f1", type=float, default=800.0, help="end frequency, Hz (800)")
    parser.add_argument("--model", default=None,
                        help="model file to compare with on hardware (file.h5 or file.h5:/group)")
    parser.add_argument("--figure", default=None,
                        help=f"also write the figure (always in the run folder as {FIGURE}) "
                             "to this PNG")
    add_run_arguments(parser)
    args = parser.parse_args(argv)
    if not (0 < args.f0 < args.f1) or args.period <= 0 or args.periods < 2:
        parser.error("need 0 < --f0 < --f1, --period > 0 and --periods >= 2")
    model = None
    if args.model:
        from labrig.modelfile import load_statespace

        model = load_statespace(args.model)  # a bad reference fails before a run file exists

    with Rig.open(args.rig, backend=args.backend) as rig:
        if "act2" not in rig.actuators or "sensor" not in rig.sensors:
            raise LabrigError(f"{rig.calibration_path}: rig {rig.name!r} has no actuator 'act2' "
                              "or no sensor 'sensor' (beam-modes drives act2, reads sensor)")
        rate = rig.sample_rate_hz
        if args.f1 >= rate / 2:
            parser.error(f"--f1 must stay below the Nyquist frequency {rate / 2:g} Hz")
        period = int(round(args.period * rate))
        band = (args.f0 * 1.5, args.f1 / 1.5)
        plant_source = rig.calibration.plant.source if rig.plant is not None else "hardware"
        params = {"period_s": args.period, "periods": args.periods, "amplitude_v": args.amplitude,
                  "f0_hz": args.f0, "f1_hz": args.f1, "band_hz": list(band),
                  "sample_rate_hz": rate, "actuator": "act2", "sensor": "sensor",
                  "plant_source": plant_source, "model": args.model or ""}
        t = np.arange(period) / rate
        one = args.amplitude * scipy.signal.chirp(t, args.f0, t[-1], args.f1, method="logarithmic")
        with Experiment("beam-modes", rig=rig, params=params, out=args.out,
                        live=args.live) as run:
            acq = rig.acquire(n_samples=period * args.periods,
                              excitation={"act2": np.tile(one, args.periods)},
                              progress=Progress("beam-modes: acquiring", quiet=args.quiet))
            plant = model if model is not None else rig.measured_plant
            f, frf = periodic_frf(acq.actuator("act2"), acq.sensor("sensor"), period, rate)
            found = resonances(f, frf, band)
            expected = model_modes(plant, band) if plant is not None else np.array([])
            table, missed = mode_table(found, expected)
            _record(run, f, frf, table, missed, expected)
            _figure(run.folder / FIGURE, f, frf, table[:, 0], expected, band)
            if args.figure:
                shutil.copyfile(run.folder / FIGURE, args.figure)

    print(f"beam-modes: periodic chirp {args.f0:g}-{args.f1:g} Hz, {args.amplitude:g} V on act2, "
          f"{args.periods} x {args.period:g} s at {rate:g} Hz; resolution {f[1] - f[0]:.3f} Hz")
    print(f"{'mode':>4}  {'measured Hz':>12}  {'damping %':>9}  {'model Hz':>10}  {'error %':>8}")
    for i, (fm, zeta, fe, err) in enumerate(table, 1):
        if np.isnan(fe):
            print(f"{i:>4}  {fm:12.3f}  {100 * zeta:9.2f}  {'-':>10}  {'-':>8}")
        else:
            print(f"{i:>4}  {fm:12.3f}  {100 * zeta:9.2f}  {fe:10.3f}  {err:8.2f}")
    for fe in missed:
        print(f"   -  {'not found':>12}  {'-':>9}  {fe:10.3f}  {'-':>8}")
    print(f"run {run.id}: {run.path}")
    print(f"figure: {run.folder / FIGURE}" + (f" (and {args.figure})" if args.figure else ""))
    return 0


def mode_table(found: list[tuple[float, float]], expected: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """The resonances against the model: rows ``(measured_hz, damping_ratio, model_hz,
    error_percent)``, shape ``(found, 4)`` (nan model columns without a model), and the model
    frequencies no resonance lies within 2 % of, shape ``(missed,)``.

    Example:
        >>> rows, missed = mode_table([(10.1, 0.01)], np.array([10.0, 50.0]))
        >>> rows.round(2).tolist(), missed.tolist()
        ([[10.1, 0.01, 10.0, 1.0]], [50.0])
    """
    rows = np.full((len(found), 4), np.nan)
    for i, (fm, zeta) in enumerate(found):
        rows[i, :2] = fm, zeta
        if expected.size:
            fe = expected[int(np.argmin(np.abs(expected - fm)))]
            rows[i, 2:] = fe, 100 * (fm - fe) / fe
    peaks = rows[:, 0]
    missed = [fe for fe in expected if not peaks.size or np.min(np.abs(peaks - fe)) > 0.02 * fe]
    return rows, np.array(missed, dtype=float)


def _record(run: Experiment, f: np.ndarray, frf: np.ndarray, table: np.ndarray,
            missed: np.ndarray, expected: np.ndarray) -> None:
    """The results in the run file: the resonance table, the FRF, the model modes, metrics."""
    run.save_array("resonances", table,
                   columns=["measured_hz", "damping_ratio", "model_hz", "error_percent"],
                   units=["Hz", "1", "Hz", "%"])
    run.save_array("frf_frequencies_hz", f, unit="Hz")
    run.save_array("frf", frf, unit="V/V", description="sensor / act2, complex")
    run.save_array("model_modes_hz", expected, unit="Hz")
    run.save_array("model_modes_missed_hz", missed, unit="Hz")
    run.metric("resolution_hz", float(f[1] - f[0]), "Hz")
    run.metric("modes_missed", int(missed.size), "1")
    if expected.size and table.size:
        run.metric("max_abs_error_percent", float(np.nanmax(np.abs(table[:, 3]))), "%")
    run.event("resonances", ", ".join(f"{fm:.3f} Hz" for fm in table[:, 0]) or "none found")
    run.headline("modes_found", int(table.shape[0]), "1")


def _figure(path: Path, f: np.ndarray, frf: np.ndarray, found: np.ndarray, expected: np.ndarray,
            band: tuple[float, float]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4))
    keep = (f >= band[0]) & (f <= band[1])
    mag = 20 * np.log10(np.abs(frf))
    ax.semilogx(f[keep], mag[keep], label="measured sensor / act2")
    for fe in expected:
        ax.axvline(fe, color="0.6", ls="--", lw=0.8)
    ax.plot(found, np.interp(found, f, mag), "rv", label="resonances found")
    ax.set_xlabel("frequency (Hz); dashed: model modes")
    ax.set_ylabel("|sensor / act2| (dB, V/V)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
