"""Tunable controller blocks: a parameter vector ``theta`` mapped to state-space matrices.

Every block (and every composition in :mod:`labrig.synthesis.structures`) implements the
:class:`Tunable` interface the optimizer works with:

- ``matrices(theta) -> (A, B, C, D)`` of shapes (ns, ns), (ns, n_in), (n_out, ns), (n_out, n_in);
- ``derivatives(theta) -> (dA, dB, dC, dD)``, the same shapes with a leading axis of length
  ``n_params`` (exact partial derivatives, used for the H-infinity and spectral-abscissa gradients);
- ``initial_params(rng)`` a random starting point, ``default_params()`` a deterministic one;
- ``statespace(theta)`` the block as a ``control.StateSpace`` (continuous time);
- ``unpack(theta) -> dict`` the physical values, and ``pack(**values) -> theta`` its inverse.

Example::

    >>> import numpy as np
    >>> k = LocalBlock()
    >>> theta = k.pack(p=2.0, fc=10.0)        # fc in rad/s, stored as log(fc)
    >>> round(k.unpack(theta)["fc"], 12)
    10.0
    >>> A, B, C, D = k.matrices(theta)        # 2 s/(s + 10) = 2 - 20/(s + 10)
    >>> [round(float(M[0, 0]), 9) for M in (A, C, D)]
    [-10.0, -20.0, 2.0]
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import control
import numpy as np

Matrices = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


class Tunable(ABC):
    """A linear time-invariant controller whose state-space matrices depend on ``theta``.

    Subclasses set ``n_in``, ``n_out``, ``n_states`` and ``n_params`` and implement
    :meth:`matrices`, :meth:`derivatives`, :meth:`initial_params`, :meth:`pack` and
    :meth:`unpack`. Instances must be picklable (they travel to worker processes).
    """

    n_in: int
    n_out: int
    n_states: int
    n_params: int

    @abstractmethod
    def matrices(self, theta: np.ndarray) -> Matrices:
        """State-space matrices ``(A, B, C, D)`` at ``theta`` (shape (n_params,))."""

    @abstractmethod
    def derivatives(self, theta: np.ndarray) -> Matrices:
        """Partial derivatives ``(dA, dB, dC, dD)``, each with leading axis ``n_params``."""

    @abstractmethod
    def initial_params(self, rng: np.random.Generator) -> np.ndarray:
        """A random starting point for the optimizer (shape (n_params,))."""

    @abstractmethod
    def pack(self, **values: Any) -> np.ndarray:
        """Parameter vector from physical values (the keys of :meth:`unpack`)."""

    @abstractmethod
    def unpack(self, theta: np.ndarray) -> dict[str, Any]:
        """Physical values at ``theta`` (for reports and for :meth:`pack`)."""

    def default_params(self) -> np.ndarray:
        """A deterministic starting point (a zero gain where the block has one)."""
        return np.zeros(self.n_params)

    def statespace(
        self,
        theta: np.ndarray,
        inputs: list[str] | None = None,
        outputs: list[str] | None = None,
    ) -> control.StateSpace:
        """The block at ``theta`` as a continuous ``control.StateSpace``."""
        A, B, C, D = self.matrices(self._check(theta))
        kwargs: dict[str, Any] = {}
        if inputs is not None:
            kwargs["inputs"] = inputs
        if outputs is not None:
            kwargs["outputs"] = outputs
        return control.ss(A, B, C, D, **kwargs)

    def _check(self, theta: np.ndarray) -> np.ndarray:
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (self.n_params,):
            raise ValueError(
                f"theta must have shape ({self.n_params},) for {type(self).__name__}, "
                f"got {theta.shape}"
            )
        return theta

    def _zero_derivatives(self) -> Matrices:
        p, ns = self.n_params, self.n_states
        return (
            np.zeros((p, ns, ns)),
            np.zeros((p, ns, self.n_in)),
            np.zeros((p, self.n_out, ns)),
            np.zeros((p, self.n_out, self.n_in)),
        )


def _positive_int(value: int, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


class StaticGain(Tunable):
    """Static gain ``u = K y``, K of shape (n_out, n_in), with an optional fixed-zero mask.

    ``mask`` (bool, shape (n_out, n_in)) marks the free entries; the others stay zero. The
    parameters are the free entries in row-major order.

    Example::

        >>> k = StaticGain(2, 2, mask=np.eye(2, dtype=bool))   # a diagonal (decentralized) gain
        >>> k.n_params
        2
        >>> k.unpack(np.array([1.0, -3.0]))["K"].tolist()
        [[1.0, 0.0], [0.0, -3.0]]
    """

    def __init__(self, n_out: int, n_in: int, mask: np.ndarray | None = None, scale: float = 1.0):
        self.n_out = _positive_int(n_out, "n_out")
        self.n_in = _positive_int(n_in, "n_in")
        self.n_states = 0
        if mask is None:
            mask = np.ones((self.n_out, self.n_in), dtype=bool)
        mask = np.asarray(mask)
        if mask.shape != (self.n_out, self.n_in):
            raise ValueError(f"mask must have shape ({self.n_out}, {self.n_in}), got {mask.shape}")
        self.mask = mask.astype(bool)
        self._rows, self._cols = np.nonzero(self.mask)
        self.n_params = int(self._rows.size)
        if self.n_params == 0:
            raise ValueError("mask must leave at least one free entry")
        if not scale > 0:
            raise ValueError(f"scale must be positive, got {scale!r}")
        self.scale = float(scale)

    def _gain(self, theta: np.ndarray) -> np.ndarray:
        K = np.zeros((self.n_out, self.n_in))
        K[self._rows, self._cols] = theta
        return K

    def matrices(self, theta: np.ndarray) -> Matrices:
        return (
            np.zeros((0, 0)),
            np.zeros((0, self.n_in)),
            np.zeros((self.n_out, 0)),
            self._gain(theta),
        )

    def derivatives(self, theta: np.ndarray) -> Matrices:
        dA, dB, dC, dD = self._zero_derivatives()
        dD[np.arange(self.n_params), self._rows, self._cols] = 1.0
        return dA, dB, dC, dD

    def initial_params(self, rng: np.random.Generator) -> np.ndarray:
        """Normal entries (HIFOO's random starts) with a standard deviation drawn log-uniformly in
        ``[scale, 100 scale]``: the starts also explore the high-gain basins where many static
        output feedback problems have their best local minima (COMPleib AC3, HE3, DIS2)."""
        spread = 10.0 ** rng.uniform(0.0, 2.0)
        return self.scale * spread * rng.standard_normal(self.n_params)

    def pack(self, **values: Any) -> np.ndarray:
        K = np.asarray(values["K"], dtype=float)
        if K.shape != (self.n_out, self.n_in):
            raise ValueError(f"K must have shape ({self.n_out}, {self.n_in}), got {K.shape}")
        if np.any(K[~self.mask] != 0):
            raise ValueError("K has non-zero entries where the mask fixes zeros")
        return K[self._rows, self._cols].copy()

    def unpack(self, theta: np.ndarray) -> dict[str, Any]:
        return {"K": self._gain(self._check(theta))}


class LocalBlock(Tunable):
    """The lab's local law ``k(s) = p s / (s + fc)`` (a high-pass with gain p), SISO.

    Parameters ``theta = [p, log(fc)]`` keep the corner frequency ``fc`` (rad/s) positive for
    every theta. With ``with_gain=False`` the block is ``s / (s + fc)`` and ``theta = [log(fc)]``
    (the kernel of :class:`labrig.synthesis.structures.Distributed`, whose gains are separate).
    Random starts draw ``fc`` log-uniformly in ``fc_range_rad_s`` and ``p`` normal with standard
    deviation ``gain_scale``.

    Realisation: ``A = -fc, B = 1, C = -p fc, D = p``.

    Example::

        >>> k = LocalBlock(fc_range_rad_s=(5.0, 50.0))
        >>> theta = k.pack(p=0.5, fc=20.0)
        >>> round(float(np.exp(theta[1])), 12)
        20.0
    """

    def __init__(
        self,
        fc_range_rad_s: tuple[float, float] = (1.0, 100.0),
        gain_scale: float = 1.0,
        with_gain: bool = True,
    ):
        lo, hi = (float(v) for v in fc_range_rad_s)
        if not 0 < lo <= hi:
            raise ValueError(f"fc_range_rad_s must be 0 < low <= high, got {fc_range_rad_s!r}")
        if not gain_scale > 0:
            raise ValueError(f"gain_scale must be positive, got {gain_scale!r}")
        self.fc_range_rad_s = (lo, hi)
        self.gain_scale = float(gain_scale)
        self.with_gain = bool(with_gain)
        self.n_in = self.n_out = self.n_states = 1
        self.n_params = 2 if self.with_gain else 1

    def _split(self, theta: np.ndarray) -> tuple[float, float]:
        if self.with_gain:
            return float(theta[0]), float(np.exp(theta[1]))
        return 1.0, float(np.exp(theta[0]))

    def matrices(self, theta: np.ndarray) -> Matrices:
        p, fc = self._split(theta)
        return np.array([[-fc]]), np.array([[1.0]]), np.array([[-p * fc]]), np.array([[p]])

    def derivatives(self, theta: np.ndarray) -> Matrices:
        p, fc = self._split(theta)
        dA, dB, dC, dD = self._zero_derivatives()
        i = 1 if self.with_gain else 0
        dA[i, 0, 0] = -fc
        dC[i, 0, 0] = -p * fc
        if self.with_gain:
            dC[0, 0, 0] = -fc
            dD[0, 0, 0] = 1.0
        return dA, dB, dC, dD

    def default_params(self) -> np.ndarray:
        log_fc = 0.5 * (np.log(self.fc_range_rad_s[0]) + np.log(self.fc_range_rad_s[1]))
        return np.array([0.0, log_fc]) if self.with_gain else np.array([log_fc])

    def initial_params(self, rng: np.random.Generator) -> np.ndarray:
        log_fc = rng.uniform(np.log(self.fc_range_rad_s[0]), np.log(self.fc_range_rad_s[1]))
        if self.with_gain:
            return np.array([self.gain_scale * rng.standard_normal(), log_fc])
        return np.array([log_fc])

    def pack(self, **values: Any) -> np.ndarray:
        fc = float(values["fc"])
        if not fc > 0:
            raise ValueError(f"fc must be a positive frequency in rad/s, got {fc!r}")
        if self.with_gain:
            return np.array([float(values["p"]), np.log(fc)])
        return np.array([np.log(fc)])

    def unpack(self, theta: np.ndarray) -> dict[str, Any]:
        p, fc = self._split(self._check(theta))
        return {"p": p, "fc": fc} if self.with_gain else {"fc": fc}


class StateSpaceBlock(Tunable):
    """A full tunable state-space controller of given order, without redundant parameters.

    Parameterisation (a parallel, partial-fraction form): the transfer matrix is written as
    ``D + sum_k C_k (s I - A_k)^-1 B_k`` over second-order sections (one first-order section when
    the order is odd). Each section is in observable canonical form,
    ``A_k = [[0, 1], [-a0, -a1]]`` (``A_k = [-a0]`` for a first-order one) with the first row of
    ``C_k`` fixed to ``[1, 0]`` (``[1]``); the other rows of ``C_k``, all of ``B_k`` and ``D`` are
    free. Why this form:

    - no redundant directions: a section's realisation is unique once its first output row is fixed
      (the similarities commuting with a non-derogatory ``A_k`` are the two-parameter family
      ``alpha I + beta A_k``, exactly what fixing ``[1, 0]`` removes), so the parameter count is
      ``order (n_in + n_out) + n_in n_out``, the dimension of the manifold of systems of that order;
    - each section covers a complex pair *and* two real poles (``a1^2 - 4 a0`` of either sign), so
      the optimizer can move between them continuously, unlike a modal form with fixed pole types;
    - low-degree polynomials only: far better conditioned than one companion form of full order.

    The parameters, section after section, are ``[a0, a1, B_k, C_k rows 2..]`` (matrices
    row-major), followed by ``D`` (row-major). The form is generic: a controller whose poles
    cannot be paired into sections observable from the first output (a measure-zero set) is not
    representable.

    With ``stable=True`` the section coefficients are stored as ``log(a0), log(a1)``: a section
    is stable exactly when its coefficients are positive (Routh-Hurwitz), so every theta gives a
    stable controller, one that can run (and track the measurements) while switched off.

    Example::

        >>> blk = StateSpaceBlock(order=5, n_out=1, n_in=1)
        >>> blk.n_params                      # 5 (1 + 1) + 1
        11
        >>> A, B, C, D = blk.matrices(blk.default_params())
        >>> A.shape, C[0].tolist()
        ((5, 5), [1.0, 0.0, 1.0, 0.0, 1.0])
        >>> StateSpaceBlock(order=1, stable=True).matrices(np.array([np.log(3.0), 1.0, 0.0]))[0]
        array([[-3.]])
    """

    def __init__(
        self,
        order: int,
        n_out: int = 1,
        n_in: int = 1,
        pole_range_rad_s: tuple[float, float] = (0.1, 10.0),
        gain_scale: float = 1.0,
        stable: bool = False,
    ):
        self.n_states = _positive_int(order, "order")
        self.n_out = _positive_int(n_out, "n_out")
        self.n_in = _positive_int(n_in, "n_in")
        lo, hi = (float(v) for v in pole_range_rad_s)
        if not 0 < lo <= hi:
            raise ValueError(f"pole_range_rad_s must be 0 < low <= high, got {pole_range_rad_s!r}")
        if not gain_scale > 0:
            raise ValueError(f"gain_scale must be positive, got {gain_scale!r}")
        self.pole_range_rad_s = (lo, hi)
        self.gain_scale = float(gain_scale)
        self.stable = bool(stable)
        self.sections = [2] * (self.n_states // 2) + [1] * (self.n_states % 2)
        self._layout: list[tuple[int, int, int, int]] = []  # (state offset, size, param offset, n)
        offset_x = offset_p = 0
        for size in self.sections:
            count = size + size * self.n_in + size * (self.n_out - 1)
            self._layout.append((offset_x, size, offset_p, count))
            offset_x += size
            offset_p += count
        self._d_offset = offset_p
        self.n_params = offset_p + self.n_out * self.n_in

    def matrices(self, theta: np.ndarray) -> Matrices:
        n, m, p = self.n_states, self.n_in, self.n_out
        A = np.zeros((n, n))
        B = np.zeros((n, m))
        C = np.zeros((p, n))
        for x0, size, p0, _ in self._layout:
            a = self._coefficients(theta[p0 : p0 + size])
            sl = slice(x0, x0 + size)
            if size == 2:
                A[sl, sl] = [[0.0, 1.0], [-a[0], -a[1]]]
            else:
                A[sl, sl] = -a[0]
            q = p0 + size
            B[sl, :] = theta[q : q + size * m].reshape(size, m)
            q += size * m
            C[0, x0] = 1.0
            C[1:, sl] = theta[q : q + size * (p - 1)].reshape(size, p - 1).T
        D = theta[self._d_offset :].reshape(p, m).copy()
        return A, B, C, D

    def derivatives(self, theta: np.ndarray) -> Matrices:
        m, p = self.n_in, self.n_out
        dA, dB, dC, dD = self._zero_derivatives()
        for x0, size, p0, _ in self._layout:
            # d a / d theta: 1, or a itself for log-coefficients
            da = self._coefficients(theta[p0 : p0 + size]) if self.stable else np.ones(size)
            if size == 2:
                dA[p0, x0 + 1, x0] = -da[0]
                dA[p0 + 1, x0 + 1, x0 + 1] = -da[1]
            else:
                dA[p0, x0, x0] = -da[0]
            q = p0 + size
            for i in range(size):
                for j in range(m):
                    dB[q, x0 + i, j] = 1.0
                    q += 1
            for i in range(size):
                for r in range(1, p):
                    dC[q, r, x0 + i] = 1.0
                    q += 1
        idx = np.arange(self._d_offset, self.n_params)
        rows, cols = np.divmod(np.arange(p * m), m)
        dD[idx, rows, cols] = 1.0
        return dA, dB, dC, dD

    def _coefficients(self, params: np.ndarray) -> np.ndarray:
        """A section's ``[a0, a1]`` (``[a0]``) from its parameters."""
        return np.exp(params) if self.stable else np.asarray(params, dtype=float)

    def _section_params(self, coefficients: np.ndarray) -> np.ndarray:
        """A section's parameters from its ``[a0, a1]`` (``[a0]``)."""
        coefficients = np.asarray(coefficients, dtype=float)
        if not self.stable:
            return coefficients
        if not np.all(coefficients > 0):
            raise ValueError(
                f"a section with denominator coefficients {coefficients.tolist()} is not stable, "
                "but the block has stable=True"
            )
        return np.log(coefficients)

    def _section_of_poles(self, poles: np.ndarray) -> np.ndarray:
        poly = np.real(np.poly(poles))  # s^2 + a1 s + a0  or  s + a0
        return self._section_params(poly[1:][::-1])

    def default_params(self) -> np.ndarray:
        """Stable sections with poles spread log-uniformly over ``pole_range_rad_s``, zero gains."""
        theta = np.zeros(self.n_params)
        mags = np.geomspace(*self.pole_range_rad_s, num=max(len(self.sections), 1))
        for (_, size, p0, _), w in zip(self._layout, mags, strict=True):
            poles = w * np.exp(1j * np.array([3, -3]) * np.pi / 4) if size == 2 else np.array([-w])
            theta[p0 : p0 + size] = self._section_of_poles(poles)
        return theta

    def initial_params(self, rng: np.random.Generator) -> np.ndarray:
        """Stable random sections (pole magnitude log-uniform in ``pole_range_rad_s``, damping
        uniform in [0.05, 1]) and normal B, C, D of standard deviation ``gain_scale``."""
        theta = self.gain_scale * rng.standard_normal(self.n_params)
        lo, hi = np.log(self.pole_range_rad_s[0]), np.log(self.pole_range_rad_s[1])
        for _, size, p0, _ in self._layout:
            w = np.exp(rng.uniform(lo, hi))
            if size == 2:
                zeta = rng.uniform(0.05, 1.0)
                theta[p0 : p0 + 2] = self._section_params([w * w, 2.0 * zeta * w])
            else:
                theta[p0] = self._section_params([w])[0]
        return theta

    def pack(self, **values: Any) -> np.ndarray:
        """Parameters of the controller ``(A, B, C, D)`` (any realisation of this order).

        The eigenvalues are grouped into sections (:func:`_group_eigenvalues`: complex pairs,
        then real ones, near-equal ones always in the same section), and A is block-diagonalised
        along the sections' invariant subspaces, each the null space of the section's real
        polynomial evaluated at A (no eigenvectors: a repeated real pole, a Jordan block, has
        none to span its subspace). Each block is then put in observable canonical form relative
        to the first output (Kailath 1980, "Linear Systems", sec. 2.1). Raises ``ValueError``
        when a section is unobservable from the first output, when sections share an
        eigenvalue (the split into sections is then not unique), or, with ``stable=True``, when
        a section is not stable.

        Example::

            >>> blk = StateSpaceBlock(order=2)
            >>> theta = blk.pack(A=[[-1.0, 1.0], [0.0, -1.0]], B=[[0.0], [1.0]], C=[[1.0, 0.0]],
            ...                  D=[[0.0]])           # 1 / (s + 1)^2: a double real pole
            >>> theta.tolist()                        # [a0, a1, B, D]
            [1.0, 2.0, 0.0, 1.0, 0.0]
        """
        A, B, C, D = (np.atleast_2d(np.asarray(values[k], dtype=float)) for k in "ABCD")
        n, m, p = self.n_states, self.n_in, self.n_out
        if A.shape != (n, n) or B.shape != (n, m) or C.shape != (p, n) or D.shape != (p, m):
            raise ValueError(
                f"(A, B, C, D) must have shapes ({n}, {n}), ({n}, {m}), ({p}, {n}), ({p}, {m}), "
                f"got {A.shape}, {B.shape}, {C.shape}, {D.shape}"
            )
        if not np.all(np.isfinite(A)):
            raise ValueError("A must be finite")
        groups = _group_eigenvalues(np.linalg.eigvals(A), self.sections)
        scale = max(1.0, float(np.linalg.norm(A, 2)))
        bases = []
        for poles in groups:
            # The section's invariant subspace: the null space of its polynomial at A (scaled).
            M = np.eye(n)
            for c in np.real(np.poly(poles / scale))[1:]:
                M = M @ (A / scale) + c * np.eye(n)
            bases.append(np.linalg.svd(M)[2][n - poles.size :].T)
        T = np.hstack(bases)
        if np.linalg.cond(T) > 1e10:
            raise ValueError(
                "the controller's sections share an eigenvalue (their invariant subspaces "
                "overlap): it is not representable in the parallel form"
            )
        At = np.linalg.solve(T, A @ T)
        Bt = np.linalg.solve(T, B)
        Ct = C @ T
        theta = np.zeros(self.n_params)
        for x0, size, p0, _ in self._layout:
            sl = slice(x0, x0 + size)
            As, Bs, Cs = At[sl, sl], Bt[sl, :], Ct[:, sl]
            obs = np.vstack([Cs[0] @ np.linalg.matrix_power(As, k) for k in range(size)])
            if np.linalg.cond(obs) > 1e12:
                raise ValueError(
                    "a section of the controller is unobservable from its first output"
                )
            Az = obs @ As @ np.linalg.inv(obs)
            Bz = obs @ Bs
            Cz = Cs @ np.linalg.inv(obs)
            coefficients = [-Az[1, 0], -Az[1, 1]] if size == 2 else [-Az[0, 0]]
            theta[p0 : p0 + size] = self._section_params(coefficients)
            q = p0 + size
            theta[q : q + size * m] = Bz.ravel()
            q += size * m
            theta[q : q + size * (p - 1)] = Cz[1:, :].T.ravel()
        theta[self._d_offset :] = D.ravel()
        return theta

    def unpack(self, theta: np.ndarray) -> dict[str, Any]:
        A, B, C, D = self.matrices(self._check(theta))
        return {"A": A, "B": B, "C": C, "D": D}


def _group_eigenvalues(lam: np.ndarray, sections: list[int]) -> list[np.ndarray]:
    """The eigenvalues ``lam`` of each section (of sizes ``sections``, second-order ones first).

    Complex conjugate pairs (by increasing magnitude) fill the first second-order sections. A
    repeated real eigenvalue (a Jordan block: computed as two nearly equal reals, or as a pair
    with a tiny imaginary part, which counts as a complex pair) keeps a section to itself; the
    other real eigenvalues, in increasing order, are paired consecutively, the one of largest
    magnitude going to the first-order section when the order is odd.
    """
    tol = 1e-9 * max(1.0, float(np.max(np.abs(lam))))
    upper = sorted((x for x in lam if x.imag > tol), key=abs)
    if len(upper) != int(np.sum(lam.imag < -tol)):
        raise ValueError("the controller's complex eigenvalues do not form conjugate pairs")
    groups = [np.array([x, np.conj(x)]) for x in upper]
    clusters: list[list[float]] = []
    for x in sorted(float(x.real) for x in lam if abs(x.imag) <= tol):
        if clusters and abs(x - clusters[-1][-1]) <= 1e-6 * max(1.0, abs(x)):
            clusters[-1].append(x)
        else:
            clusters.append([x])
    if any(len(c) > 2 for c in clusters):
        raise ValueError(
            "the controller has a real eigenvalue repeated more than twice, which the parallel "
            "form of second- and first-order sections cannot represent"
        )
    groups += [np.array(c, dtype=complex) for c in clusters if len(c) == 2]
    single = [c[0] for c in clusters if len(c) == 1]
    last = []
    if sections[-1] == 1:
        if not single:
            raise ValueError("cannot group the controller's eigenvalues into sections")
        last = [np.array([single.pop(int(np.argmax(np.abs(single))))], dtype=complex)]
    groups += [np.array(single[k : k + 2], dtype=complex) for k in range(0, len(single), 2)]
    if len(groups) != sections.count(2):
        raise ValueError("the controller has more complex pairs than second-order sections")
    return groups + last
