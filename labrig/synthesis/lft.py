"""Lower linear fractional transformation of a plant with a controller, and its derivatives.

The plant P has inputs ``[w; u]`` and outputs ``[z; y]`` (the last ``ncon`` inputs are controls,
the last ``nmeas`` outputs are measurements)::

    dx = A x + B1 w + B2 u,   z = C1 x + D11 w + D12 u,   y = C2 x + D21 w + D22 u

and the controller ``K = (Ak, Bk, Ck, Dk)`` closes ``u = K y``. Appending the controller states to
the plant makes the controller a static gain ``Kt = [[Ak, Bk], [Ck, Dk]]`` on an augmented plant
(the standard trick of fixed-order synthesis), so that, with ``R = (I - D22t Kt)^-1`` and
``L = (I - Kt D22t)^-1``::

    Acl = At + B2t Kt R C2t,   Bcl = B1t + B2t Kt R D21t
    Ccl = C1t + D12t Kt R C2t, Dcl = D11 + D12t Kt R D21t

and every closed-loop matrix varies as ``X L dKt R Y`` (``d(Kt R) = L dKt R``). This gives the
closed-loop derivatives and the gradients of the spectral abscissa and of ``sigma_max(T(j w))`` with
respect to ``Kt`` in closed form (the HIFOO gradient, Burke, Henrion, Lewis & Overton 2006, "HIFOO -
a MATLAB package for fixed-order controller design and H-infinity optimization").

Example::

    >>> import control, numpy as np
    >>> P = control.ss([[-1.0]], [[1.0, 1.0]], [[1.0], [1.0]], np.zeros((2, 2)))
    >>> T = lft(P, control.ss([], [], [], [[-2.0]]), nmeas=1, ncon=1)   # u = -2 y
    >>> float(T.A[0, 0])
    -3.0
"""

from __future__ import annotations

from dataclasses import dataclass

import control
import numpy as np

from labrig.synthesis.blocks import Tunable


@dataclass(frozen=True)
class PlantParts:
    """The blocks of an augmented plant, split by the number of measurements and controls.

    Shapes: A (n, n), B1 (n, nw), B2 (n, nu), C1 (nz, n), C2 (ny, n), D11 (nz, nw),
    D12 (nz, nu), D21 (ny, nw), D22 (ny, nu); ``dt`` is 0 for continuous time.
    """

    A: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C1: np.ndarray
    C2: np.ndarray
    D11: np.ndarray
    D12: np.ndarray
    D21: np.ndarray
    D22: np.ndarray
    dt: float = 0.0
    w_labels: tuple[str, ...] = ()
    z_labels: tuple[str, ...] = ()

    @property
    def sizes(self) -> tuple[int, int, int, int, int]:
        """``(n, nw, nu, nz, ny)``."""
        return (
            self.A.shape[0],
            self.B1.shape[1],
            self.B2.shape[1],
            self.C1.shape[0],
            self.C2.shape[0],
        )


def split_plant(P: control.StateSpace, nmeas: int, ncon: int) -> PlantParts:
    """Split P (inputs ``[w; u]``, outputs ``[z; y]``) into its blocks.

    Example::

        >>> import control, numpy as np
        >>> P = control.ss([[-1.0]], [[1.0, 2.0]], [[1.0], [3.0]], np.zeros((2, 2)))
        >>> split_plant(P, 1, 1).B2.tolist()
        [[2.0]]
    """
    if not isinstance(P, control.StateSpace):
        raise TypeError(f"P must be a control.StateSpace, got {type(P).__name__}")
    nmeas, ncon = int(nmeas), int(ncon)
    if not 0 < nmeas < P.noutputs + 1 or not 0 < ncon < P.ninputs + 1:
        raise ValueError(
            f"nmeas={nmeas} and ncon={ncon} must be positive and at most the plant's "
            f"{P.noutputs} outputs and {P.ninputs} inputs"
        )
    nw, nz = P.ninputs - ncon, P.noutputs - nmeas
    if nw < 1 or nz < 1:
        raise ValueError(
            f"P needs at least one exogenous input and one performance output besides the "
            f"{ncon} controls and {nmeas} measurements, got {P.ninputs} inputs and "
            f"{P.noutputs} outputs"
        )
    A, B, C, D = (np.asarray(M, dtype=float) for M in (P.A, P.B, P.C, P.D))
    dt = 0.0 if P.dt in (0, None) else (float(P.dt) if P.dt is not True else 1.0)
    return PlantParts(
        A=A,
        B1=B[:, :nw],
        B2=B[:, nw:],
        C1=C[:nz, :],
        C2=C[nz:, :],
        D11=D[:nz, :nw],
        D12=D[:nz, nw:],
        D21=D[nz:, :nw],
        D22=D[nz:, nw:],
        dt=dt,
        w_labels=tuple(P.input_labels[:nw]),
        z_labels=tuple(P.output_labels[:nz]),
    )


