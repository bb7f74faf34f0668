"""``labrig show RUN``: one run's metadata, streams (shapes and per-channel summary), events and
results, and the summary of the run's CAN bus traffic log when one lies next to the run file
(``run.can.blf`` or ``run.can.asc``: frames per identifier, error frames, bus load). RUN is a run
file, a run folder, or a run id (or its unique prefix) in the folder of runs; a ``*.can.blf`` /
``*.can.asc`` file is summarised on its own. Works on a live run (the file is opened in SWMR read
mode); a run that has just started, whose file its writer is still laying out, is read again for
up to ``--wait`` seconds before ``labrig show`` says it is not ready."""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from labrig.commands.runs import DEFAULT_FOLDER, format_duration, table
from labrig.errors import LabrigError
from labrig.store import RunFile, Stream, iter_run_files, open_run, read_run

SUMMARY_ROWS = 1 << 20
#: Traffic-log formats, in the order they are looked for next to a run file.
TRAFFIC_FORMATS = ("blf", "asc")
#: The bitrate assumed for a log's bus load when neither --bitrate nor the calibration gives one.
DEFAULT_BITRATE_BPS = 1_000_000
#: How long ``labrig show`` reads a live run file again while its writer is not ready (s).
DEFAULT_WAIT_S = 2.0


def resolve_run(run: str, folder: str | Path = DEFAULT_FOLDER) -> Path:
    """The run file named by ``run``.

    Parameters
    ----------
    run
        A run file, a run folder, or a run id (or a unique prefix of one) in ``folder``.
    folder
        The folder of runs the id is looked up in.

    Returns
    -------
    pathlib.Path
        The run file.

    Raises
    ------
    labrig.errors.LabrigError
        No such file or id, or a prefix matching several runs (some are named).

    Examples
    --------
    >>> import tempfile
    >>> from labrig.store import RunWriter
    >>> folder = Path(tempfile.mkdtemp())
    >>> with RunWriter(folder / "20261212T050102Z-3fa9c1" / "run.h5",
    ...                {"experiment": "demo", "run_id": "20261212T050102Z-3fa9c1"}):
    ...     pass
    >>> resolve_run("20261212T0501", folder).parent.name
    '20261212T050102Z-3fa9c1'
    """
    path = Path(run)
    if path.is_file():
        return path
    if path.is_dir() and (path / "run.h5").is_file():
        return path / "run.h5"
    base = Path(folder)
    if not base.is_dir():
        raise LabrigError(f"{run}: no such run file, and no folder of runs {base} to look in")
    candidates = [p for p in iter_run_files(base)
                  if (p.parent.name if p.name == "run.h5" else p.stem).startswith(run)]
    exact = [p for p in candidates if (p.parent.name if p.name == "run.h5" else p.stem) == run]
    if exact:
        return exact[0]
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        raise LabrigError(f"{run}: no such run file or run id in {base}")
    names = ", ".join(p.parent.name if p.name == "run.h5" else p.stem for p in candidates[:5])
    raise LabrigError(f"{run}: ambiguous run id in {base} (matches {names}"
                      f"{', ...' if len(candidates) > 5 else ''})")


def stream_summary(stream: Stream) -> list[dict[str, str]]:
    """Per channel: unit, mean, RMS, min, max, computed over the whole stream in slices.

    Parameters
    ----------
    stream
        A stream of a run file (read ``SUMMARY_ROWS`` rows at a time).

    Returns
    -------
    list of dict
        One row per channel, keys ``channel``, ``unit``, ``mean``, ``rms``, ``min``, ``max``
        (formatted numbers; empty for an empty stream).
    """
    n, k = stream.shape
    total = np.zeros(k)
    squares = np.zeros(k)
    low = np.full(k, np.inf)
    high = np.full(k, -np.inf)
    for start in range(0, n, SUMMARY_ROWS):
        part = stream.rows(start, min(n, start + SUMMARY_ROWS))
        total += part.sum(axis=0)
        squares += np.square(part).sum(axis=0)
        low = np.minimum(low, part.min(axis=0))
        high = np.maximum(high, part.max(axis=0))
    rows = []
    for j, (channel, unit) in enumerate(zip(stream.channels, stream.units, strict=True)):
        if n == 0:
            values = ["", "", "", ""]
        else:
            values = [f"{total[j] / n:.4g}", f"{np.sqrt(squares[j] / n):.4g}",
                      f"{low[j]:.4g}", f"{high[j]:.4g}"]
        rows.append(dict(zip(["channel", "unit", "mean", "rms", "min", "max"],
                             [channel, unit, *values], strict=True)))
    return rows


