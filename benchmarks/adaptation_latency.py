"""End-to-end latency: wrist pose in -> adapted plan to the robot, through a real router.

A ``kobo router`` process, the perception and the adaptation service in one of two layouts,
and this process as the outside world: it publishes a 150 Hz wrist stream of a person next
to the robot's plan (``stamp_s`` = wall time of publication) and subscribes to what comes
back. Layouts, measured in the same run in alternating blocks of the same length
(``--rounds``, 2 by default: separate, colocated, colocated, separate), each on a fresh
stack, so that the shared machine's drift during the run falls on both alike (with one block
each, which layout won flipped between repeated runs on the same code). Each block is the
whole workload from its start (the plan goes back and forth past the person with an 8 s
period): shorter blocks would measure another part of it, not the same one more often:

- ``separate``: ``kobo perception serve`` and ``kobo adaptation serve``, two processes (the
  baseline: as ``kobo up`` runs them by default);
- ``colocated``: ``kobo colocate perception adaptation``, one process, one session, a thread
  each (``kobo up --colocate perception,adaptation``): the prediction reaches the
  adaptation through zenoh's session-local path.

Perception predicts at ``prediction_rate_hz``; the adaptation replans as soon as a
prediction arrives and publishes the TaskTrajectory to ``sim/command`` (what the robot
executes), then the AdaptedTrajectory carrying the stamp of the newest prediction it used
(= the wrist sample that prediction was rolled from), the command's ``command_id`` and the
plan's predicted clearance, which is computed between the two. Latency = arrival here of the
command of the first AdaptedTrajectory carrying a prediction, minus that stamp: the plan as
it reaches the robot. Its parts (all clocks are this machine's):

- ``perceive``: the prediction's arrival here minus the wrist stamp (wrist transport,
  perception's update and roll-out, prediction transport);
- ``wake``: the replan's start (``AdaptedTrajectory.stamp_s``) minus the prediction's
  arrival here (the adaptation's queueing and wake-up, the GIL);
- ``solve``: the replan itself (``solve_time_ms``, the adaptation's own measurement);
  ``cpu``: the replan's CPU time (``cpu_time_ms``): solve minus cpu is time spent waiting
  for a core or the GIL;
- ``deliver``: the command's arrival here minus the replan's end (encoding, transport);
- ``report``: the AdaptedTrajectory's arrival here minus the wrist stamp (the latency as
  measured before stop 19, which now includes the predicted clearance: a figure for
  people, not for the robot).

Warm-up: the plans that react to wrist samples of the first ``--warmup-s`` (0.5 s) after
the plan was sent are left out of the figures and reported apart (``warmup``: their count
and worst latency). They are the start of a motion and of a person, not the reaction to
one: perception persists the new subject's first goal (fsync) before it announces it, and
the adaptation fits the new plan and builds its link model (about 10 ms), which took the
first one or two reactions of every block to 25-70 ms. In the first 0.5 s the plan is
within 4 % of its start, far from the person, so no heavy replan of the workload is left
out.

Target: p99 <= 15 ms in the colocated layout, and no worse than the separate one.

    .venv/bin/python benchmarks/adaptation_latency.py [--quick] [--rounds R] [--json]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from kobo.common import messages as m
from kobo.common.bus import Bus, BusConfig, open_session
from kobo.common.config import write_config
from kobo.common.net import free_endpoint
from kobo.common.testing import client_bus, wait_alive, wait_for_subscriber
from kobo.services.adaptation.config import AdaptationConfig, AdapterConfig
from kobo.services.perception.config import PerceptionServiceConfig

TARGET_P99_MS = 15.0
START = np.array([0.30, 0.55, 0.10])
GOAL = np.array([0.50, -0.25, 0.10])
KOBO = str(Path(sys.executable).with_name("kobo"))
LAYOUTS = ("separate", "colocated")


def _plan(plan_id: int, duration_s: float) -> m.RobotTrajectory:
    # A slow back-and-forth so the plan stays active for the whole measurement.
    times = np.linspace(0.0, duration_s, 200)
    s = 0.5 - 0.5 * np.cos(2.0 * np.pi * times / 8.0)
    positions = START + np.outer(s, GOAL - START)
    return m.RobotTrajectory(
        source="bench",
        space="task",
        times_s=m.NDArray.of(times),
        positions=m.NDArray.of(positions),
        plan_id=plan_id,
    )


@contextlib.contextmanager
def _processes(commands: list[list[str]]) -> Iterator[None]:
    procs = [subprocess.Popen(c) for c in commands]
    try:
        yield
    finally:
        for proc in reversed(procs):
            proc.terminate()
        for proc in reversed(procs):
            try:
                proc.wait(timeout=15.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@contextlib.contextmanager
def _stack(
    layout: str, state_dir: Path, duration_s: float, solver: str = "convex"
) -> Iterator[str]:
    """Router + services in ``layout``; yields the router's endpoint once all are alive."""
    endpoint = free_endpoint()
    perception = write_config(
        state_dir / "perception.toml",
        PerceptionServiceConfig(state_dir=str(state_dir / "perception"), prediction_rate_hz=10.0),
        "perception",
    )
    adaptation = write_config(
        state_dir / "adaptation.toml",
        AdaptationConfig(
            mode="spatial",
            replan_rate_hz=20.0,
            replan_on_prediction=True,
            unnamed_plans="fit",  # the slow back-and-forth below, not a learned skill
            adapter=AdapterConfig(solver=solver),  # type: ignore[arg-type]
        ),
        "adaptation",
    )
    flags = ["--connect", endpoint, "--log-level", "warning"]
    if layout == "separate":
        services = [
            [KOBO, "perception", "serve", *flags, "--config", str(perception)],
            [KOBO, "adaptation", "serve", *flags, "--config", str(adaptation)],
        ]
    else:
        configs = ["--config", f"perception={perception}", "--config", f"adaptation={adaptation}"]
        services = [[KOBO, "colocate", "perception", "adaptation", *flags, *configs]]
    router = [KOBO, "router", "--listen", endpoint, "--log-format", "json"]
    with _processes([router]), _processes(services):
        # the router process may take a few seconds to start on a loaded machine
        with open_session(BusConfig(connect=(endpoint,), connect_timeout_s=60.0)) as session:
            bus = Bus(session, service="bench-watch")
            for name in ("perception", "adaptation"):
                if not wait_alive(bus, name, timeout_s=60.0):
                    raise RuntimeError(f"{name} did not come up ({layout})")
            bus.close()
        yield endpoint


