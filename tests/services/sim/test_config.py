from __future__ import annotations

import numpy as np
import pytest

from kobo.common.config import ConfigError, load_config
from kobo.common.panda.limits import PANDA_LIMITS
from kobo.services.sim.config import SimConfig


def test_defaults_are_frankas_limits_at_1khz_and_200hz() -> None:
    config = SimConfig()
    assert config.physics_dt_s == 0.001 and config.publish_rate_hz == 200.0
    limits = config.limits.joint_limits()
    np.testing.assert_array_equal(limits.v_max, PANDA_LIMITS.v_max)
    np.testing.assert_array_equal(limits.j_max, PANDA_LIMITS.j_max)


def test_overrides_reach_nested_fields() -> None:
    config = load_config(SimConfig, overrides=["limits.velocity_scale=0.5", "ik_damping=0.1"])
    np.testing.assert_allclose(config.limits.joint_limits().v_max, PANDA_LIMITS.v_max * 0.5)
    assert config.ik_damping == 0.1


@pytest.mark.parametrize(
    "override",
    ["publish_rate_hz=50", "limits.velocity_scale=1.5", "physics_dt_s=0", "no_such_field=1"],
)
def test_bad_values_are_one_line_config_errors(override: str) -> None:
    with pytest.raises(ConfigError) as info:
        load_config(SimConfig, overrides=[override])
    assert "\n" not in str(info.value)