def lateness_line(lateness: dict[str, Any]) -> str:
    """The lateness line of a stream: late ticks, p50 / p99 / max, where the ticks ran.

    Example:
        >>> print(lateness_line({"ticks": 1000, "late": 1, "p50_s": 2e-5, "p99_s": 5e-5,
        ...                      "max_s": 3e-4, "period_s": 2e-4, "worker": {}}))
        ... # doctest: +NORMALIZE_WHITESPACE
        lateness: 1 of 1000 ticks late (0.100 %), p50 20 us, p99 50 us, max 300 us
        (period 200 us); in-process
    """
    ticks = int(lateness.get("ticks", 0))
    late = int(lateness.get("late", 0))
    pct = 100.0 * late / ticks if ticks else 0.0
    worker = lateness.get("worker") or {}
    where = "in-process"
    if worker:
        where = (f"worker pid {worker.get('pid')}, {worker.get('policy')} priority "
                 f"{worker.get('priority')}, nice {worker.get('nice')}, CPUs "
                 f"{','.join(str(c) for c in worker.get('affinity', []))}")
    period = float(lateness["period_s"])
    after = float(lateness.get("late_after_s") or period)
    beyond = f", late beyond {after * 1e3:g} ms" if abs(after - period) > 1e-3 * period else ""
    return (f"lateness: {late} of {ticks} ticks late ({pct:.3f} %), p50 "
            f"{lateness['p50_s'] * 1e6:.0f} us, p99 {lateness['p99_s'] * 1e6:.0f} us, max "
            f"{lateness['max_s'] * 1e6:.0f} us (period {period * 1e6:.0f} us{beyond}); "
            f"{where}")


def _model_line(name: str, sys: Any) -> str:
    kind = "continuous" if not sys.dt else f"discrete, dt = {sys.dt:g} s"
    return (f"{name}: {sys.nstates} states, inputs ({', '.join(sys.input_labels)}), "
            f"outputs ({', '.join(sys.output_labels)}), {kind}")


