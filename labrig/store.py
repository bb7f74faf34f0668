"""HDF5 run files (schema ``labrig-run/1``): the streaming SWMR writer and the reader.

A run file holds one run: metadata as root attributes, streams of samples under
``/streams/<name>/data`` (samples x channels), events in ``/events``, and results under
``/results`` (models, controllers, metrics, arrays). The layout is documented in
``docs/run-file.md``; any HDF5 tool (h5dump, HDFView, MATLAB's ``h5read``) can read it.

:class:`RunWriter` is a :class:`labrig.sink.Sink`: it writes while the run goes, in HDF5's
single-writer/multiple-reader (SWMR) mode, and flushes at least once a second (by a timer, not per
block), so a reader can follow a live run and a writer killed by SIGKILL leaves a file from which
every sample up to the last flush reads back. :func:`open_run` is the reader.

Example::

    with RunWriter("runs/demo.h5", {"experiment": "demo", "run_id": "r1"}) as w:
        w.open_stream("sensors", ["sensor"], ["V"], sample_rate_hz=10_000.0)
        w.write_block("sensors", np.zeros((1000, 1)))
        w.event(0.05, "controller_on")
    run = open_run("runs/demo.h5")
    t, y = run.streams["sensors"].time, run.streams["sensors"].data
"""

from __future__ import annotations

import json
import math
import os
import socket
import threading
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple

import h5py
import numpy as np

from labrig.errors import ConfigError, LabrigError
from labrig.modelfile import read_statespace_group, write_statespace_group

SCHEMA = "labrig-run/1"
STATUSES = ("running", "completed", "aborted", "failed")
JSON_ATTRIBUTES = ("parameters", "seeds")
KIND_BYTES = 64
MESSAGE_BYTES = 1024
EVENT_DTYPE = np.dtype(
    [
        ("time", "<f8"),
        ("kind", h5py.string_dtype("utf-8", KIND_BYTES)),
        ("message", h5py.string_dtype("utf-8", MESSAGE_BYTES)),
    ]
)
# SWMR needs the HDF5 1.10 file format; capping it there keeps files readable by every HDF5 1.10+
# library (MATLAB, HDFView, h5dump) instead of only by the 2.0 library writing them.
FILE_FORMAT = ("v110", "v110")
_CHUNK_TARGET_BYTES = 512 * 1024
_EVENT_CHUNK_ROWS = 64


def utc_now_iso() -> str:
    """The current time in ISO 8601, UTC, to the microsecond (``2026-12-12T05:01:02.123456Z``)."""
    return datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def parse_iso(text: str) -> datetime | None:
    """Parse a time written by :func:`utc_now_iso`; ``None`` for an empty string."""
    if not text:
        return None
    return datetime.fromisoformat(text.replace("Z", "+00:00"))


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot store {type(value).__name__} {value!r} in a run file as JSON")


def to_json(value: Any) -> str:
    """JSON text of ``value`` (numpy scalars and arrays become numbers and lists)."""
    return json.dumps(value, default=_json_default, sort_keys=True)


def _fit_utf8(text: str, limit: int) -> str:
    """``text`` cut to at most ``limit`` UTF-8 bytes, ending in an ellipsis when it was cut."""
    raw = text.encode("utf-8")
    if len(raw) <= limit:
        return text
    return raw[: limit - 3].decode("utf-8", errors="ignore") + "\u2026"


def _attr_value(value: Any) -> Any:
    """A metadata value as an HDF5 attribute: strings, numbers, string lists; dicts become JSON."""
    if isinstance(value, (dict, list, tuple)) and not _is_string_list(value):
        return to_json(value)
    if isinstance(value, (list, tuple)):
        return np.array([str(v) for v in value], dtype=h5py.string_dtype())
    if value is None:
        return ""
    if isinstance(value, bool):
        return np.int8(value)
    if isinstance(value, Path):
        return str(value)
    return value


