"""Ridge-regression weights of trajectories (thesis eq. 1.3, 2.3-2.4) and observation matrices.

Notation: ``Phi`` :math:`\\Phi` has shape ``(T, N)`` (the thesis writes its transpose, N x T),
a trajectory :math:`\\tau` has shape ``(T, D)``. Per dimension :math:`d`,
:math:`\\tilde w_d = (\\Phi^T \\Phi + \\beta I)^{-1} \\Phi^T \\tau_{:, d}` (eq. 2.3), and the
stacked weight vector is :math:`w = [\\tilde w_1; \\dots; \\tilde w_D]`, shape ``(D N,)``
(eq. 2.4): the block of dimension ``d`` is ``w[d*N:(d+1)*N]``.

The observation matrix :math:`H` (shape ``(T d, D N)``) maps the stacked weights to the
stacked observed values :math:`o = [\\tau_{:, d_1}; \\tau_{:, d_2}; \\dots]` of the observed
dimensions ``dims``: ``o = H w`` (the thesis' :math:`H_t^T`, eq. 2.14).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

__all__ = ["observation_matrix", "ridge_weights", "stack_observation"]

Array = npt.NDArray[np.float64]


def ridge_weights(Phi: npt.ArrayLike, trajectory: npt.ArrayLike, ridge: float = 1e-6) -> Array:
    """Stacked weights ``(D N,)`` of ``trajectory`` ``(T, D)`` on ``Phi`` ``(T, N)``.

    Eq. (2.3)-(2.4); ``ridge`` is the thesis' beta (lambda in eq. 1.3).
    """
    phi = np.asarray(Phi, dtype=np.float64)
    y = np.asarray(trajectory, dtype=np.float64)
    if y.ndim != 2 or phi.ndim != 2 or phi.shape[0] != y.shape[0]:
        raise ValueError(f"Phi (T, N) and trajectory (T, D) disagree: {phi.shape}, {y.shape}")
    if ridge < 0.0:
        raise ValueError("ridge must be non-negative")
    gram = phi.T @ phi + ridge * np.eye(phi.shape[1])
    W = np.asarray(np.linalg.solve(gram, phi.T @ y), dtype=np.float64)  # (N, D)
    out: Array = W.T.reshape(-1)
    return out


def observation_matrix(Phi: npt.ArrayLike, n_dims: int, dims: npt.ArrayLike) -> Array:
    """:math:`H`, shape ``(T len(dims), n_dims N)``; block row ``j`` is ``Phi`` at ``dims[j]``."""
    phi = np.asarray(Phi, dtype=np.float64)
    idx = np.asarray(dims, dtype=np.intp).reshape(-1)
    t, n = phi.shape
    if np.any(idx < 0) or np.any(idx >= n_dims):
        raise ValueError(f"dims {idx.tolist()} outside 0..{n_dims - 1}")
    H = np.zeros((t * idx.size, n_dims * n))
    for j, d in enumerate(idx):
        H[j * t : (j + 1) * t, d * n : (d + 1) * n] = phi
    return H


def stack_observation(values: npt.ArrayLike) -> Array:
    """Observed values ``(T, d)`` -> stacked ``o`` ``(T d,)``, as :func:`observation_matrix`."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 2:
        raise ValueError(f"values must have shape (T, d), got {v.shape}")
    out: Array = v.T.reshape(-1)
    return out