def describe(run: RunFile, max_events: int = 50) -> str:
    """The text ``labrig show`` prints for ``run``.

    Parameters
    ----------
    run
        An open run file (live, finished or left by a killed writer).
    max_events
        Show at most the last this many events.

    Returns
    -------
    str
        Metadata, streams with their per-channel summary, events and results.
    """
    meta = run.metadata
    lines = [f"run {run.run_id}  ({run.path})"]

    def field(label: str, value: Any) -> None:
        if value not in ("", None, [], {}):
            lines.append(f"  {label:<12} {value}")

    status = run.effective_status
    if status == "running":
        status += f" (writer pid {meta.get('pid')} on {meta.get('host')})"
    elif status == "interrupted":
        status += " (recorded as running; its writer is gone: data up to the last flush)"
    field("experiment", run.experiment)
    field("status", status)
    field("error", meta.get("error"))
    field("start", meta.get("start_time"))
    field("end", meta.get("end_time"))
    field("duration", format_duration(run.duration_s))
    if meta.get("rig"):
        field("rig", meta["rig"])
        field("calibration", f"{meta.get('calibration_path')} (sha256 "
                             f"{str(meta.get('calibration_sha256'))[:12]})")
    if meta.get("script_path"):
        field("script", f"{meta['script_path']} (sha256 {str(meta.get('script_sha256'))[:12]})")
    if meta.get("git_commit"):
        dirty = {"yes": ", with uncommitted changes", "no": ""}.get(meta.get("git_dirty"), "")
        field("git", f"{meta['git_commit'][:12]}{dirty}")
    versions = [f"{key[len('version_'):].replace('_', '-')} {value}"
                for key, value in meta.items() if key.startswith("version_") and value]
    field("versions", ", ".join(versions))
    field("seeds", ", ".join(f"{k}={v}" for k, v in (meta.get("seeds") or {}).items()))
    field("command", meta.get("command_line"))
    params = meta.get("parameters") or {}
    if params:
        lines.append("  parameters")
        for key, value in params.items():
            lines.append(f"    {key} = {json.dumps(value)}")

    streams = run.streams
    lines.append(f"streams ({len(streams)})")
    for name, stream in streams.items():
        n, k = stream.shape
        lines.append(f"  {name}: {n} samples x {k} channels, {stream.sample_rate_hz:g} Hz, "
                     f"t0 = {stream.t0:g} s, {format_duration(stream.duration_s)}")
        summary = stream_summary(stream)
        columns = [(c, c) for c in ("channel", "unit", "mean", "rms", "min", "max")]
        lines.extend("    " + line for line in table(summary, columns).splitlines())
        lateness = stream.lateness
        if lateness is not None:
            lines.append("    " + lateness_line(lateness))

    events = run.events
    lines.append(f"events ({len(events)})")
    shown = events if len(events) <= max_events else events[-max_events:]
    if len(shown) < len(events):
        lines.append(f"  ... {len(events) - len(shown)} earlier events not shown")
    for event in shown:
        text = f"  {event.t:10.4f} s  {event.kind}"
        lines.append(f"{text}  {event.message}" if event.message else text)

    results = run.results
    headline = meta.get("headline")
    lines.append("results")
    for name, sys in results.models.items():
        lines.append(f"  model       {_model_line(name, sys)}")
    for name, sys in results.controllers.items():
        lines.append(f"  controller  {_model_line(name, sys)}")
    for name, metric in results.metrics.items():
        mark = "  (headline)" if name == headline else ""
        lines.append(f"  metric      {name} = {metric}{mark}")
    for name, array in results.arrays.items():
        lines.append(f"  array       {name}: shape {array.shape}, {array.dtype}")
    if not (results.models or results.controllers or results.metrics or results.arrays):
        lines.append("  (none)")
    return "\n".join(lines)


def is_traffic_log(path: str | Path) -> bool:
    """Whether ``path`` names a CAN traffic log (``*.can.blf`` or ``*.can.asc``).

    Examples
    --------
    >>> is_traffic_log("runs/r1/run.can.blf"), is_traffic_log("runs/r1/run.h5")
    (True, False)
    """
    return any(Path(path).name.lower().endswith(f".can.{fmt}") for fmt in TRAFFIC_FORMATS)


def traffic_logs(run_path: str | Path) -> list[Path]:
    """The CAN traffic logs lying next to a run file (``run.h5`` -> ``run.can.blf``, ...).

    Parameters
    ----------
    run_path
        The run file.

    Returns
    -------
    list of pathlib.Path
        The logs that exist, in the order of ``TRAFFIC_FORMATS``.

    Examples
    --------
    >>> traffic_logs("/no/such/run.h5")
    []
    """
    run_path = Path(run_path)
    found = [run_path.with_name(f"{run_path.stem}.can.{fmt}") for fmt in TRAFFIC_FORMATS]
    return [p for p in found if p.is_file()]


def calibration_bitrate(calibration_text: str) -> int | None:
    """The CAN bitrate (bit/s) a calibration's ``[amplifier.canamp] bitrate`` sets, if any.

    Parameters
    ----------
    calibration_text
        The calibration file's text (as a run file records it).

    Returns
    -------
    int or None
        The bitrate, or ``None`` when the text sets none (or is not valid TOML).

    Examples
    --------
    >>> calibration_bitrate('[amplifier.canamp]\\nbitrate = 500000')
    500000
    >>> calibration_bitrate("[rig]") is None
    True
    """
    try:
        table = tomllib.loads(calibration_text)
    except tomllib.TOMLDecodeError:
        return None
    canamp = table.get("amplifier", {}).get("canamp", {})
    value = canamp.get("bitrate") if isinstance(canamp, dict) else None
    return value if isinstance(value, int) and not isinstance(value, bool) and value > 0 else None


