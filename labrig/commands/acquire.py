"""``labrig acquire RIG --duration S``: an acquisition in block mode, with a per-channel summary.

The acquisition itself is :func:`acquisition`, which takes an opened rig; the command wraps it in
an :class:`labrig.experiment.Experiment`, so every acquisition is recorded as a run (``--out``,
``--live``).
"""

from __future__ import annotations

import argparse
import secrets
import sys

import numpy as np

from labrig.errors import LabrigError
from labrig.experiment import Experiment
from labrig.live import LIVE_MODES
from labrig.progress import Progress
from labrig.rig import Acquisition, Rig

EXCITE_HELP = ("drive an actuator (V at the patch), repeatable: ACT:sine:AMPLITUDE:FREQ_HZ, "
               "ACT:chirp:AMPLITUDE:F0_HZ:F1_HZ, ACT:noise:RMS[:SEED], ACT:dc:VOLTS")


def excitation_signal(spec: str, n: int, rate_hz: float) -> tuple[str, np.ndarray]:
    """Parse one ``--excite`` spec into the actuator's name and its samples.

    Parameters
    ----------
    spec
        ``ACT:sine:AMPLITUDE:FREQ_HZ``, ``ACT:chirp:AMPLITUDE:F0_HZ:F1_HZ`` (logarithmic),
        ``ACT:noise:RMS[:SEED]`` or ``ACT:dc:VOLTS`` (V at the patch, Hz).
    n
        Number of samples.
    rate_hz
        Sample rate, Hz.

    Returns
    -------
    tuple of (str, numpy.ndarray)
        The actuator's name and ``n`` samples, V at the patch.

    Raises
    ------
    labrig.errors.LabrigError
        The spec is malformed; the message quotes it and says what was expected.

    Examples
    --------
    >>> name, x = excitation_signal("act2:sine:20:80", 5000, 5000.0)
    >>> name, round(float(x.max()), 1)
    ('act2', 20.0)
    >>> excitation_signal("act2:square:20", 10, 5000.0)
    Traceback (most recent call last):
    ...
    labrig.errors.LabrigError: --excite 'act2:square:20': kind must be one of sine, chirp, noise, dc
    """
    parts = spec.split(":")
    if len(parts) < 3:
        raise LabrigError(f"--excite {spec!r}: expected ACT:KIND:VALUES ({EXCITE_HELP})")
    name, kind, raw = parts[0], parts[1], parts[2:]
    try:
        values = [float(v) for v in raw]
    except ValueError:
        raise LabrigError(f"--excite {spec!r}: the values after the kind must be numbers") from None
    t = np.arange(n) / rate_hz
    wanted = {"sine": (2,), "chirp": (3,), "noise": (1, 2), "dc": (1,)}
    if kind not in wanted:
        raise LabrigError(f"--excite {spec!r}: kind must be one of {', '.join(wanted)}")
    if len(values) not in wanted[kind]:
        raise LabrigError(f"--excite {spec!r}: {kind} takes {' or '.join(map(str, wanted[kind]))} "
                          f"numbers ({EXCITE_HELP})")
    if kind == "sine":
        return name, values[0] * np.sin(2 * np.pi * values[1] * t)
    if kind == "chirp":
        import scipy.signal

        if not 0 < values[1] < values[2] < rate_hz / 2:
            raise LabrigError(f"--excite {spec!r}: need 0 < F0 < F1 < {rate_hz / 2:g} Hz")
        return name, values[0] * scipy.signal.chirp(t, values[1], t[-1] if n > 1 else 1.0,
                                                    values[2], method="logarithmic")
    if kind == "noise":
        seed = int(values[1]) if len(values) > 1 else None
        return name, values[0] * np.random.default_rng(seed).standard_normal(n)
    return name, np.full(n, values[0])


