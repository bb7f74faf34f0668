"""Discrete controllers that run in the control loop: ``step(y) -> u`` in a few microseconds.

:class:`StateSpaceController` runs a discrete ``control.StateSpace``
``x[k+1] = A x[k] + B y[k]``, ``u[k] = C x[k] + D y[k]`` as one product with the stacked matrix
``[[A, B], [C, D]]`` into preallocated arrays. Its inputs are sensor names, its outputs actuator
names (the model's ``input_labels`` / ``output_labels``).

Bumpless switch-on (Astrom & Wittenmark 1997, "Computer-Controlled Systems", sec. 9.5, bumpless
transfer): while off, a stable controller keeps tracking the measurements (its state follows ``y``
with the output not applied), an unstable one is held at rest and starts from ``x = 0``; on
:meth:`~StateSpaceController.switch_on` the applied output is blended from 0 to the controller's
output over ``ramp_s`` seconds, so the actuators never see a step.

Controllers are picklable: the real-time worker (:mod:`labrig.realtime`) receives them before a
run starts. A pickled :class:`StateSpaceController` carries its matrices and state, not the
``control.StateSpace`` it was built from, so the worker does not import ``control``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    import control

DEFAULT_RAMP_S = 0.05


@runtime_checkable
class Controller(Protocol):
    """What the loop needs: names, ``step``, ``reset``, ``switch_on`` / ``switch_off``."""

    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    enabled: bool

    def step(self, y: np.ndarray) -> np.ndarray:
        """One sample: measurements ``y`` (shape ``(inputs,)``) -> commands (``(outputs,)``)."""

    def reset(self) -> None:
        """Return to rest."""

    def switch_on(self) -> None:
        """Start applying the output (bumpless)."""

    def switch_off(self) -> None:
        """Stop applying the output."""


class StateSpaceController:
    """A discrete state-space controller ``sys`` (``dt`` > 0), sensors in, actuators out.

    ``ramp_s``: blend-in time of the output at switch-on (s). ``track_when_off``: keep the state
    following the measurements while off (default: when the controller is stable). The controller
    starts on; call :meth:`switch_off` first for a later bumpless :meth:`switch_on`.

    Example:
        >>> import control
        >>> k = control.ss([[0.5]], [[1.0]], [[-2.0]], [[-1.0]], 1e-3,
        ...                inputs=["sensor"], outputs=["act1"])
        >>> ctl = StateSpaceController(k, ramp_s=0.0)
        >>> [float(ctl.step(np.array([1.0]))[0]) for _ in range(3)]
        [-1.0, -3.0, -4.0]
    """

    def __init__(self, sys: control.StateSpace, *, ramp_s: float = DEFAULT_RAMP_S,
                 track_when_off: bool | None = None):
        import control

        if not isinstance(sys, control.StateSpace):
            raise TypeError(f"sys must be a control.StateSpace, got {type(sys).__name__}")
        if not sys.dt or sys.dt is True:
            raise ValueError("sys must be discrete with a sample time in seconds (dt > 0); "
                             "discretise it with control.c2d or "
                             "StateSpaceController.from_continuous")
        if not (ramp_s >= 0 and np.isfinite(ramp_s)):
            raise ValueError(f"ramp_s must be a non-negative number of seconds, got {ramp_s!r}")
        self.sys = sys
        self.dt_s = float(sys.dt)
        self.inputs = tuple(sys.input_labels)
        self.outputs = tuple(sys.output_labels)
        self.order = sys.nstates
        a = np.asarray(sys.A, dtype=float).reshape(self.order, self.order)
        self.stable = bool(self.order == 0 or np.max(np.abs(np.linalg.eigvals(a))) < 1.0)
        self.track_when_off = self.stable if track_when_off is None else bool(track_when_off)
        self.ramp_samples = int(round(ramp_s / self.dt_s))
        n, m, p = self.order, sys.ninputs, sys.noutputs
        self._stacked = np.ascontiguousarray(np.block([
            [a, np.asarray(sys.B, float).reshape(n, m)],
            [np.asarray(sys.C, float).reshape(p, n), np.asarray(sys.D, float).reshape(p, m)],
        ]))
        self._z = np.zeros(n + m)
        self._w = np.zeros(n + p)
        self._views()
        self._blended = np.zeros(p)
        self._zero = np.zeros(p)
        self.enabled = True
        self._weight = 1.0
        self._weight_step = 0.0

    def _views(self) -> None:
        n = self.order
        self._x = self._z[:n]
        self._y = self._z[n:]
        self._x_next = self._w[:n]
        self._u = self._w[n:]

    def __getstate__(self) -> dict[str, Any]:
        # The state vectors are views of _z and _w (pickling would copy them apart), and the
        # control.StateSpace stays behind so that a worker unpickling this needs numpy only.
        state = self.__dict__.copy()
        for name in ("_x", "_y", "_x_next", "_u", "sys"):
            state.pop(name, None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self.sys = None
        self._views()

    @classmethod
    def from_continuous(cls, sys: control.StateSpace, sample_rate_hz: float,
                        method: str = "tustin", **kwargs: object) -> StateSpaceController:
        """Discretise a continuous controller at ``sample_rate_hz`` (``control.c2d`` with
        ``method``) and wrap it. Example: ``StateSpaceController.from_continuous(k, 5000.0)``."""
        import control

        if not sample_rate_hz > 0:
            raise ValueError(f"sample_rate_hz must be positive, got {sample_rate_hz!r}")
        return cls(control.c2d(sys, 1.0 / sample_rate_hz, method), **kwargs)

    @property
    def state(self) -> np.ndarray:
        """The controller state ``x[k]`` (a copy), shape ``(order,)``."""
        return self._x.copy()

    def reset(self, x0: Sequence[float] | None = None) -> None:
        """Set the state to ``x0`` (default zero)."""
        self._x[:] = 0.0 if x0 is None else np.asarray(x0, dtype=float)

    def switch_off(self) -> None:
        """Stop applying the output (it reads 0 from the next step on)."""
        self.enabled = False

    def switch_on(self) -> None:
        """Start applying the output, blended in over ``ramp_samples`` steps; a controller that did
        not track while off starts from rest."""
        if self.enabled:
            return
        if not self.track_when_off:
            self.reset()
        self.enabled = True
        if self.ramp_samples > 0:
            self._weight = 0.0
            self._weight_step = 1.0 / self.ramp_samples
        else:
            self._weight = 1.0

    def step(self, y: np.ndarray) -> np.ndarray:
        """One sample: measurements ``y`` (shape ``(inputs,)``) -> commands (``(outputs,)``).

        Returns an internal buffer, valid until the next call."""
        if not self.enabled:
            if not self.track_when_off:
                return self._zero
            self._y[:] = y
            self._stacked.dot(self._z, self._w)
            self._x[:] = self._x_next
            return self._zero
        self._y[:] = y
        self._stacked.dot(self._z, self._w)
        self._x[:] = self._x_next
        if self._weight >= 1.0:
            return self._u
        self._weight = min(1.0, self._weight + self._weight_step)
        np.multiply(self._u, self._weight, out=self._blended)
        return self._blended