def traffic_text(path: Path, bitrate_bps: float) -> str:
    """The traffic summary ``labrig show`` prints for one log.

    Parameters
    ----------
    path
        A ``*.can.blf`` or ``*.can.asc`` log.
    bitrate_bps
        The bus bitrate the bus load is computed for, bit/s.

    Returns
    -------
    str
        Frames per identifier, error frames, bus load.

    Raises
    ------
    labrig.errors.LabrigError
        The log cannot be read; the message names it.
    """
    from drivers.canamp.traffic import show

    try:
        return show(path, bitrate_bps=bitrate_bps)
    except Exception as exc:  # any reader failure (struct, parse, OS errors) means unreadable
        raise LabrigError(f"{path}: cannot be read as a CAN traffic log "
                          f"({type(exc).__name__}: {exc})") from None


def _bitrate(args: argparse.Namespace, calibration_text: str) -> float:
    if args.bitrate is not None:
        if not args.bitrate > 0:
            raise LabrigError(f"--bitrate must be a positive number of bit/s, got {args.bitrate}")
        return float(args.bitrate)
    return float(calibration_bitrate(calibration_text) or DEFAULT_BITRATE_BPS)


def _show_log(args: argparse.Namespace, path: Path) -> int:
    if not path.is_file():
        raise LabrigError(f"{path}: no such CAN traffic log")
    calibration = ""
    run_file = path.with_name(path.name[: path.name.lower().rfind(".can.")] + ".h5")
    if args.bitrate is None and run_file.is_file():
        with open_run(run_file) as run:
            calibration = str(run.metadata.get("calibration") or "")
    print(traffic_text(path, _bitrate(args, calibration)))
    return 0


def main(args: argparse.Namespace) -> int:
    """Show ``args.run`` (``labrig show``).

    Returns
    -------
    int
        0.

    Raises
    ------
    labrig.errors.LabrigError
        The run cannot be found or read (see :func:`resolve_run`), or a bad ``--wait``.
    """
    if is_traffic_log(args.run):
        return _show_log(args, Path(args.run))
    if not (args.wait >= 0):
        raise LabrigError(f"--wait must be a number of seconds >= 0, got {args.wait}")
    path = resolve_run(args.run, args.folder)

    def read(run: RunFile) -> tuple[str, str]:
        return describe(run, max_events=args.events), str(run.metadata.get("calibration") or "")

    text, calibration = read_run(path, read, wait_s=args.wait)
    print(text)
    logs = traffic_logs(path)
    if logs:
        bitrate = _bitrate(args, calibration)
        for log in logs:
            try:
                print(traffic_text(log, bitrate))
            except LabrigError as exc:  # e.g. a live run's log, complete only at the run's end
                print(exc)
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``labrig show`` to the ``labrig`` parser's sub-commands."""
    parser = subparsers.add_parser(
        "show", help="print one run's metadata, streams, events and results",
        description="Print a run's metadata, its streams (shape, rate and a per-channel "
                    "mean/RMS/min/max), its events and its results (models, controllers, "
                    "metrics, arrays), then the summary of its CAN bus traffic log (frames per "
                    "identifier, error frames, bus load) when one lies next to the run file. "
                    "RUN is a run file, a run folder, or a run id (or its unique prefix) in the "
                    "folder of runs, or a *.can.blf / *.can.asc log to summarise on its own. A "
                    "live run can be shown while it is being written.")
    parser.add_argument("run", help="run file, run folder, run id or CAN traffic log")
    parser.add_argument("--folder", default=DEFAULT_FOLDER,
                        help="folder of runs to look the id up in (default: %(default)s)")
    parser.add_argument("--events", type=int, default=50, metavar="N",
                        help="show at most the last N events (default: %(default)s)")
    parser.add_argument("--wait", type=float, default=DEFAULT_WAIT_S, metavar="S",
                        help="a live run whose writer is still laying out its file (or adding "
                             "a stream) is read again for up to S seconds "
                             "(default: %(default)s)")
    parser.add_argument("--bitrate", type=float, default=None, metavar="BPS",
                        help="the CAN bus bitrate for the traffic log's bus load, bit/s "
                             "(default: the run's calibration, [amplifier.canamp] bitrate, else "
                             f"{DEFAULT_BITRATE_BPS})")
    parser.set_defaults(func=main)
