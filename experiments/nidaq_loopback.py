"""Verify the NI-DAQmx backend on a real device: an analog output wired back into an analog input.

Run once per device, with a wire (or BNC cable) from the output to the input and nothing else
connected to them::

    python experiments/nidaq_loopback.py --device Dev1 --ao ao0 --ai ai0

It writes a known sine and a step in each timing mode (finite, continuous, hardware-timed single
point), reads them back, and checks the amplitude, the delay (phase of the sine, latency of the
step), the late samples of the single-point loop, that the outputs are at 0 V after stop, and that
the DAQmx watchdog drives the output to 0 V when the loop stalls. It prints a pass/fail table and
returns 0 only if every check passed. Without NI hardware it stops with the driver's error.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drivers.base import ChannelSpec, Daq, DriverError, FaultError, Timing, TimingMode
from labrig.analysis import amplitude_at


@dataclass(frozen=True)
class Check:
    """One row of the table: what was measured, against which limit, and whether it passed."""

    mode: str
    name: str
    value: str
    limit: str
    passed: bool


@dataclass(frozen=True)
class Loopback:
    """What the checks drive and read: the wired channels, the rate, the levels."""

    ao: str
    ai: str
    rate_hz: float
    duration_s: float
    amplitude_v: float
    range_v: float
    single_point_hz: float

    @property
    def sine_hz(self) -> float:
        """A sine of 50 samples per period at the buffered rate (delays resolve to 1/50 period)."""
        return self.rate_hz / 50.0


def sine_gain_and_delay(written: np.ndarray, read: np.ndarray, sample_rate_hz: float,
                        frequency_hz: float) -> tuple[float, float]:
    """Gain (read over written amplitude) and delay in samples of the sinusoid at
    ``frequency_hz`` in two equally long records (shape ``(samples,)``).

    Amplitude and phase come from the lock-in of :func:`labrig.analysis.amplitude_at` (a
    single-bin DFT over whole periods); the delay is the phase lag divided by ``2 pi f``, so it is
    known modulo one period. Example: a 2-sample shift of a 50-sample period gives ``(1.0, 2.0)``.
    """
    a_w, ph_w = amplitude_at(written, sample_rate_hz, frequency_hz)
    a_r, ph_r = amplitude_at(read, sample_rate_hz, frequency_hz)
    lag = float(np.angle(np.exp(1j * (ph_w - ph_r))))
    return a_r / a_w, lag / (2 * np.pi * frequency_hz) * sample_rate_hz


def step_latency(read: np.ndarray, step_index: int, level_v: float) -> int | None:
    """Samples from ``step_index`` (where the written step rises to ``level_v``) to the first read
    sample above half of it; ``None`` if it never gets there.

    Example: ``step_latency(np.r_[0, 0, 0, 1, 1], 2, 1.0)`` is 1.
    """
    above = np.flatnonzero(read[step_index:] > level_v / 2)
    return int(above[0]) if above.size else None


def _sine_and_step(n: int, rate_hz: float, frequency_hz: float, amplitude_v: float) -> tuple:
    """A record whose first half is a sine and whose second half is 0 V then a step."""
    half = n // 2
    t = np.arange(half) / rate_hz
    sine = amplitude_v * np.sin(2 * np.pi * frequency_hz * t)
    step_at = half + n // 4
    record = np.zeros(n)
    record[:half] = sine
    record[step_at:] = amplitude_v
    return record, half, step_at


def _checks_of(mode: str, record: np.ndarray, back: np.ndarray, half: int, step_at: int,
               rate_hz: float, frequency_hz: float, amplitude_v: float,
               max_delay: float) -> list[Check]:
    settle = half // 5  # skip the start of the sine, where the wire has not reached steady state
    gain, delay = sine_gain_and_delay(record[settle:half], back[settle:half], rate_hz,
                                      frequency_hz)
    latency = step_latency(back, step_at, amplitude_v)
    return [
        Check(mode, f"sine {frequency_hz:g} Hz gain", f"{gain:.4f}", "1 +- 0.02",
              abs(gain - 1.0) <= 0.02),
        Check(mode, "sine delay (samples)", f"{delay:.2f}", f"0 .. {max_delay:g}",
              -0.25 <= delay <= max_delay),
        Check(mode, "step latency (samples)", "never" if latency is None else str(latency),
              f"0 .. {max_delay:g}", latency is not None and latency <= max_delay),
    ]


def check_finite(daq: Daq, lb: Loopback) -> list[Check]:
    """A finite record (sine, then a step) generated and acquired on one clock."""
    n = int(lb.rate_hz * lb.duration_s)
    record, half, step_at = _sine_and_step(n, lb.rate_hz, lb.sine_hz, lb.amplitude_v)
    ai, ao = _configure(daq, lb, Timing(TimingMode.FINITE, lb.rate_hz, n))
    ao.write(record[:, None])
    daq.start()
    back = ai.read(n)[:, 0]
    daq.stop()
    return _checks_of("finite", record, back, half, step_at, lb.rate_hz, lb.sine_hz,
                      lb.amplitude_v, 2.5)


def check_continuous(daq: Daq, lb: Loopback) -> list[Check]:
    """The same record streamed in blocks, the writes staying ahead of the reads."""
    block = max(1, int(lb.rate_hz * 0.05))
    n = block * max(8, int(lb.rate_hz * lb.duration_s) // block)
    record, half, step_at = _sine_and_step(n, lb.rate_hz, lb.sine_hz, lb.amplitude_v)
    ahead = 4
    ai, ao = _configure(daq, lb, Timing(TimingMode.CONTINUOUS, lb.rate_hz, block * 2 * ahead))
    padded = np.concatenate([record, np.zeros(block * ahead)])
    for k in range(ahead):
        ao.write(padded[k * block:(k + 1) * block, None])
    daq.start()
    back = np.empty(n)
    for k in range(n // block):
        back[k * block:(k + 1) * block] = ai.read(block)[:, 0]
        j = k + ahead
        ao.write(padded[j * block:(j + 1) * block, None])
    daq.stop()
    return _checks_of("continuous", record, back, half, step_at, lb.rate_hz, lb.sine_hz,
                      lb.amplitude_v, 2.5)


def check_single_point(daq: Daq, lb: Loopback) -> list[Check]:
    """A control-loop-like read, write, read... at the single-point rate; counts late samples."""
    rate = lb.single_point_hz
    n = int(rate * lb.duration_s)
    frequency = rate / 20.0  # 20 samples per period: whole periods even in a short record
    record, half, step_at = _sine_and_step(n, rate, frequency, lb.amplitude_v)
    ai, ao = _configure(daq, lb, Timing(TimingMode.SINGLE_POINT, rate))
    back = np.empty(n)
    u = np.zeros(1)
    daq.start()
    for k in range(n):
        back[k] = ai.read_sample()[0]
        u[0] = record[k]
        ao.write_sample(u)
    late = daq.late_samples
    daq.stop()
    rows = _checks_of("single point", record, back, half, step_at, rate, frequency,
                      lb.amplitude_v, 3.5)
    rows.append(Check("single point", "late samples", f"{late} of {n}", "<= 1 %",
                      late <= 0.01 * n))
    return rows


def check_zero_after_stop(daq: Daq, lb: Loopback) -> list[Check]:
    """Drive the output to the test level, stop, then read what the output holds."""
    ai, ao = _configure(daq, lb, Timing(TimingMode.SINGLE_POINT, lb.single_point_hz))
    daq.start()
    level = np.array([lb.amplitude_v])
    for _ in range(20):
        ai.read_sample()
        ao.write_sample(level)
    before = float(np.mean([ai.read_sample()[0] for _ in range(5)]))
    daq.stop()
    after = _hold_level(daq, lb)
    return [
        Check("stop", "output at level before stop (V)", f"{before:.3f}",
              f"{lb.amplitude_v:g} +- 5 %", abs(before - lb.amplitude_v) <= 0.05 * lb.amplitude_v),
        Check("stop", "output after stop (V)", f"{after:.4f}", "|v| <= 0.02",
              abs(after) <= 0.02),
    ]


def check_watchdog(daq: Daq, lb: Loopback, timeout_s: float,
                   sleep: Callable[[float], None] = time.sleep) -> list[Check]:
    """Stall a single-point loop for three watchdog timeouts and read the output back."""
    ai, ao = _configure(daq, lb, Timing(TimingMode.SINGLE_POINT, lb.single_point_hz))
    daq.start()
    level = np.array([lb.amplitude_v])
    for _ in range(20):
        ai.read_sample()
        ao.write_sample(level)
    sleep(3 * timeout_s)  # the loop stalls: nothing feeds the watchdog
    expired = bool(getattr(daq, "watchdog_expired", False))
    rows = [Check("watchdog", "watchdog expired after the stall", str(expired), "True", expired)]
    try:
        stalled = float(np.mean([ai.read_sample()[0] for _ in range(5)]))
        rows.append(Check("watchdog", "output during the stall (V)", f"{stalled:.4f}",
                          "|v| <= 0.02", abs(stalled) <= 0.02))
    except FaultError as exc:
        rows.append(Check("watchdog", "output during the stall (V)",
                          f"unread: {str(exc).splitlines()[0]}", "|v| <= 0.02", False))
    try:
        daq.stop()
    except DriverError as exc:
        rows.append(Check("watchdog", "stop after the expiry", str(exc).splitlines()[0],
                          "no error", False))
    after = _hold_level(daq, lb)
    rows.append(Check("watchdog", "output after stop (V)", f"{after:.4f}", "|v| <= 0.02",
                      abs(after) <= 0.02))
    return rows


def _configure(daq: Daq, lb: Loopback, timing: Timing):
    span = (-lb.range_v, lb.range_v)
    return daq.configure(timing, {"loop_in": ChannelSpec(lb.ai, span)},
                         {"loop_out": ChannelSpec(lb.ao, span)})


def _hold_level(daq: Daq, lb: Loopback) -> float:
    n = max(10, int(lb.rate_hz * 0.01))
    ai, _ = daq.configure(Timing(TimingMode.FINITE, lb.rate_hz, n),
                          {"loop_in": ChannelSpec(lb.ai, (-lb.range_v, lb.range_v))}, {})
    daq.start()
    level = float(np.mean(ai.read(n)))
    daq.stop()
    return level


def format_table(checks: list[Check]) -> str:
    """The checks as a plain-text table, one row each, and a last line with the verdict.

    Example: ``print(format_table([Check("finite", "gain", "1.0", "1 +- 0.02", True)]))``.
    """
    head = ("mode", "check", "measured", "limit", "result")
    rows = [(c.mode, c.name, c.value, c.limit, "PASS" if c.passed else "FAIL") for c in checks]
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
    lines = ["  ".join(cell.ljust(w) for cell, w in zip(r, widths, strict=True)).rstrip()
             for r in [head, *rows]]
    lines.insert(1, "  ".join("-" * w for w in widths))
    failed = sum(not c.passed for c in checks)
    lines.append(f"{len(checks) - failed} of {len(checks)} checks passed"
                 + ("" if failed else ": the nidaq backend works on this device"))
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nidaq_loopback",
        description="Verify drivers.nidaq on a real device with an output wired to an input.")
    parser.add_argument("--device", required=True, help="DAQmx device name, e.g. Dev1")
    parser.add_argument("--ao", required=True, help="analog output wired to the input, e.g. ao0")
    parser.add_argument("--ai", required=True, help="analog input it is wired to, e.g. ai0")
    parser.add_argument("--terminal", default="rse",
                        help="input terminal configuration: rse, nrse, diff, pseudo_diff, default")
    parser.add_argument("--rate-hz", type=float, default=10e3,
                        help="buffered sample rate (default 10000)")
    parser.add_argument("--single-point-hz", type=float, default=1e3,
                        help="hardware-timed single-point loop rate (default 1000)")
    parser.add_argument("--duration-s", type=float, default=1.0,
                        help="length of each record (default 1 s)")
    parser.add_argument("--amplitude-v", type=float, default=1.0,
                        help="sine amplitude and step height in volts (default 1)")
    parser.add_argument("--range-v", type=float, default=10.0,
                        help="input and output range +-V (default 10)")
    parser.add_argument("--watchdog-timeout-s", type=float, default=0.1,
                        help="DAQmx watchdog timeout (default 0.1 s)")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run every check on the device named in ``argv``; 0 if all passed, 1 if one failed, 2 if
    the device could not be used (the error is printed, without a traceback)."""
    args = build_parser().parse_args(argv)
    from drivers.nidaq import open_daq

    if not (0 < args.amplitude_v < args.range_v):
        print("nidaq_loopback: error: --amplitude-v must be positive and below --range-v",
              file=sys.stderr)
        return 2
    lb = Loopback(ao=args.ao, ai=args.ai, rate_hz=args.rate_hz, duration_s=args.duration_s,
                  amplitude_v=args.amplitude_v, range_v=args.range_v,
                  single_point_hz=args.single_point_hz)
    settings = {"device": args.device, "terminal_config": args.terminal,
                "watchdog_timeout_s": args.watchdog_timeout_s}
    try:
        daq = open_daq(settings)
    except (DriverError, ValueError, TypeError) as exc:
        print(f"nidaq_loopback: error: {exc}", file=sys.stderr)
        return 2
    steps = [
        ("finite", lambda: check_finite(daq, lb)),
        ("continuous", lambda: check_continuous(daq, lb)),
        ("single point", lambda: check_single_point(daq, lb)),
        ("stop", lambda: check_zero_after_stop(daq, lb)),
        ("watchdog", lambda: check_watchdog(daq, lb, args.watchdog_timeout_s)),
    ]
    checks: list[Check] = []
    with daq:
        for mode, step in steps:
            try:
                checks += step()
            except (DriverError, ValueError) as exc:
                checks.append(Check(mode, "ran without a driver error", str(exc).splitlines()[0],
                                    "no error", False))
                try:
                    daq.stop()
                except DriverError as again:
                    checks.append(Check(mode, "stop after the error",
                                        str(again).splitlines()[0], "no error", False))
    print(format_table(checks))
    return 0 if all(c.passed for c in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