def controller_gain(Ak: np.ndarray, Bk: np.ndarray, Ck: np.ndarray, Dk: np.ndarray) -> np.ndarray:
    """``Kt = [[Ak, Bk], [Ck, Dk]]`` of shape (nk + nu, nk + ny)."""
    return np.block([[Ak, Bk], [Ck, Dk]])


def controller_gain_derivatives(controller: Tunable, theta: np.ndarray) -> np.ndarray:
    """``dKt/dtheta`` of shape (n_params, nk + nu, nk + ny)."""
    dA, dB, dC, dD = controller.derivatives(theta)
    return np.concatenate(
        [np.concatenate([dA, dB], axis=2), np.concatenate([dC, dD], axis=2)], axis=1
    )


class Interconnection:
    """The augmented plant for a controller of ``nk`` states; :meth:`close` forms closed loops.

    Example::

        >>> import control, numpy as np
        >>> P = control.ss([[1.0]], [[1.0, 1.0]], [[1.0], [1.0]], np.zeros((2, 2)))
        >>> cl = Interconnection(split_plant(P, 1, 1), nk=0).close(np.array([[-3.0]]))
        >>> cl.Acl.tolist()
        [[-2.0]]
    """

    def __init__(self, parts: PlantParts, nk: int):
        self.parts = parts
        n, nw, nu, nz, ny = parts.sizes
        self.nk = nk = int(nk)
        zk = np.zeros
        self.At = np.block([[parts.A, zk((n, nk))], [zk((nk, n)), zk((nk, nk))]])
        self.B1t = np.vstack([parts.B1, zk((nk, nw))])
        self.B2t = np.block([[zk((n, nk)), parts.B2], [np.eye(nk), zk((nk, nu))]])
        self.C1t = np.hstack([parts.C1, zk((nz, nk))])
        self.C2t = np.block([[zk((nk, n)), np.eye(nk)], [parts.C2, zk((ny, nk))]])
        self.D12t = np.hstack([zk((nz, nk)), parts.D12])
        self.D21t = np.vstack([zk((nk, nw)), parts.D21])
        self.D22t = np.block([[zk((nk, nk)), zk((nk, nu))], [zk((ny, nk)), parts.D22]])
        self.has_d22 = bool(np.any(parts.D22))

    def close(self, Kt: np.ndarray) -> ClosedLoop:
        """Closed loop with the static augmented gain ``Kt`` (shape (nk + nu, nk + ny)).

        Raises ``ValueError`` when the loop is not well posed (``I - D22 Dk`` singular).
        """
        if self.has_d22:
            m = Kt.shape[1]
            nk = self.nk
            # I - D22t Kt is block lower triangular with identity in its first block: the loop is
            # well posed exactly when its last block, I - D22 Dk, is invertible (large controller
            # C entries make the whole matrix ill conditioned without any loss of well-posedness).
            if np.linalg.cond(np.eye(m - nk) - self.parts.D22 @ Kt[nk:, nk:]) > 1e12:
                raise ValueError("the loop is not well posed: I - D22 Dk is singular")
            Mr = np.eye(m) - self.D22t @ Kt
            R = np.linalg.inv(Mr)
            L = np.linalg.inv(np.eye(Kt.shape[0]) - Kt @ self.D22t)
            KR = Kt @ R
        else:
            R = L = None
            KR = Kt
        B2KR = self.B2t @ KR
        D12KR = self.D12t @ KR
        return ClosedLoop(
            self,
            Kt,
            L,
            R,
            self.At + B2KR @ self.C2t,
            self.B1t + B2KR @ self.D21t,
            self.C1t + D12KR @ self.C2t,
            self.parts.D11 + D12KR @ self.D21t,
        )


