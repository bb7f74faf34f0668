"""Actuator clusters on the plate: how controllable each mode stays when patches share a drive unit,
and the search for the best grouping of the patches into ``k`` units.

**The measure.** A grouping ``G`` is a list of disjoint clusters of patches; each cluster is driven
by one unit, every patch of a cluster with the same voltage. To compare groupings at equal
actuation effort, unit ``c`` with ``n_c`` patches applies ``u_c / sqrt(n_c)`` to each of them: a
unit input of intensity 1 then costs the same electrical effort (sum over the patches of the
squared voltage, proportional to the reactive power into the patch capacitances) as one
independent patch driven at intensity 1. The input matrix of the grouping is ``B S_G`` with
``S_G`` (patches x units) holding ``1 / sqrt(n_c)`` where patch j belongs to unit c. Its columns
are orthonormal, so ``S_G S_G'`` is an orthogonal projector and the controllability gramian
``Wc_G`` (``A Wc + Wc A' + B S_G S_G' B' = 0``) satisfies ``Wc_G <= Wc_full`` in the Loewner
order; a refinement of a grouping never lowers it, and every Hankel singular value of the grouped
system is at most the full set's.

Per mode ``r`` (2 x 2 block of a modal-form model), the *modal controllability* is the mean of the
block's diagonal of ``Wc_G``, ``c_r(G)``, and the mode's Hankel singular value in the (nearly
balanced) modal coordinates is ``gamma_r(G) = sqrt(c_r(G) o_r)`` with ``o_r`` the same for the
observability gramian of all sensors (Gawronski 2004, "Advanced Structural Dynamics and Active
Control of Structures", sec. 4.3). The grouping's score is the mean over the first ``m`` modes of
``rho_r(G) = c_r(G) / c_r(full) = (gamma_r(G) / gamma_r(full))^2`` (1 for the full set, each mode
weighted equally whatever its absolute level).

**The search.** For lightly damped modes ``c_r ~ ||B_r S_G||^2 / (4 zeta_r omega_r)``, so
``rho_r ~ sum_c ||sum_{j in c} b_rj||^2 / (n_c ||B_r||^2)`` (``b_rj``: column j of mode r's input
block). With the patch vectors ``x_j = [b_1j / ||B_1||, ..., b_mj / ||B_m||]`` the score is
``(1/m) sum_c ||sum_{j in c} x_j||^2 / n_c = (1/m) (sum_j ||x_j||^2 - W(G))``, ``W`` the
within-cluster sum of squares (Huygens' decomposition): the best grouping into ``k`` units is the
k-means partition of the 25 patch vectors. It is searched by Hartigan's single-point moves, each
accepted when it raises the score (Hartigan & Wong 1979, "Algorithm AS 136: A K-Means Clustering
Algorithm"; its local optima are a subset of Lloyd's, Telgarsky & Vattani 2010, "Hartigan's
method: k-means clustering without Voronoi"), from k-means++ seeds (Arthur & Vassilvitskii 2007,
"k-means++: the advantages of careful seeding") and from the best split of the ``k - 1`` result,
which makes the scores non-decreasing in ``k``. :func:`exhaustive_best` enumerates every partition
for small instances (the tests compare both).

Examples
--------
>>> import numpy as np
>>> x = np.array([[1.0, 0.0], [0.9, 0.1], [0.0, 1.0], [0.1, 0.9]])
>>> best_grouping(x, 2, starts=4, seed=0).clusters
[(1, 2), (3, 4)]
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import control
import numpy as np

from labrig.models.gramians import modal_gramians

Grouping = list[tuple[int, ...]]
"""Clusters of 1-based patch numbers, as the lab writes them."""

LAB_CONCEPTS: dict[str, Grouping] = {
    "Ver. 1": [(1, 2, 6, 7), (3, 4, 8, 9), (5, 10), (11, 16), (12, 13, 17, 18),
               (14, 15, 19, 20), (21, 22), (23, 24), (25,)],
    "Ver. 2": [(1, 7, 11), (2, 8, 4), (5, 9, 15), (3,), (6, 12, 16), (13, 17, 19, 23),
               (10, 14, 20), (21,), (25,), (18, 22, 24)],
    "Ver. 3": [(1, 5, 7, 9, 13, 17, 19, 21, 25), (3, 11, 15, 23)],
    "Ver. 4": [(7, 9), (17, 19), (2, 4), (12, 14), (22, 24)],
}
"""The lab's four cluster concepts on the 5 x 5 plate (patches numbered row by row, 1..25)."""