def measure(
    layout: str, seconds: float, solver: str = "convex", warmup_s: float = 0.5
) -> dict[str, np.ndarray]:
    """Per reacting plan after the warm-up: latency and its parts (ms); ``warmup``: the
    latencies (ms) of the plans reacting to the first ``warmup_s`` of wrist samples."""
    lock = threading.Lock()
    arrivals: dict[float, float] = {}  # prediction stamp -> its arrival here
    commands: dict[int, float] = {}  # command_id -> the TaskTrajectory's arrival here
    reactions: list[tuple[m.AdaptedTrajectory, float]] = []  # with their arrival here
    seen: set[float] = set()

    def on_prediction(msg: m.HumanPrediction, _key: str) -> None:
        with lock:
            arrivals.setdefault(msg.stamp_s, time.time())

    def on_command(msg: m.SimCommand, _key: str) -> None:
        if isinstance(msg, m.TaskTrajectory):
            with lock:
                commands.setdefault(msg.command_id, time.time())

    def on_adapted(msg: m.AdaptedTrajectory, _key: str) -> None:
        arrived = time.time()
        stamp = msg.prediction_stamp_s
        # The first plan that carries a prediction is the one that reacted to it.
        with lock:
            if stamp > 0.0 and stamp not in seen and stamp in arrivals:
                seen.add(stamp)
                reactions.append((msg, arrived))

    with (
        tempfile.TemporaryDirectory() as state_dir,
        _stack(layout, Path(state_dir), seconds, solver) as endpoint,
        client_bus(endpoint, service="bench-outside") as bus,
    ):
        bus.subscribe(bus.keys.prediction_any, on_prediction)
        bus.subscribe(bus.keys.adapted_trajectory, on_adapted)
        bus.subscribe(bus.keys.sim_command, on_command)
        wait_for_subscriber(bus, bus.keys.wrist("alice"))
        wait_for_subscriber(bus, bus.keys.adaptation_plan)
        plan_sent_s = time.time()  # read only once the run is over
        bus.publish(bus.keys.adaptation_plan, _plan(1, seconds + 30.0))
        rng = np.random.default_rng(0)
        wrist = START + 0.4 * (GOAL - START) + np.array([0.0, 0.1, 0.05])
        period = 1.0 / 150.0
        next_t = time.perf_counter()
        end = next_t + seconds
        seq = 0
        while next_t < end:
            x = wrist + 0.005 * rng.normal(size=3)
            bus.publish(
                bus.keys.wrist("alice"),
                m.WristPose(
                    subject="alice",
                    stamp_s=time.time(),
                    position_m=(float(x[0]), float(x[1]), float(x[2])),
                    seq=seq,
                ),
            )
            seq += 1
            next_t += period
            # Pacing the injected stream at 150 Hz (not synchronisation).
            time.sleep(max(next_t - time.perf_counter(), 0.0))
    rows: list[tuple[float, ...]] = []
    warmup: list[float] = []
    unmatched = 0
    with lock:
        for msg, arrived in reactions:
            stamp = msg.prediction_stamp_s
            commanded = commands.get(msg.command_id)
            if commanded is None:  # its command never arrived here: counted, not timed
                unmatched += 1
                continue
            if stamp < plan_sent_s + warmup_s:
                warmup.append((commanded - stamp) * 1e3)
                continue
            predicted = arrivals[stamp]
            rows.append(
                (
                    (commanded - stamp) * 1e3,
                    (predicted - stamp) * 1e3,
                    (msg.stamp_s - predicted) * 1e3,
                    msg.solve_time_ms,
                    msg.cpu_time_ms,
                    (commanded - msg.stamp_s) * 1e3 - msg.solve_time_ms,
                    (arrived - stamp) * 1e3,
                )
            )
    table = np.asarray(rows).reshape(-1, 7)
    names = ("latency", "perceive", "wake", "solve", "cpu", "deliver", "report")
    parts = {name: table[:, i] for i, name in enumerate(names)}
    parts["warmup"] = np.asarray(warmup)
    parts["unmatched"] = np.asarray([unmatched])
    return parts


