"""HDF5 run files (schema ``labrig-run/1``): the streaming SWMR writer and the reader.

A run file holds one run: metadata as root attributes, streams of samples under
``/streams/<name>/data`` (samples x channels), events in ``/events``, and results under
``/results`` (models, controllers, metrics, arrays). The layout is documented in
``docs/run-file.md``; any HDF5 tool (h5dump, HDFView, MATLAB's ``h5read``) can read it.

:class:`RunWriter` is a :class:`labrig.sink.Sink`: it writes while the run goes, in HDF5's
single-writer/multiple-reader (SWMR) mode, and flushes at least once a second (by a timer, not per
block), so a reader can follow a live run and a writer killed by SIGKILL leaves a file from which
every sample up to the last flush reads back. :func:`open_run` is the reader.

A live file has two moments a reader cannot read it: while the writer lays the file out (a
few milliseconds before SWMR mode starts; HDF5 keeps the file locked), and briefly while the writer
adds a stream or a result (HDF5's SWMR promises readers only appends to existing datasets, so a
reader can meet a new object not yet flushed whole). The first raises :class:`RunFileNotReady`;
in the second, a stream or result not yet readable is left out of what the reader returns, and
what cannot be left out (a group's list of members, the root attributes) raises RunFileNotReady.
``open_run(path, wait_s=...)`` and :func:`read_run` retry until a deadline.

Example::

    with RunWriter("runs/demo.h5", {"experiment": "demo", "run_id": "r1"}) as w:
        w.open_stream("sensors", ["sensor"], ["V"], sample_rate_hz=10_000.0)
        w.write_block("sensors", np.zeros((1000, 1)))
        w.event(0.05, "controller_on")
    run = open_run("runs/demo.h5")
    t, y = run.streams["sensors"].time, run.streams["sensors"].data
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import functools
import json
import math
import os
import socket
import threading
import time
import zlib
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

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
    are stored as JSON text). Samples are buffered a chunk at a time; each whole chunk is
    shuffled and deflated (gzip level ``compression_level``, the dataset's own filters) in a
    compressor thread, so the caller does not wait for zlib, and written as stored bytes
    (``write_direct_chunk``); a flush writes every finished chunk first. A timer thread flushes the
    file at least every ``flush_interval_s`` seconds, so a reader sees data at most that old and a
    killed writer loses at most that much. :meth:`close` records the final status.

    ``layout``, if given, is called with the open ``h5py.File`` after labrig's own layout and
    before SWMR mode starts: the one moment groups, datasets or attributes of the caller's own can
    be added such that a reader of the live file sees them whole. The file stays locked (readers
    get :class:`RunFileNotReady`) until it returns; if it raises, the file is closed and the error
    propagates.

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
        layout: Callable[[h5py.File], None] | None = None,
    ) -> None:
        if layout is not None and not callable(layout):
            raise TypeError(f"layout must be a callable taking the h5py.File, got {layout!r}")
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
        self._compressor: ThreadPoolExecutor | None = None
        self._in_flight: deque[tuple[_StreamState, int, Future]] = deque()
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
        if layout is not None:
            try:
                layout(self._file)
            except BaseException:
                self._file.close()
                raise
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
                    self._submit_chunk(state, block[i : i + state.rows])
                    i += state.rows
                    continue
                take = min(n - i, state.rows - state.fill)
                state.buffer[state.fill : state.fill + take] = block[i : i + take]
                state.fill += take
                i += take
                if state.fill == state.rows:
                    self._submit_chunk(state, state.buffer)
                    state.fill = 0
            self._write_compressed(wait=False)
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

    def timing(self, stream: str, summary: Mapping[str, Any], counts: np.ndarray,
               edges_s: np.ndarray, worker: Mapping[str, Any]) -> None:
        """Store a run's per-tick lateness at ``/streams/<stream>/lateness`` (implements
        :class:`labrig.sink.TimingSink`): the histogram ``counts`` as the dataset, the bin
        ``edges_s`` (s) and the ``summary`` (``period_s``, ``ticks``, ``late``, ``p50_s``,
        ``p99_s``, ``max_s``) as attributes, ``worker`` (the worker's scheduling) as JSON."""
        with self._lock:
            self._check_open()
            state = self._streams.get(stream)
            group = self._file["streams"][state.name if state is not None else stream]
            if "lateness" in group:
                del group["lateness"]
            dataset = group.create_dataset("lateness", data=np.asarray(counts, dtype=np.int64))
            dataset.attrs["edges_s"] = np.asarray(edges_s, dtype=float)
            for key, value in summary.items():
                dataset.attrs[key] = _attr_value(value)
            dataset.attrs["worker"] = to_json(dict(worker))
            self._flush_locked()

    def set_metadata(self, **values: Any) -> None:
        """Set root attributes (for example ``headline="reduction_80hz"``)."""
        with self._lock:
            self._check_open()
            for key, value in values.items():
                if key == "schema":
                    raise ValueError("the schema attribute is fixed")
                self._file.attrs[key] = _attr_value(value)
            self._flush_locked()  # a changed attribute is whole for readers once flushed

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
                self._in_flight.clear()
                if self._compressor is not None:
                    self._compressor.shutdown(wait=True)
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

    def _submit_chunk(self, state: _StreamState, rows: np.ndarray) -> None:
        """Hand one whole chunk (``state.rows`` rows, the next after ``state.committed``) to the
        compressor thread; it is written by :meth:`_write_compressed`."""
        if self._compressor is None:
            self._compressor = ThreadPoolExecutor(
                max_workers=1, thread_name_prefix=f"RunWriter-deflate:{self.path.name}")
        chunk = np.array(rows, dtype="<f8", order="C", copy=True)
        future = self._compressor.submit(_deflate_chunk, chunk, self.compression_level)
        self._in_flight.append((state, state.committed, future))
        state.committed += state.rows

    def _write_compressed(self, wait: bool) -> None:
        """Write the chunks the compressor has finished, in order (all of them when ``wait``):
        resize the dataset to the chunk's end and write its bytes as they are stored."""
        while self._in_flight and (wait or self._in_flight[0][2].done()):
            state, start, future = self._in_flight.popleft()
            data = future.result()
            end = start + state.rows
            if state.dataset.shape[0] < end:
                state.dataset.resize((end, state.channels))
            state.dataset.id.write_direct_chunk((start, 0), data, filter_mask=0)

    def _write_pending(self, state: _StreamState) -> None:
        self._write_compressed(wait=True)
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


def _deflate_chunk(chunk: np.ndarray, level: int) -> bytes:
    """A chunk of float64 samples as HDF5 stores it through the run file's filter pipeline:
    the shuffle filter (byte k of every value together, k = 0..7), then deflate (zlib stream) at
    ``level``. Runs in the compressor thread; zlib releases the GIL while it compresses."""
    shuffled = chunk.view(np.uint8).reshape(-1, 8).T.tobytes()
    return zlib.compress(shuffled, level)


def _check_result_name(name: str) -> None:
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise ValueError(f"name must be a non-empty result name without '/', got {name!r}")


# --- the reader -----------------------------------------------------------------------------------

T = TypeVar("T")

#: What h5py raises when a live file changes under a reader (an object past the end of the file
#: the reader knows, a checksum that does not match, a link whose object is not there yet), and
#: what a model group not yet written whole raises (ConfigError is a ValueError).
_READ_ERRORS = (KeyError, OSError, RuntimeError, ValueError)
#: HDF5 reads a metadata block whose checksum fails again and again, sleeping 1, 2, 4, ... ns in
#: between; its default of 100 attempts sleeps ~2**100 ns (for ever) on a block a live writer
#: has moved. 24 attempts give up after ~17 ms and let the reader open the file afresh.
METADATA_READ_ATTEMPTS = 24
#: HDF5 writes a new file's superblock at once; a run file still empty after this long was left
#: by a writer that stopped as it created it.
_EMPTY_GRACE_S = 10.0


class RunFileNotReady(LabrigError):
    """A live run file cannot be read at this moment: its writer is still laying the file out
    (before SWMR mode starts), or is adding a stream or a result not yet flushed whole. Reading
    again a moment later works; ``open_run(path, wait_s=...)`` and :func:`read_run` retry until a
    deadline.

    Example::

        try:
            run = open_run(path)
        except RunFileNotReady:
            run = open_run(path, wait_s=5.0)
    """

    def __init__(self, path: str | Path, message: str) -> None:
        self.path = Path(path)
        super().__init__(message)


def _not_ready_message(path: Path) -> str:
    return (f"run file {path} is being created by a running experiment; not ready yet, "
            "retry in a second")


@functools.cache
def _read_attempts_setter() -> Any:
    """HDF5's ``H5Pset_metadata_read_attempts`` from the library h5py runs on (found through an
    h5py extension module, whose dependencies the loader searches), or None where the loader
    cannot find it that way; h5py does not wrap it."""
    try:
        function = ctypes.CDLL(h5py.h5p.__file__).H5Pset_metadata_read_attempts
    except (OSError, AttributeError):
        return None
    function.argtypes = [ctypes.c_int64, ctypes.c_uint]
    function.restype = ctypes.c_int
    return function


def _reader_fapl() -> h5py.h5p.PropFAID:
    """File access properties of a reader: :data:`METADATA_READ_ATTEMPTS` where settable."""
    fapl = h5py.h5p.create(h5py.h5p.FILE_ACCESS)
    setter = _read_attempts_setter()
    if setter is not None:
        setter(fapl.id, METADATA_READ_ATTEMPTS)
    return fapl


def _open_failure(path: Path, exc: OSError) -> LabrigError:
    """The error to report for an HDF5 open of the run file ``path`` that failed with ``exc``."""
    text = str(exc)
    if exc.errno == errno.EAGAIN or "unable to lock file" in text:
        # only a writer that has not started SWMR mode holds the file's lock: the layout window
        return RunFileNotReady(path, _not_ready_message(path))
    if "not already open for SWMR writing" in text:
        # marked as open for writing, not in SWMR mode, and nobody holds the lock
        if os.environ.get("HDF5_USE_FILE_LOCKING", "").upper() == "FALSE":
            return RunFileNotReady(path, (
                f"run file {path} is being created by a running experiment, or its writer "
                "stopped while creating it (with HDF5_USE_FILE_LOCKING=FALSE the two look "
                "alike); retry in a second"))
        return LabrigError(
            f"run file {path} was left unfinished: its writer stopped (was killed) while laying "
            "the file out, before the run recorded anything; it holds no samples, events or "
            "results")
    try:
        info = path.stat()
    except OSError:
        info = None
    if info is not None and info.st_size == 0:
        if time.time() - info.st_mtime < _EMPTY_GRACE_S:
            return RunFileNotReady(path, _not_ready_message(path))
        return LabrigError(
            f"run file {path} is empty: its writer stopped (was killed) as it created the file, "
            "before the run recorded anything")
    return LabrigError(f"{path}: not a readable HDF5 run file ({exc})")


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
    time vector in seconds, ``stream["sensor"]`` one channel, ``read(start_s, stop_s)`` a window,
    ``rows(first, stop)`` samples by index.

    Example: ``t, y = run.streams["sensors"].read(10.0, 12.0)``.
    """

    def __init__(self, run: RunFile, name: str) -> None:
        self._run = run
        self.name = name
        with run._reading(f"stream {name!r}"):
            attrs = self.dataset.attrs
            self.channels: list[str] = _decode(attrs["channels"])
            self.units: list[str] = _decode(attrs["units"])
            self.sample_rate_hz = float(attrs["sample_rate_hz"])
            self.t0 = float(attrs["t0"])

    @property
    def dataset(self) -> h5py.Dataset:
        """The ``h5py.Dataset`` (refreshed), for reading slices of a long stream lazily."""
        with self._run._reading(f"stream {self.name!r}"):
            dataset = self._run.h5["streams"][self.name]["data"]
            dataset.refresh()
        return dataset

    @property
    def n_samples(self) -> int:
        return int(self.dataset.shape[0])

    @property
    def lateness(self) -> dict[str, Any] | None:
        """The per-tick lateness of the run behind this stream (``period_s``, ``ticks``,
        ``late``, ``p50_s``, ``p99_s``, ``max_s``, ``counts``, ``edges_s``, ``worker``), or
        ``None`` when the run did not measure it (a fast simulator run)."""
        with self._run._reading(f"stream {self.name!r}"):
            group = self._run.h5["streams"][self.name]
            if "lateness" not in group:
                return None
            dataset = group["lateness"]
            out: dict[str, Any] = {k: _decode(v) for k, v in dataset.attrs.items()}
            out["counts"] = dataset[()]
            out["worker"] = json.loads(out.get("worker") or "{}")
        return out


    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.dataset.shape)

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.sample_rate_hz

    @property
    def data(self) -> np.ndarray:
        """Every sample, shape ``(samples, channels)``."""
        return self.rows()

    def rows(self, first: int = 0, stop: int | None = None) -> np.ndarray:
        """Samples ``first`` to ``stop - 1`` (all from ``first`` when ``stop`` is None), shape
        ``(samples, channels)``. Example: ``stream.rows(0, 1000)``."""
        dataset = self.dataset
        with self._run._reading(f"samples of stream {self.name!r}"):
            return dataset[first:stop]

    @property
    def time(self) -> np.ndarray:
        """Seconds since the run's start of each sample: ``t0 + k / sample_rate_hz``."""
        return self.t0 + np.arange(self.n_samples) / self.sample_rate_hz

    def read(self, start_s: float | None = None, stop_s: float | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """Samples with ``start_s <= t < stop_s``: ``(time (n,), data (n, channels))``."""
        n = self.n_samples
        first = 0 if start_s is None else math.ceil((start_s - self.t0) * self.sample_rate_hz)
        last = n if stop_s is None else math.ceil((stop_s - self.t0) * self.sample_rate_hz)
        first, last = max(0, min(first, n)), max(0, min(last, n))
        last = max(first, last)
        return self.t0 + np.arange(first, last) / self.sample_rate_hz, self.rows(first, last)

    def __getitem__(self, channel: str) -> np.ndarray:
        try:
            k = self.channels.index(channel)
        except ValueError:
            raise KeyError(f"stream {self.name!r} has no channel {channel!r}; "
                           f"channels: {self.channels}") from None
        dataset = self.dataset
        with self._run._reading(f"samples of stream {self.name!r}"):
            return dataset[:, k]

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


def _read_metric(dataset: h5py.Dataset) -> Metric:
    value = dataset[()]
    value = float(value) if np.ndim(value) == 0 else np.asarray(value)
    return Metric(value, _decode(dataset.attrs.get("unit", "")))


def _writer_alive(status: str, host: str, pid: Any) -> bool | None:
    """Whether the writer of a file recorded with ``status``, ``host``, ``pid`` still exists
    (None: another host's, or not to be told)."""
    if status != "running":
        return False
    if host != socket.gethostname():
        return None
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError, TypeError):
        return None
    return True


class RunFile:
    """A run file opened for reading (also while it is being written, or after its writer died).

    ``metadata`` (root attributes, ``parameters`` and ``seeds`` decoded from JSON), ``streams``
    (:class:`Stream` by name), ``events`` (list of :class:`Event`), ``results`` (:class:`Results`).
    :meth:`refresh` re-reads a live file. Use :func:`open_run` to get one.

    Reading a live file can meet a part its writer is adding right then. A stream or a result
    that is not readable whole yet is left out of ``streams`` and ``results``; anything else
    (the list of streams, the root attributes) raises :class:`RunFileNotReady` (``refresh()`` and
    read again, or use :func:`read_run`). A part that cannot be read in a file whose writer is
    gone raises a LabrigError naming it.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise LabrigError(f"{self.path}: no such run file")
        self._file: h5py.File | None = None
        self._open()

    def _open(self) -> None:
        flags = h5py.h5f.ACC_RDONLY | h5py.h5f.ACC_SWMR_READ
        try:
            fid = h5py.h5f.open(os.fsencode(self.path), flags, fapl=_reader_fapl())
        except OSError as exc:
            raise _open_failure(self.path, exc) from None
        self._file = h5py.File(fid)
        try:
            with self._reading("its root attributes"):
                schema = _decode(self._file.attrs.get("schema", ""))
            if schema != SCHEMA:
                raise ConfigError(self.path, "schema", f"{SCHEMA!r} (a labrig run file)",
                                  schema or "no schema attribute")
            with self._reading("its layout (/streams, /events, /results)"):
                for name in ("streams", "events", "results"):
                    self._file[name]
        except BaseException:
            self.close()
            raise

    @contextlib.contextmanager
    def _reading(self, what: str) -> Iterator[None]:
        """Report what h5py raises while reading ``what`` as :class:`RunFileNotReady` (the writer
        is live: the file changed under the reader) or as a LabrigError naming the part."""
        try:
            yield
        except RunFileNotReady:
            raise
        except _READ_ERRORS as exc:
            raise self._read_failure(what, exc) from None

    def _read_failure(self, what: str, exc: Exception) -> LabrigError:
        try:
            status = self._raw_attr("status")
            alive = _writer_alive(status, self._raw_attr("host"), self._raw_attr("pid", -1))
        except _READ_ERRORS:
            status, alive = "running", None
        if status == "running" and alive is not False:
            return RunFileNotReady(self.path, (
                f"run file {self.path} is being written by a running experiment, which was "
                f"adding {what} as it was read; not ready yet, retry in a second "
                f"({type(exc).__name__}: {exc})"))
        if isinstance(exc, LabrigError):
            return exc
        cause = ("its writer was killed while writing it" if status == "running"
                 else "the file is damaged")
        return LabrigError(f"{self.path}: {what} cannot be read "
                           f"({type(exc).__name__}: {exc}); {cause}")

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
        with self._reading("its root attributes"):
            items = list(self.h5.attrs.items())
        for key, value in items:
            value = _decode(value)
            if key in JSON_ATTRIBUTES and isinstance(value, str) and value:
                value = json.loads(value)
            out[key] = value
        return out

    def _raw_attr(self, key: str, default: Any = "") -> Any:
        return _decode(self.h5.attrs.get(key, default))

    def _attr(self, key: str, default: Any = "") -> Any:
        with self._reading(f"its root attribute {key!r}"):
            return self._raw_attr(key, default)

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
        return _writer_alive(self.status, self._attr("host"), self._attr("pid", -1))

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
        """Streams by name. In a live file, a stream the writer is adding right then is left out
        until it can be read whole (``refresh()`` shows it)."""
        with self._reading("/streams"):
            names = list(self.h5["streams"])
        out = {}
        for name in names:
            try:
                out[name] = Stream(self, name)
            except RunFileNotReady:
                continue  # only raised while the writer is live: the stream is being added
        return out

    @property
    def events(self) -> list[Event]:
        with self._reading("/events"):
            dataset = self.h5["events"]
            dataset.refresh()
            rows = dataset[()]
        return [Event(float(r["time"]), _decode(r["kind"]), _decode(r["message"])) for r in rows]

    @property
    def results(self) -> Results:
        """Models, controllers, metrics and arrays. In a live file, a result the writer is
        adding right then is left out until it can be read whole (``refresh()`` shows it)."""
        models = self._each("results/models", read_statespace_group)
        controllers = self._each("results/controllers", read_statespace_group)
        metrics = self._each("results/metrics", _read_metric)
        arrays = self._each("results/arrays", lambda d: (
            d[()], {a: _decode(v) for a, v in d.attrs.items()}))
        return Results(models, controllers, metrics, {k: v[0] for k, v in arrays.items()},
                       {k: v[1] for k, v in arrays.items()})

    def _each(self, group: str, read: Callable[[Any], T]) -> dict[str, T]:
        """``read(member)`` for every member of ``group``, by name; members a live writer is
        adding right then are left out."""
        with self._reading(f"/{group}"):
            names = list(self.h5[group])
        out = {}
        for name in names:
            try:
                with self._reading(f"/{group}/{name}"):
                    out[name] = read(self.h5[group][name])
            except RunFileNotReady:
                continue  # only raised while the writer is live: the member is being added
        return out

    @property
    def headline(self) -> tuple[str, Metric] | None:
        """The metric named by the ``headline`` attribute, if any (and readable): ``(name,
        Metric)``."""
        name = self._attr("headline")
        if not name:
            return None
        metric = self._each("results/metrics", _read_metric).get(name)
        return None if metric is None else (name, metric)

    def __repr__(self) -> str:
        return f"RunFile({str(self.path)!r}, run_id={self.run_id!r}, status={self.status!r})"


def _retry(attempt: Callable[[], T], path: Path, wait_s: float, poll_s: float) -> T:
    """``attempt()`` again every ``poll_s`` while it raises RunFileNotReady (or ``path`` does not
    exist yet) and ``wait_s`` seconds have not passed; then its result or its error."""
    if not (wait_s >= 0 and math.isfinite(wait_s)):
        raise ValueError(f"wait_s must be a finite number of seconds >= 0, got {wait_s!r}")
    if not (poll_s > 0 and math.isfinite(poll_s)):
        raise ValueError(f"poll_s must be a positive number of seconds, got {poll_s!r}")
    deadline = time.monotonic() + wait_s
    while True:
        if path.exists() or time.monotonic() >= deadline:
            try:
                return attempt()
            except RunFileNotReady:
                if time.monotonic() >= deadline:
                    raise
        time.sleep(max(0.0, min(poll_s, deadline - time.monotonic())))


def open_run(path: str | Path, *, wait_s: float = 0.0, poll_s: float = 0.05) -> RunFile:
    """Open a run file for reading: finished, live (being written), or left by a killed writer.

    A live file its writer is still laying out raises :class:`RunFileNotReady`; with ``wait_s``
    seconds, ``open_run`` tries again every ``poll_s`` until it opens (also waiting for the file
    to appear) or the time is up. To read a live file whole, use :func:`read_run`.

    Example::

        run = open_run("runs/20261212T050102Z-a1b2/run.h5")
        run.metadata["parameters"], run.status
        y = run.streams["sensors"]["sensor"]         # one channel, volts
        sys = run.results.models["beam14"]           # control.StateSpace
        live = open_run("runs/20261212T050102Z-a1b2/run.h5", wait_s=5.0)   # just started
    """
    path = Path(path)
    return _retry(lambda: RunFile(path), path, wait_s, poll_s)


def read_run(path: str | Path, read: Callable[[RunFile], T], *, wait_s: float = 0.0,
             poll_s: float = 0.05) -> T:
    """``read(run)`` on the run file at ``path``, opened afresh and read again every ``poll_s``
    while the live file is not ready (:class:`RunFileNotReady`) until ``wait_s`` seconds pass.
    ``read`` must not keep the RunFile (it is closed on return).

    Example::

        n = read_run(path, lambda run: run.streams["sensors"].n_samples, wait_s=5.0)
    """
    path = Path(path)

    def attempt() -> T:
        with RunFile(path) as run:
            return read(run)

    return _retry(attempt, path, wait_s, poll_s)


def iter_run_files(folder: str | Path) -> Iterator[Path]:
    """Run files in ``folder``: ``<folder>/<run id>/run.h5`` and ``<folder>/*.h5``, sorted."""
    folder = Path(folder)
    found = set(folder.glob("*/run.h5")) | set(folder.glob("*.h5"))
    yield from sorted(found)


def newest_run(folder: str | Path, experiment: str) -> Path | None:
    """The newest completed run of ``experiment`` in ``folder`` (by start time, to the
    microsecond; run ids only resolve seconds), or None.

    Files that cannot be read as run files (also live ones not ready yet) are passed over.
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