def check_grouping(clusters: Iterable[Iterable[int]], n_patches: int) -> Grouping:
    """The clusters as sorted tuples of 1-based patch numbers, checked.

    Parameters
    ----------
    clusters
        Clusters of 1-based patch numbers (patches in no cluster are not driven).
    n_patches
        Number of patches.

    Returns
    -------
    Grouping
        Each cluster as a sorted tuple.

    Raises
    ------
    ValueError
        An empty cluster, a patch outside ``1..n_patches``, a patch in two clusters, or no cluster.

    Examples
    --------
    >>> check_grouping([[2, 1], [3]], 4)
    [(1, 2), (3,)]
    """
    if n_patches < 1:
        raise ValueError(f"n_patches must be positive, got {n_patches}")
    out: Grouping = []
    seen: dict[int, int] = {}
    for c, members in enumerate(clusters):
        cluster = tuple(sorted(int(j) for j in members))
        if not cluster:
            raise ValueError(f"clusters[{c}] is empty")
        for j in cluster:
            if not 1 <= j <= n_patches:
                raise ValueError(f"clusters[{c}]: patch {j} is not in 1..{n_patches}")
            if j in seen:
                raise ValueError(f"clusters[{c}]: patch {j} is already in clusters[{seen[j]}]")
            seen[j] = c
        out.append(cluster)
    if not out:
        raise ValueError("clusters must hold at least one cluster")
    return out


def incidence(clusters: Iterable[Iterable[int]], n_patches: int) -> np.ndarray:
    """The equal-effort input map ``S_G`` of a grouping.

    Parameters
    ----------
    clusters
        Clusters of 1-based patch numbers.
    n_patches
        Number of patches.

    Returns
    -------
    numpy.ndarray
        (n_patches, units): ``1 / sqrt(n_c)`` where patch j (1-based) belongs to unit c, 0
        elsewhere; its columns are orthonormal.

    Raises
    ------
    ValueError
        A grouping :func:`check_grouping` refuses.

    Examples
    --------
    >>> incidence([[1, 2], [3]], 3).round(4).tolist()
    [[0.7071, 0.0], [0.7071, 0.0], [0.0, 1.0]]
    """
    groups = check_grouping(clusters, n_patches)
    S = np.zeros((n_patches, len(groups)))
    for c, members in enumerate(groups):
        S[np.array(members) - 1, c] = 1.0 / np.sqrt(len(members))
    return S


def labels_to_clusters(labels: Sequence[int]) -> Grouping:
    """Unit labels per patch to clusters of 1-based patch numbers.

    Parameters
    ----------
    labels
        The unit of each patch (0-based patch index -> unit).

    Returns
    -------
    Grouping
        Clusters ordered by their smallest patch.

    Examples
    --------
    >>> labels_to_clusters([1, 0, 1])
    [(1, 3), (2,)]
    """
    lab = np.asarray(labels, dtype=int)
    clusters = [tuple(int(j) + 1 for j in np.flatnonzero(lab == u)) for u in np.unique(lab)]
    return sorted(clusters)


@dataclass(frozen=True)
class ClusterControllability:
    """Per-mode controllability of a grouping against the full set of independent patches.

    Attributes
    ----------
    frequencies_hz : numpy.ndarray
        (m,): the modes considered, Hz.
    gramian, gramian_full : numpy.ndarray
        (m,): modal controllability ``c_r`` of the grouping and of the full set (mean of the
        mode's 2 x 2 diagonal block of Wc; units of the model's states).
    hsv, hsv_full : numpy.ndarray
        (m,): modal Hankel singular values ``sqrt(c_r o_r)`` (V/V).
    ratio : numpy.ndarray
        (m,): ``c_r / c_r(full)`` in [0, 1]; ``hsv / hsv_full`` is its square root.
    score : float
        Mean of ``ratio`` over the modes.
    n_units : int
        Number of units (clusters).
    ratio_same_voltage : numpy.ndarray
        (m,): for comparison, the ratio without the equal-effort scaling (every patch of a unit
        at the unit's full voltage, ``S_G`` of ones): it can exceed 1 when a unit's patches
        strain a mode with the same sign, because such a unit then spends ``n_c`` times the
        effort of one patch.

    Examples
    --------
    See :func:`cluster_controllability`.
    """

    frequencies_hz: np.ndarray
    gramian: np.ndarray
    gramian_full: np.ndarray
    hsv: np.ndarray
    hsv_full: np.ndarray
    ratio: np.ndarray
    score: float
    n_units: int
    ratio_same_voltage: np.ndarray


