"""Topics: declared once (key, type, delivery), health tokens outside the data wildcard."""

from __future__ import annotations

import pytest
import zenoh

from kobo.common import messages as m
from kobo.common.keys import COMMAND, EVENT, STREAM, TOPICS, Keys, subject_of


def test_the_keys_other_tools_rely_on() -> None:
    keys = Keys()
    assert keys.wrist("alice").key == "kobo/lab/mocap/alice/wrist"
    assert keys.sim_joint_state.key == "kobo/lab/sim/joint_state"
    assert keys.sim_command.key == "kobo/lab/sim/command"
    assert keys.sim_status.key == "kobo/lab/sim/status"
    assert keys.alive("sim") == "kobo/lab/@alive/sim"
    assert subject_of(keys.belief("bob").key) == "bob"


def test_each_topic_carries_its_declared_type_and_delivery() -> None:
    keys = Keys()
    assert keys.wrist("alice").message_type is m.WristPose
    assert keys.wrist_any.delivery == STREAM
    assert keys.sim_command.message_type == m.SimCommand
    assert keys.sim_command.delivery == COMMAND
    assert keys.learner_input.delivery == EVENT
    assert keys.wrist("alice").with_delivery(EVENT).delivery == EVENT
    assert keys.wrist("alice").delivery == STREAM  # the override is a copy


def test_every_key_is_declared_once() -> None:
    paths = [spec.path for spec in TOPICS]
    assert len(paths) == len(set(paths))


def test_health_tokens_do_not_match_the_data_wildcard() -> None:
    keys = Keys("cell2")
    everything = zenoh.KeyExpr(keys.everything.key)
    assert everything.intersects(zenoh.KeyExpr(keys.wrist("alice").key))
    assert not everything.intersects(zenoh.KeyExpr(keys.alive("sim")))


@pytest.mark.parametrize("bad", ["", "a/b", "*", "x y", "@alive", "a" * 65, "-x", "é"])
def test_chunks_are_validated(bad: str) -> None:
    with pytest.raises(ValueError, match="1-64 characters"):
        Keys().wrist(bad)
