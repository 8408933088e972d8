"""Human-motion perception (thesis section 3.2.3): goals, goal belief, predicted particles.

In-process API (pure, no transport; one :class:`Perception` per tracked subject)::

    import numpy as np
    from kobo.services.perception import Perception, TrackerConfig

    p = Perception(TrackerConfig(seed=1))          # defaults: 150 Hz wrist, 1 cm noise
    p.seed_goals(goals_m)                          # optional: known goals (K, 3), skip learning
    for t, x in zip(times_s, positions_m):         # wrist samples, seconds / metres
        u = p.update(t, x)                         # -> Update
        u.accepted, u.rejection                    # False, "nan" | "stale" | "teleport"
        u.goal_ids, u.probabilities                # (K,) stable ids, belief b_t (eq. 3.12)
        u.most_likely, u.at_goal                   # goal ids (-1: none / moving)
        u.position_m, u.velocity_m_s               # filtered (3,), smoothed (3,)
        u.goals_changed                            # the goal GMM changed (eq. 3.9-3.11)
    particles_m, times_s = p.predict(stamp_s, m_particles=50, s_steps=20, dt_s=0.05)
    # particles_m (M, S, 3) metres at absolute times_s (S,) = stamp_s + dt_s * (1..S);
    # stamp_s (default: the last sample) may lie after the last sample: particles roll on.
    p.goals                                        # GoalSnapshot: ids, means_m (K, 3),
                                                   #   covariances_m2 (K, 3, 3), supports (K,)
    p.transition_matrix                            # (K, K) p(g_k | last goal) (eq. 3.14-3.15)
    p.reach_speed_m_s, p.dwell_by_goal_s           # learned speed, mean stay per goal id
    p.stats                                        # accepted / rejected_* / zero_velocity_points
    p.save(path); p.load(path)                     # learned state, atomic, msgpack (no pickle)
    p.restore(other.state())                       # copy a learned model (e.g. trained offline)

Costs on this 2-core VM (``benchmarks/perception_throughput.py``): ``update`` ~11-25 us p50,
``predict`` (M = 50, S = 20) ~130-220 us p50. ``Perception`` is not thread-safe; use one
per subject and call it from one thread. Seeding goals with ``seed_goals(goals_m,
transitions=P)`` skips learning (benchmarks); learning continues from there.

Over the bus (``kobo.services.perception.service``), per subject ``<s>``: ``GoalModel`` on
``keys.goals(s)``, ``GoalBelief`` on ``keys.belief(s)``, ``HumanPrediction`` on
``keys.prediction(s)`` with ``particles_m`` (M, S, 3) and absolute ``times_s`` (S,).

Modules: :mod:`.zero_velocity` (smoothed velocity, stops), :mod:`.goals` (incremental GMM),
:mod:`.transitions` (eq. 3.14-3.15), :mod:`.belief` (eq. 3.12-3.13, particles),
:mod:`.tracker` (the composition), :mod:`.config`, :mod:`.service`, :mod:`.cli`.
"""

from __future__ import annotations

from kobo.services.perception.config import PerceptionServiceConfig, TrackerConfig
from kobo.services.perception.goals import GoalSnapshot
from kobo.services.perception.tracker import (
    Perception,
    PerceptionState,
    PerceptionStats,
    Prediction,
    StateError,
    Update,
)

__all__ = [
    "GoalSnapshot",
    "Perception",
    "PerceptionServiceConfig",
    "PerceptionState",
    "PerceptionStats",
    "Prediction",
    "StateError",
    "TrackerConfig",
    "Update",
]