def _modal_part(sys: control.StateSpace, n_modes: int) -> int:
    if not isinstance(sys, control.StateSpace):
        raise TypeError(f"sys must be a control.StateSpace, got {type(sys).__name__}")
    r = sys.nstates // 2
    if not 1 <= n_modes <= r:
        raise ValueError(f"n_modes must be between 1 and the model's {r} modes, got {n_modes}")
    return r


def cluster_controllability(sys: control.StateSpace, clusters: Iterable[Iterable[int]],
                            n_modes: int, n_patches: int = 25) -> ClusterControllability:
    """The exact modal controllability of a grouping (gramians by Lyapunov equations).

    Parameters
    ----------
    sys
        A modal-form model (2 x 2 blocks per mode, as ``labrig.models`` builds them) whose first
        ``n_patches`` inputs are the patches 1..n (further inputs, such as forces, are ignored)
        and whose outputs are all the sensors.
    clusters
        The grouping: clusters of 1-based patch numbers.
    n_modes
        The first modes considered.
    n_patches
        Number of patch inputs.

    Returns
    -------
    ClusterControllability
        Per mode, the grouping's controllability against the full set's, and the mean ratio.

    Raises
    ------
    TypeError
        ``sys`` is not a ``control.StateSpace``.
    ValueError
        A bad mode or patch count, or a grouping :func:`check_grouping` refuses.

    Examples
    --------
    >>> from labrig.models import plate
    >>> sys = plate(n_x=8, n_y=8).state_space(4)
    >>> full = [(j,) for j in range(1, 26)]
    >>> round(cluster_controllability(sys, full, 4).score, 9)
    1.0
    """
    _modal_part(sys, n_modes)
    if not 1 <= n_patches <= sys.ninputs:
        raise ValueError(f"n_patches must be between 1 and {sys.ninputs}, got {n_patches}")
    groups = check_grouping(clusters, n_patches)
    patches = list(sys.input_labels[:n_patches])
    single = modal_gramians(_inputs(sys, patches))
    c_full = single.controllability.sum(axis=1)
    c_group = np.zeros_like(c_full)
    c_same = np.zeros_like(c_full)
    for members in groups:
        idx = np.array(members) - 1
        # the unit's input column is sum_j b_j / sqrt(n_c); its gramian is linear in b b'
        col = np.asarray(sys.B, float)[:, idx].sum(axis=1) / np.sqrt(len(members))
        unit = _column_gramian_diagonal(sys, col)
        c_group += unit
        c_same += len(members) * unit
    o = single.observability
    m = slice(0, n_modes)
    ratio = np.clip(c_group[m] / c_full[m], 0.0, None)
    return ClusterControllability(single.frequencies_hz[m], c_group[m], c_full[m],
                                  np.sqrt(c_group[m] * o[m]), np.sqrt(c_full[m] * o[m]), ratio,
                                  float(ratio.mean()), len(groups), c_same[m] / c_full[m])


def _inputs(sys: control.StateSpace, names: Sequence[str]) -> control.StateSpace:
    idx = [sys.input_labels.index(n) for n in names]
    return control.ss(sys.A, np.asarray(sys.B)[:, idx], sys.C, np.asarray(sys.D)[:, idx],
                      inputs=list(names), outputs=sys.output_labels)


def _column_gramian_diagonal(sys: control.StateSpace, b: np.ndarray) -> np.ndarray:
    """Per-mode mean diagonal of the gramian of one input column ``b`` (n,)."""
    one = control.ss(sys.A, b[:, None], sys.C, np.zeros((sys.noutputs, 1)))
    return modal_gramians(one).controllability[:, 0]


