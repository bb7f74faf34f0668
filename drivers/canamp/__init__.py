"""Piezo amplifier on a CAN bus: DBC protocol, python-can driver, simulated node, traffic logs.

The registry's entry point is :func:`open_amplifier`; calibration files select it with
``[amplifier] backend = "canamp"``. See ``docs/canamp-protocol.md`` for the protocol.

Example::

    >>> amp = open_amplifier({"interface": "ipc", "channel": "doc-init", "simulate_node": True,
    ...                       "limits_v": [-50.0, 150.0]}, channels=["act1", "act2"])
    >>> amp.enable(); amp.status().ok
    True
    >>> amp.close()
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from drivers.canamp.driver import CanAmplifier, FaultEvent, fault_text
from drivers.canamp.ipcbus import INTERFACE as IPC_INTERFACE
from drivers.canamp.ipcbus import IpcBus
from drivers.canamp.nodeproc import NodeProcess, NodeProcessError
from drivers.canamp.protocol import Protocol, bus_load, frame_bits, load_database
from drivers.canamp.simnode import SimAmplifierNode
from drivers.canamp.traffic import TrafficLog, log_path_next_to, show, summarise

__all__ = [
    "CanAmplifier",
    "FaultEvent",
    "IpcBus",
    "NodeProcess",
    "NodeProcessError",
    "Protocol",
    "SimAmplifierNode",
    "TrafficLog",
    "bus_load",
    "fault_text",
    "frame_bits",
    "is_log",
    "load_database",
    "log_summary",
    "log_path_next_to",
    "open_amplifier",
    "show",
    "summarise",
]

#: Settings keys passed to the driver as they are (name -> expected type, for the error message).
_DRIVER_KEYS = {
    "node_id": "an integer 1..127",
    "node_channels": "a list of channel indices 0..31",
    "gain_v_per_v": "a number or a list of numbers (V/V)",
    "limits_v": "[low, high] or one [low, high] per channel (V)",
    "status_period_s": "a positive number (s)",
    "status_timeout_s": "a positive number (s)",
    "heartbeat_period_s": "a positive number (s)",
    "heartbeat_timeout_s": "a positive number (s)",
    "node_watchdog_s": "a positive number (s)",
    "ack_timeout_s": "a positive number (s)",
    "retries": "a non-negative integer",
    "connect_timeout_s": "a positive number (s)",
    "clear_faults_on_open": "true or false",
}
_SIM_NODE_KEYS = {"gain_range_v_per_v", "output_range_v", "over_temperature_c",
                  "load_capacitance_f", "channels"}
_OTHER_KEYS = {"backend", "interface", "channel", "bitrate", "bus_options", "log", "simulate_node",
               "sim_node", "channels"}


TABLE = "[amplifier.canamp]"


def is_log(path: str | Path) -> bool:
    """Whether ``path`` is a CAN traffic log this backend writes next to a run file
    (``*.can.blf``, ``*.can.asc``): with :func:`log_summary`, the ``drivers.base.ShowsLogs``
    capability ``labrig show`` asks for.

    Example::

        >>> is_log("runs/x/run.can.blf"), is_log("runs/x/run.h5")
        (True, False)
    """
    return Path(path).name.endswith((".can.blf", ".can.asc"))


def log_summary(path: str | Path, settings: dict) -> str:
    """The summary of the traffic log ``path``; ``settings`` is the run calibration's
    ``[amplifier.canamp]`` table (its ``bitrate``, 1 Mbit/s by default, sets the bus load).

    Example::

        >>> # print(log_summary("runs/x/run.can.blf", {"bitrate": 500000}))
    """
    bitrate = settings.get("bitrate", 1_000_000) if isinstance(settings, dict) else 1_000_000
    return show(path, bitrate_bps=float(bitrate))


def _bad(key: str, expected: str, got: Any) -> ValueError:
    return ValueError(f"{TABLE} {key}: expected {expected}, got {got!r}")


def open_amplifier(settings: dict, **context: Any) -> CanAmplifier:
    """Open the CAN amplifier described by the calibration's ``[amplifier.canamp]`` table.

    ``context`` (what ``labrig.rig`` passes): ``channels`` (the amplifier's logical channel
    names, else ``settings["channels"]``), ``gains_v_per_v`` and ``limits_v`` (per channel, from
    the actuators; the settings' ``gain_v_per_v`` / ``limits_v`` take precedence), ``daq`` (with
    ``simulate_node``, the simulated node drives ``daq.power_stage`` when it has one),
    ``run_path`` (with ``log``, the traffic log is written next to it), ``on_fault`` (the hook).
    Bad settings raise ``ValueError`` naming the key.

    Example::

        >>> # open_amplifier({"interface": "socketcan", "channel": "can0", "node_id": 3,
        >>> #                 "limits_v": [-50, 150]}, channels=["act1", "act2"])
    """
    if not isinstance(settings, dict):
        raise TypeError(f"settings must be a dict (the {TABLE} table), got {type(settings)}")
    unknown = sorted(set(settings) - set(_DRIVER_KEYS) - _OTHER_KEYS)
    if unknown:
        known = sorted(set(_DRIVER_KEYS) | _OTHER_KEYS)
        raise ValueError(f"{TABLE} unknown keys {unknown} for backend canamp; known: {known}")
    channels = context.get("channels") or settings.get("channels")
    if not channels or isinstance(channels, str):
        raise _bad("channels", "a list of channel names (the rig's actuators or the key "
                   "'channels')", channels)
    interface = settings.get("interface")
    if not isinstance(interface, str) or not interface:
        raise _bad("interface", "a python-can interface name such as 'socketcan', 'pcan', "
                   "'kvaser' or 'virtual'", interface)
    channel = settings.get("channel")
    bitrate = settings.get("bitrate", 1_000_000)
    if not isinstance(bitrate, int) or isinstance(bitrate, bool) or bitrate <= 0:
        raise _bad("bitrate", "a positive integer (bit/s)", bitrate)
    bus_options = settings.get("bus_options", {})
    if not isinstance(bus_options, dict):
        raise _bad("bus_options", "a table of python-can bus arguments", bus_options)
    log = settings.get("log", "none")
    if log not in ("none", "blf", "asc"):
        raise _bad("log", "'blf', 'asc' or 'none'", log)
    options = {key: settings[key] for key in _DRIVER_KEYS if key in settings}
    if "gain_v_per_v" not in options and context.get("gains_v_per_v") is not None:
        options["gain_v_per_v"] = context["gains_v_per_v"]
    if "limits_v" not in options and context.get("limits_v") is not None:
        options["limits_v"] = context["limits_v"]
    for key in ("node_channels", "gain_v_per_v", "limits_v"):
        if key in options and isinstance(options[key], str):
            raise _bad(key, _DRIVER_KEYS[key], options[key])
    if "on_fault" in context:
        options["on_fault"] = context["on_fault"]

    simulate = settings.get("simulate_node", False)
    if not isinstance(simulate, bool):
        raise _bad("simulate_node", "true or false", simulate)
    node = None
    if simulate:
        if interface == "virtual":
            raise ValueError(
                f"{TABLE} interface = 'virtual' with simulate_node = true: python-can's virtual "
                "bus connects buses inside one process only, and the simulated node runs in a "
                f"process of its own, as a real amplifier on the bus; write interface = "
                f"'{IPC_INTERFACE}' (the inter-process bus of this machine; channel = "
                f"{channel!r} names it)"
            )
        if interface != IPC_INTERFACE:
            raise _bad("simulate_node", f"true only with interface = '{IPC_INTERFACE}' (a "
                       "simulated node never goes on a real bus)", f"interface {interface!r}")
        if not isinstance(channel, str) or not channel:
            raise _bad("channel", f"a bus name for interface '{IPC_INTERFACE}' (any string, "
                       "e.g. 'beam'; rigs on the same name share the bus)", channel)
        node = _start_sim_node(settings.get("sim_node", {}), channel, options, len(channels),
                               getattr(context.get("daq"), "power_stage", None), bus_options)
    try:
        amp = CanAmplifier.open(interface=interface, channel=channel, bitrate=bitrate,
                                channels=list(channels), bus_options=bus_options,
                                sim_node=node, **options)
    except BaseException:
        if node is not None:
            node.stop()
        raise
    amp.log_format = None if log == "none" else log
    run_path = context.get("run_path")
    if amp.log_format is not None and run_path is not None:
        amp.log_traffic(run_path, amp.log_format)
    return amp


def _start_sim_node(table: Any, channel: Any, options: dict, n_channels: int,
                    stage: Any, bus_options: dict) -> NodeProcess:
    if not isinstance(table, dict) or set(table) - _SIM_NODE_KEYS:
        raise ValueError(f"{TABLE[:-1]}.sim_node]: expected a table with keys from "
                         f"{sorted(_SIM_NODE_KEYS)}, got {table!r}")
    node_channels = table.get("channels")
    if node_channels is None and stage is None:
        node_channels = max(options.get("node_channels", range(n_channels))) + 1
    extra = {k: tuple(v) if isinstance(v, list) else v for k, v in table.items()
             if k != "channels"}
    return NodeProcess(
        channel, interface=IPC_INTERFACE, node_id=options.get("node_id", 1),
        channels=node_channels, status_period_s=options.get("status_period_s", 0.02),
        heartbeat_period_s=options.get("heartbeat_period_s", 0.05), power_stage=stage,
        bus_options=bus_options, **extra,
    ).start()
