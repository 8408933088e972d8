"""Intention-aware online adaptation of task-space ProMPs (thesis 3.2.1-3.2.2, 3.3).

In-process API (pure, no transport)::

    import numpy as np
    from kobo.services.adaptation.adapter import Adapter, Prediction
    from kobo.services.adaptation.config import AdapterConfig
    from kobo.common.promp.task import TaskProMP

    promp = TaskProMP.fit("F->E", demonstrations)      # [(times_s (T,), positions_m (T, 3))]
    # or TaskProMP.from_plan(name, times_s, positions_m) around one planned trajectory
    adapter = Adapter(promp, AdapterConfig(), mode="combined", start_s=now)
    plan = adapter.replan(now, [Prediction(times_s, particles_m)])  # (S,) abs., (M, S, 3)
    plan.times_s, plan.positions_m                      # (T,) from 0, (T, 3): send to the sim
    plan.phase, plan.phase_velocity                     # z and sigma (eq. 3.4-3.5)
    plan.min_predicted_distance_m, plan.solve_time_ms, plan.feasible, plan.fallback, plan.done
    adapter.set_mode("temporal")                        # none | spatial | temporal | combined

Modules: :mod:`.geometry` (segment distances, eq. 3.2-3.3), :mod:`.spatial` (eq. 3.1 with
analytic Jacobians, SLSQP), :mod:`.temporal` (eq. 3.4-3.8), :mod:`.adapter` (modes and
fallbacks), :mod:`.promp_task` (task-space ProMPs on ``kobo.common.promp``), :mod:`.demos`
(generated kinesthetic-style refill demonstrations), :mod:`.human` (reactive simulated
person of fig. 3.5), :mod:`.sharedspace` (the task on sim time, ``kobo bench sharedspace``),
:mod:`.config`, :mod:`.service` (the only module that sees a Bus), :mod:`.cli`.
"""