def patch_vectors(sys: control.StateSpace, n_modes: int, n_patches: int = 25) -> np.ndarray:
    """The patch vectors ``x_j`` of the search.

    For each of the first ``n_modes`` modes, patch j's column of the mode's 2 x 2-block input
    matrix divided by the block's Frobenius norm (so each mode has weight 1).

    Parameters
    ----------
    sys
        A modal-form model, as for :func:`cluster_controllability`.
    n_modes
        The first modes considered.
    n_patches
        Number of patch inputs.

    Returns
    -------
    numpy.ndarray
        (n_patches, 2 n_modes).

    Raises
    ------
    ValueError
        A bad mode or patch count, or a mode without input coupling.

    Examples
    --------
    >>> from labrig.models import plate
    >>> x = patch_vectors(plate(n_x=8, n_y=8).state_space(4), 4)
    >>> x.shape, round(float((x ** 2).sum()), 6)
    ((25, 8), 4.0)
    """
    _modal_part(sys, n_modes)
    if not 1 <= n_patches <= sys.ninputs:
        raise ValueError(f"n_patches must be between 1 and {sys.ninputs}, got {n_patches}")
    B = np.asarray(sys.B, float)[: 2 * n_modes, :n_patches]
    blocks = B.reshape(n_modes, 2, n_patches)
    norms = np.linalg.norm(blocks, axis=(1, 2))
    if np.any(norms == 0):
        raise ValueError("a mode has no input coupling at all (zero input block)")
    return (blocks / norms[:, None, None]).transpose(2, 0, 1).reshape(n_patches, 2 * n_modes)


def grouping_score(x: np.ndarray, labels: Sequence[int]) -> float:
    """The approximate score of a partition, ``(1/m) sum_c ||sum_{j in c} x_j||^2 / n_c``.

    Parameters
    ----------
    x
        Patch vectors (n_patches, 2 m) of ``m`` modes (:func:`patch_vectors`).
    labels
        (n_patches,): each patch's unit.

    Returns
    -------
    float
        The score, 1 for independent patches.

    Raises
    ------
    ValueError
        ``labels`` of the wrong shape.

    Examples
    --------
    >>> x = np.eye(2) / np.sqrt(2)                # one mode, two patches
    >>> round(grouping_score(x, [0, 1]), 6), round(grouping_score(x, [0, 0]), 6)
    (1.0, 0.5)
    """
    x = _check_x(x)
    lab = np.asarray(labels, dtype=int)
    if lab.shape != (x.shape[0],):
        raise ValueError(f"labels must have shape ({x.shape[0]},), got {lab.shape}")
    total = 0.0
    for u in np.unique(lab):
        s = x[lab == u].sum(axis=0)
        total += float(s @ s) / int(np.sum(lab == u))
    return total / (x.shape[1] / 2)


def _check_x(x: np.ndarray) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] < 1:
        raise ValueError(f"x must be a 2-D array (patches, features), got shape {x.shape}")
    return x


@dataclass(frozen=True)
class SearchResult:
    """The best grouping found into ``k`` units.

    Attributes
    ----------
    k : int
        Number of units.
    labels : numpy.ndarray
        (n_patches,): the unit of each patch, units numbered in the order of their first patch.
    clusters : Grouping
        The same as clusters of 1-based patch numbers.
    score : float
        Approximate score (:func:`grouping_score`).
    """

    k: int
    labels: np.ndarray
    clusters: Grouping
    score: float


def _hartigan(x: np.ndarray, labels: np.ndarray, k: int) -> np.ndarray:
    """Single-point moves that raise ``sum_c ||s_c||^2 / n_c`` until none does."""
    lab = labels.copy()
    sums = np.array([x[lab == c].sum(axis=0) for c in range(k)])
    counts = np.bincount(lab, minlength=k).astype(float)
    improved = True
    while improved:
        improved = False
        for j in range(x.shape[0]):
            a = lab[j]
            if counts[a] == 1:
                continue  # every unit keeps at least one patch
            xj = x[j]
            s_a = sums[a] - xj
            loss = sums[a] @ sums[a] / counts[a] - s_a @ s_a / (counts[a] - 1)
            grown = sums + xj
            gain = np.einsum("ij,ij->i", grown, grown) / (counts + 1) \
                - np.einsum("ij,ij->i", sums, sums) / counts
            gain[a] = -np.inf
            b = int(np.argmax(gain))
            if gain[b] - loss > 1e-12 * max(1.0, abs(loss)):
                lab[j] = b
                sums[a] = s_a
                sums[b] += xj
                counts[a] -= 1
                counts[b] += 1
                improved = True
    return lab


