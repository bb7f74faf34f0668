"""``labrig rigs``: list the rigs (calibration files) with their backends and channels.

Examples
--------
>>> from labrig.cli import main
>>> main(["rigs"])  # doctest: +ELLIPSIS
beam: 2 actuators, 1 sensors, daq sim, amplifier sim, 5000 Hz, max 150 V, plant fem
  file: .../beam.toml
...
0
"""

from __future__ import annotations

import argparse
import textwrap

from labrig.calibration import Calibration, calibration_dirs, list_calibrations, load_calibration
from labrig.errors import ConfigError


def _actuator(a) -> str:
    return f"{a.gain_v_per_v:g} V/V, {a.limits_v[0]:g}..{a.limits_v[1]:g} V"


def _sensor(s) -> str:
    return f"{s.unit}, {s.front_end.kind} {s.front_end.corner_hz:.3g} Hz"


def _listed(items: list, describe) -> str:
    """``name (channel, details)`` each; many channels sharing their details as one range."""
    details = {describe(x) for x in items}
    if len(items) > 4 and len(details) == 1:
        return (f"{items[0].name}..{items[-1].name} on {items[0].daq_channel}.."
                f"{items[-1].daq_channel} ({details.pop()})")
    return ", ".join(f"{x.name} ({x.daq_channel}, {describe(x)})" for x in items)


def _channels(cal: Calibration) -> tuple[str, str]:
    return (_listed(list(cal.actuators.values()), _actuator),
            _listed(list(cal.sensors.values()), _sensor))


def format_rig(cal: Calibration, width: int = 100) -> str:
    """The listing of one rig: name, backends, rate, plant source, file, then its channels.

    Parameters
    ----------
    cal
        A loaded calibration.
    width
        The width the channel lists are wrapped to (characters).

    Returns
    -------
    str
        The lines ``labrig rigs`` prints for the rig (many channels with equal settings are
        shown as one range, e.g. ``act01..act25 on ao0..ao24``).

    Examples
    --------
    >>> from labrig.calibration import find_calibration
    >>> print(format_rig(load_calibration(find_calibration("plate"))))  # doctest: +ELLIPSIS
    plate: 25 actuators, 25 sensors, daq sim, amplifier sim, ...
      file: .../plate.toml
      ...
      actuators: act01..act25 on ao0..ao24 (...)
      sensors: sen01..sen25 on ai0..ai24 (...)
    """
    head = (f"{cal.name}: {len(cal.actuators)} actuators, {len(cal.sensors)} sensors, "
            f"daq {cal.daq.backend}, amplifier {cal.amplifier.backend}, "
            f"{cal.sample_rate_hz:g} Hz, max {cal.max_patch_voltage_v:g} V, "
            f"plant {cal.plant.source}")
    lines = [head, f"  file: {cal.path}"]
    if cal.description:
        lines.append(f"  {cal.description}")
    acts, sens = _channels(cal)
    for label, text in (("actuators", acts), ("sensors", sens)):
        lines.extend(textwrap.wrap(text, width=width, initial_indent=f"  {label}: ",
                                   subsequent_indent=" " * (len(label) + 4)))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Print every rig found (``labrig rigs``).

    Returns
    -------
    int
        0, or 1 when no calibration file is found or one is invalid (listed with its error).
    """
    found = list_calibrations()
    if not found:
        print(f"no calibration files in {', '.join(map(str, calibration_dirs()))}")
        return 1
    bad = 0
    for name, path in found.items():
        try:
            print(format_rig(load_calibration(path)))
        except ConfigError as exc:
            bad += 1
            print(f"{name}: INVALID: {exc}")
        print()
    return 1 if bad else 0


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    """Add ``labrig rigs`` to the ``labrig`` parser's sub-commands."""
    parser = subparsers.add_parser(
        "rigs", help="list the rigs with their channels",
        description="List every rig whose calibration file is found ($LABRIG_CALIBRATIONS, the "
                    "lab workspace's calibrations/, then the shipped ones), with its backends, "
                    "sample rate, plant source and channels by logical name. Exit code 1 if a "
                    "file is invalid.")
    parser.set_defaults(func=run)
