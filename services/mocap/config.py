"""Typed configuration of the mocap injector (``kobo inject``; TOML table ``[inject]``)."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from kobo.common.config import Config

__all__ = ["InjectConfig"]

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]


class InjectConfig(Config, frozen=True, kw_only=True):
    """How one subject's wrist stream is replayed onto the bus."""

    subject: str = "alice"  # key chunk of kobo/<cell>/mocap/<subject>/wrist
    speed: Positive = 1.0  # replay speed relative to the stream's own time
    loop: bool = False  # repeat the stream instead of ending with it
    max_lag_s: NonNegative = 0.5  # further behind than this, give up catching up (rebase)
    catchup_factor: Annotated[float, msgspec.Meta(gt=1.0)] = 2.0  # max rate while catching up
    wait_subscriber_s: NonNegative = 1.0  # wait this long for a listener before streaming
    block_on_congestion: bool = False  # True: block the pacer instead of dropping samples
    # built-in scenarios (kobo inject --scenario ...)
    scenario: Literal["", "salad", "pickplace"] = ""  # "" = replay a file
    seed: int = 0
    duration_s: NonNegative = 0.0  # scenario length; 0 = endless
    noise_std_m: NonNegative = 0.01  # marker noise std per axis
