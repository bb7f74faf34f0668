"""The run context: every experiment in labrig is a run with an id, metadata, sinks and results.

``with Experiment("beam-80hz", rig=rig, params={...}) as run:`` creates ``<out>/<run id>/`` with
the run file ``run.h5`` (:mod:`labrig.store`) and, unless ``live="off"``, the Rerun recording
``run.rrd`` (:mod:`labrig.live`); both are attached to ``rig.sinks`` for the duration, so every
block the rig and the control loop acquire is recorded and shown. The run file gets the
metadata: experiment name, run id, status, start and end times (ISO 8601, UTC), the parameters,
the calibration file verbatim and its SHA-256, the script's path, text and SHA-256, the git commit
of the script's working tree, library versions, the random seeds, host, user and command line.

On every way out (normal end, exception, Ctrl-C, SIGTERM) the rig's outputs are zeroed and its
amplifiers disabled first (``rig.safe_stop()``, recorded as a ``safe_stop`` event), then the sinks
are detached and the file is closed with status ``completed``, ``aborted`` (KeyboardInterrupt,
SIGTERM) or ``failed`` (with the error text and traceback).

The rig is duck-typed; the attributes used are ``name``, ``calibration_path`` (and
``calibration_text`` when present, else the file is read), ``sinks`` (a list) and
``safe_stop()``; ``sensor_grid`` (rows, columns), when present, sets the RMS-per-patch view; and
``time_s``, when present, is the rig's clock: it is set to 0 when the run starts, so streams and
events share the run's time axis, and :meth:`Experiment.event` stamps events with it. A rig with a
``begin_run()`` method has it called instead, to reset its clock and whatever else a new run needs
(for instance its stream names, so each run file starts with ``sensors`` and ``actuators``), with
the run file's path when it takes one (a bus traffic log goes next to it); a rig's ``end_run()``,
when present, is called once the outputs are zeroed, before the sinks are detached.

Example::

    with Experiment("beam-80hz", rig=rig, params={"f_hz": 80.0}) as run:
        rig.acquire(duration_s=5.0)
        run.event("controller_on", "K5 engaged")
        run.save_model("beam14", sys)
        run.headline("reduction_80hz", 81.0, "%")
"""

from __future__ import annotations

import argparse
import getpass
import hashlib
import inspect
import os
import platform
import secrets
import signal
import subprocess
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata as importlib_metadata
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

import numpy as np

from labrig.errors import LabrigError
from labrig.live import LIVE_MODES, RerunSink, make_live_sink, rig_live_options
from labrig.store import RunWriter

VERSIONED = {
    "labrig": "labrig",
    "numpy": "numpy",
    "scipy": "scipy",
    "control": "control",
    "slycot": "slycot",
    "h5py": "h5py",
    "rerun_sdk": "rerun-sdk",
    "python_can": "python-can",
    "cantools": "cantools",
    "cvxpy": "cvxpy",
}


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options every experiment script shares: ``--out`` (the folder of runs) and
    ``--live`` (the Rerun mode), read by :class:`Experiment` as ``out=args.out, live=args.live``."""
    parser.add_argument("--out", default="runs", help="folder of runs (runs)")
    parser.add_argument("--live", choices=LIVE_MODES, default="save",
                        help="Rerun: save the .rrd, spawn a viewer, serve, or off (save)")
    parser.add_argument("--quiet", action="store_true", help="no progress (labrig.progress)")


@dataclass
class CalibrationOnly:
    """A calibration standing in for the rig of a model or design study: the run file records it
    (name, file, text) like any rig's, and since no DAQ or amplifier is open there is nothing to
    stop.

    Example::

        >>> from labrig.calibration import find_calibration, load_calibration
        >>> cal = load_calibration(find_calibration("plate"))
        >>> CalibrationOnly(cal.name, str(cal.path), cal.text, []).name
        'plate'
    """

    name: str
    calibration_path: str
    calibration_text: str
    sinks: list

    def safe_stop(self) -> None:
        """Nothing to stop: no DAQ or amplifier is open."""


class RunTerminated(KeyboardInterrupt):
    """Raised in the main thread when the process gets SIGTERM during a run (ends it aborted)."""


def new_run_id() -> str:
    """A run id: the UTC time to the second plus six random hex digits,
    for example ``20261212T050102Z-3fa9c1`` (ids sort by start time)."""
    return f"{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}-{secrets.token_hex(3)}"


def library_versions() -> dict[str, str]:
    """Installed versions of labrig and the libraries a run's numbers depend on."""
    out = {"python": platform.python_version()}
    for key, dist in VERSIONED.items():
        try:
            out[key] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            out[key] = ""
    return out


