"""``labrig runs [FOLDER]``: list runs (id, experiment, status, duration, headline metric).

A run whose file its writer is still laying out (or adding a stream to) right then is listed as
``starting``; a file its writer left unreadable (killed while laying it out) as ``unreadable``
with the reason.

Examples
--------
>>> import tempfile
>>> import numpy as np
>>> from labrig.store import RunWriter
>>> folder = Path(tempfile.mkdtemp())
>>> with RunWriter(folder / "r1" / "run.h5", {"experiment": "demo", "run_id": "r1"}) as w:
...     w.open_stream("sensors", ["sensor"], ["V"], sample_rate_hz=100.0)
...     w.write_block("sensors", np.zeros((250, 1)))
>>> print(table(run_rows(folder), [("id", "id"), ("experiment", "experiment"),
...                                ("status", "status")]))
ID  EXPERIMENT  STATUS
r1  demo        completed
"""

from __future__ import annotations

import argparse
from pathlib import Path

from labrig.errors import LabrigError
from labrig.store import RunFile, RunFileNotReady, iter_run_files, read_run

DEFAULT_FOLDER = "runs"


def format_duration(seconds: float) -> str:
    """A duration as ``labrig runs`` shows it.

    Parameters
    ----------
    seconds
        The duration, s.

    Returns
    -------
    str
        ``12.3 s`` below a minute, ``4 min 05 s`` below an hour, else ``2 h 03 min``.

    Examples
    --------
    >>> format_duration(12.34), format_duration(245.0), format_duration(7380.0)
    ('12.3 s', '4 min 05 s', '2 h 03 min')
    """
    if seconds < 60:
        return f"{seconds:.1f} s"
    minutes, secs = divmod(int(round(seconds)), 60)
    if minutes < 60:
        return f"{minutes} min {secs:02d} s"
    hours, minutes = divmod(minutes, 60)
    return f"{hours} h {minutes:02d} min"


def _row(run: RunFile, path: Path) -> dict[str, str]:
    headline = run.headline
    return {
        "id": run.run_id or path.parent.name,
        "experiment": run.experiment,
        "status": run.effective_status,
        "duration": format_duration(run.duration_s),
        "headline": f"{headline[0]} = {headline[1]}" if headline else "",
        "path": str(path),
    }


def run_rows(folder: str | Path, wait_s: float = 0.5) -> list[dict[str, str]]:
    """One row per run file in ``folder``, sorted by run id.

    Parameters
    ----------
    folder
        A folder of runs (``<folder>/<run id>/run.h5`` and ``<folder>/*.h5``).
    wait_s
        How long a live file its writer is still laying out is read again (s).

    Returns
    -------
    list of dict
        Keys ``id``, ``experiment``, ``status``, ``duration``, ``headline``, ``path`` (all str).
        A live file still not ready after ``wait_s`` has status ``starting``; a file that cannot
        be read has status ``unreadable`` and the reason as its headline.

    Examples
    --------
    See the module's example.
    """
    rows = []
    for path in iter_run_files(folder):
        try:
            rows.append(read_run(path, lambda run, p=path: _row(run, p), wait_s=wait_s))
        except (LabrigError, OSError, KeyError) as exc:
            starting = isinstance(exc, RunFileNotReady)
            rows.append({"id": path.parent.name if path.name == "run.h5" else path.stem,
                         "experiment": "", "status": "starting" if starting else "unreadable",
                         "duration": "", "headline": "" if starting else str(exc),
                         "path": str(path)})
    rows.sort(key=lambda r: r["id"])
    return rows


def table(rows: list[dict[str, str]], columns: list[tuple[str, str]]) -> str:
    """Rows as an aligned text table.

    Parameters
    ----------
    rows
        One dict of strings per row.
    columns
        ``(key, title)`` pairs, in order; the titles are shown in capitals.

    Returns
    -------
    str
        The table, one line per row under a header line, columns two spaces apart.

    Examples
    --------
    >>> print(table([{"a": "1", "b": "two"}, {"a": "333", "b": ""}], [("a", "a"), ("b", "bee")]))
    A    BEE
    1    two
    333
    """
    widths = [max([len(title)] + [len(r[key]) for r in rows]) for key, title in columns]
    lines = ["  ".join(t.upper().ljust(w) for (_, t), w in zip(columns, widths, strict=True))]
    for row in rows:
        lines.append("  ".join(row[k].ljust(w) for (k, _), w in zip(columns, widths,
                                                                     strict=True)))
    return "\n".join(line.rstrip() for line in lines)


def main(args: argparse.Namespace) -> int:
    """List the runs of ``args.folder`` (``labrig runs``).

    Returns
    -------
    int
        0 (also for a folder without runs).

    Raises
    ------
    labrig.errors.LabrigError
        ``args.folder`` is not a folder.
    """
    folder = Path(args.folder)
    if not folder.is_dir():
        raise LabrigError(f"{folder}: no such folder of runs")
    rows = run_rows(folder)
    if not rows:
        print(f"no runs in {folder}")
        return 0
    columns = [("id", "id"), ("experiment", "experiment"), ("status", "status"),
               ("duration", "duration"), ("headline", "headline")]
    print(table(rows, columns))
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``labrig runs`` to the ``labrig`` parser's sub-commands."""
    parser = subparsers.add_parser(
        "runs", help="list the runs in a folder",
        description="List the run files in FOLDER (default: runs): run id, experiment, status "
                    "(running, completed, aborted, failed; 'interrupted' when the writer of a "
                    "running run is gone), duration and headline metric.")
    parser.add_argument("folder", nargs="?", default=DEFAULT_FOLDER,
                        help="folder of runs (default: %(default)s)")
    parser.set_defaults(func=main)
