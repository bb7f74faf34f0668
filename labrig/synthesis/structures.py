"""Compositions of tunable blocks: decentralized and distributed control laws, and grid graphs.

Both compositions are :class:`labrig.synthesis.blocks.Tunable` controllers (``u = K(s) y``) and come
in two flavours: *uniform* (one parameter set shared by every node) and *relaxed* (a parameter set
per node).

- :class:`Decentralized`: node i feeds back its own measurement, ``u_i = -k_i(s) y_i``.
- :class:`Distributed`: node i also uses its neighbours ``E(i)`` of a graph,
  ``u_i = -p_i1 k_i(s) y_i - sum_{j in E(i)} p_i2 k_i(s) y_j``.

Worked example, the lab's plate laws (25 collocated patches, centre patch 13)::

    >>> from labrig.synthesis import Decentralized, Distributed, LocalBlock, grid_graph
    >>> dec = Decentralized(LocalBlock(), 25, uniform=True)       # u_i = -p s/(s+fc) y_i
    >>> dec.n_params
    2
    >>> dist = Distributed(grid_graph(5, 5), uniform=False)       # p_i1, p_i2, fc_i per node
    >>> dist.n_params, dist.n_states
    (75, 25)
    >>> sorted(grid_graph(5, 5)[12])                              # patch 13's neighbours (0-based)
    [7, 11, 13, 17]

With a plant ``G`` (inputs ``act01..act25`` and a disturbance force ``f``, outputs
``sen01..sen25``) the design is then::

    from labrig.synthesis import augmented_plant, hinfstruct, performance_weight
    aug = augmented_plant(
        G,
        controls=[f"act{i:02d}" for i in range(1, 26)],
        measurements=[f"sen{i:02d}" for i in range(1, 26)],
        disturbances=["f"],
        performance={"sen13": performance_weight()},           # Wp = 512 (s+1)^3/(s+8)^3
    )
    result = hinfstruct(aug.P, dist, aug.nmeas, aug.ncon, seed=0)
    result.values()["p1"], result.values()["fc"]              # one value per node (relaxed)
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Sequence
from typing import Any

import control
import numpy as np

from labrig.synthesis.blocks import LocalBlock, Matrices, Tunable

Graph = list[list[int]]


def grid_graph(rows: int, cols: int, diagonal: bool = False) -> Graph:
    """Neighbour lists of a ``rows x cols`` grid, nodes numbered row by row from 0.

    Each node's neighbours are the nodes above, below, left and right of it (plus the four diagonal
    ones with ``diagonal=True``). The plate's patches 1..25 are nodes 0..24 of ``grid_graph(5, 5)``.

    Example::

        >>> grid_graph(2, 3)
        [[1, 3], [0, 2, 4], [1, 5], [0, 4], [1, 3, 5], [2, 4]]
    """
    if rows < 1 or cols < 1:
        raise ValueError(f"rows and cols must be positive, got {rows} x {cols}")
    steps = [(-1, 0), (0, -1), (0, 1), (1, 0)]
    if diagonal:
        steps += [(-1, -1), (-1, 1), (1, -1), (1, 1)]
    graph: Graph = []
    for r in range(rows):
        for c in range(cols):
            nbrs = [
                (r + dr) * cols + (c + dc)
                for dr, dc in steps
                if 0 <= r + dr < rows and 0 <= c + dc < cols
            ]
            graph.append(sorted(nbrs))
    return graph


def _check_graph(graph: Sequence[Sequence[int]]) -> Graph:
    n = len(graph)
    out: Graph = []
    for i, nbrs in enumerate(graph):
        row = sorted({int(j) for j in nbrs})
        if any(j < 0 or j >= n for j in row):
            raise ValueError(f"graph[{i}] names a node outside 0..{n - 1}: {list(nbrs)}")
        if i in row:
            raise ValueError(f"graph[{i}] lists node {i} as its own neighbour")
        out.append(row)
    return out


class _NodeComposition(Tunable):
    """Shared machinery: per-node parameters ``phi_i`` from theta (shared or one set per node)."""

    n_nodes: int
    n_node_params: int
    uniform: bool

    def _node_theta(self, theta: np.ndarray) -> np.ndarray:
        """Per-node parameters, shape (n_nodes, n_node_params)."""
        theta = np.asarray(theta, dtype=float)
        if self.uniform:
            return np.tile(theta, (self.n_nodes, 1))
        return theta.reshape(self.n_nodes, self.n_node_params)

    def _param_index(self, node: int, k: int) -> int:
        return k if self.uniform else node * self.n_node_params + k

    def from_uniform(self, theta_uniform: np.ndarray) -> np.ndarray:
        """Parameters of this structure equal to a uniform law's ``theta_uniform`` at every node:
        the natural start of a relaxed design (``hinfstruct(..., initial=...)``), which then
        cannot end above the uniform level."""
        theta_uniform = np.asarray(theta_uniform, dtype=float).ravel()
        if theta_uniform.shape != (self.n_node_params,):
            raise ValueError(
                f"theta_uniform must have {self.n_node_params} parameters, got {theta_uniform.size}"
            )
        return theta_uniform.copy() if self.uniform else np.tile(theta_uniform, self.n_nodes)

    def initial_params(self, rng: np.random.Generator) -> np.ndarray:
        count = 1 if self.uniform else self.n_nodes
        return np.concatenate([self._node_initial(rng) for _ in range(count)])

    def default_params(self) -> np.ndarray:
        count = 1 if self.uniform else self.n_nodes
        return np.tile(self._node_default(), count)

    @abstractmethod
    def _node_initial(self, rng: np.random.Generator) -> np.ndarray:
        """Random parameters of one node."""

    @abstractmethod
    def _node_default(self) -> np.ndarray:
        """Deterministic parameters of one node."""


class Decentralized(_NodeComposition):
    """One block per channel: ``u_i = -k_i(s) y_i`` (``K = -blockdiag(k_1, ..., k_n)``).

    ``block`` is any :class:`Tunable` (a SISO :class:`LocalBlock` for the plate, a
    :class:`StaticGain` for a decentralized static law); node i takes measurements
    ``i*block.n_in ... (i+1)*block.n_in - 1`` and drives controls likewise. ``uniform=True``
    shares one parameter set, ``uniform=False`` tunes one per channel.

    Example::

        >>> from labrig.synthesis import LocalBlock
        >>> law = Decentralized(LocalBlock(), 3, uniform=False)
        >>> theta = law.pack(p=[1.0, 2.0, 3.0], fc=[10.0, 10.0, 20.0])
        >>> K = law.statespace(theta)
        >>> K.ninputs, K.noutputs, K.nstates
        (3, 3, 3)
    """

    def __init__(self, block: Tunable, n_channels: int, uniform: bool = True):
        if not isinstance(block, Tunable):
            raise TypeError(f"block must be a Tunable block, got {type(block).__name__}")
        if n_channels < 1:
            raise ValueError(f"n_channels must be positive, got {n_channels!r}")
        self.block = block
        self.n_nodes = int(n_channels)
        self.uniform = bool(uniform)
        self.n_node_params = block.n_params
        self.n_in = block.n_in * self.n_nodes
        self.n_out = block.n_out * self.n_nodes
        self.n_states = block.n_states * self.n_nodes
        self.n_params = self.n_node_params * (1 if self.uniform else self.n_nodes)

    def _node_initial(self, rng: np.random.Generator) -> np.ndarray:
        return self.block.initial_params(rng)

    def _node_default(self) -> np.ndarray:
        return self.block.default_params()

    def _slices(self, i: int) -> tuple[slice, slice, slice]:
        b = self.block
        return (
            slice(i * b.n_states, (i + 1) * b.n_states),
            slice(i * b.n_in, (i + 1) * b.n_in),
            slice(i * b.n_out, (i + 1) * b.n_out),
        )

    def matrices(self, theta: np.ndarray) -> Matrices:
        phi = self._node_theta(self._check(theta))
        A = np.zeros((self.n_states, self.n_states))
        B = np.zeros((self.n_states, self.n_in))
        C = np.zeros((self.n_out, self.n_states))
        D = np.zeros((self.n_out, self.n_in))
        for i in range(self.n_nodes):
            a, b, c, d = self.block.matrices(phi[i])
            xs, ys, us = self._slices(i)
            A[xs, xs] = a
            B[xs, ys] = b
            C[us, xs] = -c
            D[us, ys] = -d
        return A, B, C, D

    def derivatives(self, theta: np.ndarray) -> Matrices:
        phi = self._node_theta(self._check(theta))
        dA, dB, dC, dD = self._zero_derivatives()
        for i in range(self.n_nodes):
            da, db, dc, dd = self.block.derivatives(phi[i])
            xs, ys, us = self._slices(i)
            for k in range(self.n_node_params):
                q = self._param_index(i, k)
                dA[q, xs, xs] += da[k]
                dB[q, xs, ys] += db[k]
                dC[q, us, xs] -= dc[k]
                dD[q, us, ys] -= dd[k]
        return dA, dB, dC, dD

    def pack(self, **values: Any) -> np.ndarray:
        """Uniform: the block's values. Relaxed: each value a sequence with one item per node."""
        if self.uniform:
            return self.block.pack(**values)
        parts = []
        for i in range(self.n_nodes):
            parts.append(self.block.pack(**{k: v[i] for k, v in values.items()}))
        return np.concatenate(parts)

    def unpack(self, theta: np.ndarray) -> dict[str, Any]:
        phi = self._node_theta(self._check(theta))
        if self.uniform:
            return self.block.unpack(phi[0])
        per_node = [self.block.unpack(phi[i]) for i in range(self.n_nodes)]
        return {k: [d[k] for d in per_node] for k in per_node[0]}