def _is_string_list(value: Any) -> bool:
    return isinstance(value, (list, tuple)) and len(value) > 0 and all(
        isinstance(v, str) for v in value
    )


def _decode(value: Any) -> Any:
    """An attribute as Python: bytes to str, string arrays to lists, numpy scalars to numbers."""
    if isinstance(value, bytes):
        return value.decode("utf-8")
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "OSU":
            return [v.decode("utf-8") if isinstance(v, bytes) else str(v) for v in value.ravel()]
        return value
    if isinstance(value, np.generic):
        return value.item()
    return value


# --- the writer -----------------------------------------------------------------------------------


@dataclass
class _StreamState:
    name: str
    dataset: h5py.Dataset
    channels: int
    rows: int
    buffer: np.ndarray
    fill: int = 0
    committed: int = 0
    flushed: int = 0


class RunWriter:
    """Write one run file in SWMR mode while the run goes; implements :class:`labrig.sink.Sink`.

    ``metadata`` becomes root attributes (strings, numbers, string lists; dicts and other lists
    are stored as JSON text). Samples are buffered a chunk at a time and written as whole
    compressed chunks (gzip level ``compression_level`` with shuffle); a timer thread flushes the
    file at least every ``flush_interval_s`` seconds, so a reader sees data at most that old and a
    killed writer loses at most that much. :meth:`close` records the final status.

    Example::

        w = RunWriter("run.h5", {"experiment": "beam-80hz", "run_id": "20261212T050102Z-a1b2"})
        w.open_stream("sensors", ["sensor"], ["V"], 10_000.0)
        w.write_block("sensors", block)            # block: (samples, 1), volts
        w.metric("reduction_80hz", 81.0, "%")
        w.close("completed")
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Mapping[str, Any] | None = None,
        *,
        flush_interval_s: float = 1.0,
        compression_level: int = 4,
        overwrite: bool = False,
    ) -> None:
        if not (flush_interval_s > 0 and math.isfinite(flush_interval_s)):
            raise ValueError(
                f"flush_interval_s must be a positive number, got {flush_interval_s!r}")
        if not 0 <= int(compression_level) <= 9:
            raise ValueError(f"compression_level must be 0..9, got {compression_level!r}")
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"{self.path}: a run file already exists there")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_interval_s = float(flush_interval_s)
        self.compression_level = int(compression_level)
        self._lock = threading.RLock()
        self._streams: dict[str, _StreamState] = {}
        self._closed = False
        self._dirty = False
        self._events_written = 0
        base = {
            "experiment": "",
            "run_id": "",
            "status": "running",
            "start_time": utc_now_iso(),
            "end_time": "",
            "error": "",
            "headline": "",
            "host": socket.gethostname(),
            "pid": os.getpid(),
        }
        base.update(dict(metadata or {}))
        if base["status"] not in STATUSES:
            raise ValueError(
                f"metadata['status'] must be one of {STATUSES}, got {base['status']!r}")
        self._file = h5py.File(self.path, "w", libver=FILE_FORMAT,
                               rdcc_nbytes=8 * 1024 * 1024)
        root = self._file.attrs
        root["schema"] = SCHEMA
        for key, value in base.items():
            root[key] = _attr_value(value)
        self._file.create_group("streams", track_order=True)
        results = self._file.create_group("results")
        for sub in ("models", "controllers", "metrics", "arrays"):
            results.create_group(sub)
        self._events = self._file.create_dataset(
            "events",
            shape=(0,),
            maxshape=(None,),
            dtype=EVENT_DTYPE,
            chunks=(_EVENT_CHUNK_ROWS,),
            compression="gzip",
            compression_opts=self.compression_level,
            shuffle=True,
        )
        self._file.swmr_mode = True
        self._file.flush()
        self._last_flush = time.monotonic()
        self._stop = threading.Event()
        self._flusher = threading.Thread(
            target=self._flush_loop, name=f"RunWriter-flush:{self.path.name}", daemon=True
        )
        self._flusher.start()

    # --- Sink protocol ---

    def open_stream(
        self,
        name: str,
        channels: Sequence[str],
        units: Sequence[str],
        sample_rate_hz: float,
        t0: float = 0.0,
    ) -> None:
        """Create ``/streams/<name>/data`` (a second stream of the same name becomes
        ``<name>_2``, ``<name>_3``, ... in the file; blocks then go to the newest one)."""
        channels = [str(c) for c in channels]
        units = [str(u) for u in units]
        if not name or "/" in name:
            raise ValueError(f"name must be a non-empty stream name without '/', got {name!r}")
        if not channels:
            raise ValueError(f"channels of stream {name!r} must not be empty")
        if len(units) != len(channels):
            raise ValueError(
                f"units of stream {name!r} must have one entry per channel "
                f"({len(channels)}), got {len(units)}"
            )
        if not (sample_rate_hz > 0 and math.isfinite(sample_rate_hz)):
            raise ValueError(f"sample_rate_hz must be a positive number, got {sample_rate_hz!r}")
        with self._lock:
            self._check_open()
            if name in self._streams:
                self._write_pending(self._streams[name])
            key = name
            k = 1
            while key in self._file["streams"]:
                k += 1
                key = f"{name}_{k}"
            width = len(channels)
            rows = int(2 ** round(math.log2(max(1.0, _CHUNK_TARGET_BYTES / (8 * width)))))
            rows = max(256, min(rows, 65536))
            group = self._file["streams"].create_group(key)
            dataset = group.create_dataset(
                "data",
                shape=(0, width),
                maxshape=(None, width),
                dtype="<f8",
                chunks=(rows, width),
                compression="gzip",
                compression_opts=self.compression_level,
                shuffle=True,
            )
            for target in (group, dataset):
                target.attrs["channels"] = np.array(channels, dtype=h5py.string_dtype())
                target.attrs["units"] = np.array(units, dtype=h5py.string_dtype())
                target.attrs["sample_rate_hz"] = float(sample_rate_hz)
                target.attrs["t0"] = float(t0)
            self._streams[name] = _StreamState(
                name=key, dataset=dataset, channels=width, rows=rows,
                buffer=np.empty((rows, width)),
            )
            self._file.flush()

    def write_block(self, name: str, data: np.ndarray) -> None:
        """Append ``data`` (shape ``(samples, channels)``, volts or the stream's units)."""
        state = self._streams.get(name)
        if state is None:
            raise KeyError(f"stream {name!r} was not opened (open_stream first)")
        block = np.asarray(data, dtype=float)
        if block.ndim == 1 and state.channels == 1:
            block = block[:, None]
        if block.ndim != 2 or block.shape[1] != state.channels:
            raise ValueError(
                f"data for stream {name!r} must have shape (samples, {state.channels}), "
                f"got {block.shape}"
            )
        with self._lock:
            self._check_open()
            n = block.shape[0]
            i = 0
            while i < n:
                if state.fill == 0 and n - i >= state.rows:
                    whole = (n - i) // state.rows * state.rows
                    self._write_rows(state, state.committed, block[i : i + whole])
                    state.committed += whole
                    i += whole
                    continue
                take = min(n - i, state.rows - state.fill)
                state.buffer[state.fill : state.fill + take] = block[i : i + take]
                state.fill += take
                i += take
                if state.fill == state.rows:
                    self._write_rows(state, state.committed, state.buffer)
                    state.committed += state.rows
                    state.fill = 0
            self._dirty = True
            if time.monotonic() - self._last_flush >= self.flush_interval_s:
                self._flush_locked()

    def event(self, t: float, kind: str, message: str = "") -> None:
        """Append an event at ``t`` seconds since the run's start (``kind`` up to 64 bytes,
        ``message`` up to 1024 bytes of UTF-8; longer text is cut and ends in an ellipsis)."""
        if not kind:
            raise ValueError("kind must be a non-empty string")
        row = np.array(
            [(float(t), _fit_utf8(str(kind), KIND_BYTES), _fit_utf8(str(message), MESSAGE_BYTES))],
            dtype=EVENT_DTYPE,
        )
        with self._lock:
            self._check_open()
            n = self._events_written
            self._events.resize((n + 1,))
            self._events[n : n + 1] = row
            self._events_written = n + 1
            self._dirty = True

    # --- results ---

    def save_model(self, name: str, sys: Any, **attrs: Any) -> str:
        """Store a model at ``/results/models/<name>``; returns the reference
        ``"<file>:/results/models/<name>"`` that ``labrig.modelfile.load_statespace`` reads."""
        return self._save_statespace("models", name, sys, attrs)

    def save_controller(self, name: str, sys: Any, **attrs: Any) -> str:
        """Store a controller at ``/results/controllers/<name>`` (same layout as a model)."""
        return self._save_statespace("controllers", name, sys, attrs)

    def metric(self, name: str, value: Any, unit: str = "") -> None:
        """Store a metric at ``/results/metrics/<name>``: the value (a number or an array) as the
        dataset, its ``unit`` as an attribute. Storing the same name again replaces it."""
        _check_result_name(name)
        array = np.asarray(value)
        if array.dtype.kind not in "biuf":
            raise TypeError(f"value of metric {name!r} must be numeric, got {value!r}")
        with self._lock:
            self._check_open()
            group = self._file["results/metrics"]
            if name in group:
                del group[name]
            dataset = group.create_dataset(name, data=array.astype(float))
            dataset.attrs["unit"] = str(unit)
            self._flush_locked()

    def save_array(self, name: str, array: Any, **attrs: Any) -> None:
        """Store an array at ``/results/arrays/<name>`` (gzip + shuffle when large), ``attrs``
        as its attributes."""
        _check_result_name(name)
        data = np.asarray(array)
        if data.dtype.kind not in "biufc":
            raise TypeError(f"array {name!r} must be numeric, got dtype {data.dtype}")
        with self._lock:
            self._check_open()
            group = self._file["results/arrays"]
            if name in group:
                del group[name]
            options: dict[str, Any] = {}
            if data.size >= 4096:
                options = {"compression": "gzip", "compression_opts": self.compression_level,
                           "shuffle": True, "chunks": True}
            dataset = group.create_dataset(name, data=data, **options)
            for key, value in attrs.items():
                dataset.attrs[key] = _attr_value(value)
            self._flush_locked()

    def set_metadata(self, **values: Any) -> None:
        """Set root attributes (for example ``headline="reduction_80hz"``)."""
        with self._lock:
            self._check_open()
            for key, value in values.items():
                if key == "schema":
                    raise ValueError("the schema attribute is fixed")
                self._file.attrs[key] = _attr_value(value)
            self._dirty = True

    # --- flushing and closing ---

    @property
    def samples_flushed(self) -> dict[str, int]:
        """Samples per stream (by name in the file) that the last flush made durable."""
        with self._lock:
            return {s.name: s.flushed for s in self._streams.values()}

    @property
    def closed(self) -> bool:
        return self._closed

    def flush(self) -> None:
        """Write buffered samples and flush the file now."""
        with self._lock:
            self._check_open()
            self._flush_locked()

    def close(self, status: str = "completed", error: str = "") -> None:
        """Write what is buffered, record ``status`` (completed, aborted, failed), ``end_time``
        and ``error``, and close the file. Closing twice does nothing."""
        if status not in STATUSES[1:]:
            raise ValueError(f"status must be one of {STATUSES[1:]}, got {status!r}")
        with self._lock:
            if self._closed:
                return
            self._stop.set()
            try:
                for state in self._streams.values():
                    self._write_pending(state)
                    end = state.committed + state.fill
                    if state.dataset.shape[0] != end:
                        state.dataset.resize((end, state.channels))
                if self._events.shape[0] != self._events_written:
                    self._events.resize((self._events_written,))
                attrs = self._file.attrs
                attrs["status"] = status
                attrs["end_time"] = utc_now_iso()
                attrs["error"] = str(error)
                self._file.flush()
            finally:
                self._closed = True
                self._file.close()
        if self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5.0)

    def __enter__(self) -> RunWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: object) -> None:
        if exc_type is None:
            self.close("completed")
        elif issubclass(exc_type, KeyboardInterrupt):
            self.close("aborted", "KeyboardInterrupt")
        else:
            self.close("failed", f"{exc_type.__name__}: {exc}")

    # --- internals ---

    def _save_statespace(self, kind: str, name: str, sys: Any, attrs: dict[str, Any]) -> str:
        _check_result_name(name)
        with self._lock:
            self._check_open()
            parent = self._file[f"results/{kind}"]
            if name in parent:
                del parent[name]
            group = parent.create_group(name)
            write_statespace_group(group, sys, **attrs)
            self._flush_locked()
        return f"{self.path}:/results/{kind}/{name}"

    def _check_open(self) -> None:
        if self._closed:
            raise LabrigError(f"{self.path}: the run file is closed")

    def _write_rows(self, state: _StreamState, start: int, rows: np.ndarray) -> None:
        end = start + rows.shape[0]
        if state.dataset.shape[0] < end:
            state.dataset.resize((end, state.channels))
        state.dataset[start:end] = rows

    def _write_pending(self, state: _StreamState) -> None:
        if state.fill:
            self._write_rows(state, state.committed, state.buffer[: state.fill])

    def _flush_locked(self) -> None:
        for state in self._streams.values():
            self._write_pending(state)
        self._file.flush()
        for state in self._streams.values():
            state.flushed = state.committed + state.fill
        self._dirty = False
        self._last_flush = time.monotonic()

    def _flush_loop(self) -> None:
        period = self.flush_interval_s / 4.0
        while not self._stop.wait(period):
            with self._lock:
                if self._closed:
                    return
                overdue = time.monotonic() - self._last_flush >= self.flush_interval_s
                if self._dirty and overdue:
                    self._flush_locked()


