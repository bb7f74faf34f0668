"""Shared systems of the modal tests (labrig.modal)."""

from __future__ import annotations

import control
import numpy as np


def two_dof_chain(k: float = 4.0e4, m: float = 1.0, alpha: float = 0.5, beta: float = 2e-5):
    """Fixed - k - m - k - m chain, Rayleigh damping C = alpha M + beta K; force on both masses,
    displacements out. Analytic: w^2 = (k/m)(3 -+ sqrt 5)/2, zeta = alpha/(2w) + beta w/2,
    shapes (1, (1+sqrt5)/2) and (1, (1-sqrt5)/2)."""
    M = np.eye(2) * m
    K = np.array([[2 * k, -k], [-k, k]])
    C = alpha * M + beta * K
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-np.linalg.solve(M, K), -np.linalg.solve(M, C)]])
    B = np.vstack([np.zeros((2, 2)), np.linalg.inv(M)])
    Cm = np.hstack([np.eye(2), np.zeros((2, 2))])
    sys = control.ss(A, B, Cm, 0, inputs=["f1", "f2"], outputs=["x1", "x2"])
    w = np.sqrt(k / m * (3 - np.array([1, -1]) * np.sqrt(5)) / 2)
    zeta = alpha / (2 * w) + beta * w / 2
    golden = (1 + np.sqrt(5)) / 2
    shapes = np.array([[1.0, 1.0], [golden, 1 - golden]])
    return sys, w / (2 * np.pi), zeta, shapes
