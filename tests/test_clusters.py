"""labrig.clusters: the grouping measure against exact gramians and Hankel singular values, the
search against exhaustive enumeration, input checks."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from labrig import clusters as cl
from labrig.models import gramians, hankel_singular_values, plate


@pytest.fixture(scope="module")
def plant():
    return plate(n_x=8, n_y=8).state_space(8)


def _stirling2(n: int, k: int) -> int:
    terms = sum((-1) ** i * math.comb(k, i) * (k - i) ** n for i in range(k + 1))
    return terms // math.factorial(k)


@pytest.mark.parametrize(("n", "k"), [(6, 2), (6, 3), (7, 4), (5, 5), (4, 1)])
def test_set_partitions_are_all_distinct_partitions(n, k):
    parts = [tuple(p) for p in cl.set_partitions(n, k)]
    assert len(parts) == len(set(parts)) == _stirling2(n, k)
    assert all(set(p) == set(range(k)) for p in parts)


def test_search_matches_exhaustive_search_on_plate_patches(plant):
    # 6 patches of the plate (a 2 x 3 corner block and the centre row) into 2 and 3 units,
    # and 8 patches into 3 units: the heuristic must find the exact optimum
    x_all = cl.patch_vectors(plant, 6)
    for subset, k in (([0, 1, 2, 5, 6, 7], 2), ([0, 1, 2, 5, 6, 7], 3),
                      ([10, 11, 12, 13, 14, 2], 3), ([0, 2, 4, 6, 8, 12, 18, 24], 3)):
        x = x_all[subset]
        exact = cl.exhaustive_best(x, k)
        found = cl.best_grouping(x, k, starts=20, seed=3)
        assert found.score == pytest.approx(exact.score, rel=1e-12), (subset, k)
        assert found.clusters == exact.clusters


def test_search_matches_exhaustive_search_on_random_vectors():
    rng = np.random.default_rng(7)
    for trial in range(5):
        x = rng.standard_normal((7, 4))
        for k in (2, 3):
            exact = cl.exhaustive_best(x, k)
            found = cl.best_grouping(x, k, starts=25, seed=trial)
            assert found.score == pytest.approx(exact.score, rel=1e-12), (trial, k)


def test_score_is_kmeans_objective():
    # sum_c ||sum x||^2 / n_c = sum ||x||^2 - within-cluster sum of squares (Huygens)
    rng = np.random.default_rng(2)
    x = rng.standard_normal((9, 6))
    labels = np.array([0, 1, 2, 0, 1, 2, 0, 0, 1])
    wcss = sum(((x[labels == c] - x[labels == c].mean(axis=0)) ** 2).sum() for c in range(3))
    expected = ((x ** 2).sum() - wcss) / 3
    assert cl.grouping_score(x, labels) == pytest.approx(expected, rel=1e-12)


def test_search_scores_never_decrease_with_k(plant):
    x = cl.patch_vectors(plant, 6)
    found = cl.search_groupings(x, range(2, 9), starts=3, seed=1)
    scores = [found[k].score for k in range(2, 9)]
    assert all(a <= b + 1e-12 for a, b in zip(scores, scores[1:], strict=False))
    for k, res in found.items():
        assert len(res.clusters) == k
        assert sorted(j for c in res.clusters for j in c) == list(range(1, 26))


def test_exact_measure_against_lyapunov_and_hsv(plant):
    full = [(j,) for j in range(1, 26)]
    res_full = cl.cluster_controllability(plant, full, 6)
    np.testing.assert_allclose(res_full.ratio, 1.0, rtol=1e-12)
    # the full set's modal gramian is the diagonal block of Wc (scipy's Lyapunov solver)
    Wc, Wo = gramians(plant)
    block = Wc.diagonal().reshape(-1, 2).mean(axis=1)[:6]
    np.testing.assert_allclose(res_full.gramian, block, rtol=1e-9)
    # modal HSVs approximate the exact ones (lightly damped, nearly balanced modal coordinates)
    hsv = hankel_singular_values(plant)
    pairs = np.sort(hsv)[::-1]
    modal = np.sort(np.sqrt(Wc.diagonal().reshape(-1, 2).mean(axis=1)
                            * Wo.diagonal().reshape(-1, 2).mean(axis=1)))[::-1]
    np.testing.assert_allclose(modal[:6], pairs[0:12:2], rtol=0.05)
    # a concept: the same numbers from a grouped system built by hand
    concept = cl.LAB_CONCEPTS["Ver. 1"]
    res = cl.cluster_controllability(plant, concept, 6)
    S = cl.incidence(concept, 25)
    grouped = control.ss(plant.A, np.asarray(plant.B) @ S, plant.C, np.zeros((25, 9)))
    Wg, _ = gramians(grouped)
    np.testing.assert_allclose(res.gramian, Wg.diagonal().reshape(-1, 2).mean(axis=1)[:6],
                               rtol=1e-9)
    # equal effort: a projection, so no mode gains and every exact HSV is dominated
    assert np.all(res.ratio <= 1 + 1e-12)
    hsv_g = hankel_singular_values(grouped)
    assert np.all(hsv_g[:9] <= hsv[:9] * (1 + 1e-9))
    # the approximation used by the search agrees with the exact measure
    x = cl.patch_vectors(plant, 6)
    labels = np.zeros(25, dtype=int)
    for c, members in enumerate(concept):
        labels[np.array(members) - 1] = c
    assert cl.grouping_score(x, labels) == pytest.approx(res.score, rel=0.02)


def test_refinement_never_lowers_controllability(plant):
    coarse = [(1, 2, 6, 7, 3, 4, 8, 9), tuple(range(10, 26)) + (5,)]
    fine = cl.LAB_CONCEPTS["Ver. 1"]
    a = cl.cluster_controllability(plant, coarse, 6)
    b = cl.cluster_controllability(plant, fine, 6)
    assert np.all(a.ratio <= b.ratio + 1e-12)


def test_same_voltage_ratio_can_exceed_one(plant):
    # mode 1 strains all patches with one sign: one unit at full voltage on four patches
    res = cl.cluster_controllability(plant, [(1, 2, 6, 7)], 1)
    assert res.ratio_same_voltage[0] == pytest.approx(4 * res.ratio[0], rel=1e-12)


def test_lab_concepts_cover_the_stated_patches():
    sizes = {"Ver. 1": 9, "Ver. 2": 10, "Ver. 3": 2, "Ver. 4": 5}
    for name, concept in cl.LAB_CONCEPTS.items():
        assert len(cl.check_grouping(concept, 25)) == sizes[name]
    assert sorted(j for c in cl.LAB_CONCEPTS["Ver. 1"] for j in c) == list(range(1, 26))


def test_bad_groupings_are_refused(plant):
    with pytest.raises(ValueError, match=r"clusters\[1\]: patch 2 is already"):
        cl.check_grouping([[1, 2], [2]], 25)
    with pytest.raises(ValueError, match="not in 1..25"):
        cl.check_grouping([[0]], 25)
    with pytest.raises(ValueError, match=r"clusters\[0\] is empty"):
        cl.check_grouping([[]], 25)
    with pytest.raises(ValueError, match="n_modes"):
        cl.cluster_controllability(plant, [(1,)], 99)
    with pytest.raises(ValueError, match="k must be"):
        cl.best_grouping(np.ones((3, 2)), 4)
    with pytest.raises(ValueError, match="initial labels"):
        cl.best_grouping(np.ones((3, 2)), 2, initial=[[0, 0, 0]])
    with pytest.raises(ValueError, match="at most 12"):
        cl.exhaustive_best(np.ones((13, 2)), 2)
