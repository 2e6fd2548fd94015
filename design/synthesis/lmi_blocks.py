"""The cell's LMIs rebuilt in numpy from a certificate ``(P, Y, eps)`` (no solver).

Shared by the independent verification (:func:`design.synthesis.verify.rebuild_lmis`)
and the least-residual step after a solve
(:func:`design.synthesis.lmi.minimum_variance_gain`), so that both judge the
same matrices.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["chain", "largest_eigenvalues", "lmi_blocks"]


def chain(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``A``, ``C`` and ``E`` of the torque-coordinate chain (as :func:`design.synthesis.lmi.chain_matrices`)."""
    A = np.zeros((3 * n, 3 * n))
    A[:n, n : 2 * n] = np.eye(n)
    A[n : 2 * n, 2 * n :] = -np.eye(n)
    C = np.hstack([np.eye(2 * n), np.zeros((2 * n, n))])
    E = np.zeros((3 * n, n))
    E[2 * n :] = np.eye(n)
    return A, C, E


def largest_eigenvalues(stack: np.ndarray) -> np.ndarray:
    """Largest eigenvalue of each (symmetrised) matrix of a stack."""
    return np.linalg.eigvalsh(0.5 * (stack + stack.transpose(0, 2, 1)))[:, -1]


def lmi_blocks(data: Any, P: np.ndarray, Y: np.ndarray, eps: float) -> list[np.ndarray]:
    """The pole-disk, robust-decay and mean-square LMIs at ``(P, Y, eps)``, as stacks.

    ``[disk (1, ., .), robust decay (1, ., .), mean-square (V, ., .)]``, the
    last at each distinct ``B_w`` vertex (its only vertex data); each must
    be negative definite with the margin.  Also the least-residual step's
    constraints (:func:`design.synthesis.lmi.minimum_variance_gain`).
    """
    n = data.n
    nx = 3 * n
    A, C, E = chain(n)
    PA = P @ A - Y @ C
    decay = PA + PA.T + 2 * data.alpha * P
    YD = Y @ np.diag(data.measurement)
    disk = np.block([[-P, P + PA], [P.T + PA.T, -P]])
    robust = np.block([[decay + data.rate**2 * eps * (E @ E.T), P @ E],
                       [(P @ E).T, -eps * np.eye(n)]])
    performance = []
    for Bv in data.unique_inputs:
        Bw = np.zeros((nx, n))
        Bw[n : 2 * n] = Bv
        PB = P @ Bw
        performance.append(np.block([
            [decay, PB, -YD],
            [PB.T, -np.eye(n), np.zeros((n, 2 * n))],
            [-YD.T, np.zeros((2 * n, n)), -np.eye(2 * n)],
        ]))
    return [disk[None], robust[None], np.array(performance)]