def _kmeanspp(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """Labels from k-means++ seeding: centres drawn with probability ~ squared distance."""
    n = x.shape[0]
    centres = [int(rng.integers(n))]
    d2 = np.sum((x - x[centres[0]]) ** 2, axis=1)
    while len(centres) < k:
        p = d2 / d2.sum() if d2.sum() > 0 else np.full(n, 1.0 / n)
        p[centres] = 0.0
        p = p / p.sum() if p.sum() > 0 else np.full(n, 1.0 / n)
        c = int(rng.choice(n, p=p))
        centres.append(c)
        d2 = np.minimum(d2, np.sum((x - x[c]) ** 2, axis=1))
    dist = ((x[:, None, :] - x[centres][None, :, :]) ** 2).sum(axis=2)
    lab = np.argmin(dist, axis=1)
    lab[centres] = np.arange(k)  # every centre keeps its own unit: k non-empty units
    return lab


def best_grouping(x: np.ndarray, k: int, *, starts: int = 50, seed: int = 0,
                  initial: Iterable[Sequence[int]] = ()) -> SearchResult:
    """The best partition of the patches into exactly ``k`` units found by Hartigan's moves.

    Parameters
    ----------
    x
        Patch vectors (n_patches, features), the rows to group.
    k
        Number of units.
    starts
        Number of k-means++ seeds.
    seed
        Seed of the k-means++ draws.
    initial
        Further starting label vectors (each using every unit ``0..k-1``).

    Returns
    -------
    SearchResult
        The best grouping of all starts.

    Raises
    ------
    ValueError
        ``k`` out of range, negative ``starts``, bad initial labels, or no start at all.

    Examples
    --------
    >>> x = np.array([[1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    >>> best_grouping(x, 2, starts=3).clusters
    [(1, 2), (3,)]
    """
    x = _check_x(x)
    n = x.shape[0]
    if not 1 <= k <= n:
        raise ValueError(f"k must be between 1 and the {n} patches, got {k}")
    if starts < 0:
        raise ValueError(f"starts must be >= 0, got {starts}")
    rng = np.random.default_rng(seed)
    candidates = [np.asarray(lab, dtype=int) for lab in initial]
    for lab in candidates:
        if lab.shape != (n,) or set(lab.tolist()) != set(range(k)):
            raise ValueError(f"initial labels must use every unit 0..{k - 1} over {n} patches")
    candidates += [_kmeanspp(x, k, rng) for _ in range(starts)]
    if not candidates:
        raise ValueError("give starts > 0 or an initial grouping")
    best_lab, best = None, -np.inf
    for lab in candidates:
        lab = _hartigan(x, lab, k)
        score = grouping_score(x, lab)
        if score > best + 1e-12:
            best_lab, best = lab, score
    return SearchResult(k, _canonical(best_lab), labels_to_clusters(best_lab), best)


def _canonical(labels: np.ndarray) -> np.ndarray:
    """Relabel units in the order of their first patch."""
    order: dict[int, int] = {}
    for v in labels.tolist():
        order.setdefault(v, len(order))
    return np.array([order[v] for v in labels.tolist()], dtype=int)


def _splits(labels: np.ndarray, x: np.ndarray, k: int) -> np.ndarray:
    """The best ``k``-unit grouping obtained by splitting one unit of a ``k - 1``-unit grouping
    in two (each unit's best split by Hartigan's moves from 2-means++ seeds)."""
    best_lab, best = None, -np.inf
    rng = np.random.default_rng(k)
    for c in range(k - 1):
        members = np.flatnonzero(labels == c)
        if members.size < 2:
            continue
        sub = best_grouping(x[members], 2, starts=4, seed=int(rng.integers(1 << 31)))
        lab = labels.copy()
        lab[members[sub.labels == 1]] = k - 1
        score = grouping_score(x, lab)
        if score > best:
            best_lab, best = lab, score
    if best_lab is None:
        raise ValueError(f"no unit of the {k - 1}-unit grouping can be split")
    return best_lab


def search_groupings(x: np.ndarray, k_values: Iterable[int], *, starts: int = 50,
                     seed: int = 0) -> dict[int, SearchResult]:
    """:func:`best_grouping` for each ``k`` (ascending).

    Each ``k`` also starts from the best split of the ``k - 1`` result, so the scores never
    decrease with ``k``.

    Parameters
    ----------
    x
        Patch vectors (n_patches, features).
    k_values
        The numbers of units.
    starts, seed
        As for :func:`best_grouping`.

    Returns
    -------
    dict of int to SearchResult
        The best grouping per ``k``.

    Examples
    --------
    >>> x = np.random.default_rng(1).standard_normal((8, 4))
    >>> res = search_groupings(x, [2, 3, 4], starts=5)
    >>> all(res[k].score <= res[k + 1].score for k in (2, 3))
    True
    """
    x = _check_x(x)
    ks = sorted({int(k) for k in k_values})
    out: dict[int, SearchResult] = {}
    previous: SearchResult | None = None
    for k in ks:
        initial = []
        if previous is not None and previous.k == k - 1 and k >= 2:
            initial.append(_splits(previous.labels, x, k))
        result = best_grouping(x, k, starts=starts, seed=seed + k, initial=initial)
        out[k] = result
        previous = result
    return out


def set_partitions(n: int, k: int) -> Iterator[np.ndarray]:
    """Every partition of ``n`` items into exactly ``k`` non-empty blocks.

    Restricted-growth label vectors (Knuth 2011, TAOCP vol. 4A, sec. 7.2.1.5); there are S(n, k)
    of them (Stirling numbers of the second kind).

    Parameters
    ----------
    n, k
        Items and blocks, ``1 <= k <= n``.

    Yields
    ------
    numpy.ndarray
        (n,) labels, block 0 first.

    Raises
    ------
    ValueError
        ``k`` out of range.

    Examples
    --------
    >>> sum(1 for _ in set_partitions(4, 2))      # Stirling number S(4, 2)
    7
    """
    if not 1 <= k <= n:
        raise ValueError(f"need 1 <= k <= n, got n={n}, k={k}")
    for tail in itertools.product(range(k), repeat=n - 1):
        lab = (0, *tail)
        top = 0
        ok = True
        for v in tail:
            if v > top + 1:
                ok = False
                break
            top = max(top, v)
        if ok and top == k - 1:
            yield np.array(lab)


def exhaustive_best(x: np.ndarray, k: int) -> SearchResult:
    """The exact best partition into ``k`` units, by enumerating all S(n, k) of them.

    Parameters
    ----------
    x
        Patch vectors (n_patches, features), at most 12 patches.
    k
        Number of units.

    Returns
    -------
    SearchResult
        The best grouping.

    Raises
    ------
    ValueError
        More than 12 patches.

    Examples
    --------
    >>> x = np.array([[1.0, 0.0], [0.9, 0.1], [0.0, 1.0]])
    >>> exhaustive_best(x, 2).clusters
    [(1, 2), (3,)]
    """
    x = _check_x(x)
    if x.shape[0] > 12:
        raise ValueError(f"exhaustive search is for at most 12 patches, got {x.shape[0]}")
    best_lab, best = None, -np.inf
    for lab in set_partitions(x.shape[0], k):
        score = grouping_score(x, lab)
        if score > best + 1e-12:
            best_lab, best = lab, score
    return SearchResult(k, best_lab, labels_to_clusters(best_lab), best)


def groups_by_name(clusters: Iterable[Iterable[int]], n_patches: int = 25,
                   prefix: str = "act") -> Mapping[str, list[str]]:
    """Clusters as named groups of actuator names (for ``labrig.models.group_inputs``).

    Parameters
    ----------
    clusters
        Clusters of 1-based patch numbers.
    n_patches
        Number of patches.
    prefix
        The actuators' name prefix.

    Returns
    -------
    Mapping of str to list of str
        ``{"unit1": ["act01", "act02"], ...}``.

    Examples
    --------
    >>> dict(groups_by_name([[1, 2], [13]]))
    {'unit1': ['act01', 'act02'], 'unit2': ['act13']}
    """
    return {f"unit{c + 1}": [f"{prefix}{j:02d}" for j in members]
            for c, members in enumerate(check_grouping(clusters, n_patches))}
