"""Speed and separation monitoring: S_p, stopping times, the speed bound inverts S_p."""

from __future__ import annotations

import numpy as np
import pytest

from kobo.common.panda.limits import PANDA_LIMITS
from kobo.common.ssm import (
    SeparationModel,
    max_speed_fraction,
    protective_distance_m,
    stopping_time_s,
    violated,
)


def test_protective_distance_follows_iso_ts_15066() -> None:
    model = SeparationModel(human_speed_m_s=1.6, reaction_time_s=0.1, uncertainty_m=0.02)
    # S_h = 1.6 (0.1 + 0.2), S_r = 0.5 0.1, S_s = 0.5 0.2 / 2, + Z
    assert protective_distance_m(0.5, 0.2, model) == pytest.approx(0.48 + 0.05 + 0.05 + 0.02)
    # moving away counts as not approaching
    assert protective_distance_m(-1.0, 0.2, model) == pytest.approx(1.6 * 0.3 + 0.02)


def test_stopping_time_from_the_panda_limits() -> None:
    qd = np.zeros(7)
    qd[1] = 0.75  # joint 2: a = 7.5 rad/s^2
    expected = max(
        0.75 / 7.5 + 7.5 / 3750.0, float(np.max(PANDA_LIMITS.a_max / PANDA_LIMITS.j_max))
    )
    assert stopping_time_s(qd) == pytest.approx(expected)


@pytest.mark.parametrize("separation", [0.2, 0.3, 0.5])
def test_the_speed_bound_inverts_s_p(separation: float) -> None:
    model = SeparationModel()
    u, k, tj = 0.4, 0.15, 0.002
    sigma = max_speed_fraction(separation, u, k, tj, model)
    assert 0.0 <= sigma <= 1.0
    s_p = protective_distance_m(sigma * u, sigma * k + tj, model)
    if 0.0 < sigma < 1.0:
        assert s_p == pytest.approx(separation, abs=1e-9)
    else:
        assert s_p <= separation + 1e-9 or sigma == 0.0


def test_too_close_stops_and_moving_away_never_limits() -> None:
    model = SeparationModel()
    assert max_speed_fraction(0.05, 0.4, 0.1, 0.002, model) == 0.0
    assert max_speed_fraction(0.05, -0.4, 0.1, 0.002, model) == 1.0
    assert not violated(0.05, 0.3, 0.0, model)  # at rest: no violation
    assert violated(0.05, 0.3, 0.2, model)
