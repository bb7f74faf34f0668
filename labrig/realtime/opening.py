"""Open a rig's DAQ and amplifier backends from its calibration (host or worker, same code).

:func:`open_drivers` is what :meth:`labrig.rig.Rig.open` does for an in-process rig and what the
real-time worker does in its own process: look the backends up in :mod:`drivers.registry`, pass
each its settings table and the rig's context (channels, gains, limits, the simulated plant, the
amplifier's ``on_fault`` hook), check the amplifier's gains against the calibration, program its
limits and leave it disabled. It imports neither ``control`` nor the FEM code: a simulated plant
arrives as matrices.

Examples
--------
>>> from labrig.calibration import find_calibration, load_calibration
>>> cal = load_calibration(find_calibration("beam"))
>>> plant = {"a": [[-1.0]], "b": [[1.0, 0.0]], "c": [[1.0]], "d": [[0.0, 0.0]], "dt": 0.0}
>>> opened = open_drivers(cal, "sim", "sim", plant)
>>> opened.amplifier.channels, opened.faults is None
(('act1', 'act2'), True)
>>> opened.close()
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers import registry
from drivers.base import Amplifier, ChannelSpec, Daq, DriverError
from labrig.calibration import Calibration
from labrig.errors import ConfigError, LabrigError

#: Amplifier backends that take an ``on_fault`` hook in their context (called once, from the
#: driver's own thread, with the event that ended the run).
FAULT_HOOK_BACKENDS = ("canamp",)


def load_backend(name: str, cal: Calibration, key: str) -> Any:
    """The backend ``name`` from the registry; a :class:`ConfigError` naming ``key`` if unknown."""
    try:
        return registry.get(name)
    except KeyError:
        known = ", ".join(registry.available())
        raise ConfigError(cal.path, key, f"one of the known backends ({known})", name) from None
    except ImportError as exc:
        raise ConfigError(cal.path, key, "a backend whose module can be imported",
                          f"{name}: {exc}") from None


def needs_plant(cal: Calibration, daq_name: str) -> bool:
    """Whether the DAQ backend simulates a plant (``sim``, or one declaring ``NEEDS_PLANT``)."""
    return daq_name == "sim" or bool(getattr(load_backend(daq_name, cal, "daq.backend"),
                                             "NEEDS_PLANT", False))


def channel_specs(cal: Calibration) -> tuple[dict[str, ChannelSpec], dict[str, ChannelSpec]]:
    """The DAQ channel specs of the sensors and of the actuators, by logical name."""
    return ({s.name: ChannelSpec(s.daq_channel, s.daq_range_v) for s in cal.sensors.values()},
            {a.name: ChannelSpec(a.daq_channel, a.daq_range_v) for a in cal.actuators.values()})


@dataclass
class OpenedDrivers:
    """A DAQ and an amplifier opened from a calibration; ``faults``: the deque the amplifier's
    ``on_fault`` hook appends to (``None`` for a backend without the hook)."""

    daq: Daq
    amplifier: Amplifier
    faults: deque | None

    def close(self) -> None:
        """Zero the outputs, disable the amplifier, release both (errors of one do not stop the
        other)."""
        errors: list[BaseException] = []
        for action in (self.daq.stop, self.amplifier.disable, self.amplifier.close,
                       self.daq.close):
            try:
                action()
            except Exception as exc:  # noqa: BLE001 - every step must run
                errors.append(exc)
        if errors:
            raise LabrigError(f"closing the rig's drivers: {errors[0]}")


def open_drivers(cal: Calibration, daq_name: str, amp_name: str, plant: Any = None,
                 on_fault: Callable[[Any], None] | None = None) -> OpenedDrivers:
    """Open the DAQ backend ``daq_name`` and the amplifier backend ``amp_name`` of ``cal``.

    Parameters
    ----------
    cal : Calibration
        The rig's calibration.
    daq_name, amp_name : str
        Registry names of the backends.
    plant : object, optional
        The simulated plant as the DAQ sees it (a ``control.StateSpace``, or a mapping with
        ``a, b, c, d, dt``), for a backend that simulates one.
    on_fault : callable, optional
        Passed to an amplifier backend that takes the hook (default: append to
        :attr:`OpenedDrivers.faults`).

    Returns
    -------
    OpenedDrivers

    Raises
    ------
    ConfigError
        An unknown backend, or settings it refuses (naming the table), or an amplifier whose
        gain disagrees with the calibration.
    LabrigError
        A backend that could not open its device.
    """
    daq_backend = load_backend(daq_name, cal, "daq.backend")
    amp_backend = load_backend(amp_name, cal, "amplifier.backend")
    for part, mod, attr in (("daq", daq_backend, "open_daq"),
                            ("amplifier", amp_backend, "open_amplifier")):
        if not callable(getattr(mod, attr, None)):
            raise ConfigError(cal.path, f"{part}.backend", f"a backend providing {attr}()",
                              daq_name if part == "daq" else amp_name)
    context: dict[str, Any] = {
        "ai_channels": [s.daq_channel for s in cal.sensors.values()],
        "ao_channels": [a.daq_channel for a in cal.actuators.values()],
        "calibration_path": cal.path,
    }
    if plant is not None:
        context["plant"] = plant
    daq = _open_part(cal, "daq", daq_name, daq_backend.open_daq, cal.daq.table(daq_name),
                     context)
    amp_context: dict[str, Any] = {
        "daq": daq, "channels": list(cal.actuators),
        "gains_v_per_v": [a.gain_v_per_v for a in cal.actuators.values()],
        "limits_v": [list(a.limits_v) for a in cal.actuators.values()],
        "calibration_path": cal.path}
    faults: deque | None = None
    if amp_name in FAULT_HOOK_BACKENDS:
        faults = deque()
        amp_context["on_fault"] = on_fault or faults.append
    try:
        amp = _open_part(cal, "amplifier", amp_name, amp_backend.open_amplifier,
                         cal.amplifier.table(amp_name), amp_context)
    except BaseException:
        daq.close()
        raise
    opened = OpenedDrivers(daq, amp, faults)
    try:
        _check_amplifier_setup(cal, amp)
    except BaseException:
        opened.close()
        raise
    return opened


def _check_amplifier_setup(cal: Calibration, amp: Amplifier) -> None:
    gains = np.asarray(amp.gain_v_per_v, dtype=float)
    for i, (name, act) in enumerate(cal.actuators.items()):
        if not np.isclose(gains[i], act.gain_v_per_v, rtol=1e-9):
            raise ConfigError(cal.path, f"actuators.{name}.gain_v_per_v",
                              f"the amplifier's gain ({gains[i]:g} V/V)", float(act.gain_v_per_v))
    amp.set_limits(np.array([a.limits_v for a in cal.actuators.values()], dtype=float))
    amp.disable()


def _open_part(cal: Calibration, part: str, name: str, opener: Callable, settings: dict,
               context: dict) -> Any:
    try:
        return opener(settings, **context)
    except (ValueError, TypeError) as exc:
        raise ConfigError(cal.path, f"{part}.{name}", f"settings the {name!r} backend accepts",
                          str(exc)) from None
    except DriverError as exc:
        raise LabrigError(f"{cal.path}: the {part} backend {name!r} could not open: {exc}") \
            from None