def summary(parts: dict[str, np.ndarray]) -> dict[str, Any]:
    lat = parts["latency"]
    if lat.size == 0:
        return {"plans": 0}
    warmup = parts["warmup"]
    out: dict[str, Any] = {
        "plans": int(lat.size),
        "commands_not_seen": int(parts["unmatched"].sum()),
        "warmup": {
            "plans": int(warmup.size),
            "max_ms": float(warmup.max()) if warmup.size else math.nan,
        },
    }
    for name, values in parts.items():
        if name in ("warmup", "unmatched"):
            continue
        p50, p95, p99 = np.percentile(values, [50, 95, 99])
        out[name] = {"p50_ms": p50, "p95_ms": p95, "p99_ms": p99, "max_ms": float(values.max())}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="8 s blocks instead of 30 s")
    parser.add_argument("--seconds", type=float, default=None, help="seconds per block")
    parser.add_argument(
        "--rounds",
        type=int,
        default=2,
        help="blocks per layout, the layouts alternating (ABBA...), so that the machine's "
        "drift during the run falls on both alike",
    )
    parser.add_argument(
        "--warmup-s",
        type=float,
        default=0.5,
        help="seconds of wrist samples after the plan is sent whose reactions are reported "
        "apart (the motion's start), not in the figures",
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--layout", choices=LAYOUTS, action="append", help="only these layouts")
    parser.add_argument(
        "--solver",
        choices=("convex", "vectorised", "reference"),
        default="convex",
        help="the adapter's eq. 3.1 solver (vectorised: SLSQP, the solver before the convex "
        "one; reference: the code before issue 10/12's speed-ups)",
    )
    args = parser.parse_args()
    seconds = args.seconds or (8.0 if args.quick else 30.0)
    if args.rounds < 1:
        parser.error(f"--rounds must be >= 1, got {args.rounds}")
    if not 0.0 <= args.warmup_s < seconds:
        parser.error(f"--warmup-s must be in [0, {seconds:g}) (the block), got {args.warmup_s}")
    layouts = tuple(args.layout or LAYOUTS)
    blocks: dict[str, list[dict[str, np.ndarray]]] = {layout: [] for layout in layouts}
    for round_ in range(args.rounds):
        for layout in layouts if round_ % 2 == 0 else layouts[::-1]:
            blocks[layout].append(measure(layout, seconds, args.solver, args.warmup_s))
    results = {
        layout: summary({k: np.concatenate([b[k] for b in parts]) for k in parts[0]})
        for layout, parts in blocks.items()
    }
    # Each block's own p99, in run order: the spread within a layout beside the difference
    # between layouts (the check is on the pooled figures).
    for layout, parts in blocks.items():
        if results[layout].get("plans"):
            results[layout]["block_p99_ms"] = [
                float(np.percentile(b["latency"], 99)) if b["latency"].size else math.nan
                for b in parts
            ]
    colocated = results.get("colocated", {})
    separate = results.get("separate", {})
    passed = bool(
        colocated.get("plans")
        and colocated["latency"]["p99_ms"] <= TARGET_P99_MS
        and (
            not separate.get("plans")
            or colocated["latency"]["p99_ms"] <= separate["latency"]["p99_ms"]
        )
    )
    if args.json:
        print(
            json.dumps(
                {
                    "benchmark": "adaptation_latency",
                    "seconds_per_block": seconds,
                    "rounds": args.rounds,
                    "solver": args.solver,
                    "warmup_s": args.warmup_s,
                    "target": {"colocated_p99_ms": TARGET_P99_MS, "no_worse_than": "separate"},
                    "layouts": results,
                    "pass": passed,
                }
            )
        )
        return
    print(
        f"wrist pose -> adapted plan, seen from outside through a router process, 150 Hz "
        f"stream, predictions at 10 Hz, {args.rounds} alternating blocks of {seconds:.0f} s "
        f"per layout"
    )
    header = f"{'layout':<11}{'plans':>6}{'p50 ms':>9}{'p95 ms':>9}{'p99 ms':>9}{'max ms':>9}"
    print(header + "   p50 / p99 ms of: perceive     wake    solve      cpu  deliver   report")
    for layout, r in results.items():
        if not r.get("plans"):
            print(f"{layout:<11}  (no adapted plan carried a prediction stamp)")
            continue
        lat = r["latency"]
        parts = "  ".join(
            f"{r[p]['p50_ms']:>4.1f}/{r[p]['p99_ms']:<5.1f}"
            for p in ("perceive", "wake", "solve", "cpu", "deliver", "report")
        )
        print(
            f"{layout:<11}{r['plans']:>6}{lat['p50_ms']:>9.2f}{lat['p95_ms']:>9.2f}"
            f"{lat['p99_ms']:>9.2f}{lat['max_ms']:>9.2f}            {parts}"
        )
    warm = "; ".join(
        f"{layout} {r['warmup']['plans']} plans, worst {r['warmup']['max_ms']:.1f} ms"
        for layout, r in results.items()
        if r.get("plans")
    )
    print(f"warm-up (the first {args.warmup_s:g} s of each block, not in the figures): {warm}")
    spread = "; ".join(
        f"{layout} " + ", ".join(f"{x:.2f}" for x in r["block_p99_ms"])
        for layout, r in results.items()
        if r.get("plans")
    )
    print(f"p99 of each block, in run order (ms): {spread}")
    for layout, r in results.items():
        if r.get("commands_not_seen"):
            print(f"{layout}: {r['commands_not_seen']} plans whose command never came here")
    print(
        f"target: colocated p99 <= {TARGET_P99_MS:.0f} ms and no worse than separate: "
        f"{'PASS' if passed else 'FAIL'}"
    )


if __name__ == "__main__":
    main()
