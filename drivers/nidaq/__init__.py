"""NI-DAQmx devices through NI's ``nidaqmx`` package (the optional extra ``labrig[nidaq]``).

Select it in a calibration file with ``[daq] backend = "nidaq"`` and a ``[daq.nidaq]`` table with
at least ``device = "Dev1"``; the keys are described in :mod:`drivers.nidaq.settings`. This package
imports without nidaqmx or the NI driver installed; :func:`open_daq` then raises a
:class:`drivers.base.DriverError` saying what is missing.

This backend is contract-tested against an autospec of nidaqmx's interpreter (the exact DAQmx calls
of every mode), not yet verified on hardware: run ``experiments/nidaq_loopback.py`` once on a real
device with an output wired to an input.
"""

from __future__ import annotations

from typing import Any

from drivers.base import Daq
from drivers.nidaq.settings import NidaqSettings

__all__ = ["NidaqSettings", "open_daq"]


def open_daq(settings: dict, **context: Any) -> Daq:
    """Open the NI-DAQmx device named by ``settings`` (the calibration's ``[daq.nidaq]`` table).

    ``context`` may carry ``clock`` (a monotonic seconds function pacing the watchdog feeding);
    anything else the rig layer passes is ignored.

    Example::

        daq = open_daq({"device": "Dev1", "terminal_config": "diff"})
    """
    parsed = NidaqSettings.from_dict(settings)
    from drivers.nidaq.device import load_nidaqmx

    load_nidaqmx()
    from drivers.nidaq.daq import NidaqDaq

    clock = context.get("clock")
    return NidaqDaq(parsed) if clock is None else NidaqDaq(parsed, clock=clock)
