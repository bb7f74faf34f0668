"""Finding the NI-DAQmx runtime and a device, and checking channels, ranges and rates against it.

Every check turns what DAQmx reports (or fails to report) into a :class:`drivers.base.DriverError`
that names the device, the channel or the setting, and what the device offers instead.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType
from typing import Any

from drivers.base import DriverError

INSTALL_HINT = (
    "install the NI-DAQmx driver from ni.com (on Linux: `python -m nidaqmx installdriver`, "
    "then reboot), check that NI MAX or `nidaqmx` lists the device, and rerun"
)


def load_nidaqmx() -> ModuleType:
    """The ``nidaqmx`` package, or a :class:`DriverError` saying how to install it.

    Example: ``load_nidaqmx().__name__`` is ``"nidaqmx"``.
    """
    try:
        return importlib.import_module("nidaqmx")
    except ImportError as exc:
        raise DriverError(
            "backend 'nidaq' needs the nidaqmx package, which is not installed: "
            "pip install 'labrig[nidaq]'"
        ) from exc


def local_system(nidaqmx: ModuleType) -> Any:
    """``nidaqmx.system.System.local()``, with a missing or unusable NI-DAQmx runtime reported
    as a :class:`DriverError` (nidaqmx itself is only a wrapper around NI's C library).

    Example: ``local_system(load_nidaqmx()).devices.device_names`` lists the devices.
    """
    errors = importlib.import_module("nidaqmx.errors")
    system_module = importlib.import_module("nidaqmx.system")
    version = getattr(nidaqmx, "__version__", "?")
    try:
        return system_module.System.local()
    except errors.DaqNotFoundError as exc:
        raise DriverError(
            f"backend 'nidaq': the nidaqmx package ({version}) is installed but the NI-DAQmx "
            f"driver runtime is not (its C library could not be loaded); {INSTALL_HINT}"
        ) from exc
    except errors.DaqNotSupportedError as exc:
        raise DriverError(f"backend 'nidaq': NI-DAQmx does not run here: {exc}") from exc
    except errors.DaqFunctionNotSupportedError as exc:
        raise DriverError(
            f"backend 'nidaq': the installed NI-DAQmx runtime is too old for nidaqmx {version}: "
            f"{exc}"
        ) from exc
    except errors.DaqError as exc:
        raise DriverError(f"backend 'nidaq': NI-DAQmx could not start: {exc}") from exc


@dataclass(frozen=True)
class DeviceInfo:
    """What a DAQmx device offers, read once when the DAQ is opened."""

    name: str
    product_type: str
    ai_channels: tuple[str, ...]
    ao_channels: tuple[str, ...]


def find_device(system: Any, name: str) -> tuple[Any, DeviceInfo]:
    """The nidaqmx ``Device`` called ``name`` and its channel lists, or a :class:`DriverError`
    naming the devices that do exist.

    Example: ``device, info = find_device(local_system(load_nidaqmx()), "Dev1")``.
    """
    errors = importlib.import_module("nidaqmx.errors")
    try:
        names = list(system.devices.device_names)
    except errors.DaqError as exc:
        raise DriverError(f"backend 'nidaq': NI-DAQmx could not list its devices: {exc}") from exc
    if name not in names:
        found = ", ".join(repr(n) for n in names) if names else "none"
        raise DriverError(
            f"[daq.nidaq] device {name!r} does not exist in NI-DAQmx; devices found: {found} "
            "(device names are shown by NI MAX)"
        )
    device = system.devices[name]
    try:
        info = DeviceInfo(
            name=name,
            product_type=device.product_type,
            ai_channels=tuple(device.ai_physical_chans.channel_names),
            ao_channels=tuple(device.ao_physical_chans.channel_names),
        )
    except errors.DaqError as exc:
        raise DriverError(f"NI-DAQmx device {name!r}: could not read its channels: {exc}") from exc
    return device, info


def physical_channel(info: DeviceInfo, physical: str, logical: str, kind: str) -> str:
    """The full DAQmx name (``"Dev1/ai0"``) of ``physical`` (``"ai0"`` or ``"Dev1/ai0"``), checked
    against the device's ``kind`` (``"ai"`` or ``"ao"``) channels.

    Example: ``physical_channel(info, "ai0", "sensor", "ai")`` is ``"Dev1/ai0"``.
    """
    if not isinstance(physical, str) or not physical.strip():
        raise ValueError(f"channel {logical!r}: physical must be a channel name such as "
                         f"'{kind}0', got {physical!r}")
    text = physical.strip().lstrip("/")
    full = text if "/" in text else f"{info.name}/{text}"
    device_part = full.split("/", 1)[0]
    if device_part != info.name:
        raise DriverError(
            f"channel {logical!r}: {physical!r} is on device {device_part!r}, but every channel "
            f"of this DAQ must be on [daq.nidaq] device {info.name!r} (one sample clock)"
        )
    available = info.ai_channels if kind == "ai" else info.ao_channels
    if full not in available:
        what = "analog input" if kind == "ai" else "analog output"
        listed = ", ".join(available) if available else "none"
        raise DriverError(
            f"channel {logical!r}: {what} {full!r} does not exist on {info.name} "
            f"({info.product_type}); its {what} channels are: {listed}"
        )
    return full


def check_range(ranges_flat: list[float], range_v: tuple[float, float], logical: str,
                physical: str, device: DeviceInfo) -> None:
    """A :class:`DriverError` unless ``range_v`` fits in one of the device's voltage ranges
    (``ranges_flat`` is DAQmx's flat list ``[low0, high0, low1, high1, ...]`` in volts).

    Example: ``check_range([-10, 10, -5, 5], (-5.0, 5.0), "sensor", "Dev1/ai0", info)`` passes.
    """
    low, high = (float(v) for v in range_v)
    if not low < high:
        raise ValueError(f"channel {logical!r}: range_v must be (low, high) with low < high, "
                         f"got {range_v!r}")
    pairs = [(ranges_flat[i], ranges_flat[i + 1]) for i in range(0, len(ranges_flat) - 1, 2)]
    if any(lo <= low and high <= hi for lo, hi in pairs):
        return
    offered = ", ".join(f"[{lo:g}, {hi:g}] V" for lo, hi in pairs) or "none reported"
    raise DriverError(
        f"channel {logical!r}: range {low:g}..{high:g} V of {physical} is beyond "
        f"{device.name} ({device.product_type}); its ranges are {offered}"
    )


def max_ai_rate_hz(device: Any, n_channels: int) -> float:
    """The highest per-channel AI sample rate of ``device`` for ``n_channels`` channels.

    DAQmx reports a single-channel maximum and a multi-channel maximum; on a multiplexed device the
    latter is the aggregate rate shared by the channels, on a simultaneous-sampling one it is per
    channel (NI-DAQmx Help, "AI.Max.MultiChanRate").

    Example: a multiplexed 500 kS/s device gives ``max_ai_rate_hz(device, 4) == 125e3``.
    """
    single = float(device.ai_max_single_chan_rate)
    if n_channels <= 1:
        return single
    multi = float(device.ai_max_multi_chan_rate)
    if device.ai_simultaneous_sampling_supported:
        return min(single, multi)
    return min(single, multi / n_channels)


def check_rates(device: Any, info: DeviceInfo, rate_hz: float, n_inputs: int,
                n_outputs: int) -> None:
    """A :class:`DriverError` if ``rate_hz`` is outside what the device's AI (for ``n_inputs``
    channels) or AO timing engine can do.

    Example: ``check_rates(device, info, 10e3, 1, 2)`` passes on any X-series device.
    """
    where = f"{info.name} ({info.product_type})"
    if n_inputs:
        top = max_ai_rate_hz(device, n_inputs)
        bottom = float(device.ai_min_rate)
        if not bottom <= rate_hz <= top:
            raise DriverError(
                f"sample_rate_hz={rate_hz:g} is beyond {where}: with {n_inputs} analog input "
                f"channel(s) it samples between {bottom:g} and {top:g} Hz per channel"
            )
    if n_outputs:
        top = float(device.ao_max_rate)
        bottom = float(device.ao_min_rate)
        if not bottom <= rate_hz <= top:
            raise DriverError(
                f"sample_rate_hz={rate_hz:g} is beyond {where}: its analog outputs update "
                f"between {bottom:g} and {top:g} Hz"
            )


def check_terminal(device: Any, info: DeviceInfo, full_name: str, terminal: Any,
                   logical: str) -> None:
    """A :class:`DriverError` if physical channel ``full_name`` does not support ``terminal`` (a
    ``nidaqmx.constants.TerminalConfiguration`` other than ``DEFAULT``).

    Example: ``check_terminal(device, info, "Dev1/ai0", TerminalConfiguration.DIFF, "sensor")``.
    """
    supported = device.ai_physical_chans[full_name].ai_term_cfgs
    if terminal not in supported:
        names = ", ".join(t.name for t in supported) or "none"
        raise DriverError(
            f"channel {logical!r}: terminal configuration {terminal.name} is not supported by "
            f"{full_name} on {info.name} ({info.product_type}); it supports {names}"
        )
