"""Key expressions: one builder, health tokens outside the data wildcard."""

from __future__ import annotations

import pytest
import zenoh

from kobo.common.keys import Keys, subject_of


def test_the_keys_other_tools_rely_on() -> None:
    keys = Keys()
    assert keys.wrist("alice") == "kobo/lab/mocap/alice/wrist"
    assert keys.sim_joint_state == "kobo/lab/sim/joint_state"
    assert keys.sim_command == "kobo/lab/sim/command"
    assert keys.alive("sim") == "kobo/lab/@alive/sim"
    assert subject_of(keys.belief("bob")) == "bob"


def test_health_tokens_do_not_match_the_data_wildcard() -> None:
    keys = Keys("cell2")
    everything = zenoh.KeyExpr(keys.everything)
    assert everything.intersects(zenoh.KeyExpr(keys.wrist("alice")))
    assert not everything.intersects(zenoh.KeyExpr(keys.alive("sim")))


@pytest.mark.parametrize("bad", ["", "a/b", "*", "x y", "@alive"])
def test_chunks_are_validated(bad: str) -> None:
    with pytest.raises(ValueError, match="key chunk"):
        Keys().wrist(bad)
