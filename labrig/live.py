"""Live dashboards in Rerun: a sink that streams every acquired block, with a default blueprint.

:class:`RerunSink` implements :class:`labrig.sink.Sink` over its own ``rerun.RecordingStream`` (one
per run). Blocks go out with ``send_columns`` on the ``time`` timeline (seconds since the run's
start), one entity per logical channel (``/rig/sensor``, ``/rig/act1``; streams other than
``sensors`` and ``actuators``, or their repeats ``sensors_2``..., go to ``/<stream>/<channel>``),
with the unit in the series name
(``sensor [V]``). Events become text-log entries at ``/events``. From the ``sensors`` stream the
sink also logs a live amplitude spectrum per sensor (``/spectrum/<sensor>``, a bar chart over
frequency in Hz) and, for a rig whose sensors form a grid (the plate's 5 x 5), the RMS vibration
per patch as a tensor at ``/grid/rms``.

Modes: ``save`` writes an ``.rrd`` file (open it later with ``rerun FILE.rrd``); ``spawn`` also
starts the native viewer (or uses one already listening) and streams to it; ``serve`` also starts
a gRPC server and the web viewer, both bound to 127.0.0.1, and streams to them; ``off`` is no live
sink at all (see :func:`make_live_sink`). ``spawn`` and ``serve`` save the ``.rrd`` file too, so a
run can always be replayed.

Example::

    sink = RerunSink("runs/r1/run.rrd", run_id="r1", grid=None)
    sink.open_stream("sensors", ["sensor"], ["V"], 10_000.0)
    sink.write_block("sensors", block)             # (samples, 1), volts
    sink.event(11.5, "controller_on", "K5")
    sink.close()
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import quote

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from labrig.errors import LabrigError

LIVE_MODES = ("save", "spawn", "serve", "off")
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
_SCALARS = rr.Scalars.descriptor_scalars()
RIG_GRIDS: dict[str, tuple[int, int]] = {"plate": (5, 5)}
EVENT_LEVELS = {
    "amplifier_fault": "ERROR",
    "failed": "ERROR",
    "over_range": "WARN",
    "clamp": "WARN",
    "aborted": "WARN",
}


def amplitude_spectrum(x: np.ndarray, sample_rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Single-sided amplitude spectrum of each column of ``x`` (shape ``(samples, channels)``)
    with a Hann window, scaled so a sine of amplitude ``a`` on a bin shows a peak of ``a``
    (Heinzel, Ruediger, Schilling 2002, "Spectrum and spectral density estimation by the DFT",
    sec. 9: divide by the window's sum, double every bin but DC and Nyquist).

    Returns ``(frequency_hz (bins,), amplitude (bins, channels))`` in the units of ``x``.
    Example: ``f, a = amplitude_spectrum(y, 10_000.0)``.
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    n = x.shape[0]
    if n < 2:
        raise ValueError(f"x needs at least 2 samples, got {n}")
    window = np.hanning(n + 1)[:-1] if n > 2 else np.ones(n)
    spectrum = np.abs(np.fft.rfft(x * window[:, None], axis=0)) * (2.0 / window.sum())
    spectrum[0] /= 2.0
    if n % 2 == 0:
        spectrum[-1] /= 2.0
    return np.fft.rfftfreq(n, 1.0 / sample_rate_hz), spectrum


def default_blueprint(
    sensors: Sequence[str],
    actuators: Sequence[str],
    grid: tuple[int, int] | None = None,
    *,
    window_s: float = 2.0,
) -> rrb.Blueprint:
    """The default dashboard of a rig: time series of the sensors and of the actuators over the
    last ``window_s`` seconds, the sensors' amplitude spectrum, the events, and for a rig with a
    sensor ``grid`` (rows, columns) a tensor view of the RMS vibration per patch.

    Example: ``default_blueprint(["sensor"], ["act1", "act2"])``.
    """
    recent = rrb.VisibleTimeRange(
        "time",
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-float(window_s)),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )
    left = [
        rrb.TimeSeriesView(name="Sensors", origin="/rig",
                           contents=[f"+ /rig/{s}" for s in sensors] or ["- /**"],
                           time_ranges=recent),
        rrb.TimeSeriesView(name="Actuators", origin="/rig",
                           contents=[f"+ /rig/{a}" for a in actuators] or ["- /**"],
                           time_ranges=recent),
    ]
    right: list[rrb.View] = [
        rrb.BarChartView(name="Sensor amplitude spectrum", origin="/spectrum"),
    ]
    if grid is not None:
        right.append(rrb.TensorView(name=f"RMS per patch ({grid[0]} x {grid[1]})",
                                    origin="/grid/rms"))
    right.append(rrb.TextLogView(name="Events", origin="/events"))
    return rrb.Blueprint(rrb.Horizontal(rrb.Vertical(*left), rrb.Vertical(*right)),
                         collapse_panels=True)


@dataclass
class _LiveStream:
    name: str
    paths: list[str]
    sample_rate_hz: float
    t0: float
    batch: int
    buffer: np.ndarray
    fill: int = 0
    sent: int = 0
    ns_per_sample: float = field(init=False)

    def __post_init__(self) -> None:
        self.ns_per_sample = 1e9 / self.sample_rate_hz


class RerunSink:
    """Stream a run to Rerun (see the module docstring for paths, modes and views).

    ``rrd_path``: the recording file (written in every mode). ``mode``: ``save``, ``spawn`` or
    ``serve``. ``grid``: (rows, columns) of the sensor grid, for the RMS-per-patch view (the
    plate's is (5, 5)); ``None`` for no grid. ``batch_s``: samples are sent in batches of this
    many seconds (at least one block), which keeps the cost per sample low. ``spectrum_window_s``
    and ``spectrum_period_s``: length of the spectrum and RMS window and how often they are
    recomputed. ``spectrum_max_hz``: highest frequency shown (default: half the sample rate).
    ``grpc_port`` / ``web_port``: ports of the viewer (``spawn``) or of the server and web viewer
    (``serve``), on 127.0.0.1. ``viewer_command``: the program started for ``spawn``/``serve``
    (default: this Python's ``rerun_cli``).

    Example::

        sink = RerunSink("run.rrd", mode="save", run_id="r1", grid=(5, 5))
    """

    def __init__(
        self,
        rrd_path: str | Path,
        mode: str = "save",
        *,
        run_id: str | None = None,
        grid: tuple[int, int] | None = None,
        batch_s: float = 0.2,
        spectrum_window_s: float = 1.0,
        spectrum_period_s: float = 1.0,
        spectrum_max_hz: float | None = None,
        grpc_port: int = DEFAULT_GRPC_PORT,
        web_port: int = DEFAULT_WEB_PORT,
        viewer_command: Sequence[str] | None = None,
    ) -> None:
        if mode not in LIVE_MODES[:3]:
            raise ValueError(f"mode must be one of {LIVE_MODES[:3]} ('off' is no sink), "
                             f"got {mode!r}")
        for arg, value in (("batch_s", batch_s), ("spectrum_window_s", spectrum_window_s),
                           ("spectrum_period_s", spectrum_period_s)):
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{arg} must be a positive number of seconds, got {value!r}")
        if grid is not None and (len(grid) != 2 or min(grid) < 1):
            raise ValueError(f"grid must be (rows, columns) of positive integers, got {grid!r}")
        self.rrd_path = Path(rrd_path)
        self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
        self.mode = mode
        self.grid = tuple(int(g) for g in grid) if grid is not None else None
        self.batch_s = float(batch_s)
        self.spectrum_window_s = float(spectrum_window_s)
        self.spectrum_period_s = float(spectrum_period_s)
        self.spectrum_max_hz = spectrum_max_hz
        self.grpc_port = int(grpc_port)
        self.web_port = int(web_port)
        self.viewer_url: str | None = None
        self.viewer_pid: int | None = None
        self._viewer_process: subprocess.Popen | None = None
        self._viewer_command = list(viewer_command) if viewer_command else [
            sys.executable, "-m", "rerun_cli"]
        self._streams: dict[str, _LiveStream] = {}
        self._closed = False
        self._sensors: list[str] = []
        self._actuators: list[str] = []
        self._sensor_stream = ""
        self._offsets: dict[int, np.ndarray] = {}
        self._layout: tuple[tuple[str, ...], tuple[str, ...]] = ((), ())
        self._ring: np.ndarray | None = None
        self._ring_pos = 0
        self._ring_fill = 0
        self._since_spectrum = 0
        self._abscissa_sent = False
        self.recording = rr.RecordingStream("labrig", recording_id=run_id)
        sinks: list = [rr.FileSink(str(self.rrd_path))]
        if mode in ("spawn", "serve"):
            grpc_url = self._start_viewer()
            if grpc_url is not None:
                sinks.insert(0, rr.GrpcSink(grpc_url))
        self.recording.set_sinks(*sinks)

    # --- viewer processes ---

    def _start_viewer(self) -> str | None:
        """Start (or find) the viewer or server on 127.0.0.1; its gRPC URL, or ``None`` with a
        warning when it could not be started (the run then only saves the ``.rrd`` file)."""
        grpc_url = f"rerun+http://127.0.0.1:{self.grpc_port}/proxy"
        if self.mode == "serve":
            args = ["--serve-web", "--bind", "127.0.0.1", "--port", str(self.grpc_port),
                    "--web-viewer-port", str(self.web_port)]
            ready_ports = (self.grpc_port, self.web_port)
            self.viewer_url = (f"http://127.0.0.1:{self.web_port}/?url="
                               f"{quote(grpc_url, safe='')}")
        else:
            args = ["--bind", "127.0.0.1", "--port", str(self.grpc_port),
                    "--hide-welcome-screen", "--expect-data-soon"]
            ready_ports = (self.grpc_port,)
            self.viewer_url = grpc_url
        if all(_port_open(p) for p in ready_ports):
            return grpc_url
        env = dict(os.environ, RERUN_APP_ONLY="true")
        try:
            process = subprocess.Popen(
                [*self._viewer_command, *args], stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                start_new_session=True,
            )
        except OSError as exc:
            warnings.warn(f"could not start the Rerun viewer ({exc}); the run is saved to "
                          f"{self.rrd_path} only", RuntimeWarning, stacklevel=3)
            self.viewer_url = None
            return None
        self.viewer_pid = process.pid
        self._viewer_process = process
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline:
            if all(_port_open(p) for p in ready_ports):
                return grpc_url
            if process.poll() is not None:
                break
            time.sleep(0.05)
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGTERM)
        process.wait(timeout=10.0)
        self._viewer_process = None
        warnings.warn(
            f"the Rerun viewer ({' '.join(self._viewer_command)}) did not come up on 127.0.0.1:"
            f"{self.grpc_port} (exit code {process.poll()}); the run is saved to "
            f"{self.rrd_path} only", RuntimeWarning, stacklevel=3)
        self.viewer_url = None
        self.viewer_pid = None
        return None

    # --- Sink protocol ---

    def open_stream(
        self,
        name: str,
        channels: Sequence[str],
        units: Sequence[str],
        sample_rate_hz: float,
        t0: float = 0.0,
    ) -> None:
        """Declare a stream: one entity per channel, named ``<channel> [<unit>]``."""
        channels = [str(c) for c in channels]
        units = [str(u) for u in units]
        if len(units) != len(channels) or not channels:
            raise ValueError(f"stream {name!r} needs one unit per channel, got channels="
                             f"{channels} units={units}")
        if not (sample_rate_hz > 0 and math.isfinite(sample_rate_hz)):
            raise ValueError(f"sample_rate_hz must be a positive number, got {sample_rate_hz!r}")
        self._check_open()
        if name in self._streams:
            self._send(self._streams[name])
        role = _role(name)
        prefix = "/rig" if role else f"/{name}"
        paths = [f"{prefix}/{c}" for c in channels]
        for path, channel, unit in zip(paths, channels, units, strict=True):
            self.recording.log(path, rr.SeriesLines(names=[f"{channel} [{unit}]"]), static=True)
        batch = max(1, round(self.batch_s * sample_rate_hz))
        self._streams[name] = _LiveStream(
            name=name, paths=paths, sample_rate_hz=float(sample_rate_hz), t0=float(t0),
            batch=batch, buffer=np.empty((len(channels), batch)),
        )
        if role == "sensors":
            self._sensor_stream = name
            self._sensors = channels
            window = max(2, round(self.spectrum_window_s * sample_rate_hz))
            self._ring = np.zeros((window, len(channels)))
            self._ring_pos = 0
            self._ring_fill = 0
            self._since_spectrum = 0
            self._abscissa_sent = False
        elif role == "actuators":
            self._actuators = channels
        layout = (tuple(self._sensors), tuple(self._actuators))
        if role and layout != self._layout:
            self._layout = layout
            self.recording.send_blueprint(
                default_blueprint(self._sensors, self._actuators, self._grid_for_sensors()),
                make_active=True, make_default=True)

    def _grid_for_sensors(self) -> tuple[int, int] | None:
        if self.grid and self.grid[0] * self.grid[1] == len(self._sensors):
            return self.grid
        return None

    def write_block(self, name: str, data: np.ndarray) -> None:
        """Queue ``data`` (shape ``(samples, channels)``) for the viewer; sent in batches."""
        stream = self._streams.get(name)
        if stream is None:
            raise KeyError(f"stream {name!r} was not opened (open_stream first)")
        block = np.asarray(data, dtype=float)
        if block.ndim == 1 and len(stream.paths) == 1:
            block = block[:, None]
        if block.ndim != 2 or block.shape[1] != len(stream.paths):
            raise ValueError(f"data for stream {name!r} must have shape (samples, "
                             f"{len(stream.paths)}), got {block.shape}")
        self._check_open()
        n = block.shape[0]
        if stream.fill + n > stream.buffer.shape[1]:
            self._send(stream)
        if n >= stream.batch:
            self._send_columns(stream, block.T)
        else:
            stream.buffer[:, stream.fill : stream.fill + n] = block.T
            stream.fill += n
            if stream.fill >= stream.batch:
                self._send(stream)
        if name == self._sensor_stream:
            self._update_spectrum(stream, block)

    def event(self, t: float, kind: str, message: str = "") -> None:
        """Log an event at ``t`` seconds as a text entry at ``/events``."""
        self._check_open()
        self.recording.set_time("time", duration=float(t))
        text = f"{kind}: {message}" if message else kind
        self.recording.log("/events", rr.TextLog(text, level=EVENT_LEVELS.get(kind, "INFO")))

    def close(self) -> None:
        """Send what is queued and close the recording (the ``.rrd`` file is complete after)."""
        if self._closed:
            return
        for stream in self._streams.values():
            self._send(stream)
        self._closed = True
        try:
            self.recording.flush(timeout_sec=5.0)
        except RuntimeError as exc:
            warnings.warn(f"the Rerun viewer did not take every message ({exc}); the recording "
                          f"is complete in {self.rrd_path}", RuntimeWarning, stacklevel=2)
        self.recording.disconnect()

    @property
    def closed(self) -> bool:
        return self._closed

    def stop_viewer(self) -> None:
        """Stop the viewer or server this sink started (it outlives the run otherwise, so the
        dashboard stays open); one that was already running is left alone."""
        if self.viewer_pid is None:
            return
        try:
            os.killpg(self.viewer_pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        if self._viewer_process is not None:
            self._viewer_process.wait(timeout=10.0)
            self._viewer_process = None
        self.viewer_pid = None

    def __enter__(self) -> RerunSink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- internals ---

    def _check_open(self) -> None:
        if self._closed:
            raise LabrigError(f"{self.rrd_path}: the live recording is closed")

    def _send(self, stream: _LiveStream) -> None:
        if stream.fill:
            self._send_columns(stream, stream.buffer[:, : stream.fill])
            stream.fill = 0

    def _send_columns(self, stream: _LiveStream, columns: np.ndarray) -> None:
        """Send ``columns`` (shape ``(channels, samples)``) with one ``send_columns`` per channel,
        the time column built once, as integer nanoseconds, each sample a one-scalar row."""
        n = columns.shape[1]
        k = np.arange(stream.sent, stream.sent + n, dtype=float)
        nanos = np.round(stream.t0 * 1e9 + k * stream.ns_per_sample).astype(np.int64)
        index = [rr.TimeColumn("time", duration=nanos.view("timedelta64[ns]"))]
        offsets = self._offsets.get(n)
        if offsets is None:
            offsets = self._offsets[n] = np.arange(n + 1, dtype=np.int32)
        rows = np.ascontiguousarray(columns)
        for path, row in zip(stream.paths, rows, strict=True):
            column = rr.ComponentColumn(_SCALARS, rr.components.ScalarBatch(row), offsets=offsets)
            self.recording.send_columns(path, indexes=index, columns=[column])
        stream.sent += n

    def _update_spectrum(self, stream: _LiveStream, block: np.ndarray) -> None:
        """Keep the last window of sensor samples in a ring; every period, log the amplitude
        spectrum per sensor and, for a grid rig, the RMS per patch over that window."""
        ring = self._ring
        if ring is None:
            return
        window = ring.shape[0]
        tail = block[-window:]
        m = tail.shape[0]
        first = min(m, window - self._ring_pos)
        ring[self._ring_pos : self._ring_pos + first] = tail[:first]
        ring[: m - first] = tail[first:]
        self._ring_pos = (self._ring_pos + m) % window
        self._ring_fill = min(window, self._ring_fill + m)
        self._since_spectrum += block.shape[0]
        period = max(1, round(self.spectrum_period_s * stream.sample_rate_hz))
        if self._ring_fill < window or self._since_spectrum < period:
            return
        self._since_spectrum = 0
        recent = np.concatenate((ring[self._ring_pos :], ring[: self._ring_pos]))
        t_end = stream.t0 + (stream.sent + stream.fill - 1) / stream.sample_rate_hz
        self.recording.set_time("time", duration=t_end)
        freq, amp = amplitude_spectrum(recent, stream.sample_rate_hz)
        top = self.spectrum_max_hz if self.spectrum_max_hz is not None else freq[-1]
        bins = int(np.searchsorted(freq, top, side="right"))
        values = np.ascontiguousarray(amp[:bins].T)
        for channel, row in zip(self._sensors, values, strict=True):
            if self._abscissa_sent:
                chart = rr.BarChart.from_fields(values=row)
            else:
                chart = rr.BarChart(row, abscissa=freq[:bins])
            self.recording.log(f"/spectrum/{channel}", chart)
        self._abscissa_sent = True
        grid = self._grid_for_sensors()
        if grid is not None:
            rms = np.sqrt(np.mean(recent**2, axis=0)).reshape(grid)
            self.recording.log("/grid/rms", rr.Tensor(rms, dim_names=["row", "column"]))


def _role(stream: str) -> str:
    """``"sensors"`` or ``"actuators"`` for the rig's streams (``sensors``, ``sensors_2``, ...),
    else ``""``."""
    base, _, suffix = stream.partition("_")
    if base in ("sensors", "actuators") and (not suffix or suffix.isdigit()):
        return base
    return ""


def _port_open(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.settimeout(0.2)
        return probe.connect_ex(("127.0.0.1", port)) == 0


def make_live_sink(mode: str, rrd_path: str | Path, **options: object) -> RerunSink | None:
    """The live sink for ``mode`` (``save``, ``spawn``, ``serve``), or ``None`` for ``off``.

    Example: ``make_live_sink("save", "runs/r1/run.rrd", run_id="r1")``.
    """
    if mode not in LIVE_MODES:
        raise ValueError(f"live mode must be one of {LIVE_MODES}, got {mode!r}")
    if mode == "off":
        return None
    return RerunSink(rrd_path, mode, **options)  # type: ignore[arg-type]
