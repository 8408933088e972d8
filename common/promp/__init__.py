"""ProMP core (thesis sec. 1.3.2 and ch. 2): pure numpy/scipy, no transport.

Stable API (also used by the task-space ProMPs of ch. 3)::

    from kobo.common.promp import RBFBasis, ProMP, InteractionProMP, ridge_weights, ...

    basis = RBFBasis(n_basis=8, width=1.0)      # normalised RBFs on explicit phase z in [0,1]
    Phi = basis(phase)                          # (T, N) for phase (T,)
    w = ridge_weights(Phi, traj, ridge=1e-6)    # (D N,) stacked per dimension, eq. 1.3/2.3-2.4
    promp = ProMP.from_weight_samples(basis, D, W, floor=1e-6)   # W (M, D N)
    promp.mean_trajectory(phase)                # (T, D)
    promp.variance_trajectory(phase)            # (T, D)
    promp.sample_trajectories(rng, phase, n)    # (n, T, D)
    post, log_ml = promp.condition(phase_obs, values, dims, noise_var)   # eq. 2.14

    ip = InteractionProMP(promp, n_human=3)     # stacked [human; robot] weights, eq. 2.1
    post, log_ml = ip.condition_on_human(phase_obs, human_obs, noise_var)
    post.robot_mean(phase)                      # (T, Dr)

    est = estimate_phase_end(ip.human(), progress, human_obs, noise_var, grid)  # phase speed
    est.phase_end, est.log_marginal             # a PhaseEstimate
    phase_from_times(times_s)                   # (T,) phase of a complete movement
    resample_equidistant(path, n)               # equidistant spatial re-sampling (2.3.1)
    arclength_progress(path, min_step)          # (T,) arc-length fraction (dead band)
    arclength(path, min_step)                   # (T,) cumulative arc length (dead band)
    GrowingArclength(min_step)(path)            # the same, walking only appended samples
    moving_mean(path, times_s, window_s)        # (T, D) centred moving mean
    H = observation_matrix(Phi, D, dims); o = stack_observation(values)   # o = H w

Weight layout (eq. 2.4): ``w[d*N:(d+1)*N]`` is dimension ``d``; the observation matrix
``H = observation_matrix(Phi, D, dims)`` maps it to ``o = [y_{:,d1}; y_{:,d2}; ...]`` (the
thesis' ``H_t^T``). Weight distributions are :class:`kobo.common.gaussian.Gaussian` (mean +
Cholesky). Nothing here mutates its inputs.
"""

from kobo.common.promp.basis import RBFBasis, phase_from_times
from kobo.common.promp.promp import InteractionProMP, PhaseEstimate, ProMP, estimate_phase_end
from kobo.common.promp.regression import observation_matrix, ridge_weights, stack_observation
from kobo.common.promp.resample import (
    GrowingArclength,
    arclength,
    arclength_progress,
    moving_mean,
    resample_equidistant,
)

__all__ = [
    "GrowingArclength",
    "InteractionProMP",
    "PhaseEstimate",
    "ProMP",
    "RBFBasis",
    "arclength",
    "arclength_progress",
    "estimate_phase_end",
    "moving_mean",
    "observation_matrix",
    "phase_from_times",
    "resample_equidistant",
    "ridge_weights",
    "stack_observation",
]
