"""The backend registry: selection by name, registration, entry points, and its error."""

from __future__ import annotations

import types

import pytest

import drivers
from drivers import registry


def test_registered_backend_is_returned_by_name():
    backend = types.SimpleNamespace(open_daq=lambda settings, **context: ("daq", settings))
    registry.register("test-lab-daq", backend)
    try:
        assert drivers.get("test-lab-daq") is backend
        assert "test-lab-daq" in drivers.available()
        assert drivers.get("test-lab-daq").open_daq({"rate": 1}) == ("daq", {"rate": 1})
    finally:
        registry._registered.pop("test-lab-daq")


def test_builtin_names_are_listed():
    assert {"sim", "nidaq", "canamp"} <= set(drivers.available())


def test_unknown_backend_names_the_known_ones():
    with pytest.raises(KeyError, match=r"unknown driver backend 'no-such-daq'.*sim"):
        drivers.get("no-such-daq")


def test_entry_point_backend_is_loaded(monkeypatch):
    loaded = types.SimpleNamespace(open_amplifier=lambda settings, **context: "amp")

    class FakeEntryPoint:
        name = "lab-amp"

        def load(self):
            return loaded

    def fake_entry_points(group):
        return [FakeEntryPoint()] if group == "labrig.drivers" else []

    monkeypatch.setattr(registry, "entry_points", fake_entry_points)
    try:
        assert drivers.get("lab-amp") is loaded
        assert "lab-amp" in drivers.available()
    finally:
        registry._registered.pop("lab-amp", None)