def acquisition(rig: Rig, duration_s: float, *, rate_hz: float | None = None,
                paced: bool = False, excite: list[str] | tuple[str, ...] = (),
                progress: bool = True) -> Acquisition:
    """The acquisition of ``labrig acquire`` on an opened rig.

    Parameters
    ----------
    rig
        An opened rig.
    duration_s
        Length, s.
    rate_hz
        Sample rate, Hz (default: the rig's).
    paced
        Follow the wall clock.
    excite
        ``--excite`` specs (see :func:`excitation_signal`); specs for one actuator add up.
    progress
        Report progress on stderr (see :class:`labrig.progress.Progress`).

    Returns
    -------
    labrig.rig.Acquisition
        Every sensor and actuator, in their units.

    Raises
    ------
    labrig.errors.LabrigError
        A bad duration or spec, or an actuator the rig does not have.

    Examples
    --------
    >>> with Rig.open("beam") as rig:
    ...     acq = acquisition(rig, 0.2, excite=["act2:dc:5"], progress=False)
    >>> acq.sensors.shape, float(acq.actuator("act2").max())
    ((1000, 1), 5.0)
    """
    rate = float(rate_hz or rig.sample_rate_hz)
    if not duration_s > 0:
        raise LabrigError(f"--duration must be a positive number of seconds, got {duration_s}")
    n = int(round(duration_s * rate))
    excitation: dict[str, np.ndarray] = {}
    for spec in excite:
        name, signal = excitation_signal(spec, n, rate)
        if name not in rig.actuators:
            raise LabrigError(f"--excite {spec!r}: {name!r} is not an actuator of rig "
                              f"{rig.name!r} ({', '.join(rig.actuators)})")
        excitation[name] = excitation.get(name, 0.0) + signal
    with Progress(f"acquire {rig.name}:", rate_hz=rate, quiet=not progress) as report:
        return rig.acquire(n_samples=n, sample_rate_hz=rate, paced=paced, excitation=excitation,
                           progress=report)


def format_summary(rig: Rig, acq: Acquisition) -> str:
    """The per-channel summary printed by ``labrig acquire``."""
    n = acq.sensors.shape[0]
    lines = [f"{rig.name}: {n / acq.sample_rate_hz:.3f} s at {acq.sample_rate_hz:g} Hz "
             f"({n} samples), backend {rig.backend}, {sum(acq.clamped.values())} clamped, "
             f"{acq.late_samples} late",
             f"{'channel':<10} {'kind':<9} {'unit':<5} {'mean':>11} {'rms':>11} {'min':>11} "
             f"{'max':>11} {'clamped':>8}"]
    for row in acq.summary():
        clamped = "" if row["clamped"] is None else str(row["clamped"])
        lines.append(f"{row['name']:<10} {row['kind']:<9} {row['unit']:<5} {row['mean']:11.4g} "
                     f"{row['rms']:11.4g} {row['min']:11.4g} {row['max']:11.4g} {clamped:>8}")
    return "\n".join(lines)


def seeded_specs(specs: list[str] | tuple[str, ...]) -> tuple[list[str], dict[str, int]]:
    """``--excite`` specs with a seed added to every unseeded ``noise`` spec.

    Parameters
    ----------
    specs
        ``--excite`` specs.

    Returns
    -------
    tuple of (list of str, dict)
        The specs, each ``noise`` spec with its seed, and the seeds by name (``excite_<ACT>``),
        which the run file records so the excitation can be repeated.

    Examples
    --------
    >>> seeded_specs(["act2:noise:3:7", "act1:dc:1"])
    (['act2:noise:3:7', 'act1:dc:1'], {'excite_act2': 7})
    >>> specs, seeds = seeded_specs(["act2:noise:3"])
    >>> specs[0] == f"act2:noise:3:{seeds['excite_act2']}"
    True
    """
    out, seeds = [], {}
    for spec in specs:
        parts = spec.split(":")
        if len(parts) >= 2 and parts[1] == "noise":
            if len(parts) == 3:
                parts.append(str(secrets.randbits(32)))
                spec = ":".join(parts)
            if len(parts) == 4:
                seeds[f"excite_{parts[0]}"] = int(float(parts[3]))
        out.append(spec)
    return out, seeds


