"""End-to-end latency: wrist pose in -> adapted command at the sim, through a real router.

A zenoh router in this process, the perception and the adaptation service as separate
processes (``kobo perception serve`` / ``kobo adaptation serve``, clients of the router, as
deployed; ``--in-process`` runs them on threads of this process instead, where they share
one GIL with the stream publisher) and a stand-in for the sim that subscribes to the
command key. A 150 Hz wrist stream of a person next to the robot's plan is published with
``stamp_s`` = wall time of publication; perception predicts at ``prediction_rate_hz``; the
adaptation replans and publishes the TaskTrajectory to ``sim/command`` and then the
AdaptedTrajectory carrying the stamp of the newest prediction used (= the wrist sample it
was rolled from). Latency = arrival of the first AdaptedTrajectory carrying a prediction
at the sim-side subscriber (it comes after the command it describes) minus the stamp of
the wrist sample the prediction was rolled from.

Side by side: replanning as soon as a prediction arrives (the default) and the baseline of
a fixed 20 Hz replan timer. Target: p99 <= 15 ms.

    .venv/bin/python benchmarks/adaptation_latency.py [--quick]
"""

from __future__ import annotations

import argparse
import contextlib
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from kobo.common import messages as m
from kobo.common.config import write_config
from kobo.common.testing import (
    client_bus,
    in_process_router,
    running,
    wait_alive,
    wait_for_subscriber,
)
from kobo.services.adaptation.config import AdaptationConfig
from kobo.services.adaptation.service import AdaptationService
from kobo.services.perception.config import PerceptionServiceConfig
from kobo.services.perception.service import PerceptionService

START = np.array([0.30, 0.55, 0.10])
GOAL = np.array([0.50, -0.25, 0.10])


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


KOBO = str(Path(sys.executable).with_name("kobo"))


@contextlib.contextmanager
def _services_as_processes(endpoint: str, state_dir: str, on_prediction: bool) -> Iterator[None]:
    perception = write_config(
        Path(state_dir) / "perception.toml",
        PerceptionServiceConfig(state_dir=state_dir, prediction_rate_hz=10.0),
        "perception",
    )
    adaptation = write_config(
        Path(state_dir) / "adaptation.toml",
        AdaptationConfig(mode="spatial", replan_rate_hz=20.0, replan_on_prediction=on_prediction),
        "adaptation",
    )
    commands = [
        [KOBO, "perception", "serve", "--connect", endpoint, "--log-level", "warning",
         "--config", str(perception)],
        [KOBO, "adaptation", "serve", "--connect", endpoint, "--log-level", "warning",
         "--config", str(adaptation)],
    ]  # fmt: skip
    procs = [subprocess.Popen(c) for c in commands]
    try:
        with client_bus(endpoint, service="bench-watch") as bus:
            for name in ("perception", "adaptation"):
                if not wait_alive(bus, name, timeout_s=30.0):
                    raise RuntimeError(f"{name} service did not come up")
        yield
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            try:
                proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@contextlib.contextmanager
def _services_in_process(endpoint: str, state_dir: str, on_prediction: bool) -> Iterator[None]:
    perception = PerceptionService(
        PerceptionServiceConfig(state_dir=state_dir, prediction_rate_hz=10.0)
    )
    adaptation = AdaptationService(
        AdaptationConfig(mode="spatial", replan_rate_hz=20.0, replan_on_prediction=on_prediction)
    )
    with running(perception, endpoint), running(adaptation, endpoint):
        yield


def measure(on_prediction: bool, seconds: float, in_process: bool) -> tuple[np.ndarray, np.ndarray]:
    """Latencies (ms) of the first plan reacting to each prediction, and its solve times."""
    latencies: list[float] = []
    lock = threading.Lock()
    commands = [0]  # TaskTrajectory commands seen at the sim stand-in

    seen: set[float] = set()
    solves: list[float] = []

    def on_adapted(msg: m.AdaptedTrajectory, _key: str) -> None:
        arrived = time.time()
        # The first plan that carries a prediction is the one that reacted to it.
        if msg.prediction_stamp_s > 0.0 and msg.prediction_stamp_s not in seen:
            with lock:
                seen.add(msg.prediction_stamp_s)
                latencies.append((arrived - msg.prediction_stamp_s) * 1e3)
                solves.append(msg.solve_time_ms)

    def on_command(_msg: m.TaskTrajectory, _key: str) -> None:
        with lock:
            commands[0] += 1

    services = _services_in_process if in_process else _services_as_processes
    with (
        tempfile.TemporaryDirectory() as state_dir,
        in_process_router() as endpoint,
        services(endpoint, state_dir, on_prediction),
        client_bus(endpoint, service="sim-stand-in") as bus,
    ):
        bus.subscribe(bus.keys.adapted_trajectory, on_adapted)
        bus.subscribe(bus.keys.sim_command, on_command)
        wait_for_subscriber(bus, bus.keys.wrist("alice"))
        wait_for_subscriber(bus, bus.keys.adaptation_plan)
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
    with lock:
        return np.asarray(latencies), np.asarray(solves)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 s per variant instead of 30 s")
    parser.add_argument("--in-process", action="store_true", help="services on threads here")
    args = parser.parse_args()
    seconds = 5.0 if args.quick else 30.0
    where = "threads of one process" if args.in_process else "separate processes"
    print(
        f"wrist pose -> adapted command at the sim, 150 Hz stream, {seconds:.0f} s per "
        f"variant, services as {where}"
    )
    print(
        f"{'replanning':<22}{'plans':>7}{'p50 ms':>9}{'p95 ms':>9}{'p99 ms':>9}{'max ms':>9}"
        f"{'solve p50':>11}{'rest p50':>10}{'rest p99':>10}"
    )
    for label, on_prediction in (("on each prediction", True), ("fixed 20 Hz timer", False)):
        lat, solve = measure(on_prediction, seconds, args.in_process)
        if lat.size == 0:
            print(f"{label:<22}  (no adapted plan carried a prediction stamp)")
            continue
        p50, p95, p99 = np.percentile(lat, [50, 95, 99])
        rest = lat - solve  # perception, transport, waiting
        print(
            f"{label:<22}{lat.size:>7}{p50:>9.2f}{p95:>9.2f}{p99:>9.2f}{lat.max():>9.2f}"
            f"{np.median(solve):>11.2f}{np.median(rest):>10.2f}{np.percentile(rest, 99):>10.2f}"
        )
    print("target: p99 <= 15 ms")


if __name__ == "__main__":
    main()
