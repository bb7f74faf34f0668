"""Calibration files: one TOML file per rig, loaded and validated into typed objects.

A calibration states the backend and its settings, the channel map by logical name, the amplifier
gain and voltage limits of each actuator, the front end and sensitivity of each sensor, the maximum
patch voltage, and where the simulator's plant comes from. Every problem is reported as a
:class:`labrig.errors.ConfigError` naming the file, the key and what was expected; the documented
layout is in ``calibrations/beam.toml``.

Example:
    >>> cal = load_calibration(find_calibration("beam"))
    >>> cal.name, tuple(cal.actuators), tuple(cal.sensors)
    ('beam', ('act1', 'act2'), ('sensor',))
"""

from __future__ import annotations

import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from labrig.errors import ConfigError
from labrig.workspace import search_dirs, shipped_dir

ENV_CALIBRATIONS = "LABRIG_CALIBRATIONS"
#: The calibrations shipped with labrig (the repository's calibrations/, or the wheel's copy).
SHIPPED_CALIBRATIONS = shipped_dir("calibrations")
REPOSITORY_CALIBRATIONS = SHIPPED_CALIBRATIONS  # the name used before the wheel shipped them

FRONT_ENDS = ("voltage", "buffer", "charge")
PLANT_SOURCES = ("placeholder", "fem", "file")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_-]*$")
_TABLES = ("rig", "daq", "amplifier", "actuators", "sensors", "plant")
_SIM_DAQ_KEYS = ("seed", "noise_rms_v", "resolution_bits")
_SIM_AMPLIFIER_KEYS = ("bandwidth_hz", "slew_rate_v_per_s")
_FRONT_END_KEYS = {
    "voltage": ("input_impedance_ohm", "patch_capacitance_f"),
    "buffer": ("input_impedance_ohm", "patch_capacitance_f", "gain_v_per_v"),
    "charge": ("feedback_capacitance_f", "feedback_resistance_ohm", "patch_capacitance_f"),
}


@dataclass(frozen=True)
class FrontEnd:
    """How a sensor patch is read: its charge or voltage reaches the ADC through a front end.

    ``voltage``: the DAQ input itself (impedance ``input_impedance_ohm``, gain 1); ``buffer``: a
    high-impedance voltage buffer of gain ``gain_v_per_v``; ``charge``: a charge amplifier with
    feedback ``feedback_capacitance_f`` parallel to ``feedback_resistance_ohm`` (output
    ``-C_patch / C_f`` times the open-circuit patch voltage). Each is a first-order high-pass.

    Example:
        >>> fe = FrontEnd("voltage", input_impedance_ohm=1e6, patch_capacitance_f=50e-9)
        >>> round(fe.corner_hz, 2), fe.gain_v_per_v
        (3.18, 1.0)
    """

    kind: str
    patch_capacitance_f: float
    input_impedance_ohm: float | None = None
    buffer_gain_v_per_v: float = 1.0
    feedback_capacitance_f: float | None = None
    feedback_resistance_ohm: float | None = None

    @property
    def gain_v_per_v(self) -> float:
        """Pass-band gain: volts at the DAQ per volt of open-circuit patch voltage."""
        if self.kind == "charge":
            return -self.patch_capacitance_f / self.feedback_capacitance_f
        return self.buffer_gain_v_per_v

    @property
    def time_constant_s(self) -> float:
        """Time constant of the high-pass (s): ``R C_patch``, or ``R_f C_f`` (charge amplifier)."""
        if self.kind == "charge":
            return self.feedback_resistance_ohm * self.feedback_capacitance_f
        return self.input_impedance_ohm * self.patch_capacitance_f

    @property
    def corner_hz(self) -> float:
        """The high-pass corner frequency (Hz)."""
        return 1.0 / (2.0 * math.pi * self.time_constant_s)


