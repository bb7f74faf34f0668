"""hinfstruct: results, errors, several peaks, reproducibility, and a Dask cluster as executor."""

from __future__ import annotations

import control
import numpy as np
import pytest
import scipy.optimize

from labrig.errors import LabrigError
from labrig.synthesis import (
    NoStabilizingControllerError,
    Options,
    StateSpaceBlock,
    StaticGain,
    hinfnorm,
    hinfstruct,
    lft,
    split_plant,
)
from labrig.synthesis.optimizer import Objective, min_norm_element


@pytest.mark.parametrize("seed", range(5))
def test_min_norm_element_matches_a_quadratic_program(seed):
    rng = np.random.default_rng(seed)
    G = rng.standard_normal((7, 4)) + rng.uniform(-1, 1, 4)
    x, w = min_norm_element(G)
    assert w.min() >= 0 and w.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(x, w @ G, atol=1e-12)
    res = scipy.optimize.minimize(
        lambda lam: float(np.sum((lam @ G) ** 2)),
        np.full(7, 1 / 7),
        jac=lambda lam: 2 * G @ (lam @ G),
        bounds=[(0, 1)] * 7,
        constraints=[{"type": "eq", "fun": lambda lam: lam.sum() - 1}],
        method="SLSQP",
        options={"ftol": 1e-14, "maxiter": 500},
    )
    assert np.linalg.norm(x) == pytest.approx(np.linalg.norm(res.x @ G), abs=1e-6)


def _first_order_plant():
    """dx = -x + w + u, z = [x; u], y = x: ||[1; k]/(s + 1 - k)|| is minimal at k = -1."""
    return control.ss([[-1.0]], [[1.0, 1.0]], [[1.0], [0.0], [1.0]], [[0, 0], [0, 1], [0, 0]])


def test_analytic_optimum_and_result_fields():
    P = _first_order_plant()
    res = hinfstruct(P, StaticGain(1, 1), 1, 1, starts=2, seed=0, workers=1)
    assert res.gamma == pytest.approx(np.sqrt(0.5), rel=1e-6)
    assert res.values()["K"][0, 0] == pytest.approx(-1.0, abs=1e-3)
    assert isinstance(res.controller, control.StateSpace)
    assert res.controller.input_labels == [P.output_labels[-1]]
    assert res.controller.output_labels == [P.input_labels[-1]]
    # gamma is recomputed on the closed loop of the returned controller
    assert res.gamma == pytest.approx(hinfnorm(lft(P, res.controller, 1, 1))[0], rel=1e-12)
    assert [s.origin for s in res.info] == ["default", "random", "random"]
    for s in res.info:
        assert s.time_s > 0 and s.iterations["bfgs"] >= 1 and s.gamma_history
        assert s.gamma_history[-1] == pytest.approx(s.gamma)
        steps = zip(s.gamma_history[:-1], s.gamma_history[1:], strict=True)
        assert all(b <= a * (1 + 1e-12) for a, b in steps)


