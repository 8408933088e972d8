"""Typed configuration of the Rerun bridge (``[bridge]`` table of a Kobo config file).

Rates are upper bounds on how often a stream is written to the recording, in messages per
second of the stream's own clock (``sim_time_s`` for joint state, ``stamp_s`` otherwise);
``0`` keeps every message. Lengths count samples.
"""

from __future__ import annotations

from typing import Annotated

import msgspec

from kobo.common.config import Config

__all__ = ["VIEW_RATES", "BridgeConfig", "MappingConfig"]

RateHz = Annotated[float, msgspec.Meta(ge=0.0, le=10_000.0)]
Port = Annotated[int, msgspec.Meta(ge=1, le=65535)]


class MappingConfig(Config, frozen=True, kw_only=True):
    """How messages become Rerun entities (see :mod:`kobo.services.bridge.mapping`)."""

    joint_state_rate_hz: RateHz = 50.0  # q<i> scalars + ee point; the sim publishes >= 100 Hz
    wrist_rate_hz: RateHz = 0.0  # wrist points: every sample (150 Hz per subject)
    trail_length: Annotated[int, msgspec.Meta(ge=2, le=100_000)] = 150  # 1 s at 150 Hz
    trail_rate_hz: RateHz = 15.0  # re-log the trail strip at most this often
    ee_path_length: Annotated[int, msgspec.Meta(ge=2, le=100_000)] = 500  # 10 s at 50 Hz
    belief_rate_hz: RateHz = 30.0  # goal belief scalars per subject
    activation_rate_hz: RateHz = 30.0  # skill responsibilities per subject
    prediction_rate_hz: RateHz = 10.0  # predicted particles (M x S points each)
    max_prediction_points: Annotated[int, msgspec.Meta(ge=1)] = 2000  # subsample beyond this
    goal_sigma: Annotated[float, msgspec.Meta(gt=0.0)] = 2.0  # ellipsoid half-axes in std devs
    command_text_rate_hz: RateHz = 2.0  # sim/command text lines of repeated commands
    max_subjects: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 64  # least recent forgotten
    robot_links: bool = True  # the Panda's capsules posed by forward kinematics
    links_rate_hz: RateHz = 15.0  # robot link capsules (sim time)
    arm_rate_hz: RateHz = 15.0  # a person's arm capsules, when shoulder/elbow are given


# The live view's rates ("view rates"): what the web viewer is sent when the bridge also
# records -- the recording keeps `mapping`'s full rates. A software-rendered browser (no
# GPU, 2 cores) ingests only a few chunks per drawn frame, so the live stream is kept to
# about a fifth of the rows (wrist 150 -> 30 Hz, joint states 200 -> 25 Hz, beliefs and
# skill activations 10 Hz, predictions 5 Hz of <= 500 particles, trails 5 Hz, capsules
# 10 Hz); benchmarks/bridge_viewer_lag.py measures both ("batched" vs "full-rate live").
VIEW_RATES = MappingConfig(
    wrist_rate_hz=30.0,
    joint_state_rate_hz=25.0,
    belief_rate_hz=10.0,
    activation_rate_hz=10.0,
    prediction_rate_hz=5.0,
    max_prediction_points=500,
    trail_rate_hz=5.0,
    links_rate_hz=10.0,
    arm_rate_hz=10.0,
)


class BridgeConfig(Config, frozen=True, kw_only=True):
    """Where the bridge writes and serves."""

    record_path: str = ""  # .rrd to write ("" = no file)
    serve: bool = False  # host a live web viewer on 127.0.0.1
    bind: str = "127.0.0.1"  # address of the spawned viewer's web and gRPC servers
    web_port: Port = 9090  # HTTP port of the web viewer
    grpc_port: Port = 9876  # gRPC proxy port the SDK streams to
    # What the viewer's gRPC proxy keeps for late viewers, oldest dropped first: its memory
    # bound (measured at view rates it grows ~18 MiB a minute: ~15 min of history).
    server_memory_limit: str = "256MiB"
    newest_first: bool = True  # a late viewer gets the present first, then the history
    viewer_pid_file: str = ""  # the spawned viewer's pid, for `kobo down` and restarts
    compact_on_close: bool = True  # `rerun rrd optimize` the recording when it is closed
    # All of a stop -- the last flush, the viewer's stop and the compaction -- within this,
    # inside the bridge's stop grace (25 s under kobo up, SIGKILL after it): the compaction
    # gets what is left, at most compact_timeout_s. One that would not finish is given up
    # and the complete, uncompacted recording kept (`kobo compact FILE` compacts it later).
    stop_budget_s: Annotated[float, msgspec.Meta(gt=0.0)] = 20.0
    compact_timeout_s: Annotated[float, msgspec.Meta(gt=0.0)] = 15.0
    blueprint: bool = True  # ship Kobo's layout (False: Rerun's automatic grid)
    # The blueprint's plots show this many seconds back from the time cursor.
    plot_window_s: Annotated[float, msgspec.Meta(gt=0.0, le=86_400.0)] = 30.0
    view_3d: bool = True  # the blueprint's 3D view (False: plots and logs only)
    application_id: str = "kobo"
    queue_size: Annotated[int, msgspec.Meta(ge=1)] = 20_000  # FIFO between zenoh and Rerun
    flush_timeout_s: Annotated[float, msgspec.Meta(gt=0.0)] = 20.0  # at close
    viewer_start_timeout_s: Annotated[float, msgspec.Meta(gt=0.0)] = 15.0
    stats_period_s: Annotated[float, msgspec.Meta(gt=0.0)] = 1.0  # bridge/* counters
    # Rows are gathered per entity and sent as columns this often (0: one log call per row).
    batch_period_s: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 0.2
    mapping: MappingConfig = MappingConfig()
    # The live viewer's own rates (serve): a second stream to the viewer, decimated with
    # `live_mapping`, while the file keeps `mapping` (view_rates=false: one stream, the
    # file's rates, to both).
    view_rates: bool = True
    live_mapping: MappingConfig = VIEW_RATES
    # How often the viewer's own stream is sent (a chunk per entity each time; the web
    # viewer ingests about 10 ms of chunks per frame it draws). 0.5 s halves the chunks,
    # but on the loaded 2-core machine the benchmark's runs did not separate it from 0.2 s
    # (the browser's software rasteriser, starved of CPU, sets the lag there), and with a
    # GPU it only adds latency: 0.2 s.
    live_batch_period_s: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 0.2
