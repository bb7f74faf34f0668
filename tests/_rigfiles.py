"""Helpers for the rig, loop and CLI tests: a TOML writer, calibration variants, a memory sink."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np

from labrig.calibration import REPOSITORY_CALIBRATIONS


def _string(text: str) -> str:
    out = []
    for ch in text:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ch == "\x7f":
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_string(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def dump_toml(data: dict, prefix: str = "") -> str:
    """TOML text for nested dicts of scalars and lists (tables as [a.b] headers)."""
    lines = []
    scalars = {k: v for k, v in data.items() if not isinstance(v, dict)}
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    if prefix and (scalars or not tables):
        lines.append(f"[{prefix}]")
    for k, v in scalars.items():
        lines.append(f"{_string(k)} = {_value(v)}")
    for k, v in tables.items():
        name = f"{prefix}.{_string(k)}" if prefix else _string(k)
        lines.append(dump_toml(v, name))
    return "\n".join(lines) + "\n"


def shipped(name: str) -> dict:
    """The parsed shipped calibration ``calibrations/<name>.toml``."""
    return tomllib.loads((REPOSITORY_CALIBRATIONS / f"{name}.toml").read_text())


def write_calibration(folder: Path, data: dict, name: str = "testrig") -> Path:
    """Write ``data`` as ``folder/<name>.toml`` and return the path."""
    path = folder / f"{name}.toml"
    path.write_text(dump_toml(data))
    return path


def static_beam(folder: Path, gain: list[list[float]] | None = None, noise_rms_v: float = 0.0,
                resolution_bits: int = 16, **sensor: object) -> Path:
    """A beam calibration whose simulated plant is a static gain (V at the sensor per V at
    act1, act2) saved in a model file next to it, with a front end that passes DC (1 POhm)."""
    import control

    from labrig.modelfile import save_statespace

    data = shipped("beam")
    data["rig"]["name"] = "beam"
    gain = gain or [[0.05, 0.02]]
    save_statespace(folder / "static.h5", control.ss([], [], [], gain, inputs=["act1", "act2"],
                                                     outputs=["sensor"]))
    data["plant"] = {"source": "file", "model": "static.h5"}
    data["daq"]["sim"]["noise_rms_v"] = noise_rms_v
    data["daq"]["sim"]["resolution_bits"] = resolution_bits
    data["sensors"]["sensor"]["input_impedance_ohm"] = 1e15
    data["sensors"]["sensor"].update(sensor)
    return write_calibration(folder, data, "static_beam")


class MemorySink:
    """A sink that keeps everything in memory (the labrig.sink protocol)."""

    def __init__(self) -> None:
        self.streams: dict[str, dict] = {}
        self.blocks: dict[str, list[np.ndarray]] = {}
        self.events: list[tuple[float, str, str]] = []

    def open_stream(self, name, channels, units, sample_rate_hz, t0=0.0) -> None:
        self.streams[name] = {"channels": tuple(channels), "units": tuple(units),
                              "sample_rate_hz": sample_rate_hz, "t0": t0}
        self.blocks[name] = []

    def write_block(self, name, data) -> None:
        assert name in self.streams, f"block for undeclared stream {name}"
        self.blocks[name].append(np.array(data, copy=True))

    def event(self, t, kind, message="") -> None:
        self.events.append((t, kind, message))

    def data(self, name: str) -> np.ndarray:
        return np.vstack(self.blocks[name])

    def kinds(self) -> list[str]:
        return [kind for _, kind, _ in self.events]