def test_hard_constraint_moves_the_optimum_to_its_boundary():
    """With the constraint ||2 k|| <= 1 (a static constraint plant z = 2 u, y = w) the optimum of
    sqrt(1 + k^2) / (1 - k) over |k| <= 1/2 is k = -1/2, gamma = sqrt(1.25) / 1.5."""
    P = _first_order_plant()
    Pc = control.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)), [[0.0, 2.0], [1.0, 0.0]])
    res = hinfstruct(P, StaticGain(1, 1), 1, 1, starts=2, seed=0, workers=1, constraint=Pc)
    assert res.values()["K"][0, 0] == pytest.approx(-0.5, abs=1e-5)
    assert res.gamma == pytest.approx(np.sqrt(1.25) / 1.5, rel=1e-5)
    assert res.constraint_norm == pytest.approx(1.0, abs=1e-5)
    # an inactive constraint leaves the unconstrained optimum k = -1
    loose = control.ss(np.zeros((0, 0)), np.zeros((0, 2)), np.zeros((2, 0)),
                       [[0.0, 0.5], [1.0, 0.0]])
    res = hinfstruct(P, StaticGain(1, 1), 1, 1, starts=1, seed=0, workers=1, constraint=loose)
    assert res.gamma == pytest.approx(np.sqrt(0.5), rel=1e-6)
    assert res.constraint_norm == pytest.approx(0.5, rel=1e-3)
    # the penalised objective's gradient where the constraint is violated
    obj = Objective(split_plant(P, 1, 1), StaticGain(1, 1), Options(), split_plant(Pc, 1, 1))
    f, g = obj.hinf(np.array([-0.8]))
    h = 1e-6
    fd = (obj.hinf(np.array([-0.8 + h]))[0] - obj.hinf(np.array([-0.8 - h]))[0]) / (2 * h)
    assert f == pytest.approx(np.sqrt(1.64) / 1.8 + 100 * 0.6, rel=1e-9)
    assert g[0] == pytest.approx(fd, rel=1e-5)
    with pytest.raises(ValueError, match="sampling period"):
        hinfstruct(P, StaticGain(1, 1), 1, 1, workers=1, constraint=control.c2d(P, 0.1))


def test_without_the_default_start():
    P = _first_order_plant()
    res = hinfstruct(P, StaticGain(1, 1), 1, 1, starts=0, initial=[np.array([-0.9])], workers=1,
                     default_start=False)
    assert [s.origin for s in res.info] == ["initial"]
    with pytest.raises(ValueError, match="default_start=False"):
        hinfstruct(P, StaticGain(1, 1), 1, 1, starts=0, workers=1, default_start=False)


def test_initial_controller_is_a_start():
    P = _first_order_plant()
    res = hinfstruct(P, StaticGain(1, 1), 1, 1, starts=0, initial=[np.array([-0.9])], workers=1)
    assert res.info[0].origin == "initial"
    assert res.gamma == pytest.approx(np.sqrt(0.5), rel=1e-6)
    with pytest.raises(ValueError, match="initial"):
        hinfstruct(P, StaticGain(1, 1), 1, 1, initial=[np.zeros(3)], workers=1)


def test_no_stabilising_controller_error():
    """An unstable mode that u cannot reach: no controller stabilises; the error says how far
    the best start got (the abscissa of that mode, 2)."""
    A = np.diag([2.0, -1.0])
    B = np.array([[1.0, 0.0], [1.0, 1.0]])  # [w, u]: u does not reach the first state
    C = np.array([[1.0, 1.0], [1.0, 1.0]])
    P = control.ss(A, B, C, np.zeros((2, 2)))
    with pytest.raises(NoStabilizingControllerError) as info:
        hinfstruct(P, StaticGain(1, 1), 1, 1, starts=2, workers=1)
    err = info.value
    assert isinstance(err, LabrigError)
    assert err.best_abscissa == pytest.approx(2.0, abs=1e-9)
    assert "2" in str(err) and "spectral abscissa" in str(err)


def test_argument_errors():
    P = _first_order_plant()
    with pytest.raises(ValueError, match="controller has 2 inputs"):
        hinfstruct(P, StaticGain(1, 2), 1, 1, workers=1)
    with pytest.raises(TypeError, match="Tunable"):
        hinfstruct(P, np.eye(1), 1, 1, workers=1)
    with pytest.raises(ValueError, match="3 measurements"):
        hinfstruct(P, StaticGain(1, 1), 3, 1, workers=1)


def _two_mode_plant():
    """Two lightly damped modes (1 and 3 rad/s) seen by z; u adds damping to the first only."""
    A = np.zeros((4, 4))
    A[0, 1] = A[2, 3] = 1.0
    A[1, :2] = [-1.0, -0.02]
    A[3, 2:] = [-9.0, -0.06]
    B = np.zeros((4, 2))
    B[1, 0] = 1.0
    B[3, 0] = 2.0
    B[1, 1] = 1.0
    C = np.array([[0.0, 1.0, 0.0, 1.0], [0.0, 1.0, 0.0, 0.0]])  # z: both velocities; y: first
    return control.ss(A, B, C, np.zeros((2, 2)))


