"""The Franka Emika Panda as Kobo knows it: limits, MJCF model, forward kinematics (pure).

One home for the robot's facts, used by the simulator, by the adaptation (link geometry,
stopping distances) and by the scenario generators (joint trajectories within the limits):

- :mod:`.limits` -- Franka's published joint limits (libfranka), :data:`HOME_RAD`, clipping;
- :mod:`.model` -- the packaged MJCF (``panda.xml``, capsule links, gravity compensation)
  and forward kinematics on it.

No transport here; MuJoCo is imported by :mod:`.model` only.
"""