@dataclass(frozen=True)
class Actuator:
    """An actuator patch: its DAQ output, amplifier gain and the voltage limits at the patch."""

    name: str
    daq_channel: str
    daq_range_v: tuple[float, float]
    gain_v_per_v: float
    limits_v: tuple[float, float]
    amplifier_channel: str | None = None


@dataclass(frozen=True)
class Sensor:
    """A sensor: its DAQ input, front end, sensitivity (DAQ-side volts per unit) and unit."""

    name: str
    daq_channel: str
    daq_range_v: tuple[float, float]
    front_end: FrontEnd
    unit: str = "V"
    sensitivity_v_per_unit: float = 1.0

    @property
    def volts_per_unit(self) -> float:
        """Volts at the DAQ input per unit of the quantity (front-end gain times sensitivity)."""
        return self.front_end.gain_v_per_v * self.sensitivity_v_per_unit


@dataclass(frozen=True)
class Backend:
    """A driver backend by name with every backend table of the file (``settings[name]``)."""

    backend: str
    settings: dict[str, dict] = field(default_factory=dict)

    def table(self, name: str | None = None) -> dict:
        """The settings table of backend ``name`` (default: the selected one), ``{}`` if absent."""
        return dict(self.settings.get(name or self.backend, {}))


@dataclass(frozen=True)
class PlantSource:
    """Where the simulator's plant comes from; ``table`` is the ``[plant]`` table untouched."""

    source: str
    model: str | None
    table: dict


@dataclass(frozen=True)
class Calibration:
    """A validated calibration file (``path``; ``text`` is the file verbatim)."""

    path: Path
    text: str
    name: str
    description: str
    sample_rate_hz: float
    max_patch_voltage_v: float
    daq: Backend
    amplifier: Backend
    actuators: dict[str, Actuator]
    sensors: dict[str, Sensor]
    plant: PlantSource

    def resolve(self, relative: str) -> str:
        """A path (or ``file.h5:/group`` reference) given relative to the calibration's folder."""
        file_part, sep, group = relative.rpartition(":")
        if sep and group.startswith("/") and len(file_part) > 1:
            return f"{self._absolute(file_part)}:{group}"
        return str(self._absolute(relative))

    def _absolute(self, part: str) -> Path:
        p = Path(part).expanduser()
        return p if p.is_absolute() else (self.path.parent / p)


# -- finding files ------------------------------------------------------------------------------
def calibration_dirs() -> list[Path]:
    """Folders searched for ``<name>.toml``, first match first: ``$LABRIG_CALIBRATIONS`` (if
    set), the lab workspace's ``calibrations/`` (see :mod:`labrig.workspace`), then the shipped
    calibrations."""
    return search_dirs("calibrations")


def list_calibrations() -> dict[str, Path]:
    """Every rig name found in :func:`calibration_dirs` with its file (the first folder wins)."""
    found: dict[str, Path] = {}
    for folder in calibration_dirs():
        if folder.is_dir():
            for path in sorted(folder.glob("*.toml")):
                found.setdefault(path.stem, path)
    return found


def find_calibration(path_or_name: str | os.PathLike) -> Path:
    """The calibration file for a path, or for a rig name such as ``"beam"`` (looked up in
    :func:`calibration_dirs`: ``$LABRIG_CALIBRATIONS``, the lab workspace, the shipped files)."""
    text = os.fspath(path_or_name)
    path = Path(text).expanduser()
    if path.suffix == ".toml" or os.sep in text or "/" in text:
        if not path.is_file():
            raise ConfigError(path, "file", "an existing calibration file (.toml)")
        return path
    known = list_calibrations()
    if text in known:
        return known[text]
    where = ", ".join(str(d) for d in calibration_dirs())
    raise ConfigError(None, "rig", f"a rig name with a calibration file in {where} "
                      f"(known: {', '.join(sorted(known)) or 'none'})", text)


