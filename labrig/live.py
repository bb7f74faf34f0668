"""Live dashboards in Rerun: what a screen can show of a run, blueprints per rig and experiment.

:class:`RerunSink` implements :class:`labrig.sink.Sink` over its own ``rerun.RecordingStream`` (one
per run). The run file (``run.h5``, :mod:`labrig.store`) keeps every sample at full rate; the
viewer and the ``.rrd`` recording get what a screen can draw:

- a **display envelope** per channel: the minimum and the maximum of the samples over each display
  interval (``1 / envelope_hz``, 2 ms by default, a whole number of samples), two series per
  entity (``/rig/sensor``: ``sensor min [V]``, ``sensor max [V]``) on the ``time`` timeline
  (seconds since the run's start; each row at its interval's first sample), drawn with Rerun's
  ``MinMax`` aggregation, so a peak is never averaged away at any zoom. Streams other than
  ``sensors`` and ``actuators`` (or their repeats ``sensors_2``...) go to ``/<stream>/<channel>``;
- every ``spectrum_period_s`` (0.25 s), over the last ``spectrum_window_s`` of each sensor: the
  **amplitude spectrum in dB re 1 unit** on a log frequency axis limited to the rig's band,
  with its **peak hold** and the modes of the rig's model marked (a 2-D view: ``x`` is
  :func:`spectrum_x` of the frequency, ``y`` is minus the level in dB; ``/spectrum/sensors`` and
  ``/spectrum/peak_hold`` hold one strip per sensor in stream order, ``/spectrum/focus`` the
  experiment's sensor, ``/spectrum/modes``, ``/spectrum/axes``), the **lock-in
  amplitude** at an experiment's frequency (``/lockin/<sensor>``), and for a rig whose sensors
  form a grid (the plate's 5 x 5) the **RMS per patch** as a table (``/grid/rms``) and on the
  plate's 3-D mesh (``/plate``);
- events as text-log entries at ``/events``; the kinds in ``MARKED_EVENTS`` also as a vertical
  line in the sensor views (``/marks/<kind>_<n>``); an experiment's actuator against its limits
  (``/limits/<actuator>``).

Blueprints: :func:`default_blueprint` lays out the rig's dashboard; an experiment declares its own
with :class:`ExperimentView` (``Experiment(..., live_options={"view": ExperimentView(...)})``),
shown as the first tab. :func:`rig_live_options` reads what the views need from the rig (sensor
grid, band and modes of its model, actuator limits, plate geometry).

Modes: ``save`` writes the ``.rrd`` file (open it later with ``rerun FILE.rrd``); ``spawn`` also
starts the native viewer (or uses one already listening) and streams to it; ``serve`` also starts
a gRPC server and the web viewer, both bound to 127.0.0.1 (the address to open, with
``?url=rerun+http://...``, is printed and is :attr:`RerunSink.viewer_url`; a viewer joining mid-run
gets the newest data first); ``off`` is no live sink at all (:func:`make_live_sink`). The viewer
or server a sink starts stays up after the run so the dashboard can be read, unless
``keep_viewer=False``; the sink prints how to stop it.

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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from labrig.errors import LabrigError

LIVE_MODES = ("save", "spawn", "serve", "off")
DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
#: Memory the ``serve`` gRPC server may use to buffer a run for late viewers (oldest dropped).
SERVER_MEMORY_LIMIT = "512MiB"
_SCALARS = rr.Scalars.descriptor_scalars()
RIG_GRIDS: dict[str, tuple[int, int]] = {"plate": (5, 5)}
EVENT_LEVELS = {
    "amplifier_fault": "ERROR",
    "failed": "ERROR",
    "over_range": "WARN",
    "clamp": "WARN",
    "aborted": "WARN",
}
#: Event kinds drawn as a vertical line in the sensor views.
MARKED_EVENTS = ("controller_on", "controller_off", "amplifier_fault", "over_range", "aborted")
#: Width of the spectrum's log frequency axis in view units (see :func:`spectrum_x`).
SPECTRUM_WIDTH = 300.0
#: Display columns of the spectrum: each draws the largest bin among those it covers.
SPECTRUM_COLUMNS = 1000
#: dB shown below the top of the spectrum's level axis.
SPECTRUM_RANGE_DB = 120.0
_PALETTE = np.array([
    [31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
    [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207],
], dtype=np.uint8)
_LIMIT_COLOUR = [220, 40, 40]
_MARK_COLOUR = [230, 160, 0]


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


def display_envelope(x: np.ndarray, samples_per_interval: int) -> tuple[np.ndarray, np.ndarray]:
    """Minimum and maximum of each column of ``x`` (shape ``(samples, channels)``) over each run
    of ``samples_per_interval`` samples; ``samples`` must be a multiple of it.

    Returns
    -------
    (minimum, maximum), each of shape ``(samples // samples_per_interval, channels)``.

    Examples
    --------
    >>> lo, hi = display_envelope(np.array([[0.0], [2.0], [-1.0], [5.0]]), 2)
    >>> lo.ravel().tolist(), hi.ravel().tolist()
    ([0.0, -1.0], [2.0, 5.0])
    """
    x = np.asarray(x, dtype=float)
    m = int(samples_per_interval)
    if m < 1 or x.ndim != 2 or x.shape[0] % m:
        raise ValueError(f"x must be (samples, channels) with samples a multiple of "
                         f"{samples_per_interval}, got shape {x.shape}")
    folded = x.reshape(x.shape[0] // m, m, x.shape[1])
    return folded.min(axis=1), folded.max(axis=1)


def _nice_below(value: float) -> float:
    """The largest 1, 2 or 5 times a power of ten at or below ``value`` (> 0)."""
    decade = 10.0 ** math.floor(math.log10(value))
    return max(d * decade for d in (1.0, 2.0, 5.0) if d * decade <= value * (1 + 1e-9))


def _nice_above(value: float) -> float:
    """The smallest 1, 2 or 5 times a power of ten at or above ``value`` (> 0)."""
    decade = 10.0 ** math.floor(math.log10(value))
    return min(d * decade for d in (1.0, 2.0, 5.0, 10.0) if d * decade >= value * (1 - 1e-9))


def spectrum_band(modes_hz: Sequence[float], sample_rate_hz: float,
                  resolution_hz: float = 1.0) -> tuple[float, float]:
    """The frequency band (Hz) the spectrum view shows: from half the lowest mode to 1.25 times
    the highest mode of the rig's model, widened to 1-2-5 values and kept within
    [``resolution_hz``, Nyquist]; without modes, [``resolution_hz``, Nyquist].

    Examples
    --------
    >>> spectrum_band([9.96, 52.4, 1287.0], 5000.0)
    (2.0, 2000.0)
    """
    nyquist = sample_rate_hz / 2.0
    modes = [f for f in modes_hz if 0 < f < nyquist]
    if not modes:
        return float(resolution_hz), float(nyquist)
    low = max(resolution_hz, _nice_below(0.5 * min(modes)))
    high = min(nyquist, _nice_above(1.25 * max(modes)))
    if high <= low:
        return float(resolution_hz), float(nyquist)
    return float(low), float(high)


def spectrum_x(frequency_hz: np.ndarray | float, band_hz: tuple[float, float]) -> np.ndarray:
    """Horizontal position in the spectrum view of ``frequency_hz``: 0 at the band's low end,
    :data:`SPECTRUM_WIDTH` at its high end, linear in ``log10(f)``. (The vertical position of a
    level of ``L`` dB is ``-L``.)

    Examples
    --------
    >>> float(spectrum_x(100.0, (10.0, 1000.0)))
    150.0
    """
    lo, hi = math.log10(band_hz[0]), math.log10(band_hz[1])
    f = np.maximum(np.asarray(frequency_hz, dtype=float), 1e-300)
    return SPECTRUM_WIDTH * (np.log10(f) - lo) / (hi - lo)


def model_modes_hz(plant: Any) -> tuple[float, ...]:
    """Natural frequencies (Hz) of the lightly damped modes of a ``control.StateSpace`` plant
    (continuous, or discrete with ``dt``): ``|s| / (2 pi)`` of each eigenvalue pair of ``A``.

    Examples
    --------
    >>> import control
    >>> w = 2 * np.pi * 10.0
    >>> model_modes_hz(control.ss([[0, 1], [-w**2, -0.02 * w]], [[0], [1]], [[1, 0]], 0))
    (10.0,)
    """
    a = np.asarray(plant.A, dtype=float)
    if a.size == 0:
        return ()
    lam = np.linalg.eigvals(a)
    dt = getattr(plant, "dt", 0) or 0
    if dt and dt is not True:
        lam = np.log(lam[np.abs(lam) > 0].astype(complex)) / float(dt)
    pairs = lam[lam.imag > 1e-9]
    f = np.sort(np.abs(pairs)) / (2.0 * np.pi)
    return tuple(float(round(v, 6)) for v in f)


@dataclass(frozen=True)
class ExperimentView:
    """The dashboard an experiment declares: one sensor over the whole run with the events in
    ``marks`` drawn on it, its lock-in amplitude at ``lockin_hz`` over time, and ``actuator``
    against its limits; shown as the first tab, before the rig's dashboard.

    Parameters
    ----------
    title : str
        Name of the tab (``"80 Hz test"``).
    sensor : str
        The sensor to watch.
    lockin_hz : float or None
        Frequency (Hz) of the lock-in amplitude, computed every spectrum period over the spectrum
        window (whole periods, :func:`labrig.analysis.amplitude_at`); ``None`` for none.
    actuator : str or None
        The actuator drawn against its ``limits_v``.
    marks : tuple of str
        Event kinds drawn as vertical lines (default :data:`MARKED_EVENTS`).

    Examples
    --------
    >>> ExperimentView("80 Hz test", sensor="sensor", lockin_hz=80.0, actuator="act1").title
    '80 Hz test'
    """

    title: str
    sensor: str
    lockin_hz: float | None = None
    actuator: str | None = None
    marks: tuple[str, ...] = MARKED_EVENTS

    def __post_init__(self) -> None:
        if self.lockin_hz is not None and not (self.lockin_hz > 0
                                               and math.isfinite(self.lockin_hz)):
            raise ValueError(f"ExperimentView: lockin_hz must be a positive frequency in Hz, "
                             f"got {self.lockin_hz!r}")


def rig_live_options(rig: Any) -> dict[str, Any]:
    """What the live views need from a rig, as :class:`RerunSink` keyword arguments: ``grid``
    (its ``sensor_grid`` or :data:`RIG_GRIDS`), ``modes_hz`` of its model (``rig.plant``),
    ``band_hz`` (:func:`spectrum_band`), ``limits_v`` per actuator, ``full_scale`` of the
    sensors (their DAQ range in their units, the top of the dB axis), and ``plate_m`` (plate and
    patch sizes, m) for a plate rig. Attributes a rig lacks are left out.

    Examples
    --------
    >>> from labrig.rig import Rig
    >>> with Rig.open("beam") as rig:
    ...     rig_live_options(rig)["band_hz"]
    (2.0, 2000.0)
    """
    out: dict[str, Any] = {}
    grid = getattr(rig, "sensor_grid", None) or RIG_GRIDS.get(str(getattr(rig, "name", "")))
    if grid is not None:
        out["grid"] = tuple(int(g) for g in grid)
    plant = getattr(rig, "plant", None)
    rate = getattr(rig, "sample_rate_hz", None)
    if plant is not None and hasattr(plant, "A"):
        out["modes_hz"] = model_modes_hz(plant)
        if rate:
            out["band_hz"] = spectrum_band(out["modes_hz"], float(rate))
    actuators = getattr(rig, "actuators", None)
    limits = getattr(rig, "limits_v", None)
    if actuators is not None and limits is not None:
        out["limits_v"] = {str(a): (float(lo), float(hi))
                           for a, (lo, hi) in zip(actuators, np.asarray(limits), strict=True)}
    cal = getattr(rig, "calibration", None)
    sensors = getattr(cal, "sensors", None)
    if sensors:
        out["full_scale"] = max(max(abs(v) for v in s.daq_range_v) / abs(s.volts_per_unit)
                                for s in sensors.values())
    table = getattr(getattr(cal, "plant", None), "table", None) or {}
    structure = table.get("structure", {}) if isinstance(table, Mapping) else {}
    if structure.get("kind") == "plate":
        patches = table.get("patches", {})
        out["plate_m"] = (float(structure.get("size_x_m", 0.335)),
                          float(structure.get("size_y_m", 0.365)),
                          float(patches.get("size_x_m", 0.025)),
                          float(patches.get("size_y_m", 0.050)))
    return out


def _colour(k: int) -> list[int]:
    return [int(c) for c in _PALETTE[k % len(_PALETTE)]]


def _recent(window_s: float) -> rrb.VisibleTimeRange:
    return rrb.VisibleTimeRange(
        "time",
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-float(window_s)),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )


def _spectrum_view(band_hz: tuple[float, float], top_db: float, name: str,
                   contents: list[str] | None = None) -> rrb.Spatial2DView:
    bottom = top_db - SPECTRUM_RANGE_DB
    return rrb.Spatial2DView(
        name=name, origin="/spectrum", contents=contents or ["+ /spectrum/**"],
        visual_bounds=rrb.VisualBounds2D(x_range=[-32.0, SPECTRUM_WIDTH + 8.0],
                                         y_range=[-top_db - 6.0, -bottom + 14.0]),
        background=[255, 255, 255])


def default_blueprint(
    sensors: Sequence[str],
    actuators: Sequence[str],
    grid: tuple[int, int] | None = None,
    *,
    window_s: float = 2.0,
    band_hz: tuple[float, float] | None = None,
    top_db: float = 20.0,
    envelope_ms: float = 2.0,
    limits: Sequence[str] = (),
    view: ExperimentView | None = None,
    rig_name: str = "",
) -> rrb.Blueprint:
    """The dashboard: for the rig, the sensors' and the actuators' display envelopes over the
    last ``window_s`` seconds (with :data:`MARKED_EVENTS` as vertical lines and the actuators in
    ``limits`` against their limits), the sensors' spectrum in dB over ``band_hz`` (log axis, peak
    hold, the model's modes), the events, and for a rig with a sensor ``grid`` (rows, columns) the
    plate's mesh coloured by RMS per patch next to the table of RMS values. With an experiment's
    ``view``, its tab (:class:`ExperimentView`) comes first.

    Examples
    --------
    >>> bp = default_blueprint(["sensor"], ["act1", "act2"], band_hz=(5.0, 2000.0))
    """
    band = band_hz or (1.0, 1000.0)
    env = f"min/max per {envelope_ms:g} ms"
    left = [
        rrb.TimeSeriesView(name=f"Sensors ({env}, last {window_s:g} s)", origin="/",
                           contents=[f"+ /rig/{s}" for s in sensors] + ["+ /marks/**"]
                           if sensors else ["- /**"], time_ranges=_recent(window_s)),
        rrb.TimeSeriesView(name=f"Actuators ({env}, last {window_s:g} s)", origin="/",
                           contents=[f"+ /rig/{a}" for a in actuators]
                           + [f"+ /limits/{a}" for a in limits] if actuators else ["- /**"],
                           time_ranges=_recent(window_s)),
    ]
    spectrum = _spectrum_view(band, top_db, f"Sensor spectrum, dB re 1 unit ({band[0]:g}-"
                                            f"{band[1]:g} Hz, log; peak hold; model modes)")
    right: list[rrb.View | rrb.Container] = [spectrum]
    if grid is not None:
        right.append(rrb.Horizontal(
            rrb.Spatial3DView(name=f"Plate: RMS per patch ({grid[0]} x {grid[1]})",
                              origin="/plate", background=[250, 250, 250]),
            rrb.TensorView(name=f"RMS per patch ({grid[0]} x {grid[1]})", origin="/grid/rms"),
        ))
    right.append(rrb.TextLogView(name="Events", origin="/events"))
    rig_tab = rrb.Horizontal(rrb.Vertical(*left), rrb.Vertical(*right),
                             name=f"Rig {rig_name}".strip())
    if view is None:
        return rrb.Blueprint(rig_tab, collapse_panels=True)
    marks = ", ".join(view.marks[:1]) or "events"
    columns = [rrb.TimeSeriesView(name=f"{view.sensor}: whole run ({env}), {marks} marked",
                                  origin="/", contents=[f"+ /rig/{view.sensor}", "+ /marks/**"])]
    if view.lockin_hz is not None:
        columns.append(rrb.TimeSeriesView(
            name=f"{view.sensor}: lock-in amplitude at {view.lockin_hz:g} Hz",
            origin="/", contents=[f"+ /lockin/{view.sensor}"]))
    if view.actuator is not None:
        columns.append(rrb.TimeSeriesView(
            name=f"{view.actuator} against its limits ({env})", origin="/",
            contents=[f"+ /rig/{view.actuator}", f"+ /limits/{view.actuator}"]))
    focus = (["+ /spectrum/focus/**"] if len(sensors) > 1
             else ["+ /spectrum/sensors", "+ /spectrum/peak_hold"])
    experiment_tab = rrb.Horizontal(
        rrb.Vertical(*columns, row_shares=[2] + [1] * (len(columns) - 1)),
        rrb.Vertical(_spectrum_view(band, top_db, f"{view.sensor} spectrum, dB re 1 unit "
                                    f"({band[0]:g}-{band[1]:g} Hz, log; peak hold; modes)",
                                    ["+ /spectrum/axes/**", "+ /spectrum/modes/**",
                                     "+ /spectrum/peak"] + focus),
                     rrb.TextLogView(name="Events", origin="/events"), row_shares=[3, 1]),
        column_shares=[3, 2], name=view.title)
    return rrb.Blueprint(rrb.Tabs(experiment_tab, rig_tab, active_tab=0), collapse_panels=True)


@dataclass
class _LiveStream:
    name: str
    paths: list[str]
    sample_rate_hz: float
    t0: float
    per_interval: int
    batch_intervals: int
    rest: np.ndarray
    pending_lo: list[np.ndarray] = field(default_factory=list)
    pending_hi: list[np.ndarray] = field(default_factory=list)
    pending: int = 0
    intervals_sent: int = 0
    samples_in: int = 0
    absmax: np.ndarray | None = None


class RerunSink:
    """Stream what a screen can show of a run to Rerun (see the module docstring for the entities,
    views and modes).

    Parameters
    ----------
    rrd_path : str or Path
        The recording file (written in every mode; it holds what the viewer gets: display
        envelopes, spectra, events; the full-rate samples are in the run file).
    mode : str
        ``save``, ``spawn`` or ``serve``.
    run_id : str, optional
        Rerun's recording id.
    grid : (rows, columns), optional
        The sensor grid, for the RMS-per-patch views (the plate's is (5, 5)).
    envelope_hz : float
        Display intervals per second of the min/max envelope (500: 2 ms); a whole number of
        samples each, at least one.
    batch_s : float
        Envelope rows are sent at least this often (seconds of samples).
    spectrum_window_s, spectrum_period_s : float
        Length of the spectrum, lock-in and RMS window, and how often they are recomputed (s).
    band_hz : (low, high), optional
        Frequency band of the spectrum view (default: 1 / window to Nyquist).
    modes_hz : sequence of float
        Natural frequencies of the rig's model, marked on the spectrum.
    full_scale : float
        Sensor full scale in its units (top of the dB axis: the next 10 dB above it).
    limits_v : mapping, optional
        ``{actuator: (low, high)}`` volts; drawn for the view's actuator, and in the rig's
        actuator view when every actuator has the same limits.
    plate_m : (size_x, size_y, patch_x, patch_y), optional
        Plate and patch sizes (m) for the 3-D plate view of a grid rig.
    view : ExperimentView, optional
        The experiment's own tab.
    rig_name : str
        Shown in the rig tab's name.
    grpc_port, web_port : int
        Ports of the viewer (``spawn``) or of the server and web viewer (``serve``), 127.0.0.1.
    viewer_command : sequence of str, optional
        The program started for ``spawn``/``serve`` (default: this Python's ``rerun_cli``).
    keep_viewer : bool
        Leave the viewer or server this sink started running after :meth:`close` (default), so
        the dashboard stays readable; ``False`` stops it at close.
    announce : bool
        Print the viewer's address and how to stop it on stderr.
    spectrum_max_hz : float, optional
        Upper end of the band when ``band_hz`` is not given (kept for older callers).

    Examples
    --------
    >>> sink = RerunSink("run.rrd", mode="save", run_id="r1", grid=(5, 5))  # doctest: +SKIP
    """

    def __init__(
        self,
        rrd_path: str | Path,
        mode: str = "save",
        *,
        run_id: str | None = None,
        grid: tuple[int, int] | None = None,
        envelope_hz: float = 500.0,
        batch_s: float = 0.2,
        spectrum_window_s: float = 1.0,
        spectrum_period_s: float = 0.25,
        spectrum_max_hz: float | None = None,
        band_hz: tuple[float, float] | None = None,
        modes_hz: Sequence[float] = (),
        full_scale: float = 10.0,
        limits_v: Mapping[str, tuple[float, float]] | None = None,
        plate_m: tuple[float, float, float, float] | None = None,
        view: ExperimentView | None = None,
        rig_name: str = "",
        grpc_port: int = DEFAULT_GRPC_PORT,
        web_port: int = DEFAULT_WEB_PORT,
        viewer_command: Sequence[str] | None = None,
        keep_viewer: bool = True,
        announce: bool = True,
    ) -> None:
        if mode not in LIVE_MODES[:3]:
            raise ValueError(f"mode must be one of {LIVE_MODES[:3]} ('off' is no sink), "
                             f"got {mode!r}")
        for arg, value in (("batch_s", batch_s), ("spectrum_window_s", spectrum_window_s),
                           ("spectrum_period_s", spectrum_period_s),
                           ("envelope_hz", envelope_hz), ("full_scale", full_scale)):
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{arg} must be a positive number, got {value!r}")
        if grid is not None and (len(grid) != 2 or min(grid) < 1):
            raise ValueError(f"grid must be (rows, columns) of positive integers, got {grid!r}")
        if band_hz is not None and not (0 < band_hz[0] < band_hz[1]):
            raise ValueError(f"band_hz must be (low, high) with 0 < low < high Hz, got {band_hz!r}")
        if view is not None and not isinstance(view, ExperimentView):
            raise TypeError(f"view must be an ExperimentView, got {type(view).__name__}")
        self.rrd_path = Path(rrd_path)
        self.rrd_path.parent.mkdir(parents=True, exist_ok=True)
        self.mode = mode
        self.grid = tuple(int(g) for g in grid) if grid is not None else None
        self.envelope_hz = float(envelope_hz)
        self.batch_s = float(batch_s)
        self.spectrum_window_s = float(spectrum_window_s)
        self.spectrum_period_s = float(spectrum_period_s)
        self.spectrum_max_hz = spectrum_max_hz
        self.band_hz = tuple(float(b) for b in band_hz) if band_hz is not None else None
        self.modes_hz = tuple(float(f) for f in modes_hz)
        self.top_db = 10.0 * math.ceil(20.0 * math.log10(float(full_scale)) / 10.0 + 1e-9)
        self.limits_v = {str(k): (float(v[0]), float(v[1])) for k, v in (limits_v or {}).items()}
        self.plate_m = plate_m
        self.view = view
        self.rig_name = str(rig_name)
        self.keep_viewer = bool(keep_viewer)
        self.announce = bool(announce)
        self.grpc_port = int(grpc_port)
        self.web_port = int(web_port)
        self.viewer_url: str | None = None
        self.viewer_pid: int | None = None
        self._viewer_started = False
        self._viewer_process: subprocess.Popen | None = None
        self._viewer_command = list(viewer_command) if viewer_command else [
            sys.executable, "-m", "rerun_cli"]
        self._streams: dict[str, _LiveStream] = {}
        self._closed = False
        self._sensors: list[str] = []
        self._actuators: list[str] = []
        self._sensor_stream = ""
        self._offsets: dict[int, np.ndarray] = {}
        self._layout: tuple = ()
        self._ring: np.ndarray | None = None
        self._ring_pos = 0
        self._ring_fill = 0
        self._since_spectrum = 0
        self._peak_hold: np.ndarray | None = None
        self._spectrum_band: tuple[float, float] | None = None
        self._mark_counts: dict[str, int] = {}
        self._limit_paths: dict[str, tuple[float, float]] = {}
        self._plate_logged = False
        self._sensor_units: list[str] = []
        self._spectrum_bins: slice | None = None
        self._spectrum_xs = np.empty(0, dtype=np.float32)
        self._lockin_named = False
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
                    "--web-viewer-port", str(self.web_port), "--newest-first",
                    "--server-memory-limit", SERVER_MEMORY_LIMIT]
            ready_ports = (self.grpc_port, self.web_port)
            self.viewer_url = (f"http://127.0.0.1:{self.web_port}/?url="
                               f"{quote(grpc_url, safe='')}")
        else:
            args = ["--bind", "127.0.0.1", "--port", str(self.grpc_port),
                    "--hide-welcome-screen", "--expect-data-soon"]
            ready_ports = (self.grpc_port,)
            self.viewer_url = grpc_url
        if all(_port_open(p) for p in ready_ports):
            self._say(f"streaming to the viewer already running at {self.viewer_url}")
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
                self._viewer_started = True
                what = "web viewer" if self.mode == "serve" else "viewer"
                self._say(f"live {what}: open {self.viewer_url}"
                          + (" (the bare http://127.0.0.1:" + str(self.web_port)
                             + " shows only Rerun's welcome page)" if self.mode == "serve"
                             else ""))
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

    def _say(self, text: str) -> None:
        if self.announce:
            print(f"labrig live: {text}", file=sys.stderr, flush=True)

    # --- Sink protocol ---

    def open_stream(
        self,
        name: str,
        channels: Sequence[str],
        units: Sequence[str],
        sample_rate_hz: float,
        t0: float = 0.0,
    ) -> None:
        """Declare a stream: one entity per channel with its ``min`` and ``max`` series, named
        ``<channel> min [<unit>]`` and ``<channel> max [<unit>]``."""
        channels = [str(c) for c in channels]
        units = [str(u) for u in units]
        if len(units) != len(channels) or not channels:
            raise ValueError(f"stream {name!r} needs one unit per channel, got channels="
                             f"{channels} units={units}")
        if not (sample_rate_hz > 0 and math.isfinite(sample_rate_hz)):
            raise ValueError(f"sample_rate_hz must be a positive number, got {sample_rate_hz!r}")
        self._check_open()
        if name in self._streams:
            self._fold_rest(self._streams[name])
            self._flush_envelope(self._streams[name])
        role = _role(name)
        prefix = "/rig" if role else f"/{name}"
        paths = [f"{prefix}/{c}" for c in channels]
        offset = len(self._sensors) if role == "actuators" else 0
        for k, (path, channel, unit) in enumerate(zip(paths, channels, units, strict=True)):
            colour = _colour(k + offset)
            self.recording.log(path, rr.SeriesLines(
                names=[f"{channel} min [{unit}]", f"{channel} max [{unit}]"],
                colors=[colour, colour], widths=[1.0, 1.0],
                aggregation_policy=rr.components.AggregationPolicy.MinMax), static=True)
        per_interval = max(1, round(sample_rate_hz / self.envelope_hz))
        batch = max(1, round(self.batch_s * sample_rate_hz / per_interval))
        self._streams[name] = _LiveStream(
            name=name, paths=paths, sample_rate_hz=float(sample_rate_hz), t0=float(t0),
            per_interval=per_interval, batch_intervals=batch,
            rest=np.empty((0, len(channels))), absmax=np.zeros(len(channels)))
        if role == "sensors":
            previous = self._streams.get(self._sensor_stream) if self._sensor_stream else None
            self._sensor_stream = name
            continues = (previous is not None and previous.name != name
                         and channels == self._sensors
                         and previous.sample_rate_hz == float(sample_rate_hz))
            self._sensors = channels
            self._sensor_units = units
            if not continues:  # a next acquisition of the same sensors keeps window and hold
                window = max(2, round(self.spectrum_window_s * sample_rate_hz))
                self._ring = np.zeros((window, len(channels)))
                self._ring_pos = 0
                self._ring_fill = 0
                self._since_spectrum = 0
                self._peak_hold = None
                self._log_spectrum_axes(float(sample_rate_hz), window)
        elif role == "actuators":
            self._actuators = channels
            self._limit_paths = self._limits_to_draw(channels)
            for actuator in self._limit_paths:
                self.recording.log(f"/limits/{actuator}", rr.SeriesLines(
                    names=[f"{actuator} low limit [V]", f"{actuator} high limit [V]"],
                    colors=[_LIMIT_COLOUR, _LIMIT_COLOUR], widths=[1.5, 1.5]), static=True)
            self._log_limits(float(t0))
        if role:
            self._send_blueprint(per_interval / sample_rate_hz)

    def _limits_to_draw(self, actuators: list[str]) -> dict[str, tuple[float, float]]:
        known = {a: self.limits_v[a] for a in actuators if a in self.limits_v}
        if self.view is not None and self.view.actuator in known:
            return {self.view.actuator: known[self.view.actuator]}
        if known and len(set(known.values())) == 1 and len(known) == len(actuators):
            return {actuators[0]: known[actuators[0]]}
        return {}

    def _send_blueprint(self, interval_s: float) -> None:
        layout = (tuple(self._sensors), tuple(self._actuators))
        if layout == self._layout:
            return
        self._layout = layout
        self.recording.send_blueprint(default_blueprint(
            self._sensors, self._actuators, self._grid_for_sensors(),
            band_hz=self._spectrum_band, top_db=self.top_db, envelope_ms=interval_s * 1e3,
            limits=list(self._limit_paths), view=self.view, rig_name=self.rig_name),
            make_active=True, make_default=True)

    def _grid_for_sensors(self) -> tuple[int, int] | None:
        if self.grid and self.grid[0] * self.grid[1] == len(self._sensors):
            return self.grid
        return None

    def write_block(self, name: str, data: np.ndarray) -> None:
        """Fold ``data`` (shape ``(samples, channels)``) into the display envelope (sent every
        ``batch_s``) and, for the sensors, into the spectrum window."""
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
        m = stream.per_interval
        joined = np.concatenate((stream.rest, block)) if stream.rest.shape[0] else block
        whole = joined.shape[0] - joined.shape[0] % m
        if whole:
            lo, hi = display_envelope(joined[:whole], m)
            stream.pending_lo.append(lo)
            stream.pending_hi.append(hi)
            stream.pending += lo.shape[0]
            np.maximum(stream.absmax, np.maximum(np.abs(lo).max(axis=0), np.abs(hi).max(axis=0)),
                       out=stream.absmax)
        stream.rest = joined[whole:].copy() if whole < joined.shape[0] else joined[:0]
        stream.samples_in += block.shape[0]
        if stream.pending >= stream.batch_intervals:
            self._flush_envelope(stream)
        if name == self._sensor_stream:
            self._update_spectrum(stream, block)

    def event(self, t: float, kind: str, message: str = "") -> None:
        """Log an event at ``t`` seconds as a text entry at ``/events``; the kinds in the view's
        ``marks`` (default :data:`MARKED_EVENTS`) also as a vertical line in the sensor views,
        spanning the largest sensor value so far."""
        self._check_open()
        self.recording.set_time("time", duration=float(t))
        text = f"{kind}: {message}" if message else kind
        self.recording.log("/events", rr.TextLog(text, level=EVENT_LEVELS.get(kind, "INFO")))
        marks = self.view.marks if self.view is not None else MARKED_EVENTS
        if kind in marks:
            self._mark(float(t), kind)

    def _mark(self, t: float, kind: str) -> None:
        stream = self._streams.get(self._sensor_stream)
        height = 1.0
        if stream is not None and stream.absmax is not None and stream.absmax.max() > 0:
            height = float(stream.absmax.max())
            if self.view is not None and self.view.sensor in self._sensors:
                height = float(stream.absmax[self._sensors.index(self.view.sensor)]) or height
        n = self._mark_counts.get(kind, 0) + 1
        self._mark_counts[kind] = n
        path = f"/marks/{kind}_{n}"
        self.recording.log(path, rr.SeriesLines(names=[f"{kind} at {t:g} s"],
                                                colors=[_MARK_COLOUR], widths=[2.0]), static=True)
        nanos = np.array([round(t * 1e9), round(t * 1e9) + 1], dtype=np.int64)
        self.recording.send_columns(
            path, indexes=[rr.TimeColumn("time", duration=nanos.view("timedelta64[ns]"))],
            columns=rr.Scalars.columns(scalars=[-1.2 * height, 1.2 * height]))

    def close(self) -> None:
        """Send what is queued and close the recording (the ``.rrd`` file is complete after);
        then stop the viewer this sink started, or (``keep_viewer``) say that it stays up and
        how to stop it."""
        if self._closed:
            return
        for stream in self._streams.values():
            self._fold_rest(stream)
            self._flush_envelope(stream)
        self._closed = True
        try:
            self.recording.flush(timeout_sec=5.0)
        except RuntimeError as exc:
            warnings.warn(f"the Rerun viewer did not take every message ({exc}); the recording "
                          f"is complete in {self.rrd_path}", RuntimeWarning, stacklevel=2)
        self.recording.disconnect()
        if self._viewer_started and self.viewer_pid is not None:
            if self.keep_viewer:
                self._say(f"the viewer stays up after the run so its dashboard can be read, at "
                          f"{self.viewer_url} (process {self.viewer_pid}, ports "
                          f"{self.grpc_port}" + (f"/{self.web_port}" if self.mode == "serve"
                                                 else "")
                          + f"); stop it with: kill {self.viewer_pid}")
            else:
                self.stop_viewer()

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

    def _fold_rest(self, stream: _LiveStream) -> None:
        """Queue the samples short of a whole display interval (the stream's end) as a last,
        shorter interval."""
        if stream.rest.shape[0]:
            stream.pending_lo.append(stream.rest.min(axis=0, keepdims=True))
            stream.pending_hi.append(stream.rest.max(axis=0, keepdims=True))
            stream.pending += 1
            stream.rest = stream.rest[:0]

    def _flush_envelope(self, stream: _LiveStream) -> None:
        """Send the envelope rows queued for ``stream``: one ``send_columns`` per channel, the
        time column built once (integer nanoseconds of each interval's first sample)."""
        if not stream.pending:
            return
        lo = np.concatenate(stream.pending_lo) if len(stream.pending_lo) > 1 else \
            stream.pending_lo[0]
        hi = np.concatenate(stream.pending_hi) if len(stream.pending_hi) > 1 else \
            stream.pending_hi[0]
        stream.pending_lo.clear()
        stream.pending_hi.clear()
        n = stream.pending
        stream.pending = 0
        k = np.arange(stream.intervals_sent, stream.intervals_sent + n, dtype=np.int64)
        step_ns = stream.per_interval * 1e9 / stream.sample_rate_hz
        nanos = np.round(stream.t0 * 1e9 + k * step_ns).astype(np.int64)
        index = [rr.TimeColumn("time", duration=nanos.view("timedelta64[ns]"))]
        offsets = self._offsets.get(n)
        if offsets is None:
            offsets = self._offsets[n] = np.arange(0, 2 * n + 1, 2, dtype=np.int32)
        pairs = np.empty((lo.shape[1], n, 2))
        pairs[:, :, 0] = lo.T
        pairs[:, :, 1] = hi.T
        for path, row in zip(stream.paths, pairs, strict=True):
            column = rr.ComponentColumn(_SCALARS, rr.components.ScalarBatch(row.ravel()),
                                        offsets=offsets)
            self.recording.send_columns(path, indexes=index, columns=[column])
        stream.intervals_sent += n
        if _role(stream.name) == "actuators":
            self._log_limits(stream.t0 + stream.intervals_sent * step_ns * 1e-9)

    def _log_limits(self, t: float) -> None:
        for actuator, (lo, hi) in self._limit_paths.items():
            self.recording.set_time("time", duration=t)
            self.recording.log(f"/limits/{actuator}", rr.Scalars([lo, hi]))

    def _log_spectrum_axes(self, sample_rate_hz: float, window: int) -> None:
        """The spectrum view's static parts: frequency and level grid with labels, and the
        model's modes inside the band."""
        resolution = sample_rate_hz / window
        if self.band_hz is not None:
            band = (max(self.band_hz[0], resolution), min(self.band_hz[1], sample_rate_hz / 2))
        else:
            top = self.spectrum_max_hz if self.spectrum_max_hz else sample_rate_hz / 2
            band = (resolution, min(top, sample_rate_hz / 2))
        if not band[0] < band[1]:
            band = (resolution, sample_rate_hz / 2)
        self._spectrum_band = band
        top, bottom = self.top_db, self.top_db - SPECTRUM_RANGE_DB
        ticks = [d * 10.0 ** e for e in range(-3, 7) for d in (1.0, 2.0, 5.0)
                 if band[0] * (1 - 1e-9) <= d * 10.0 ** e <= band[1] * (1 + 1e-9)]
        xs = spectrum_x(np.array(ticks), band)
        strips = [[[x, -top], [x, -bottom]] for x in xs]
        levels = np.arange(bottom, top + 1e-9, 20.0)
        strips += [[[0.0, -v], [SPECTRUM_WIDTH, -v]] for v in levels]
        self.recording.log("/spectrum/axes/grid", rr.LineStrips2D(
            strips, colors=[[200, 200, 200]], radii=-0.5, draw_order=0.0), static=True)
        self.recording.log("/spectrum/axes/frequency", rr.Points2D(
            [[x, -bottom + 6.0] for x in xs], radii=-0.1, colors=[[90, 90, 90]],
            labels=[f"{f:g} Hz" for f in ticks], show_labels=True), static=True)
        self.recording.log("/spectrum/axes/level", rr.Points2D(
            [[-16.0, -v] for v in levels], radii=-0.1, colors=[[90, 90, 90]],
            labels=[f"{v:g} dB" for v in levels], show_labels=True), static=True)
        modes = [f for f in self.modes_hz if band[0] <= f <= band[1]]
        if modes:
            mx = spectrum_x(np.array(modes), band)
            self.recording.log("/spectrum/modes/lines", rr.LineStrips2D(
                [[[x, -top], [x, -bottom]] for x in mx], colors=[[240, 150, 40]], radii=-0.75,
                draw_order=1.0), static=True)
            self.recording.log("/spectrum/modes/labels", rr.Points2D(
                [[x, -top + 3.0 + 5.0 * (k % 2)] for k, x in enumerate(mx)], radii=-0.1,
                colors=[[200, 110, 0]], labels=[f"mode {f:.4g} Hz" for f in modes],
                show_labels=True), static=True)
        colours = np.array([_colour(k) for k in range(len(self._sensors))], dtype=np.uint8)
        faded = np.column_stack([colours, np.full(len(colours), 110, dtype=np.uint8)])
        for path, colour, radius, order, names in (
                ("/spectrum/sensors", colours, -1.0, 3.0, self._sensors),
                ("/spectrum/peak_hold", faded, -0.75, 2.0,
                 [f"{s} peak hold" for s in self._sensors])):
            self.recording.log(path, rr.LineStrips2D.from_fields(
                colors=colour, radii=radius, draw_order=order, labels=names,
                show_labels=False), static=True)
        if self.view is not None and self.view.sensor in self._sensors:
            colour = colours[self._sensors.index(self.view.sensor)]
            for name, alpha, radius, order in (("level", 255, -1.0, 3.0),
                                               ("peak_hold", 110, -0.75, 2.0)):
                self.recording.log(f"/spectrum/focus/{name}", rr.LineStrips2D.from_fields(
                    colors=[[*colour.tolist(), alpha]], radii=radius, draw_order=order),
                    static=True)
        self.recording.log("/spectrum/peak", rr.Points2D.from_fields(
            radii=-4.0, colors=[[0, 0, 0]], show_labels=True), static=True)
        self._spectrum_bins = None

    def _update_spectrum(self, stream: _LiveStream, block: np.ndarray) -> None:
        """Keep the last window of sensor samples in a ring; every period, log the spectrum in dB
        with its peak hold, the lock-in amplitude, and for a grid rig the RMS per patch."""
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
        t_end = stream.t0 + (stream.samples_in - 1) / stream.sample_rate_hz
        self.recording.set_time("time", duration=t_end)
        self._log_spectrum(recent, stream.sample_rate_hz)
        if self.view is not None and self.view.lockin_hz is not None \
                and self.view.sensor in self._sensors:
            from labrig.analysis import amplitude_at

            column = recent[:, self._sensors.index(self.view.sensor)]
            amplitude, _ = amplitude_at(column, stream.sample_rate_hz, self.view.lockin_hz)
            unit = self._sensor_units[self._sensors.index(self.view.sensor)]
            if not self._lockin_named:
                self.recording.log(f"/lockin/{self.view.sensor}", rr.SeriesLines(
                    names=[f"{self.view.sensor} at {self.view.lockin_hz:g} Hz [{unit}]"],
                    colors=[[31, 119, 180]], widths=[2.0]), static=True)
                self._lockin_named = True
            self.recording.log(f"/lockin/{self.view.sensor}", rr.Scalars(amplitude))
        grid = self._grid_for_sensors()
        if grid is not None:
            rms = np.sqrt(np.mean(recent**2, axis=0))
            self.recording.log("/grid/rms", rr.Tensor(rms.reshape(grid),
                                                      dim_names=["row", "column"]))
            self._log_plate(rms, grid)

    def _log_spectrum(self, recent: np.ndarray, sample_rate_hz: float) -> None:
        freq, amp = amplitude_spectrum(recent, sample_rate_hz)
        band = self._spectrum_band or (freq[1], freq[-1])
        if self._spectrum_bins is None:
            i0 = int(np.searchsorted(freq, band[0] * (1 - 1e-9), side="left"))
            i1 = int(np.searchsorted(freq, band[1] * (1 + 1e-9), side="right"))
            self._spectrum_bins = slice(max(i0, 1), i1)
            self._spectrum_xs = spectrum_x(freq[self._spectrum_bins], band).astype(np.float32)
            column = np.floor(self._spectrum_xs * (SPECTRUM_COLUMNS / SPECTRUM_WIDTH))
            self._spectrum_starts = np.flatnonzero(np.diff(column, prepend=-1.0))
        bins = self._spectrum_bins
        f, a = freq[bins], amp[bins]
        if self._peak_hold is None:
            self._peak_hold = a.copy()
        else:
            np.maximum(self._peak_hold, a, out=self._peak_hold)
        floor = 10.0 ** ((self.top_db - SPECTRUM_RANGE_DB) / 20.0)
        xs = self._spectrum_xs
        for path, values in (("/spectrum/sensors", a), ("/spectrum/peak_hold", self._peak_hold)):
            self._log_strips(path, *_column_peaks(xs, values, self._spectrum_starts, floor))
        focus = self.view.sensor if self.view is not None else None
        if focus in self._sensors and len(self._sensors) > 1:
            k = self._sensors.index(focus)
            for path, values in (("/spectrum/focus/level", a[:, k : k + 1]),
                                 ("/spectrum/focus/peak_hold", self._peak_hold[:, k : k + 1])):
                self._log_strips(path, *_column_peaks(xs, values, self._spectrum_starts, floor))
        k = (self._sensors.index(focus) if focus in self._sensors
             else int(np.argmax(a.max(axis=0))))
        j = int(np.argmax(a[:, k]))
        unit = self._sensor_units[k]
        peak_db = 20.0 * math.log10(max(a[j, k], floor))
        self.recording.log("/spectrum/peak", rr.Points2D.from_fields(
            positions=np.array([[xs[j], -peak_db]], dtype=np.float32),
            labels=[f"{self._sensors[k]} peak {f[j]:.4g} Hz: {a[j, k]:.4g} {unit} "
                    f"({peak_db:.1f} dB)"]))

    def _log_strips(self, path: str, xs: np.ndarray, ys: np.ndarray) -> None:
        """One line strip per column of ``xs`` and ``ys`` (positions; levels as -dB), as one
        row of ``path`` (colours, widths and names are static, logged with the axes)."""
        points = np.empty((ys.shape[1], ys.shape[0], 2), dtype=np.float32)
        points[:, :, 0] = xs.T
        points[:, :, 1] = ys.T
        self.recording.log(path, rr.LineStrips2D.from_fields(strips=points))

    def _log_plate(self, rms: np.ndarray, grid: tuple[int, int]) -> None:
        """The plate as a 3-D mesh: a grey plate, and each patch a quad lifted in proportion to
        its RMS and coloured by it (viridis, 0 to the largest patch RMS)."""
        rows, cols = grid
        size_x, size_y, patch_x, patch_y = self.plate_m or (0.335, 0.365, 0.025, 0.050)
        lift = 0.25 * max(size_x, size_y)
        if not self._plate_logged:
            self.recording.log("/plate/plate", rr.Mesh3D(
                vertex_positions=[[0, 0, 0], [size_x, 0, 0], [size_x, size_y, 0],
                                  [0, size_y, 0]],
                triangle_indices=[[0, 1, 2], [0, 2, 3]], albedo_factor=[170, 170, 175, 255]),
                static=True)
            self.recording.log("/plate/clamp", rr.LineStrips3D(
                [[[0, 0, 0], [size_x, 0, 0]]], colors=[[40, 40, 40]], radii=-3.0), static=True)
            centres = np.array([((c + 0.5) * size_x / cols, (r + 0.5) * size_y / rows)
                                for r in range(rows) for c in range(cols)])
            dx, dy = patch_x / 2, patch_y / 2
            corners = np.array([[-dx, -dy], [dx, -dy], [dx, dy], [-dx, dy]])
            self._plate_xy = (centres[:, None, :] + corners[None, :, :]).reshape(-1, 2)
            base = 4 * np.arange(rows * cols)[:, None]
            self._plate_tri = np.concatenate([base + [0, 1, 2], base + [0, 2, 3]])
            self.recording.log("/plate/patches", rr.Mesh3D.from_fields(
                triangle_indices=self._plate_tri), static=True)
            self._plate_logged = True
        top = float(rms.max())
        scale = rms / top if top > 0 else np.zeros_like(rms)
        z = np.repeat(lift * scale, 4)
        positions = np.column_stack([self._plate_xy, z]).astype(np.float32)
        import matplotlib

        colours = (matplotlib.colormaps["viridis"](np.repeat(scale, 4)) * 255).astype(np.uint8)
        self.recording.log("/plate/patches", rr.Mesh3D.from_fields(
            vertex_positions=positions, vertex_colors=colours))
        k = int(np.argmax(rms))
        self.recording.log("/plate/scale", rr.TextDocument(
            f"height and colour: RMS per patch over the last {self.spectrum_window_s:g} s, "
            f"0 (purple) to {top:.4g} (yellow, {self._sensors[k]})"))


def _column_peaks(xs: np.ndarray, amplitude: np.ndarray, starts: np.ndarray, floor: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The spectrum as drawn: for each display column (the bins from ``starts[i]`` up to the
    next start), the bin of the largest amplitude per channel, at its own position, as ``-dB``
    (at least ``floor``). Returns ``(x, -level_db)``, each of shape (columns, channels)."""
    n = amplitude.shape[0]
    top = np.maximum.reduceat(amplitude, starts, axis=0)
    lengths = np.diff(np.append(starts, n))
    is_top = amplitude == np.repeat(top, lengths, axis=0)
    index = np.where(is_top, np.arange(n)[:, None], n)
    first = np.minimum.reduceat(index, starts, axis=0)
    return xs[first], -20.0 * np.log10(np.maximum(top, floor))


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

    Examples
    --------
    >>> make_live_sink("off", "runs/r1/run.rrd") is None
    True
    """
    if mode not in LIVE_MODES:
        raise ValueError(f"live mode must be one of {LIVE_MODES}, got {mode!r}")
    if mode == "off":
        return None
    return RerunSink(rrd_path, mode, **options)  # type: ignore[arg-type]
