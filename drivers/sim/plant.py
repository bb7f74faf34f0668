"""The simulated structure: a discrete state-space plant stepped in blocks or one sample at a time.

A continuous plant is discretised exactly for a zero-order hold (Van Loan 1978, "Computing integrals
involving the matrix exponential": ``expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]]``). Blocks are
simulated in the plant's modal coordinates: each eigenvalue of ``Ad`` is a first-order recursion
filtered by :func:`scipy.signal.lfilter` with its state carried from block to block, and one of each
complex-conjugate pair is enough (its partner contributes the complex conjugate). Single samples use
one dense product with the stacked matrix ``[[Ad, Bd], [C, D]]`` into preallocated arrays.

Conventions: ``x[k+1] = Ad x[k] + Bd u[k]``, ``y[k] = C x[k] + D u[k]``; inputs shaped
``(samples, inputs)``, outputs ``(samples, outputs)``.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
import scipy.signal

_MODAL_CONDITION_LIMIT = 1e8


def zoh_discretise(
    a: np.ndarray, b: np.ndarray, dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of ``x' = A x + B u`` with sample time ``dt_s`` seconds.

    Returns ``(Ad, Bd)`` with shapes ``(n, n)`` and ``(n, m)`` (Van Loan 1978).

    Example:
        >>> ad, bd = zoh_discretise(np.array([[-1.0]]), np.array([[1.0]]), 0.1)
        >>> round(float(ad[0, 0]), 6), round(float(bd[0, 0]), 6)
        (0.904837, 0.095163)
    """
    a = np.atleast_2d(np.asarray(a, dtype=float))
    b = np.asarray(b, dtype=float).reshape(a.shape[0], -1)
    if not (dt_s > 0 and np.isfinite(dt_s)):
        raise ValueError(f"dt_s must be a positive number of seconds, got {dt_s!r}")
    n, m = b.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a * dt_s
    block[:n, n:] = b * dt_s
    phi = scipy.linalg.expm(block)
    return phi[:n, :n], phi[:n, n:]


class DiscretePlant:
    """A discrete state-space plant with a block path (modal, lfilter) and a lean per-sample path.

    ``a, b, c, d`` are the discrete matrices (shapes ``(n, n)``, ``(n, m)``, ``(p, n)``,
    ``(p, m)``). The state starts at zero and persists across calls, whichever path is used.

    Example:
        >>> plant = DiscretePlant(np.array([[0.5]]), np.array([[1.0]]), np.array([[1.0]]),
        ...                       np.zeros((1, 1)))
        >>> plant.simulate(np.ones((3, 1)))[:, 0].tolist()
        [0.0, 1.0, 1.5]
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray):
        d = np.atleast_2d(np.asarray(d, dtype=float))
        a = np.asarray(a, dtype=float)
        n = a.shape[0] if a.size else 0
        if a.size and a.shape != (n, n):
            raise ValueError(f"a must be square, got shape {a.shape}")
        a = a.reshape(n, n)
        b = np.asarray(b, dtype=float).reshape(n, d.shape[1])
        c = np.asarray(c, dtype=float).reshape(d.shape[0], n)
        self.a, self.b, self.c, self.d = a, b, c, d
        self.n_states, self.n_inputs, self.n_outputs = n, b.shape[1], c.shape[0]
        # Per-sample path: s = [x; u], r = [[A, B], [C, D]] s = [x_next; y].
        self._stacked = np.block([[a, b], [c, d]])
        self._s = np.zeros(n + self.n_inputs)
        self._r = np.zeros(n + self.n_outputs)
        self._views()
        self._modal = self._modal_form()

    def _views(self) -> None:
        n = self.n_states
        self._x = self._s[:n]
        self._u = self._s[n:]
        self._x_next = self._r[:n]
        self._y = self._r[n:]

    def __getstate__(self) -> dict:
        # The per-sample views share memory with _s and _r; pickling would copy them apart
        # (a plant moved to the real-time worker would stop evolving), so they are rebuilt.
        state = self.__dict__.copy()
        for name in ("_x", "_u", "_x_next", "_y"):
            del state[name]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._views()

    def _modal_form(self) -> dict | None:
        if self.n_states == 0:
            return None
        lam, vec = np.linalg.eig(self.a)
        if np.linalg.cond(vec) > _MODAL_CONDITION_LIMIT:
            return None
        vinv = np.linalg.inv(vec)
        keep = lam.imag >= 0.0  # one of each conjugate pair, and every real eigenvalue
        factor = np.where(lam.imag[keep] > 0.0, 2.0, 1.0)
        return {
            "lam": lam[keep],
            "vinv": vinv[keep],
            "b_stacked": np.vstack([(vinv @ self.b)[keep].real, (vinv @ self.b)[keep].imag]),
            "c": (self.c @ vec)[:, keep] * factor,
            "v": vec[:, keep] * factor,
        }

    @property
    def state(self) -> np.ndarray:
        """The current state ``x[k]`` (a copy), shape ``(n,)``."""
        return self._x.copy()

    @state.setter
    def state(self, value: np.ndarray) -> None:
        self._x[:] = value

    def reset(self) -> None:
        """Set the state to zero."""
        self._x[:] = 0.0

    def step(self, u: np.ndarray) -> np.ndarray:
        """One sample: returns ``y[k]`` (an internal buffer, valid until the next call), shape
        ``(p,)``, and advances the state with input ``u[k]`` (shape ``(m,)``)."""
        self._u[:] = u
        self._stacked.dot(self._s, self._r)
        self._x[:] = self._x_next
        return self._y

    @property
    def input_buffer(self) -> np.ndarray:
        """The input ``u[k]`` that :meth:`step_in_place` uses, shape ``(m,)`` (write into it)."""
        return self._u

    def step_in_place(self) -> np.ndarray:
        """:meth:`step` with the input already written into :attr:`input_buffer`."""
        self._stacked.dot(self._s, self._r)
        self._x[:] = self._x_next
        return self._y

    def simulate(self, u: np.ndarray) -> np.ndarray:
        """Run a block of inputs ``u`` (shape ``(N, m)``); returns the outputs, shape ``(N, p)``."""
        u = np.asarray(u, dtype=float).reshape(-1, self.n_inputs)
        n_samples = u.shape[0]
        y = u @ self.d.T if np.any(self.d) else np.zeros((n_samples, self.n_outputs))
        if self.n_states == 0 or n_samples == 0:
            return y
        modal = self._modal
        if modal is None:
            return self._simulate_dense(u, y)
        lam = modal["lam"]
        k = len(lam)
        z0 = modal["vinv"] @ self._x
        real_imag = modal["b_stacked"] @ np.ascontiguousarray(u.T)
        drive = np.empty((k, n_samples), dtype=complex)
        drive.real = real_imag[:k]
        drive.imag = real_imag[k:]
        z_next = np.empty_like(drive)
        for i in range(k):
            z_next[i] = scipy.signal.lfilter([1.0], [1.0, -lam[i]], drive[i],
                                             zi=[lam[i] * z0[i]])[0]
        c = modal["c"]
        y[0] += (c @ z0).real
        if n_samples > 1:
            zr, zi = z_next[:, :-1].real, z_next[:, :-1].imag
            y[1:] += (c.real @ zr - c.imag @ zi).T
        self._x[:] = (modal["v"] @ z_next[:, -1]).real
        return y

    def _simulate_dense(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        x = self._x.copy()
        for k in range(u.shape[0]):
            y[k] += self.c @ x
            x = self.a @ x + self.b @ u[k]
        self._x[:] = x
        return y