# -- validation ---------------------------------------------------------------------------------
class _Checker:
    def __init__(self, path: Path):
        self.path = path

    def fail(self, key: str, expected: str, got: object = ...) -> None:
        raise ConfigError(self.path, key, expected, got)

    def table(self, parent: dict, key: str, where: str) -> dict:
        if key not in parent:
            self.fail(where, "present (a table)")
        value = parent[key]
        if not isinstance(value, dict):
            self.fail(where, "a table", value)
        return value

    def keys(self, table: dict, where: str, known: tuple[str, ...],
             tables_ok: bool = False) -> None:
        for key, value in table.items():
            if key in known or (tables_ok and isinstance(value, dict)):
                continue
            self.fail(f"{where}.{key}" if where else key,
                      f"one of the known keys ({', '.join(known)})", "an unknown key")

    def string(self, table: dict, key: str, where: str, default: object = ...,
               pattern: re.Pattern | None = None, choices: tuple[str, ...] = ()) -> str:
        if key not in table:
            if default is ...:
                self.fail(f"{where}.{key}", "present (a string)")
            return default
        value = table[key]
        if not isinstance(value, str) or not value.strip():
            self.fail(f"{where}.{key}", "a non-empty string", value)
        if choices and value not in choices:
            self.fail(f"{where}.{key}", f"one of {', '.join(map(repr, choices))}", value)
        if pattern is not None and not pattern.match(value):
            self.fail(f"{where}.{key}", "a name of letters, digits, '_' or '-' starting with a "
                      "letter", value)
        return value

    def number(self, table: dict, key: str, where: str, default: object = ...,
               positive: bool = False, minimum: float | None = None,
               maximum: float | None = None) -> float:
        if key not in table:
            if default is ...:
                self.fail(f"{where}.{key}", "present (a number)")
            return default
        value = table[key]
        what = "a positive number" if positive else "a number"
        if isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value):
            self.fail(f"{where}.{key}", f"{what} (finite)", value)
        if positive and value <= 0:
            self.fail(f"{where}.{key}", what, value)
        if minimum is not None and value < minimum:
            self.fail(f"{where}.{key}", f"a number >= {minimum:g}", value)
        if maximum is not None and value > maximum:
            self.fail(f"{where}.{key}", f"a number <= {maximum:g}", value)
        return float(value)

    def integer(self, table: dict, key: str, where: str, low: int, high: int) -> int | None:
        if key not in table:
            return None
        value = table[key]
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            self.fail(f"{where}.{key}", f"an integer from {low} to {high}", value)
        return value

    def pair(self, table: dict, key: str, where: str) -> tuple[float, float]:
        if key not in table:
            self.fail(f"{where}.{key}", "present ([low, high] in volts)")
        value = table[key]
        ok = (isinstance(value, list) and len(value) == 2
              and all(isinstance(v, int | float) and not isinstance(v, bool)
                      and math.isfinite(v) for v in value))
        if not ok or value[0] >= value[1]:
            self.fail(f"{where}.{key}", "[low, high] with two finite numbers, low < high", value)
        return float(value[0]), float(value[1])


def load_calibration(path: str | os.PathLike) -> Calibration:
    """Read and validate a calibration file; a :class:`ConfigError` on any problem.

    Example:
        >>> load_calibration(find_calibration("plate")).sensors["sen13"].daq_channel
        'ai12'
    """
    path = Path(path)
    try:
        raw_bytes = path.read_bytes()
    except OSError as exc:
        raise ConfigError(path, "file", "a readable calibration file", exc.strerror) from None
    try:
        text = raw_bytes.decode("utf-8")
        data = tomllib.loads(text)
    except UnicodeDecodeError as exc:
        raise ConfigError(path, "toml", "UTF-8 text", str(exc)) from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "toml", "valid TOML", str(exc)) from None
    return validate(data, path, text)