def test_subgradients_of_two_equal_peaks():
    """At the gain where the two resonance peaks are equal, the optimizer sees one subgradient
    per peak (the first depends on k, the second hardly)."""
    P = _two_mode_plant()
    obj = Objective(split_plant(P, 1, 1), StaticGain(1, 1))
    cl_peak = [
        lambda k, w=w: np.linalg.svd(obj.close(np.array([k])).response(w)[0], compute_uv=False)[0]
        for w in (1.0, 3.0)
    ]

    def peak(k, w0):
        return -scipy.optimize.minimize_scalar(
            lambda w: -np.linalg.svd(obj.close(np.array([k])).response(w)[0], compute_uv=False)[0],
            bounds=(0.8 * w0, 1.2 * w0), method="bounded", options={"xatol": 1e-10},
        ).fun

    assert cl_peak[0](0.0) > cl_peak[1](0.0)  # without control the first mode dominates
    k_eq = scipy.optimize.brentq(lambda k: peak(k, 1.0) - peak(k, 3.0), -5.0, 0.0, xtol=1e-12)
    for k in (k_eq - 1e-3, k_eq + 1e-3):  # visit both peaks so that both are remembered
        obj.hinf(np.array([k]))
    grads = obj.subgradients(np.array([k_eq]))
    assert len(grads) == 2
    g = sorted(float(gr[0]) for gr in grads)
    assert g[0] < 0 < g[1] or abs(g[0]) < 0.1 * abs(g[1]) or abs(g[1]) < 0.1 * abs(g[0])
    assert abs(g[1] - g[0]) > 0.1 * max(abs(g[0]), abs(g[1]))
    res = hinfstruct(P, StaticGain(1, 1), 1, 1, starts=2, seed=1, workers=1)
    assert res.gamma <= peak(k_eq, 3.0) * (1 + 1e-4)  # cannot beat the uncontrollable peak


def _small_problem():
    """A dynamic first-order controller on a random 3-state plant (a few iterations)."""
    rng = np.random.default_rng(5)
    A = rng.standard_normal((3, 3))
    A -= (np.max(np.linalg.eigvals(A).real) + 0.2) * np.eye(3)
    P = control.ss(A, rng.standard_normal((3, 3)), rng.standard_normal((3, 3)), np.zeros((3, 3)))
    return P, StateSpaceBlock(1, pole_range_rad_s=(0.5, 5.0)), Options(max_iterations=40)


def test_same_seed_same_result_in_process_and_pool():
    P, law, opts = _small_problem()
    a = hinfstruct(P, law, 1, 1, starts=2, seed=7, workers=1, options=opts)
    b = hinfstruct(P, law, 1, 1, starts=2, seed=7, options=opts)  # ProcessPoolExecutor
    np.testing.assert_array_equal(a.params, b.params)
    assert a.gamma == b.gamma
    c = hinfstruct(P, law, 1, 1, starts=2, seed=8, workers=1, options=opts)
    assert not np.array_equal(c.info[1].params, a.info[1].params)


def test_dask_local_cluster_executor_gives_the_process_pool_result():
    """Documented use on a cluster: any concurrent.futures executor, here Dask's."""
    distributed = pytest.importorskip("distributed", reason="dask.distributed is a test extra")
    P, law, opts = _small_problem()
    pool = hinfstruct(P, law, 1, 1, starts=3, seed=3, options=opts)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster, distributed.Client(cluster) as client:
        res = hinfstruct(
            P, law, 1, 1, starts=3, seed=3, executor=client.get_executor(), options=opts
        )
    np.testing.assert_array_equal(res.params, pool.params)
    assert res.gamma == pool.gamma
    assert [s.gamma for s in res.info] == [s.gamma for s in pool.info]