class Distributed(_NodeComposition):
    """Node i uses its own and its neighbours' measurements through its kernel ``k_i(s)``:
    ``u_i = -k_i(s) (p_i1 y_i + p_i2 sum_{j in E(i)} y_j)``.

    ``graph[i]`` lists the neighbours ``E(i)`` of node i (e.g. :func:`grid_graph`). ``kernel`` is a
    SISO :class:`Tunable` without its own gain, by default ``LocalBlock(with_gain=False)``, i.e.
    ``s / (s + fc)``: the law is then exactly the lab's
    ``u_i = -p_i1 s/(s+fc_i) y_i - sum_j p_i2 s/(s+fc_i) y_j``, realised with one state per node.
    Node parameters are ``[p1, p2, kernel parameters]``; ``uniform=True`` shares them.

    Example::

        >>> law = Distributed(grid_graph(1, 3), uniform=True)
        >>> theta = law.pack(p1=2.0, p2=0.5, fc=10.0)
        >>> D = law.matrices(theta)[3]         # high-frequency gain -G, G = p1 I + p2 adjacency
        >>> D.tolist()
        [[-2.0, -0.5, 0.0], [-0.5, -2.0, -0.5], [0.0, -0.5, -2.0]]
    """

    def __init__(
        self,
        graph: Sequence[Sequence[int]],
        kernel: Tunable | None = None,
        uniform: bool = True,
        gain_scale: float = 1.0,
    ):
        self.graph = _check_graph(graph)
        self.kernel = LocalBlock(with_gain=False) if kernel is None else kernel
        if not isinstance(self.kernel, Tunable):
            raise TypeError(f"kernel must be a Tunable block, got {type(self.kernel).__name__}")
        if self.kernel.n_in != 1 or self.kernel.n_out != 1:
            raise ValueError("kernel must be single-input single-output")
        if not gain_scale > 0:
            raise ValueError(f"gain_scale must be positive, got {gain_scale!r}")
        self.gain_scale = float(gain_scale)
        self.uniform = bool(uniform)
        self.n_nodes = len(self.graph)
        self.n_node_params = 2 + self.kernel.n_params
        self.n_in = self.n_out = self.n_nodes
        self.n_states = self.kernel.n_states * self.n_nodes
        self.n_params = self.n_node_params * (1 if self.uniform else self.n_nodes)
        self.adjacency = np.zeros((self.n_nodes, self.n_nodes))
        for i, nbrs in enumerate(self.graph):
            self.adjacency[i, nbrs] = 1.0

    def _node_initial(self, rng: np.random.Generator) -> np.ndarray:
        gains = self.gain_scale * rng.standard_normal(2)
        return np.concatenate([gains, self.kernel.initial_params(rng)])

    def _node_default(self) -> np.ndarray:
        return np.concatenate([[0.0, 0.0], self.kernel.default_params()])

    def _mixing(self, phi: np.ndarray) -> np.ndarray:
        """G (n_nodes, n_nodes): row i combines the measurements node i uses."""
        return np.diag(phi[:, 0]) + phi[:, 1, None] * self.adjacency

    def matrices(self, theta: np.ndarray) -> Matrices:
        phi = self._node_theta(self._check(theta))
        r = self.kernel.n_states
        n = self.n_nodes
        G = self._mixing(phi)
        A = np.zeros((n * r, n * r))
        Bk = np.zeros((n * r, n))
        Ck = np.zeros((n, n * r))
        Dk = np.zeros((n, n))
        for i in range(n):
            a, b, c, d = self.kernel.matrices(phi[i, 2:])
            xs = slice(i * r, (i + 1) * r)
            A[xs, xs] = a
            Bk[xs, i] = b[:, 0]
            Ck[i, xs] = c[0]
            Dk[i, i] = d[0, 0]
        return A, Bk @ G, -Ck, -Dk @ G

    def derivatives(self, theta: np.ndarray) -> Matrices:
        phi = self._node_theta(self._check(theta))
        r = self.kernel.n_states
        n = self.n_nodes
        G = self._mixing(phi)
        dA, dB, dC, dD = self._zero_derivatives()
        for i in range(n):
            a, b, c, d = self.kernel.matrices(phi[i, 2:])
            da, db, dc, dd = self.kernel.derivatives(phi[i, 2:])
            xs = slice(i * r, (i + 1) * r)
            own = np.zeros(n)
            own[i] = 1.0
            for k, row in ((0, own), (1, self.adjacency[i])):
                q = self._param_index(i, k)
                dB[q, xs, :] += np.outer(b[:, 0], row)
                dD[q, i, :] -= d[0, 0] * row
            for k in range(self.kernel.n_params):
                q = self._param_index(i, 2 + k)
                dA[q, xs, xs] += da[k]
                dB[q, xs, :] += np.outer(db[k][:, 0], G[i])
                dC[q, i, xs] -= dc[k][0]
                dD[q, i, :] -= dd[k][0, 0] * G[i]
        return dA, dB, dC, dD

    def pack(self, **values: Any) -> np.ndarray:
        """Keys ``p1``, ``p2`` and the kernel's (``fc``); relaxed: sequences, one item per node."""
        if self.uniform:
            kern = {k: v for k, v in values.items() if k not in ("p1", "p2")}
            return np.concatenate([[values["p1"], values["p2"]], self.kernel.pack(**kern)])
        parts = []
        for i in range(self.n_nodes):
            kern = {k: v[i] for k, v in values.items() if k not in ("p1", "p2")}
            parts.append(
                np.concatenate([[values["p1"][i], values["p2"][i]], self.kernel.pack(**kern)])
            )
        return np.concatenate(parts).astype(float)

    def unpack(self, theta: np.ndarray) -> dict[str, Any]:
        phi = self._node_theta(self._check(theta))
        nodes = [
            {"p1": float(phi[i, 0]), "p2": float(phi[i, 1]), **self.kernel.unpack(phi[i, 2:])}
            for i in range(self.n_nodes)
        ]
        if self.uniform:
            return nodes[0]
        return {k: [d[k] for d in nodes] for k in nodes[0]}


