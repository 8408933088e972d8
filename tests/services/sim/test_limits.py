"""Franka's limits hold on the *actual* motion, whatever the command (property-style).

Before the control law was limited, a TaskTarget into the table (0, 0, -3) drove joint 4 to
3.5x its velocity limit, ±100 rad targets to 2x, and positions overshot by 12.5 mrad.
"""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kobo.common import messages as m
from kobo.common.panda.limits import PANDA_LIMITS
from kobo.services.sim.robot import PandaSim

finite = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False)
position = st.tuples(*(st.floats(-3.0, 3.0) for _ in range(3)))


def _trajectory(draw: st.DrawFn) -> m.SimCommand:
    n = draw(st.integers(2, 6))
    times = np.cumsum(draw(st.lists(st.floats(0.01, 0.3), min_size=n, max_size=n)))
    if draw(st.booleans()):
        q = draw(st.lists(st.tuples(*(finite for _ in range(7))), min_size=n, max_size=n))
        return m.JointTrajectory(
            times_s=m.NDArray.of(times - times[0]), positions_rad=m.NDArray.of(np.array(q))
        )
    x = draw(st.lists(position, min_size=n, max_size=n))
    return m.TaskTrajectory(
        times_s=m.NDArray.of(times - times[0]), positions_m=m.NDArray.of(np.array(x))
    )


@st.composite
def hostile_command(draw: st.DrawFn) -> m.SimCommand:
    kind = draw(st.sampled_from(["joint", "task", "trajectory", "stop"]))
    if kind == "joint":
        return m.JointTarget(position_rad=draw(st.tuples(*(finite for _ in range(7)))))
    if kind == "task":
        return m.TaskTarget(position_m=draw(position))
    if kind == "trajectory":
        return _trajectory(draw)
    return m.SimStop()


def test_the_reported_cases_stay_within_the_limits() -> None:
    sim = PandaSim()
    for command in (
        m.TaskTarget(position_m=(0.0, 0.0, -3.0)),
        m.JointTarget(position_rad=(100.0,) * 7),
        m.JointTarget(position_rad=(-100.0,) * 7),
    ):
        sim.command(command)
        sim.advance(1.2)
    c = sim.counters
    assert c.velocity_violations == 0 and c.position_violations == 0, c
    assert c.max_velocity_ratio <= 1.0 and c.max_position_excess_rad <= 1e-4
    status = sim.status()
    assert status.velocity_violations == 0 and status.position_violations == 0


@settings(
    max_examples=8,
    deadline=None,
    derandomize=True,  # the same examples on every run: a failure is reproducible
    suppress_health_check=[HealthCheck.too_slow],
)
@given(
    commands=st.lists(st.tuples(hostile_command(), st.floats(0.02, 0.6)), min_size=1, max_size=3)
)
def test_no_actual_joint_velocity_or_position_exceeds_frankas_limits(
    commands: list[tuple[m.SimCommand, float]],
) -> None:
    sim = PandaSim()
    for command, hold_s in commands:
        sim.command(command)
        sim.advance(hold_s)
    sim.advance(0.3)
    c = sim.counters
    assert c.velocity_violations == 0, c
    assert c.position_violations == 0, c
    assert np.all(np.abs(sim.velocity()) <= PANDA_LIMITS.v_max)
