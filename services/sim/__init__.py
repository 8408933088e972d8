"""The simulated Franka Emika Panda: MuJoCo physics at 1 kHz, ruckig references, DLS IK.

Two ways to drive it:

* over the bus: ``kobo sim`` (:mod:`kobo.services.sim.service`) takes
  :data:`~kobo.common.messages.SimCommand` on ``kobo/<cell>/sim/command`` and publishes
  :class:`~kobo.common.messages.JointState` at ``publish_rate_hz`` on sim time with catch-up;
* in-process, without any transport (benchmarks, the RL learner, tests)::

      from kobo.common import messages as m
      from kobo.services.sim import PandaSim, SimConfig

      sim = PandaSim(SimConfig())                 # at rest in the home pose, sim time 0
      done = sim.command(m.TaskTarget(position_m=(0.5, 0.2, 0.3), command_id=1))
      done.clipped, done.detail                   # what will be executed (IK residual, ...)
      sim.advance(1.5)                            # or sim.step(n) / sim.step_until(t_s)
      sim.ee_position()                           # (3,) metres, base frame
      sim.state()                                 # a JointState (q, q̇, q̈_r, EE pose, mode)
      sim.forward_kinematics(q)                   # Pose(position_m (3,), orientation_wxyz (4,))
      sim.stop()                                  # brake to rest within the jerk limits
      sim.reset()                                 # back to the home pose, idle
      sim.status()                                # counters: accepted/rejected/clipped/brakes

  ``command`` accepts every SimCommand (``JointTarget``, ``JointTrajectory``, ``TaskTarget``,
  ``TaskTrajectory``, ``SimStop``); trajectory times are relative to the sim time at which
  the command is given; a bad command raises :class:`InvalidCommandError` (a ValueError).
  A :class:`PandaSim` is single-threaded and runs as fast as the CPU allows; pace it
  against the wall clock with :class:`~kobo.services.sim.pacing.Pacer` if needed.

Modules: ``limits`` (Franka limits, clipping), ``model`` (MJCF loading, forward kinematics),
``ik`` (damped least squares on ``mj_jacSite``), ``motion`` (ruckig reference, PCHIP paths),
``robot`` (:class:`PandaSim`), ``pacing`` (catch-up and real-time factor), ``config``,
``service``, ``cli``. Only ``service`` and ``cli`` touch the bus.

Joint order is ``joint1..joint7``; angles in radians; positions in metres in the robot base
frame (the base stands on the table top at z = 0); quaternions ``(w, x, y, z)``. The end
effector is the Franka Hand TCP (``tcp`` site, 0.1034 m beyond the flange).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

__all__ = ["PANDA_LIMITS", "InvalidCommandError", "PandaSim", "SimConfig"]

if TYPE_CHECKING:
    from kobo.common.panda.limits import PANDA_LIMITS
    from kobo.services.sim.config import SimConfig
    from kobo.services.sim.robot import InvalidCommandError, PandaSim

_LAZY = {
    "PandaSim": "kobo.services.sim.robot",
    "InvalidCommandError": "kobo.services.sim.robot",
    "SimConfig": "kobo.services.sim.config",
    "PANDA_LIMITS": "kobo.common.panda.limits",
}


def __getattr__(name: str) -> Any:
    # Lazy, so that importing kobo.services.sim.cli (for `kobo --help`) does not load MuJoCo.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