class Sampled(Tunable):
    """A continuous tunable controller as the loop runs it: discretised at ``dt`` (s) by the
    bilinear (Tustin) transform, the map ``labrig.loop`` applies (``control.c2d(K, dt,
    "tustin")``), so a discrete-time design (``hinfstruct`` on a sampled plant) tunes exactly the
    law the rig runs while keeping the continuous parameters (``p``, ``fc``) of ``block``.

    Tustin in state space (Franklin, Powell & Workman 1998, "Digital Control of Dynamic Systems",
    the bilinear transform): with ``a = 2/dt`` and ``M = (a I - A)^-1``,
    ``Ad = (a I + A) M``, ``Bd = sqrt(2a) M B``, ``Cd = sqrt(2a) C M``, ``Dd = D + C M B``;
    the derivatives follow from ``dM = M dA M`` (``dAd = (I + Ad) dA M``).
    ``pack``, ``unpack``, the starting points and ``from_uniform`` are ``block``'s.

    Example::

        >>> from labrig.synthesis import LocalBlock
        >>> k = Sampled(LocalBlock(), dt=1e-3)
        >>> theta = k.pack(p=2.0, fc=100.0)
        >>> K = k.statespace(theta)
        >>> K.dt, round(abs(float(K.dcgain())), 12), round(float(abs(K(-1.0))), 9)  # z=-1: gain p
        (0.001, 0.0, 2.0)
    """

    def __init__(self, block: Tunable, dt: float):
        if not isinstance(block, Tunable):
            raise TypeError(f"block must be a Tunable block, got {type(block).__name__}")
        if isinstance(block, Sampled):
            raise TypeError("block is already sampled")
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive sampling period in s, got {dt!r}")
        self.block = block
        self.dt = float(dt)
        self.n_in, self.n_out = block.n_in, block.n_out
        self.n_states, self.n_params = block.n_states, block.n_params

    def _parts(self, theta: np.ndarray) -> tuple[Matrices, np.ndarray, float]:
        A, B, C, D = self.block.matrices(theta)
        a = 2.0 / self.dt
        M = np.linalg.inv(a * np.eye(self.n_states) - A)
        return (A, B, C, D), M, np.sqrt(2.0 * a)

    def matrices(self, theta: np.ndarray) -> Matrices:
        (A, B, C, D), M, r = self._parts(self._check(theta))
        a = 2.0 / self.dt
        return (a * np.eye(self.n_states) + A) @ M, r * (M @ B), r * (C @ M), D + C @ M @ B

    def derivatives(self, theta: np.ndarray) -> Matrices:
        theta = self._check(theta)
        (A, B, C, D), M, r = self._parts(theta)
        dA, dB, dC, dD = self.block.derivatives(theta)
        Ad = (2.0 / self.dt * np.eye(self.n_states) + A) @ M
        MdAM = M @ dA @ M                                   # dM, shape (p, ns, ns)
        MB, CM = M @ B, C @ M
        return (
            (np.eye(self.n_states) + Ad) @ dA @ M,
            r * (MdAM @ B + M @ dB),
            r * (dC @ M + C @ MdAM),
            dD + dC @ MB + C @ MdAM @ B + CM @ dB,
        )

    def parameter_gradient(self, theta: np.ndarray, GK: np.ndarray) -> np.ndarray:
        """Gradient with respect to ``theta`` of ``sum(GK * Kt)``, ``Kt = [[Ad, Bd], [Cd, Dd]]``
        the sampled matrices (``GK`` of shape (ns + n_out, ns + n_in): a gradient with respect to
        ``Kt``), by the adjoint of the Tustin map: the gradient with respect to the continuous
        matrices, contracted once with the block's derivatives. The same vector as contracting
        ``GK`` with :meth:`derivatives`, without forming the sampled derivatives."""
        theta = self._check(theta)
        (A, B, C, _), M, r = self._parts(theta)
        ns = self.n_states
        GA, GB, GC, GD = GK[:ns, :ns], GK[:ns, ns:], GK[ns:, :ns], GK[ns:, ns:]
        Ad = (2.0 / self.dt * np.eye(ns) + A) @ M
        Mt = M.T
        # adjoints of dAd = (I + Ad) dA M, dBd = r (M dA M B + M dB), dCd = r (dC M + C M dA M),
        # dDd = dD + dC M B + C M dA M B + C M dB
        CtGD = C.T @ GD
        inner = r * GB @ B.T + r * C.T @ GC + CtGD @ B.T
        gA = (np.eye(ns) + Ad).T @ GA @ Mt + Mt @ inner @ Mt
        gB = Mt @ (r * GB + CtGD)
        gC = (r * GC + GD @ B.T) @ Mt
        dA, dB, dC, dD = self.block.derivatives(theta)
        return (np.tensordot(dA, gA, axes=([1, 2], [0, 1]))
                + np.tensordot(dB, gB, axes=([1, 2], [0, 1]))
                + np.tensordot(dC, gC, axes=([1, 2], [0, 1]))
                + np.tensordot(dD, GD, axes=([1, 2], [0, 1])))

    def statespace(
        self,
        theta: np.ndarray,
        inputs: list[str] | None = None,
        outputs: list[str] | None = None,
    ) -> control.StateSpace:
        """The sampled block at ``theta`` as a discrete ``control.StateSpace`` (period ``dt``)."""
        kwargs: dict[str, Any] = {}
        if inputs is not None:
            kwargs["inputs"] = inputs
        if outputs is not None:
            kwargs["outputs"] = outputs
        return control.ss(*self.matrices(theta), self.dt, **kwargs)

    def continuous(self, theta: np.ndarray) -> control.StateSpace:
        """The continuous law at ``theta`` (``block.statespace``)."""
        return self.block.statespace(theta)

    def initial_params(self, rng: np.random.Generator) -> np.ndarray:
        return self.block.initial_params(rng)

    def default_params(self) -> np.ndarray:
        return self.block.default_params()

    def from_uniform(self, theta_uniform: np.ndarray) -> np.ndarray:
        """``block.from_uniform`` (a relaxed composition's start from a uniform optimum)."""
        return self.block.from_uniform(theta_uniform)

    def pack(self, **values: Any) -> np.ndarray:
        return self.block.pack(**values)

    def unpack(self, theta: np.ndarray) -> dict[str, Any]:
        return self.block.unpack(theta)
