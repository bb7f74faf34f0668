"""Piezo amplifier on a CAN bus: DBC protocol, python-can driver, simulated node, traffic logs.

The registry's entry point is :func:`open_amplifier`; calibration files select it with
``[amplifier] backend = "canamp"``. See ``docs/canamp-protocol.md`` for the protocol.

Example::

    >>> amp = open_amplifier({"interface": "virtual", "channel": "doc-init", "simulate_node": True,
    ...                       "limits_v": [-50.0, 150.0]}, channels=["act1", "act2"])
    >>> amp.enable(); amp.status().ok
    True
    >>> amp.close()
"""

from __future__ import annotations

from typing import Any

from drivers.canamp.driver import CanAmplifier, FaultEvent, fault_text
from drivers.canamp.protocol import Protocol, bus_load, frame_bits, load_database
from drivers.canamp.simnode import SimAmplifierNode
from drivers.canamp.traffic import TrafficLog, log_path_next_to, show, summarise

__all__ = [
    "CanAmplifier",
    "FaultEvent",
    "Protocol",
    "SimAmplifierNode",
    "TrafficLog",
    "bus_load",
    "fault_text",
    "frame_bits",
    "load_database",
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


def open_amplifier(settings: dict, **context: Any) -> CanAmplifier:
    """Open the CAN amplifier described by the calibration's ``[amplifier]`` table.

    ``context``: ``channels`` (the amplifier's logical channel names, else
    ``settings["channels"]``), ``daq`` (with ``simulate_node``, the simulated node drives
    ``daq.power_stage`` when it has one), ``run_path`` (with ``log``, the traffic log is written
    next to it), ``on_fault`` (the hook).
    Bad settings raise ``ValueError`` naming the key.

    Example::

        >>> # open_amplifier({"interface": "socketcan", "channel": "can0", "node_id": 3,
        >>> #                 "limits_v": [-50, 150]}, channels=["act1", "act2"])
    """
    if not isinstance(settings, dict):
        raise TypeError(f"settings must be a dict (the [amplifier] table), got {type(settings)}")
    unknown = sorted(set(settings) - set(_DRIVER_KEYS) - _OTHER_KEYS)
    if unknown:
        known = sorted(set(_DRIVER_KEYS) | _OTHER_KEYS)
        raise ValueError(f"[amplifier] unknown keys {unknown} for backend canamp; known: {known}")
    channels = context.get("channels") or settings.get("channels")
    if not channels or isinstance(channels, str):
        raise ValueError("[amplifier] channels: expected a list of channel names (from the rig's "
                         f"channel map or the key 'channels'), got {channels!r}")
    interface = settings.get("interface")
    if not isinstance(interface, str) or not interface:
        raise ValueError("[amplifier] interface: expected a python-can interface name such as "
                         f"'socketcan', 'pcan', 'kvaser' or 'virtual', got {interface!r}")
    channel = settings.get("channel")
    bitrate = settings.get("bitrate", 1_000_000)
    if not isinstance(bitrate, int) or isinstance(bitrate, bool) or bitrate <= 0:
        raise ValueError(
            f"[amplifier] bitrate: expected a positive integer (bit/s), got {bitrate!r}"
        )
    bus_options = settings.get("bus_options", {})
    if not isinstance(bus_options, dict):
        raise ValueError(f"[amplifier] bus_options: expected a table, got {bus_options!r}")
    log = settings.get("log", "none")
    if log not in ("none", "blf", "asc"):
        raise ValueError(f"[amplifier] log: expected 'blf', 'asc' or 'none', got {log!r}")
    options = {key: settings[key] for key in _DRIVER_KEYS if key in settings}
    for key in ("node_channels", "gain_v_per_v", "limits_v"):
        if key in options and isinstance(options[key], str):
            raise ValueError(f"[amplifier] {key}: expected {_DRIVER_KEYS[key]}, got "
                             f"{options[key]!r}")
    if "on_fault" in context:
        options["on_fault"] = context["on_fault"]

    node = None
    if settings.get("simulate_node", False):
        if interface != "virtual":
            raise ValueError("[amplifier] simulate_node: a simulated node runs only on the "
                             f"'virtual' interface, got interface {interface!r}")
        node_settings = settings.get("sim_node", {})
        if not isinstance(node_settings, dict) or set(node_settings) - _SIM_NODE_KEYS:
            raise ValueError(f"[amplifier.sim_node]: expected a table with keys from "
                             f"{sorted(_SIM_NODE_KEYS)}, got {node_settings!r}")
        stage = getattr(context.get("daq"), "power_stage", None)
        node_channels = node_settings.get("channels")
        if node_channels is None and stage is None:
            node_channels = max(options.get("node_channels", range(len(channels)))) + 1
        node = SimAmplifierNode(
            channel, interface="virtual", node_id=options.get("node_id", 1),
            channels=node_channels,
            status_period_s=options.get("status_period_s", 0.02),
            heartbeat_period_s=options.get("heartbeat_period_s", 0.05),
            power_stage=stage,
            **{k: tuple(v) if isinstance(v, list) else v for k, v in node_settings.items()
               if k != "channels"},
        ).start()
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
