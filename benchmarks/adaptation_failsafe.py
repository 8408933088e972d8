"""Fail safe when perception is gone (issue 11): time to rest after ``kill -9`` of perception.

A real zenoh router, the sim and the adaptation service (in this process, on their own
sessions) and perception as its own process (``kobo perception serve``). A person rests
their wrist far from the robot's refill motion and streams at 150 Hz; the robot executes
the learned F->E / E->F refills by name. Each trial:

1. wait until the robot moves (TCP speed > 5 cm/s);
2. ``kill -9`` perception (its liveliness token goes only at the zenoh lease; the predictions
   stop at once);
3. measure until the adaptation reports a safety reason, and until the robot is at rest
   (TCP speed < 5 mm/s, from the sim's joint states) -- target: at rest within 1 s;
4. start perception again and measure until the robot moves on.

Baseline in the same run: the same trials with the fail safe off (``person_timeout_s``
tiny: a streaming person is never "seen"), where the robot keeps moving.

    .venv/bin/python benchmarks/adaptation_failsafe.py [--quick] [--trials N] [--json]
"""

from __future__ import annotations

import argparse
import collections
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from kobo.bench.report import Report
from kobo.common import messages as m
from kobo.common.logs import configure_logging
from kobo.common.testing import client_bus, in_process_router, running, wait_alive
from kobo.services.adaptation.config import AdaptationConfig
from kobo.services.adaptation.service import AdaptationService
from kobo.services.sim.config import SimConfig
from kobo.services.sim.service import SimService

TARGET_S = 1.0
MOVING_M_S = 0.05
REST_M_S = 0.005
WINDOW_S = 0.1  # sim time over which the TCP speed is measured


class Probe:
    """The robot's TCP speed and the adaptation's safety reason, as seen on the bus.

    The speed is the TCP's displacement over the last ``WINDOW_S`` of sim time: from two
    consecutive states (5 ms apart, wall-stamped) a sim tick that stalls under load reads as
    a robot at rest.
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.speed = 0.0
        self.safety = ""
        self._recent: collections.deque[tuple[float, np.ndarray]] = collections.deque()

    def on_state(self, state: m.JointState, _key: str) -> None:
        p = np.asarray(state.ee_position_m)
        t = state.sim_time_s
        with self.lock:
            if self._recent and t < self._recent[-1][0]:
                self._recent.clear()  # the sim was reset
            self._recent.append((t, p))
            while len(self._recent) > 2 and t - self._recent[1][0] >= WINDOW_S:
                self._recent.popleft()
            t0, p0 = self._recent[0]
            if t - t0 >= 0.5 * WINDOW_S:
                self.speed = float(np.linalg.norm(p - p0) / (t - t0))

    def on_adapted(self, msg: m.AdaptedTrajectory, _key: str) -> None:
        with self.lock:
            self.safety = msg.safety


def _perception(endpoint: str, state_dir: str) -> subprocess.Popen[bytes]:
    exe = Path(sys.executable).with_name("kobo")
    return subprocess.Popen(
        [str(exe), "perception", "serve", "--connect", endpoint, "--set", f"state_dir={state_dir}",
         "--log-level", "warning"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip


def _until(predicate, timeout_s: float) -> float | None:  # type: ignore[no-untyped-def]
    start = time.monotonic()
    while time.monotonic() - start < timeout_s:
        if predicate():
            return time.monotonic() - start
        time.sleep(0.005)
    return None


def trial_set(trials: int, fail_safe: bool) -> list[dict[str, float | None]]:
    config = AdaptationConfig(mode="combined", person_timeout_s=1.0 if fail_safe else 1e-6)
    out: list[dict[str, float | None]] = []
    with tempfile.TemporaryDirectory() as tmp, in_process_router() as endpoint:
        sim, adaptation = SimService(SimConfig()), AdaptationService(config)
        with running(sim, endpoint), running(adaptation, endpoint), client_bus(endpoint) as bus:
            probe = Probe()
            bus.subscribe(bus.keys.sim_joint_state, probe.on_state)
            bus.subscribe(bus.keys.adapted_trajectory, probe.on_adapted)
            stop = threading.Event()

            def stream() -> None:
                k = 0
                while not stop.is_set():
                    pose = m.WristPose(subject="alice", stamp_s=time.time(),
                                       position_m=(1.0, -0.3, 0.1), seq=k)  # fmt: skip
                    bus.publish(bus.keys.wrist("alice"), pose)
                    k += 1
                    stop.wait(1.0 / 150.0)

            streamer = threading.Thread(target=stream, daemon=True)
            streamer.start()
            perception = _perception(endpoint, tmp)
            assert wait_alive(bus, "perception", 20.0), "perception did not come up"
            plan_id = 0
            try:
                for _ in range(trials):
                    plan_id += 1
                    skill = "F->E" if plan_id % 2 else "E->F"
                    bus.publish(bus.keys.adaptation_plan, m.RobotTrajectory(
                        source="bench", space="task", times_s=m.NDArray.of(np.zeros(1)),
                        positions=m.NDArray.of(np.zeros((1, 3))), plan_id=plan_id, skill=skill,
                    ))  # fmt: skip
                    if _until(lambda: probe.speed > MOVING_M_S, 20.0) is None:
                        continue
                    time.sleep(0.3)  # well under way
                    killed = time.monotonic()
                    os.kill(perception.pid, signal.SIGKILL)
                    perception.wait()
                    reason = _until(lambda: probe.safety != "", 5.0)
                    rest = _until(lambda: probe.speed < REST_M_S, 5.0)
                    perception = _perception(endpoint, tmp)
                    restarted = time.monotonic()
                    moving = _until(lambda: probe.safety == "" and probe.speed > MOVING_M_S, 30.0)
                    del killed, restarted
                    out.append(
                        {"reason_s": reason, "rest_s": rest, "moves_on_after_restart_s": moving}
                    )
                    _until(lambda: False, 0.5)
            finally:
                stop.set()
                perception.kill()
                perception.wait()
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="one trial (run_all passes it)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.quick:
        args.trials = 1
    report = Report("adaptation_failsafe", json_output=args.json)
    configure_logging("console", "warning")  # stderr: stdout is the report's
    with_safe = trial_set(args.trials, fail_safe=True)
    baseline = trial_set(max(args.trials // 2, 1), fail_safe=False)
    report.figure("fail_safe", with_safe)
    report.figure("baseline_no_fail_safe", baseline)
    report.out("time from kill -9 of perception to the robot at rest:")
    for r in with_safe:
        report.out(
            f"  reason after {_s(r['reason_s'])}, at rest after {_s(r['rest_s'])}, "
            f"moves again {_s(r['moves_on_after_restart_s'])} after the restart"
        )
    report.out("baseline, fail safe off (the robot moves on until its motion ends):")
    for r in baseline:
        report.out(f"  at rest after {_s(r['rest_s'])}")
    rests = [r["rest_s"] for r in with_safe]
    worst = max((r if r is not None else math.inf for r in rests), default=math.inf)
    resumed = sum(r["moves_on_after_restart_s"] is not None for r in with_safe)
    report.target("worst time to rest", worst, "<=", TARGET_S, "s", "issue 11")
    report.target("trials that moved on after perception came back", resumed, "==", len(rests))
    return report.finish()


def _s(value: float | None) -> str:
    return "never" if value is None else f"{value:.3f} s"


if __name__ == "__main__":
    raise SystemExit(main())
