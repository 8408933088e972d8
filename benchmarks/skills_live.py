"""Live end-of-motion robot error through the real skills service (issue 9, thesis eq. 2.14).

The offline figure (``kobo skills eval --observe 1.0``, ``benchmarks/skills_coupled.py``)
conditions each held-out motion once, on all of its samples, with the phase end known.
Here the same library (learned with the same order as the offline evaluation) runs in the
real skills service behind a real zenoh router, and each held-out motion of the coupled
generator is streamed to it sample by sample (``WristPose`` on ``mocap/<subject>/wrist``,
with rests before and after so that the segmenter sees it start and stop). The service
segments it, re-conditions the response as it unfolds and publishes revisions; the figure
is the error of the *last* revision of each motion's plan (the one decided when the motion
ended), timed by the service's own estimate from the motion start the segmenter found,
against the demonstrated robot motion on the mocap clock. The first revision's error is
printed too (what a single early conditioning, the first version, gave), and the mean
error of the onset the service estimated (the response's time origin; positive: late).

Errors are joint-space RMSE in rad, pooled as the root of the mean per-motion mean square
(as the offline evaluation pools them). Target: the live end-of-motion error within
1.25 x the offline ``--observe 1.0`` figure (the live observation ends where the segmenter
sees the hand stop and starts where it sees it move, so it cannot be identical).

``--family lift`` streams ``skills_coupled.py``'s other generator (60 Hz, no calibration:
the training bounding box is the workspace). Measured there (stop 20, seeds 0-2): live end
0.209 / 0.066 / 0.071 rad against offline 0.208 / 0.064 / 0.071 (PASS, worst 1.02 x). It
failed at first (1.8 x at seed 1): this benchmark held the motion's last noisy sample still
as the rest after it, a 2-3 cm step that the segmenter read as a new motion, and the
response scored was that motion's. The rests are now the mean of the motion's first and
last 0.1 s, which alone passed (1.11 x); the segmenter's speed is now also a least-squares
slope over its window (``segment.py``), which reads white noise at rest far less.

Stop 21: the offline timing improved (``timing_smoothing_s``: offline 0.208 / 0.027 /
0.032), and the live figure then fell behind it at seed 2 (0.049, 1.52 x): that seed's
slowest skill (about 3 s with its hold) crossed the segmenter's start speed 0.5-1.1 s into
the motion, and the observation missed 7-41 % of its path. The segmenter now begins a
motion where the hand left rest (``motion_rest_speed_m_s``, ``motion_lookback_s``): live
end 0.208 / 0.028 / 0.038 (1.19 x; before both changes 0.209 / 0.066 / 0.071); reach
0.0365 / 0.0376 / 0.0305 against offline 0.0354 / 0.0377 / 0.0302 (1.03 x, was 1.065 x).

Stop 22: the phase and the timing read the smoothed path alike and the timing's arc length
counts within the dead band's steps (``kobo.services.skills.config``); offline lift 0.204 /
0.025 / 0.028, and live seed 2 fell behind again (0.0368, 1.29 x): one motion of 20, of the
slowest skill, hovered at 0.06-0.16 m/s for its first second, and the segmenter's look back
ended at a one-sample dip below the rest speed 0.78 s into it. The look back now ends at a
run of slow samples (``motion_rest_hold_s``): live 0.206 / 0.027 / 0.030 (1.06 x); reach
0.0367 / 0.0379 / 0.0287 against offline 0.0350 / 0.0385 / 0.0280 (1.05 x).

Stop 23: the gate shares one within-skill covariance (``gate_covariance``): lift seed 0's
wrong answer at full observation is gone, live 0.046 / 0.027 / 0.030 against offline 0.044
/ 0.025 / 0.028 (1.07 x; ``--set gate_covariance=component`` in the same session 0.206 /
0.027 / 0.030, 1.06 x); reach unchanged within 0.0001 rad (1.05 x).

Usage: ``.venv/bin/python benchmarks/skills_live.py [--quick] [--json] [--seeds N]
[--family lift] [--set KEY=VALUE]`` (``--set`` overrides a ``LibraryConfig`` field).
The stream is paced at ``--speed`` x real time on the mocap clock (the service replans on
the mocap clock, so the pace does not change what it decides, as long as it keeps up).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import skills_coupled as sc  # benchmarks/ is on the path when this runs as a script
from threadpoolctl import threadpool_limits

from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.config import load_config
from kobo.common.formats import Demonstration
from kobo.common.keys import EVENT
from kobo.common.logs import configure_logging
from kobo.common.testing import (
    client_bus,
    in_process_router,
    running,
    wait_for_subscriber,
    wait_until,
)
from kobo.services.skills.config import LibraryConfig, SkillsConfig
from kobo.services.skills.evaluation import _learn, _result, _score
from kobo.services.skills.library import bounding_workspace
from kobo.services.skills.service import SkillsService

SUBJECT = "p"
REST_BEFORE_S = 0.5
REST_AFTER_S = 0.8
TARGET_RATIO = 1.25


def stream(bus: Bus, path: np.ndarray, t0: float, rate_hz: float, speed: float) -> None:
    """Publish ``path`` (T, 3) sample by sample, stamps ``t0 + i / rate_hz`` (mocap clock)."""
    topic = bus.keys.wrist(SUBJECT).with_delivery(EVENT)
    start = time.monotonic()
    for i, p in enumerate(path):
        delay = start + i / (rate_hz * speed) - time.monotonic()
        if delay > 0:
            time.sleep(delay)  # pacing a stream, not synchronising
        bus.publish(
            topic,
            m.WristPose(
                subject=SUBJECT,
                stamp_s=t0 + i / rate_hz,
                position_m=(float(p[0]), float(p[1]), float(p[2])),
                seq=i,
            ),
        )


def timed_error(plan: m.RobotTrajectory, demo: Demonstration, demo_t0: float) -> float:
    """Mean square error of a published response against the demonstrated robot motion,
    both on the mocap clock; the response holds its last sample beyond its end."""
    assert demo.robot is not None
    t = plan.stamp_s + plan.times_s.to_numpy()
    q = plan.positions.to_numpy()
    at = demo_t0 + demo.times_s
    pred = np.stack([np.interp(at, t, q[:, j]) for j in range(q.shape[1])], axis=1)
    return float(np.mean((pred - demo.robot) ** 2))


def run_seed(
    seed: int, args: argparse.Namespace, router: str, config: LibraryConfig
) -> dict[str, object]:
    train, test = sc.dataset(seed, args.skills, args.per_skill, args.tests, 1.5, 0.05, args.family)
    # lift: no calibration, the training bounding box (as skills_coupled.py takes it)
    space = (
        sc.workspace()
        if args.family in sc.CALIBRATED
        else bounding_workspace([d for _, d in train])
    )
    rate_hz = sc.SAMPLE_RATE_HZ[args.family]
    ws = {SUBJECT: space}
    learned = _learn(train, config, seed, ws)  # the offline evaluation's library and order
    offline = _result(_score(learned, test, 1.0))
    lo, hi = space.lower, space.upper
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "library.kobo"
        learned.library.save(path)
        cfg = SkillsConfig(
            library_path=str(path),
            demo_log_path=str(Path(tmp) / "demos.log"),
            command_sim=False,
            default_workspace_lower_m=tuple(float(x) for x in lo),
            default_workspace_upper_m=tuple(float(x) for x in hi),
        )
        with running(SkillsService(cfg), router), client_bus(router) as bus:
            assert wait_for_subscriber(bus, bus.keys.wrist(SUBJECT))
            plans: list[m.RobotTrajectory] = []
            lock = threading.Lock()

            def on_plan(msg: m.RobotTrajectory, _key: str) -> None:
                with lock:
                    plans.append(msg)

            bus.subscribe(bus.keys.robot_trajectory, on_plan)
            done = threading.Event()
            bus.subscribe(
                bus.keys.activation(SUBJECT),
                lambda a, _k: done.set() if a.state == "done" else None,
            )
            first, last, revisions, onset_err, unanswered = [], [], [], [], 0
            clock = 1000.0
            for _label, demo in test:
                n_before = round(REST_BEFORE_S * rate_hz)
                n_after = round(REST_AFTER_S * rate_hz)
                h = demo.human
                # The hand rests where the motion starts and ends: at the mean of its
                # first and last 0.1 s, not at one noisy sample held still (6 mm of white
                # noise frozen into a step read as a new motion, the lift family).
                edge = max(round(0.1 * rate_hz), 1)
                path_m = np.concatenate(
                    [
                        np.repeat(h[:edge].mean(axis=0, keepdims=True), n_before, 0),
                        h,
                        np.repeat(h[-edge:].mean(axis=0, keepdims=True), n_after, 0),
                    ]
                )
                with lock:
                    plans.clear()
                done.clear()
                stream(bus, path_m, clock, rate_hz, args.speed)
                ended = done.wait(10.0)
                # The end decision's revision follows its "done" activation.
                wait_until(lambda: bool(plans) and plans[-1].stamp_s > 0, timeout_s=1.0)
                with lock:
                    mine = [p for p in plans if p.stamp_s >= clock]
                demo_t0 = clock + n_before / rate_hz
                clock += path_m.shape[0] / rate_hz + 5.0
                if not ended or not mine:
                    unanswered += 1
                    continue
                plan = [p for p in mine if p.plan_id == mine[-1].plan_id]
                revisions.append(len(plan))
                first.append(timed_error(plan[0], demo, demo_t0))
                last.append(timed_error(plan[-1], demo, demo_t0))
                onset_err.append(plan[-1].stamp_s - demo_t0)
    return {
        "seed": seed,
        "offline_robot_rmse": offline["robot_rmse"],
        "offline_robot_rmse_unconditioned": offline["robot_rmse_unconditioned"],
        "live_end_rmse": math.sqrt(float(np.mean(last))) if last else math.nan,
        "live_first_revision_rmse": math.sqrt(float(np.mean(first))) if first else math.nan,
        "revisions_mean": float(np.mean(revisions)) if revisions else 0.0,
        "onset_error_mean_s": float(np.mean(onset_err)) if onset_err else math.nan,
        "motions": len(test),
        "unanswered": unanswered,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--seeds", type=int, default=None)
    parser.add_argument("--seed-offset", type=int, default=0)
    parser.add_argument("--skills", type=int, default=5)
    parser.add_argument("--per-skill", type=int, default=8)
    parser.add_argument("--tests", type=int, default=None, help="held-out motions per skill")
    parser.add_argument("--speed", type=float, default=2.0, help="x real time")
    parser.add_argument(
        "--family", choices=sorted(sc.FAMILIES), default="reach", help="skills_coupled.py's"
    )
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], help="LibraryConfig key=value"
    )
    args = parser.parse_args()
    config = load_config(LibraryConfig, None, args.overrides)
    configure_logging(level="warning")
    if args.seeds is None:
        args.seeds = 1 if args.quick else 3
    if args.tests is None:
        args.tests = 2 if args.quick else 4
    with threadpool_limits(1), in_process_router() as router:
        rows = [
            run_seed(s, args, router, config)
            for s in range(args.seed_offset, args.seed_offset + args.seeds)
        ]
    ratios = [
        float(r["live_end_rmse"]) / float(r["offline_robot_rmse"])  # type: ignore[arg-type]
        for r in rows
        if r["offline_robot_rmse"]
    ]
    checks = {
        f"live end-of-motion RMSE <= {TARGET_RATIO} x offline --observe 1.0": bool(ratios)
        and max(ratios) <= TARGET_RATIO,
        "every motion answered": all(r["unanswered"] == 0 for r in rows),
    }
    out = {"rows": rows, "ratio_max": max(ratios) if ratios else math.nan, "checks": checks}
    out["pass"] = all(checks.values())
    if args.json:
        print(json.dumps(out))
    else:
        print(
            f"live skills service, coupled generator ({args.family}): {args.skills} skills, "
            f"{args.per_skill} train + {args.tests} streamed test motions per skill, "
            f"{args.speed:g}x real time"
        )
        print(
            f"{'seed':>5} {'offline 1.0':>12} {'prior':>8} {'live end':>9} {'live first':>11}"
            f" {'revisions':>10} {'onset err s':>12} {'unanswered':>11}"
        )
        for r in rows:
            print(
                f"{r['seed']:>5} {r['offline_robot_rmse']:>12.4f} "
                f"{r['offline_robot_rmse_unconditioned']:>8.4f} {r['live_end_rmse']:>9.4f} "
                f"{r['live_first_revision_rmse']:>11.4f} {r['revisions_mean']:>10.1f} "
                f"{r['onset_error_mean_s']:>12.3f} {r['unanswered']:>11}"
            )
        for name, ok in checks.items():
            print(f"{'PASS' if ok else 'FAIL'} {name} (worst seed {out['ratio_max']:.3f})")
    return 0 if out["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