def validate(data: dict, path: str | os.PathLike, text: str = "") -> Calibration:
    """Validate the parsed TOML ``data`` of the file ``path`` into a :class:`Calibration`."""
    path = Path(path)
    c = _Checker(path)
    c.keys(data, "", _TABLES)
    rig = c.table(data, "rig", "rig")
    c.keys(rig, "rig", ("name", "description", "sample_rate_hz", "max_patch_voltage_v"))
    name = c.string(rig, "name", "rig", pattern=_NAME)
    description = c.string(rig, "description", "rig", default="")
    rate = c.number(rig, "sample_rate_hz", "rig", positive=True, maximum=1e7)
    vmax = c.number(rig, "max_patch_voltage_v", "rig", positive=True)

    backends = {}
    for part, sim_keys in (("daq", _SIM_DAQ_KEYS), ("amplifier", _SIM_AMPLIFIER_KEYS)):
        table = c.table(data, part, part)
        c.keys(table, part, ("backend",), tables_ok=True)
        backend = c.string(table, "backend", part, pattern=_NAME)
        settings = {k: v for k, v in table.items() if isinstance(v, dict)}
        if "sim" in settings:
            _check_sim(c, settings["sim"], f"{part}.sim", sim_keys)
        backends[part] = Backend(backend, settings)

    actuators = _actuators(c, c.table(data, "actuators", "actuators"), vmax)
    sensors = _sensors(c, c.table(data, "sensors", "sensors"))
    for sensor in sensors:
        if sensor in actuators:
            c.fail(f"sensors.{sensor}", "a name not already used by an actuator", sensor)
    sim_daq = backends["daq"].settings.get("sim", {})
    noise = sim_daq.get("noise_rms_v")
    if isinstance(noise, list) and len(noise) != len(sensors):
        c.fail("daq.sim.noise_rms_v", f"a number or a list of {len(sensors)} (one per sensor)",
               noise)

    plant = c.table(data, "plant", "plant")
    source = c.string(plant, "source", "plant", choices=PLANT_SOURCES)
    model = None
    if source != "fem":
        c.keys(plant, "plant", ("source", "model", "description"), tables_ok=True)
        if "description" in plant:
            c.string(plant, "description", "plant")
    if source == "file":
        model = c.string(plant, "model", "plant")
    return Calibration(
        path=path, text=text, name=name, description=description, sample_rate_hz=rate,
        max_patch_voltage_v=vmax, daq=backends["daq"], amplifier=backends["amplifier"],
        actuators=actuators, sensors=sensors,
        plant=PlantSource(source=source, model=model, table=plant),
    )


def _check_sim(c: _Checker, table: dict, where: str, known: tuple[str, ...]) -> None:
    c.keys(table, where, known)
    if where == "daq.sim":
        seed = table.get("seed")
        if "seed" in table and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
            c.fail(f"{where}.seed", "a non-negative integer", seed)
        noise = table.get("noise_rms_v", 0.0)
        values = noise if isinstance(noise, list) else [noise]
        if not values or not all(isinstance(v, int | float) and not isinstance(v, bool)
                                 and math.isfinite(v) and v >= 0 for v in values):
            c.fail(f"{where}.noise_rms_v", "a number >= 0 (V rms) or a list of them", noise)
        c.integer(table, "resolution_bits", where, 8, 24)
    else:
        for key in known:
            c.number(table, key, where, default=None, positive=True)


def _channel_name(c: _Checker, name: str, where: str) -> None:
    if not _NAME.match(name):
        c.fail(f"{where}.{name}", "a table named by a logical channel name (letters, digits, '_' "
               "or '-', starting with a letter)", name)