@dataclass
class ClosedLoop:
    """A closed loop and what its gradients need (``L``, ``R`` are None when D22 = 0)."""

    net: Interconnection
    Kt: np.ndarray
    L: np.ndarray | None
    R: np.ndarray | None
    Acl: np.ndarray
    Bcl: np.ndarray
    Ccl: np.ndarray
    Dcl: np.ndarray

    def _left(self, X: np.ndarray) -> np.ndarray:
        return X if self.L is None else X @ self.L

    def _right(self, Y: np.ndarray) -> np.ndarray:
        return Y if self.R is None else self.R @ Y

    def statespace(self) -> control.StateSpace:
        """The closed loop ``T_zw`` as a ``control.StateSpace``."""
        p = self.net.parts
        kwargs = {}
        if p.w_labels and p.z_labels:
            kwargs = {"inputs": list(p.w_labels), "outputs": list(p.z_labels)}
        return control.ss(self.Acl, self.Bcl, self.Ccl, self.Dcl, p.dt, **kwargs)

    def derivatives(
        self, dKt: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Closed-loop derivatives ``(dAcl, dBcl, dCcl, dDcl)`` for ``dKt`` (shape (p, ., .))."""
        net = self.net
        X = np.einsum("ij,pjk->pik", self._left(np.eye(self.Kt.shape[0])), dKt)
        XR = np.einsum("pij,jk->pik", X, self._right(np.eye(self.Kt.shape[1])))
        return (
            np.einsum("ij,pjk,kl->pil", net.B2t, XR, net.C2t),
            np.einsum("ij,pjk,kl->pil", net.B2t, XR, net.D21t),
            np.einsum("ij,pjk,kl->pil", net.D12t, XR, net.C2t),
            np.einsum("ij,pjk,kl->pil", net.D12t, XR, net.D21t),
        )

    def frequency_point(self, omega: float) -> complex | None:
        """The complex frequency ``s = j omega`` (or ``z = exp(j omega dt)``); None at infinity."""
        if not np.isfinite(omega):
            return None
        dt = self.net.parts.dt
        return complex(0.0, omega) if dt == 0 else complex(np.exp(1j * omega * dt))

    def response(self, omega: float) -> tuple[np.ndarray, object]:
        """``T(j omega)`` (nz, nw) and a factorisation reused by :meth:`hinf_gradient`."""
        s = self.frequency_point(omega)
        if s is None:
            return self.Dcl.astype(complex), None
        N = self.Acl.shape[0]
        resolvent = np.linalg.inv(s * np.eye(N) - self.Acl)
        RB = resolvent @ self.Bcl
        return self.Ccl @ RB + self.Dcl, (resolvent, RB)

    def hinf_gradient(
        self, factor: object, u: np.ndarray, v: np.ndarray
    ) -> np.ndarray:
        """Gradient of ``Re(u^H T(j omega) v)`` with respect to ``Kt`` (shape of ``Kt``).

        With ``u``, ``v`` the top singular vectors at a simple peak this is the gradient of the
        H-infinity norm: ``dT = a dKt b`` with ``a = (D12t + Ccl R_w B2t) L`` and
        ``b = R (C2t R_w Bcl + D21t)``, so the gradient is ``Re(conj(a^H u) (b v)^T)``.
        """
        net = self.net
        if factor is None:
            left = net.D12t.T @ u
            right = net.D21t @ v
        else:
            resolvent, RB = factor
            w1 = resolvent.conj().T @ (self.Ccl.T @ u)
            left = net.D12t.T @ u + net.B2t.T @ w1
            right = net.C2t @ (RB @ v) + net.D21t @ v
        if self.L is not None:
            left = self.L.conj().T @ left
        right = self._right(right)
        return np.real(np.outer(np.conj(left), right))

    def eigen_gradient(self, vl: np.ndarray, vr: np.ndarray, lam: complex) -> np.ndarray:
        """Gradient with respect to ``Kt`` of the stability measure of a simple eigenvalue ``lam``
        (its real part in continuous time, its modulus in discrete time); ``vl``, ``vr`` are its
        left and right eigenvectors (``vl^H Acl = lam vl^H``), and
        ``d lam = vl^H dAcl vr / (vl^H vr)``."""
        net = self.net
        c = 1.0 / np.vdot(vl, vr)
        if net.parts.dt != 0:
            c *= np.conj(lam) / max(abs(lam), 1e-300)
        left = net.B2t.T @ vl
        if self.L is not None:
            left = self.L.conj().T @ left
        right = self._right(net.C2t @ vr)
        return np.real(c * np.outer(np.conj(left), right))


def lft(
    P: control.StateSpace, K: control.StateSpace, nmeas: int, ncon: int
) -> control.StateSpace:
    """Lower LFT ``F_l(P, K)``: the closed loop from ``w`` to ``z`` with ``u = K y``.

    ``K`` has ``nmeas`` inputs and ``ncon`` outputs. The result keeps P's ``w`` and ``z`` labels.

    Example::

        >>> import control, numpy as np
        >>> P = control.ss([[0.0]], [[1.0, 1.0]], [[1.0], [1.0]], np.zeros((2, 2)))
        >>> T = lft(P, control.ss([], [], [], [[-1.0]]), 1, 1)      # integrator, u = -y
        >>> float(T.dcgain())
        1.0
    """
    parts = split_plant(P, nmeas, ncon)
    if not isinstance(K, control.StateSpace):
        K = control.ss(K)
    if K.ninputs != nmeas or K.noutputs != ncon:
        raise ValueError(
            f"K must have {nmeas} inputs and {ncon} outputs, got {K.ninputs} and {K.noutputs}"
        )
    Kt = controller_gain(*(np.asarray(M, dtype=float) for M in (K.A, K.B, K.C, K.D)))
    return Interconnection(parts, K.nstates).close(Kt).statespace()


def closed_loop_matrices(
    P: control.StateSpace, controller: Tunable, theta: np.ndarray, nmeas: int, ncon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(Acl, Bcl, Ccl, Dcl)`` of the closed loop of P with a tunable controller at ``theta``."""
    cl = Interconnection(split_plant(P, nmeas, ncon), controller.n_states).close(
        controller_gain(*controller.matrices(theta))
    )
    return cl.Acl, cl.Bcl, cl.Ccl, cl.Dcl


def closed_loop_derivatives(
    P: control.StateSpace, controller: Tunable, theta: np.ndarray, nmeas: int, ncon: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``d(Acl, Bcl, Ccl, Dcl)/dtheta``, each with leading axis ``controller.n_params``.

    Example::

        >>> import control, numpy as np
        >>> from labrig.synthesis.blocks import StaticGain
        >>> P = control.ss([[1.0]], [[1.0, 2.0]], [[1.0], [1.0]], np.zeros((2, 2)))
        >>> dA = closed_loop_derivatives(P, StaticGain(1, 1), np.array([0.5]), 1, 1)[0]
        >>> dA.tolist()                 # Acl = 1 + 2 k
        [[[2.0]]]
    """
    cl = Interconnection(split_plant(P, nmeas, ncon), controller.n_states).close(
        controller_gain(*controller.matrices(theta))
    )
    return cl.derivatives(controller_gain_derivatives(controller, theta))


def bilinear_continuous(sys: control.StateSpace) -> control.StateSpace:
    """The continuous system whose Tustin discretisation (``s = (2/dt) (z - 1)/(z + 1)``) is the
    discrete ``sys`` (which must have no pole at ``z = -1``).

    The bilinear map takes the unit circle onto the imaginary axis (``omega_c = (2/dt) tan(omega
    dt / 2)``) and commutes with the lower LFT, so it keeps every H-infinity norm and the optimal
    full-order level of a sampled generalised plant. In state space, with ``a = 2/dt`` and
    ``N = (A + I)^-1``: ``A_c = a (A - I) N``, ``B_c = sqrt(2a) N B``, ``C_c = sqrt(2a) C N``,
    ``D_c = D - C N B``, the inverse of the bilinear transform of Franklin, Powell & Workman
    (1998, "Digital Control of Dynamic Systems"). Labels are kept.

    Example::

        >>> import control, numpy as np
        >>> Gc = control.ss([[-2.0]], [[1.0]], [[3.0]], [[0.5]])
        >>> Gz = control.c2d(Gc, 0.1, "tustin")
        >>> back = bilinear_continuous(Gz)                 # 3/(s + 2) + 0.5 again
        >>> round(float(back.A[0, 0]), 9), round(float(back.D[0, 0]), 9)
        (-2.0, 0.5)
    """
    if not isinstance(sys, control.StateSpace):
        raise TypeError(f"sys must be a control.StateSpace, got {type(sys).__name__}")
    dt = sys.dt
    if dt in (0, None) or dt is True:
        raise ValueError(f"sys must be discrete with a sampling period in s, got dt={dt!r}")
    A, B, C, D = (np.asarray(M, dtype=float) for M in (sys.A, sys.B, sys.C, sys.D))
    n = A.shape[0]
    a = 2.0 / float(dt)
    try:
        N = np.linalg.inv(A + np.eye(n))
    except np.linalg.LinAlgError:
        raise ValueError("sys has a pole at z = -1: it has no continuous bilinear equivalent") \
            from None
    r = np.sqrt(2.0 * a)
    return control.ss(a * (A - np.eye(n)) @ N, r * N @ B, r * C @ N, D - C @ N @ B,
                      inputs=list(sys.input_labels), outputs=list(sys.output_labels))