def _check_result_name(name: str) -> None:
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise ValueError(f"name must be a non-empty result name without '/', got {name!r}")


# --- the reader -----------------------------------------------------------------------------------


class Event(NamedTuple):
    """One event: ``t`` seconds since the run's start, ``kind`` and ``message``."""

    t: float
    kind: str
    message: str


class Metric(NamedTuple):
    """A metric: ``value`` (a float, or an array) and its ``unit``."""

    value: Any
    unit: str

    def __str__(self) -> str:
        value = self.value
        text = f"{value:.6g}" if isinstance(value, float) else np.array2string(np.asarray(value))
        return f"{text} {self.unit}".rstrip()


class Stream:
    """One stream of a run file: ``channels``, ``units``, ``sample_rate_hz``, ``t0`` and the
    samples. ``data`` reads every sample (shape ``(samples, channels)``), ``time`` is the matching
    time vector in seconds, ``stream["sensor"]`` one channel, ``read(start_s, stop_s)`` a window.

    Example: ``t, y = run.streams["sensors"].read(10.0, 12.0)``.
    """

    def __init__(self, run: RunFile, name: str) -> None:
        self._run = run
        self.name = name
        attrs = self.dataset.attrs
        self.channels: list[str] = _decode(attrs["channels"])
        self.units: list[str] = _decode(attrs["units"])
        self.sample_rate_hz = float(attrs["sample_rate_hz"])
        self.t0 = float(attrs["t0"])

    @property
    def dataset(self) -> h5py.Dataset:
        """The ``h5py.Dataset`` (refreshed), for reading slices of a long stream lazily."""
        dataset = self._run.h5["streams"][self.name]["data"]
        dataset.refresh()
        return dataset

    @property
    def n_samples(self) -> int:
        return int(self.dataset.shape[0])

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.dataset.shape)

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate_hz

    @property
    def data(self) -> np.ndarray:
        """Every sample, shape ``(samples, channels)``."""
        return self.dataset[()]

    @property
    def time(self) -> np.ndarray:
        """Seconds since the run's start of each sample: ``t0 + k / sample_rate_hz``."""
        return self.t0 + np.arange(self.n_samples) / self.sample_rate_hz

    def read(self, start_s: float | None = None, stop_s: float | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """Samples with ``start_s <= t < stop_s``: ``(time (n,), data (n, channels))``."""
        dataset = self.dataset
        n = dataset.shape[0]
        first = 0 if start_s is None else math.ceil((start_s - self.t0) * self.sample_rate_hz)
        last = n if stop_s is None else math.ceil((stop_s - self.t0) * self.sample_rate_hz)
        first, last = max(0, min(first, n)), max(0, min(last, n))
        last = max(first, last)
        return self.t0 + np.arange(first, last) / self.sample_rate_hz, dataset[first:last]

    def __getitem__(self, channel: str) -> np.ndarray:
        try:
            k = self.channels.index(channel)
        except ValueError:
            raise KeyError(f"stream {self.name!r} has no channel {channel!r}; "
                           f"channels: {self.channels}") from None
        return self.dataset[:, k]

    def __repr__(self) -> str:
        return (f"Stream({self.name!r}, {self.n_samples} x {len(self.channels)}, "
                f"{self.sample_rate_hz:g} Hz, channels={self.channels})")


@dataclass
class Results:
    """What a run produced: ``models`` and ``controllers`` (``control.StateSpace`` by name),
    ``metrics`` (:class:`Metric` by name) and ``arrays`` (numpy arrays by name), with
    ``array_attrs`` holding each array's attributes."""

    models: dict[str, Any]
    controllers: dict[str, Any]
    metrics: dict[str, Metric]
    arrays: dict[str, np.ndarray]
    array_attrs: dict[str, dict[str, Any]]


class RunFile:
    """A run file opened for reading (also while it is being written, or after its writer died).

    ``metadata`` (root attributes, ``parameters`` and ``seeds`` decoded from JSON), ``streams``
    (:class:`Stream` by name), ``events`` (list of :class:`Event`), ``results`` (:class:`Results`).
    :meth:`refresh` re-reads a live file. Use :func:`open_run` to get one.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise LabrigError(f"{self.path}: no such run file")
        self._file: h5py.File | None = None
        self._open()

    def _open(self) -> None:
        try:
            self._file = h5py.File(self.path, "r", libver="latest", swmr=True)
        except OSError as exc:
            raise LabrigError(f"{self.path}: not a readable HDF5 run file ({exc})") from None
        schema = _decode(self._file.attrs.get("schema", ""))
        if schema != SCHEMA:
            self._file.close()
            raise ConfigError(self.path, "schema", f"{SCHEMA!r} (a labrig run file)",
                              schema or "no schema attribute")

    def refresh(self) -> RunFile:
        """Re-open the file to see what a live writer added (new samples, events, results)."""
        self.close()
        self._open()
        return self

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def __enter__(self) -> RunFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def h5(self) -> h5py.File:
        """The open ``h5py.File`` (read-only, SWMR)."""
        if self._file is None:
            raise LabrigError(f"{self.path}: the run file is closed")
        return self._file

    @property
    def metadata(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in self.h5.attrs.items():
            value = _decode(value)
            if key in JSON_ATTRIBUTES and isinstance(value, str) and value:
                value = json.loads(value)
            out[key] = value
        return out

    def _attr(self, key: str, default: Any = "") -> Any:
        return _decode(self.h5.attrs.get(key, default))

    @property
    def run_id(self) -> str:
        return self._attr("run_id")

    @property
    def experiment(self) -> str:
        return self._attr("experiment")

    @property
    def status(self) -> str:
        """As recorded: running, completed, aborted or failed."""
        return self._attr("status")

    @property
    def writer_alive(self) -> bool | None:
        """For a run recorded as running: whether its writer process still exists (``None`` when
        it ran on another host); ``False`` also for a finished run."""
        if self.status != "running":
            return False
        if self._attr("host") != socket.gethostname():
            return None
        try:
            os.kill(int(self._attr("pid", -1)), 0)
        except ProcessLookupError:
            return False
        except (PermissionError, OverflowError, ValueError):
            return None
        return True

    @property
    def effective_status(self) -> str:
        """The recorded status, except ``"interrupted"`` for a run recorded as running whose
        writer is gone (killed, or the machine lost power)."""
        if self.status == "running" and self.writer_alive is False:
            return "interrupted"
        return self.status

    @property
    def start_time(self) -> datetime | None:
        return parse_iso(self._attr("start_time"))

    @property
    def end_time(self) -> datetime | None:
        return parse_iso(self._attr("end_time"))

    @property
    def duration_s(self) -> float:
        """End minus start time; for a run without an end time, the longest stream's span."""
        start, end = self.start_time, self.end_time
        if start is not None and end is not None:
            return (end - start).total_seconds()
        spans = [s.t0 + s.duration_s for s in self.streams.values()]
        return max(spans, default=0.0)

    @property
    def streams(self) -> dict[str, Stream]:
        return {name: Stream(self, name) for name in self.h5["streams"]}

    @property
    def events(self) -> list[Event]:
        dataset = self.h5["events"]
        dataset.refresh()
        rows = dataset[()]
        return [Event(float(r["time"]), _decode(r["kind"]), _decode(r["message"])) for r in rows]

    @property
    def results(self) -> Results:
        group = self.h5["results"]
        models = {k: read_statespace_group(g) for k, g in group["models"].items()}
        controllers = {k: read_statespace_group(g) for k, g in group["controllers"].items()}
        metrics = {}
        for name, dataset in group["metrics"].items():
            value = dataset[()]
            value = float(value) if np.ndim(value) == 0 else np.asarray(value)
            metrics[name] = Metric(value, _decode(dataset.attrs.get("unit", "")))
        arrays = {k: d[()] for k, d in group["arrays"].items()}
        attrs = {k: {a: _decode(v) for a, v in d.attrs.items()} for k, d in group["arrays"].items()}
        return Results(models, controllers, metrics, arrays, attrs)

    @property
    def headline(self) -> tuple[str, Metric] | None:
        """The metric named by the ``headline`` attribute, if any: ``(name, Metric)``."""
        name = self._attr("headline")
        if not name or name not in self.h5["results/metrics"]:
            return None
        return name, self.results.metrics[name]

    def __repr__(self) -> str:
        return f"RunFile({str(self.path)!r}, run_id={self.run_id!r}, status={self.status!r})"


def open_run(path: str | Path) -> RunFile:
    """Open a run file for reading: finished, live (being written), or left by a killed writer.

    Example::

        run = open_run("runs/20261212T050102Z-a1b2/run.h5")
        run.metadata["parameters"], run.status
        y = run.streams["sensors"]["sensor"]         # one channel, volts
        sys = run.results.models["beam14"]           # control.StateSpace
    """
    return RunFile(path)


def iter_run_files(folder: str | Path) -> Iterator[Path]:
    """Run files in ``folder``: ``<folder>/<run id>/run.h5`` and ``<folder>/*.h5``, sorted."""
    folder = Path(folder)
    found = set(folder.glob("*/run.h5")) | set(folder.glob("*.h5"))
    yield from sorted(found)


def newest_run(folder: str | Path, experiment: str) -> Path | None:
    """The newest completed run of ``experiment`` in ``folder`` (by start time, to the
    microsecond; run ids only resolve seconds), or None.

    Files that cannot be read as run files are passed over.
    """
    found = []
    for path in iter_run_files(folder):
        try:
            with open_run(path) as run:
                if run.experiment == experiment and run.status == "completed":
                    found.append((run.start_time, run.run_id, path))
        except LabrigError:
            continue
    return max(found)[2] if found else None