def _actuators(c: _Checker, table: dict, vmax: float) -> dict[str, Actuator]:
    if not table:
        c.fail("actuators", "a table with at least one actuator table ([actuators.NAME])", {})
    out: dict[str, Actuator] = {}
    used: dict[str, str] = {}
    for name, entry in table.items():
        _channel_name(c, name, "actuators")
        where = f"actuators.{name}"
        if not isinstance(entry, dict):
            c.fail(where, "a table", entry)
        c.keys(entry, where, ("daq_channel", "daq_range_v", "gain_v_per_v", "limits_v",
                              "amplifier_channel"))
        channel = c.string(entry, "daq_channel", where)
        if channel in used:
            c.fail(f"{where}.daq_channel", f"a DAQ output not already used by {used[channel]}",
                   channel)
        used[channel] = name
        daq_range = c.pair(entry, "daq_range_v", where)
        gain = c.number(entry, "gain_v_per_v", where, positive=True)
        limits = c.pair(entry, "limits_v", where)
        if not limits[0] <= 0.0 <= limits[1]:
            c.fail(f"{where}.limits_v", "[low, high] with low <= 0 <= high (0 V must be allowed)",
                   list(limits))
        if max(abs(limits[0]), abs(limits[1])) > vmax:
            c.fail(f"{where}.limits_v", f"within +-{vmax:g} V ([rig] max_patch_voltage_v)",
                   list(limits))
        amp_channel = c.string(entry, "amplifier_channel", where, default=None)
        out[name] = Actuator(name, channel, daq_range, gain, limits, amp_channel)
    return out


def _sensors(c: _Checker, table: dict) -> dict[str, Sensor]:
    if not table:
        c.fail("sensors", "a table with at least one sensor table ([sensors.NAME])", {})
    out: dict[str, Sensor] = {}
    used: dict[str, str] = {}
    for name, entry in table.items():
        _channel_name(c, name, "sensors")
        where = f"sensors.{name}"
        if not isinstance(entry, dict):
            c.fail(where, "a table", entry)
        kind = c.string(entry, "front_end", where, choices=FRONT_ENDS)
        common = ("daq_channel", "daq_range_v", "unit", "sensitivity_v_per_unit", "front_end")
        c.keys(entry, where, common + _FRONT_END_KEYS[kind])
        channel = c.string(entry, "daq_channel", where)
        if channel in used:
            c.fail(f"{where}.daq_channel", f"a DAQ input not already used by {used[channel]}",
                   channel)
        used[channel] = name
        daq_range = c.pair(entry, "daq_range_v", where)
        unit = c.string(entry, "unit", where, default="V")
        sensitivity = c.number(entry, "sensitivity_v_per_unit", where, default=1.0, positive=True)
        cap = c.number(entry, "patch_capacitance_f", where, positive=True)
        if kind == "charge":
            front = FrontEnd(
                kind, cap,
                feedback_capacitance_f=c.number(entry, "feedback_capacitance_f", where,
                                                positive=True),
                feedback_resistance_ohm=c.number(entry, "feedback_resistance_ohm", where,
                                                 positive=True))
        else:
            front = FrontEnd(
                kind, cap,
                input_impedance_ohm=c.number(entry, "input_impedance_ohm", where, positive=True),
                buffer_gain_v_per_v=c.number(entry, "gain_v_per_v", where, default=1.0,
                                             positive=True))
        out[name] = Sensor(name, channel, daq_range, front, unit, sensitivity)
    return out


def describe(cal: Calibration) -> dict[str, Any]:
    """A plain summary (for listings): name, description, backends, rate, channels and limits."""
    return {
        "name": cal.name,
        "description": cal.description,
        "daq": cal.daq.backend,
        "amplifier": cal.amplifier.backend,
        "sample_rate_hz": cal.sample_rate_hz,
        "plant": cal.plant.source,
        "actuators": {a.name: {"channel": a.daq_channel, "gain_v_per_v": a.gain_v_per_v,
                               "limits_v": a.limits_v} for a in cal.actuators.values()},
        "sensors": {s.name: {"channel": s.daq_channel, "unit": s.unit,
                             "front_end": s.front_end.kind,
                             "corner_hz": s.front_end.corner_hz} for s in cal.sensors.values()},
    }