def check_excite(rig: Rig, specs: list[str], rate_hz: float) -> None:
    """Refuse bad ``--excite`` specs before the run starts (so no run file records a typo).

    Parameters
    ----------
    rig
        The opened rig.
    specs
        ``--excite`` specs.
    rate_hz
        The acquisition's sample rate, Hz.

    Raises
    ------
    labrig.errors.LabrigError
        A spec is malformed or names an actuator the rig does not have.
    """
    for spec in specs:
        name, _ = excitation_signal(spec, 2, rate_hz)
        if name not in rig.actuators:
            raise LabrigError(f"--excite {spec!r}: {name!r} is not an actuator of rig "
                              f"{rig.name!r} ({', '.join(rig.actuators)})")


def run(args: argparse.Namespace) -> int:
    """Acquire, record the run and print the summary (``labrig acquire``); returns 0."""
    with Rig.open(args.rig, backend=args.backend) as rig:
        if args.paced and rig.engine != "inprocess":
            rig.worker()  # launch it now: its start overlaps the run file's set-up
        rate = float(args.rate or rig.sample_rate_hz)
        if not args.duration > 0:
            raise LabrigError(f"--duration must be a positive number of seconds, "
                              f"got {args.duration}")
        specs, seeds = seeded_specs(args.excite or ())
        check_excite(rig, specs, rate)
        params = {"rig": rig.name, "backend": rig.backend, "duration_s": args.duration,
                  "rate_hz": rate, "paced": args.paced, "excite": specs}
        with Experiment(f"acquire-{rig.name}", rig=rig, params=params, out=args.out,
                        live=args.live, seeds=seeds) as exp:
            if exp.live_sink is not None and exp.live_sink.viewer_url:
                print(f"live view: {exp.live_sink.viewer_url}", file=sys.stderr)
            acq = acquisition(rig, args.duration, rate_hz=rate, paced=args.paced,
                              excite=specs, progress=not args.quiet)
            sensor = rig.sensors[0]
            exp.headline(f"rms_{sensor}", float(np.sqrt(np.mean(acq.sensor(sensor) ** 2))),
                         rig.sensor_units[0])
        print(format_summary(rig, acq))
        print(f"run {exp.id}: {exp.path}")
        if exp.live_sink is not None:
            print(f"recording: {exp.rrd_path} (open it with: rerun {exp.rrd_path})")
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``labrig acquire`` to the ``labrig`` parser's sub-commands."""
    parser = subparsers.add_parser(
        "acquire", help="acquire every sensor of a rig for a while",
        description="Acquire every sensor of RIG (a rig name such as 'beam', or a calibration "
                    "file) in block mode, optionally driving actuators, and print a per-channel "
                    "summary. Outputs are zeroed and amplifiers disabled at the end, and the run "
                    "stops on a sensor over-range or an amplifier fault. The run is recorded in "
                    "DIR/<run id>/run.h5 (see 'labrig runs' and 'labrig show'), with its Rerun "
                    "recording run.rrd.")
    parser.add_argument("rig", metavar="RIG", help="rig name or calibration file")
    parser.add_argument("--duration", type=float, required=True, metavar="S",
                        help="length of the acquisition, s")
    parser.add_argument("--rate", type=float, default=None, metavar="HZ",
                        help="sample rate, Hz (default: the calibration's)")
    parser.add_argument("--paced", action="store_true",
                        help="pace the simulator to the wall clock (late samples are counted)")
    parser.add_argument("--backend", default=None,
                        help="override the calibration's DAQ backend (e.g. sim)")
    parser.add_argument("--excite", action="append", metavar="SPEC", help=EXCITE_HELP)
    parser.add_argument("--quiet", action="store_true",
                        help="no progress (by default a live line on a terminal, a line every "
                             "10 %% or 5 s otherwise)")
    parser.add_argument("--out", default="runs", metavar="DIR",
                        help="folder of runs; the run goes to DIR/<run id>/ (default: %(default)s)")
    parser.add_argument("--live", choices=LIVE_MODES, default="save",
                        help="live view: save an .rrd next to the run file (default), spawn the "
                             "Rerun viewer, serve the web viewer on 127.0.0.1, or off")
    parser.set_defaults(func=run)