def sha256_of(path: str | Path) -> str:
    """SHA-256 of a file's bytes, in hex."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for piece in iter(lambda: f.read(1 << 20), b""):
            digest.update(piece)
    return digest.hexdigest()


def git_state(folder: str | Path) -> tuple[str, bool | None]:
    """``(commit, dirty)`` of the git working tree holding ``folder``; ``("", None)`` when there is
    none (or git is not installed). ``dirty``: tracked files differ from the commit."""
    try:
        commit = subprocess.run(["git", "-C", str(folder), "rev-parse", "HEAD"],
                                capture_output=True, text=True, timeout=10)
        if commit.returncode != 0:
            return "", None
        status = subprocess.run(["git", "-C", str(folder), "status", "--porcelain",
                                 "--untracked-files=no"], capture_output=True, text=True,
                                timeout=20)
    except (OSError, subprocess.TimeoutExpired):
        return "", None
    return commit.stdout.strip(), bool(status.stdout.strip()) if status.returncode == 0 else None


def _caller_script(frame: FrameType | None) -> Path | None:
    """The file of the code that created the Experiment, else the ``__main__`` file."""
    if frame is not None and frame.f_back is not None:
        candidate = Path(frame.f_back.f_code.co_filename)
        if candidate.is_file():
            return candidate.resolve()
    main_file = getattr(sys.modules.get("__main__"), "__file__", None)
    if main_file and Path(main_file).is_file():
        return Path(main_file).resolve()
    return None


class Experiment:
    """A run: id, output folder, run file and live sinks, metadata, results, fail-safe exit.

    ``name``: the experiment's name (``"beam-80hz"``). ``rig``: the rig whose blocks are recorded
    (``None`` for a run without hardware, for instance a design study). ``params``: the run's
    parameters (a JSON-able mapping). ``out``: folder of runs (default ``runs``); the run goes to
    ``<out>/<run id>/``. ``live``: ``save`` (default), ``spawn``, ``serve`` or ``off``.
    ``seeds``: random seeds by name (an int is stored as ``{"seed": n}``); :meth:`rng` adds more.
    ``script``: the experiment script recorded (default: the caller's file, else ``__main__``).
    ``live_options``: keyword arguments for :class:`labrig.live.RerunSink` (ports, windows).

    Example::

        with Experiment("plate-decentralized", rig=plate, params={"gain": 0.4}) as run:
            ...
            run.metric("rms_reduction", 0.63, "1")
    """

    def __init__(
        self,
        name: str,
        rig: Any = None,
        params: Mapping[str, Any] | None = None,
        out: str | Path = "runs",
        live: str = "save",
        seeds: Mapping[str, int] | int | None = None,
        script: str | Path | None = None,
        *,
        live_options: Mapping[str, Any] | None = None,
    ) -> None:
        if not isinstance(name, str) or not name.strip():
            raise ValueError(f"name must be a non-empty string, got {name!r}")
        if live not in LIVE_MODES:
            raise ValueError(f"live must be one of {LIVE_MODES}, got {live!r}")
        if params is not None and not isinstance(params, Mapping):
            raise TypeError(f"params must be a mapping, got {type(params).__name__}")
        if rig is not None:
            missing = [a for a in ("name", "sinks", "safe_stop") if not hasattr(rig, a)]
            if missing:
                raise TypeError(f"rig must have name, sinks and safe_stop(); "
                                f"{type(rig).__name__} lacks {missing}")
        self.name = name
        self.rig = rig
        self.params: dict[str, Any] = dict(params or {})
        self.live = live
        if isinstance(seeds, (int, np.integer)):
            seeds = {"seed": int(seeds)}
        self.seeds: dict[str, int] = {k: int(v) for k, v in dict(seeds or {}).items()}
        self.script = Path(script).resolve() if script is not None else _caller_script(
            inspect.currentframe())
        if self.script is not None and not self.script.is_file():
            raise FileNotFoundError(f"script {self.script} does not exist")
        self.live_options = dict(live_options or {})
        self.id = new_run_id()
        self.folder = Path(out) / self.id
        self.path = self.folder / "run.h5"
        self.rrd_path = self.folder / "run.rrd"
        self.writer: RunWriter | None = None
        self.live_sink: RerunSink | None = None
        self.status = "new"
        self.error = ""
        self._start = 0.0
        self._attached: list[Any] = []
        self._previous_sigterm: Any = None

    # --- context ---

    def __enter__(self) -> Experiment:
        if self.writer is not None:
            raise LabrigError(f"run {self.id} was already started; make a new Experiment")
        metadata = self._metadata()
        self.folder.mkdir(parents=True, exist_ok=False)
        self.writer = RunWriter(self.path, metadata)
        self._start = time.monotonic()
        self.status = "running"
        try:
            if self.rig is not None:
                self._begin_rig_run()
            self.live_sink = make_live_sink(self.live, self.rrd_path, **self._live_kwargs())
            if self.rig is not None:
                for sink in (self.writer, self.live_sink):
                    if sink is not None:
                        self.rig.sinks.append(sink)
                        self._attached.append(sink)
            self._install_sigterm()
        except BaseException as exc:
            self._finish("failed", f"{type(exc).__name__}: {exc}", traceback.format_exc())
            raise
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            status, error, trace = "completed", "", ""
        elif issubclass(exc_type, RunTerminated):
            status, error, trace = "aborted", "SIGTERM", ""
        elif issubclass(exc_type, KeyboardInterrupt):
            status, error, trace = "aborted", "KeyboardInterrupt", ""
        elif issubclass(exc_type, SystemExit) and exc is not None and exc.code in (0, None):
            status, error, trace = "completed", "", ""
        else:
            status, error = "failed", f"{exc_type.__name__}: {exc}"
            trace = "".join(traceback.format_exception(exc_type, exc, tb))
        self._finish(status, error, trace)

    def _finish(self, status: str, error: str, trace: str) -> None:
        """Zero the rig, detach and close the sinks, record the status; survives a second
        Ctrl-C arriving while it runs (SIGINT is ignored until the file is closed)."""
        previous_sigint = None
        if threading.current_thread() is threading.main_thread():
            previous_sigint = signal.signal(signal.SIGINT, signal.SIG_IGN)
        try:
            self._close_everything(status, error, trace)
        finally:
            if previous_sigint is not None:
                signal.signal(signal.SIGINT, previous_sigint)

    def _begin_rig_run(self) -> None:
        begin_run = getattr(self.rig, "begin_run", None)
        if not callable(begin_run):
            if hasattr(self.rig, "time_s"):
                self.rig.time_s = 0.0
            return
        try:
            inspect.signature(begin_run).bind(self.path)
        except TypeError:
            begin_run()
        else:
            begin_run(self.path)

    def _end_rig_run(self) -> None:
        end_run = getattr(self.rig, "end_run", None) if self.rig is not None else None
        if callable(end_run):
            try:
                end_run()
            except Exception as exc:  # the run file must still be closed
                self._event_quietly("end_run_failed", f"{type(exc).__name__}: {exc}")

    def _close_everything(self, status: str, error: str, trace: str) -> None:
        self._restore_sigterm()
        stop_error = self._safe_stop()
        if stop_error:
            status = "failed"
            error = f"{error}; {stop_error}" if error else stop_error
        self._end_rig_run()
        for sink in self._attached:
            while sink in self.rig.sinks:
                self.rig.sinks.remove(sink)
        self._attached.clear()
        if self.live_sink is not None:
            try:
                self.live_sink.close()
            except Exception as exc:  # the run file must still be closed
                warnings.warn(f"closing the live recording failed: {exc}", RuntimeWarning,
                              stacklevel=3)
        writer = self.writer
        if writer is not None and not writer.closed:
            if trace:
                writer.set_metadata(traceback=trace)
            writer.close(status, error)
        self.status, self.error = status, error

    def _safe_stop(self) -> str:
        if self.rig is None:
            return ""
        try:
            self.rig.safe_stop()
        except Exception as exc:
            message = f"safe stop failed: {type(exc).__name__}: {exc}"
            self._event_quietly("safe_stop_failed", message)
            return message
        self._event_quietly("safe_stop", "outputs zeroed, amplifiers disabled")
        return ""

    def _event_quietly(self, kind: str, message: str) -> None:
        for sink in (self.writer, self.live_sink):
            if sink is not None and not getattr(sink, "closed", False):
                try:
                    sink.event(self.now_s, kind, message)
                except LabrigError:
                    pass

    def _install_sigterm(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return

        def terminate(signum: int, frame: FrameType | None) -> None:
            raise RunTerminated("SIGTERM")

        self._previous_sigterm = signal.signal(signal.SIGTERM, terminate)

    def _restore_sigterm(self) -> None:
        if self._previous_sigterm is not None:
            signal.signal(signal.SIGTERM, self._previous_sigterm)
            self._previous_sigterm = None

    def _live_kwargs(self) -> dict[str, Any]:
        options: dict[str, Any] = {"run_id": self.id}
        if self.rig is not None:
            options.update(rig_live_options(self.rig), rig_name=str(self.rig.name))
        options.update(self.live_options)
        return options

    def _metadata(self) -> dict[str, Any]:
        meta: dict[str, Any] = {
            "experiment": self.name,
            "run_id": self.id,
            "parameters": self.params,
            "seeds": self.seeds,
            "rig": "",
            "calibration": "",
            "calibration_path": "",
            "calibration_sha256": "",
            "script": "",
            "script_path": "",
            "script_sha256": "",
            "user": _user(),
            "command_line": " ".join(sys.argv),
            "live": self.live,
            "traceback": "",
        }
        if self.rig is not None:
            meta["rig"] = str(self.rig.name)
            cal_path = getattr(self.rig, "calibration_path", None)
            if cal_path is not None:
                meta["calibration_path"] = str(Path(cal_path).resolve())
                raw = Path(cal_path).read_bytes()
                meta["calibration_sha256"] = hashlib.sha256(raw).hexdigest()
                text = getattr(self.rig, "calibration_text", None)
                meta["calibration"] = text if text is not None else raw.decode("utf-8")
        if self.script is not None:
            meta["script_path"] = str(self.script)
            meta["script_sha256"] = sha256_of(self.script)
            meta["script"] = self.script.read_text(encoding="utf-8", errors="replace")
        commit, dirty = git_state(self.script.parent if self.script else Path.cwd())
        meta["git_commit"] = commit
        meta["git_dirty"] = "" if dirty is None else ("yes" if dirty else "no")
        for key, version in library_versions().items():
            meta[f"version_{key}"] = version
        return meta

    # --- helpers for scripts ---

    @property
    def elapsed_s(self) -> float:
        """Seconds since the run started (wall clock, monotonic)."""
        return time.monotonic() - self._start if self._start else 0.0

    @property
    def now_s(self) -> float:
        """The run's time for events: the rig's clock (``rig.time_s``, seconds of samples since
        the run started) when the rig has one, else :attr:`elapsed_s`."""
        clock = getattr(self.rig, "time_s", None) if self.rig is not None else None
        return float(clock) if clock is not None else self.elapsed_s

    def _writer(self) -> RunWriter:
        if self.writer is None or self.writer.closed:
            raise LabrigError(f"run {self.id} is not running (use it inside its with block)")
        return self.writer

    def event(self, kind: str, message: str = "", t: float | None = None) -> None:
        """Record an event in the run file and the live view; ``t`` in seconds on the run's time
        axis (default: :attr:`now_s`). Example: ``run.event("controller_on", "K5 engaged")``."""
        writer = self._writer()
        when = self.now_s if t is None else float(t)
        writer.event(when, kind, message)
        if self.live_sink is not None:
            self.live_sink.event(when, kind, message)

    def save_model(self, name: str, sys: Any, **attrs: Any) -> str:
        """Store a plant model (``control.StateSpace``) at ``/results/models/<name>``; returns the
        reference a calibration's ``[plant] model`` can point at."""
        return self._writer().save_model(name, sys, **attrs)

    def save_controller(self, name: str, sys: Any, **attrs: Any) -> str:
        """Store a controller (``control.StateSpace``) at ``/results/controllers/<name>``."""
        return self._writer().save_controller(name, sys, **attrs)

    def metric(self, name: str, value: Any, unit: str = "") -> None:
        """Store a metric (number or array) and its unit at ``/results/metrics/<name>``."""
        self._writer().metric(name, value, unit)

    def headline(self, name: str, value: Any, unit: str = "") -> None:
        """Store a metric and make it the run's headline (shown by ``labrig runs``).
        Example: ``run.headline("reduction_80hz", 81.0, "%")``."""
        writer = self._writer()
        writer.metric(name, value, unit)
        writer.set_metadata(headline=name)

    def save_array(self, name: str, array: Any, **attrs: Any) -> None:
        """Store an array at ``/results/arrays/<name>`` with ``attrs`` (units, axes...)."""
        self._writer().save_array(name, array, **attrs)

    def rng(self, name: str = "seed") -> np.random.Generator:
        """A numpy Generator seeded from ``seeds[name]``; a missing seed is drawn at random and
        recorded in the run file. Example: ``noise = run.rng("noise").standard_normal(1000)``."""
        if name not in self.seeds:
            self.seeds[name] = secrets.randbits(63)
            if self.writer is not None and not self.writer.closed:
                self.writer.set_metadata(seeds=self.seeds)
        return np.random.default_rng(self.seeds[name])

    @property
    def sinks(self) -> list[Any]:
        """The run's sinks (run file first, then the live recording when there is one)."""
        return [s for s in (self.writer, self.live_sink) if s is not None]

    def __repr__(self) -> str:
        return f"Experiment({self.name!r}, id={self.id!r}, status={self.status!r})"


def _user() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return os.environ.get("USER", "")
