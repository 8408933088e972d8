"""Perception throughput: >= 20 subjects at 150 Hz in real time, vs a non-vectorised baseline.

Each subject replays its own generated pick-and-place wrist stream (1 cm marker noise); every
frame runs the whole per-frame pipeline (gate, smoothed velocity, zero-velocity detection,
goal GMM on stops, belief eq. 3.12-3.13) and every subject is predicted at 10 Hz on the
mocap clock (M = 50 particles x S = 20 steps). Three measurements:

1. capacity: frames interleaved across subjects as fast as possible -> achieved frames/s,
   per-frame cost p50/p99 (including the prediction when one is due), prediction cost;
2. paced: the same work released at 150 Hz ticks of wall time for a few seconds -> share
   of ticks finished before the next one and the worst lag;
3. service: ``kobo perception serve`` in its own process behind an in-process zenoh router,
   fed by this process publishing all subjects at 150 Hz -> processed frames/s and the
   wrist -> belief latency.

Baseline (same run, same streams): the same model written per element in Python loops
(velocity regression over the window, belief over goals, particles one by one) -- what the
vectorised numpy code replaces.

    .venv/bin/python benchmarks/perception_throughput.py [--quick] [--subjects N]
"""

from __future__ import annotations

import argparse
import collections
import math
import random
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path
from tempfile import TemporaryDirectory
from typing import Protocol

import numpy as np
import numpy.typing as npt
from threadpoolctl import threadpool_limits

from kobo.bench.report import Report
from kobo.common.bus import Bus, BusConfig, open_session
from kobo.common.config import write_config
from kobo.common.keys import EVENT
from kobo.common.messages import GoalBelief, WristPose
from kobo.common.testing import free_endpoint, in_process_router, wait_for_subscriber, wait_until
from kobo.scenarios.pickplace import pickplace_stream
from kobo.services.perception import Perception, PerceptionServiceConfig, TrackerConfig
from kobo.services.perception.goals import IncrementalGoalModel
from kobo.services.perception.transitions import TransitionModel

Array = npt.NDArray[np.float64]
RATE_HZ = 150.0
PREDICT_HZ = 10.0


class Tracker(Protocol):
    def update(self, stamp_s: float, position_m: Array) -> object: ...

    def predict(self) -> object: ...


class NaiveTracker:
    """The same per-frame model as :class:`Perception`, written per element in Python."""

    def __init__(self, config: TrackerConfig) -> None:
        self.cfg = config
        self.window: collections.deque[tuple[float, float, float, float]] = collections.deque()
        self.gmm = IncrementalGoalModel(config.goals)
        self.transitions = TransitionModel(config.belief.transition_decay)
        self.goals: list[tuple[float, float, float]] = []
        self.belief: list[float] = []
        self.t_last = -math.inf
        self.raw_last = (math.nan, math.nan, math.nan)
        self.pos = (0.0, 0.0, 0.0)
        self.vel = (0.0, 0.0, 0.0)
        self.in_stop = False
        self.emitted = False
        self.stop_start = 0.0
        self.stop_sum = [0.0, 0.0, 0.0]
        self.stop_n = 0
        self.last_goal = -1
        self.rng = random.Random(0)

    def update(self, stamp_s: float, position_m: Array) -> object:
        x, y, z = (float(v) for v in position_m)
        if not all(math.isfinite(v) for v in (stamp_s, x, y, z)) or stamp_s <= self.t_last:
            return None
        gate = self.cfg.gate
        dt = stamp_s - self.t_last
        jx, jy, jz = x - self.raw_last[0], y - self.raw_last[1], z - self.raw_last[2]
        if math.isfinite(dt) and math.sqrt(jx * jx + jy * jy + jz * jz) > (
            gate.max_speed_m_s * dt + gate.jump_tolerance_m
        ):
            return None
        self.t_last, self.raw_last = stamp_s, (x, y, z)
        zv = self.cfg.zero_velocity
        win = self.window
        win.append((stamp_s, x, y, z))
        while win[0][0] < stamp_s - zv.window_s:
            win.popleft()
        n = len(win)
        if n < zv.min_window_samples:
            return None
        tm = sum(s[0] - stamp_s for s in win) / n
        means = [sum(s[i] for s in win) / n for i in (1, 2, 3)]
        den = sum((s[0] - stamp_s - tm) ** 2 for s in win)
        vel = [
            sum((s[0] - stamp_s - tm) * (s[i + 1] - means[i]) for s in win) / den for i in range(3)
        ]
        pos = [means[i] - vel[i] * tm for i in range(3)]
        speed = math.sqrt(sum(v * v for v in vel))
        prev_pos = self.pos
        self.pos, self.vel = (pos[0], pos[1], pos[2]), (vel[0], vel[1], vel[2])
        # zero-velocity points with hysteresis
        if self.in_stop and speed > zv.exit_speed_m_s:
            self.in_stop = False
        elif not self.in_stop and speed < zv.speed_threshold_m_s:
            self.in_stop, self.emitted = True, False
            self.stop_start, self.stop_sum, self.stop_n = stamp_s, [0.0, 0.0, 0.0], 0
        if self.in_stop:
            self.stop_sum = [a + b for a, b in zip(self.stop_sum, (x, y, z), strict=True)]
            self.stop_n += 1
            if not self.emitted and stamp_s - self.stop_start >= zv.min_duration_s:
                self.emitted = True
                point = np.array(self.stop_sum) / self.stop_n
                outcome = self.gmm.observe(point)
                self.transitions.sync(self.gmm.ids)
                if self.last_goal in self.gmm.ids and self.last_goal != outcome.goal_id:
                    self.transitions.observe(self.last_goal, outcome.goal_id)
                self.last_goal = outcome.goal_id
                self.goals = [(float(a), float(b), float(c)) for a, b, c in self.gmm.means_m]
                self.belief = [1.0 / len(self.goals)] * len(self.goals)
            return None
        if not self.goals or speed <= self.cfg.belief.min_speed_m_s:
            return None
        # belief, eq. 3.12-3.13, goal by goal
        var = self.cfg.belief.diffusion_m2_s * dt
        mix = self.cfg.belief.prior_mix
        k = len(self.goals)
        logs = []
        for g, b in zip(self.goals, self.belief, strict=True):
            d = [g[i] - prev_pos[i] for i in range(3)]
            dist = math.sqrt(sum(c * c for c in d)) or 1e-9
            step = min(speed * dt, dist)
            r2 = sum((pos[i] - prev_pos[i] - d[i] / dist * step) ** 2 for i in range(3))
            prior = (1.0 - mix) * b + mix / k
            logs.append(math.log(prior) - 0.5 * r2 / var)
        peak = max(logs)
        w = [math.exp(v - peak) for v in logs]
        total = sum(w)
        self.belief = [v / total for v in w]
        return None

    def predict(self) -> object:
        pc = self.cfg.prediction
        out = []
        goals = self.goals
        for _ in range(pc.particles):
            x, y, z = self.pos
            if not goals:
                out.append([(x, y, z)] * pc.steps)
                continue
            g = self.rng.choices(range(len(goals)), weights=self.belief)[0]
            speed = max(math.sqrt(sum(v * v for v in self.vel)), pc.reach_speed_m_s)
            speed *= math.exp(self.rng.gauss(0.0, pc.speed_spread))
            dwell = 0.0
            path = []
            for _ in range(pc.steps):
                gx, gy, gz = goals[g]
                dx, dy, dz = gx - x, gy - y, gz - z
                dist = math.sqrt(dx * dx + dy * dy + dz * dz) or 1e-9
                if dwell > 0.0:
                    dwell -= pc.dt_s
                    step = 0.0
                else:
                    step = min(speed * pc.dt_s, dist)
                    if step >= dist:  # arrived: stay, then a next goal
                        dwell = pc.dwell_s
                        g = self.rng.randrange(len(goals))
                s = self.rng.gauss
                x += dx / dist * step + s(0.0, pc.position_noise_m)
                y += dy / dist * step + s(0.0, pc.position_noise_m)
                z += dz / dist * step + s(0.0, pc.position_noise_m)
                path.append((x, y, z))
            out.append(path)
        return out


def pct(values: list[float], q: int) -> float:
    return statistics.quantiles(values, n=100)[q - 1] if len(values) > 1 else float("nan")


def capacity(
    make: type[Perception] | type[NaiveTracker], streams: list[tuple[Array, Array]]
) -> tuple[float, list[float], list[float]]:
    """Interleave all subjects' frames; ``(frames/s, frame costs us, prediction costs us)``."""
    trackers: list[Tracker] = [make(TrackerConfig(seed=i)) for i in range(len(streams))]
    last_prediction = [-math.inf] * len(streams)
    frame_us: list[float] = []
    predict_us: list[float] = []
    n = min(len(t) for t, _ in streams)
    times = [t.tolist() for t, _ in streams]
    clock = time.perf_counter
    start = clock()
    for i in range(n):
        for s, tracker in enumerate(trackers):
            t0 = clock()
            stamp = times[s][i]
            tracker.update(stamp, streams[s][1][i])
            if stamp - last_prediction[s] >= 1.0 / PREDICT_HZ:
                last_prediction[s] = stamp
                t1 = clock()
                tracker.predict()
                predict_us.append((clock() - t1) * 1e6)
            frame_us.append((clock() - t0) * 1e6)
    elapsed = clock() - start
    return n * len(streams) / elapsed, frame_us, predict_us


def paced(
    make: type[Perception] | type[NaiveTracker],
    streams: list[tuple[Array, Array]],
    duration_s: float,
) -> tuple[float, float]:
    """Release one frame per subject every 1/150 s of wall time: (on-time share, max lag s)."""
    trackers: list[Tracker] = [make(TrackerConfig(seed=i)) for i in range(len(streams))]
    last_prediction = [-math.inf] * len(streams)
    ticks = min(int(duration_s * RATE_HZ), min(len(t) for t, _ in streams))
    period = 1.0 / RATE_HZ
    on_time = 0
    worst_lag = 0.0
    start = time.perf_counter()
    for i in range(ticks):
        release = start + i * period
        now = time.perf_counter()
        if now < release:
            time.sleep(release - now)
        for s, tracker in enumerate(trackers):
            stamp = float(streams[s][0][i])
            tracker.update(stamp, streams[s][1][i])
            if stamp - last_prediction[s] >= 1.0 / PREDICT_HZ:
                last_prediction[s] = stamp
                tracker.predict()
        done = time.perf_counter()
        lag = done - (release + period)
        worst_lag = max(worst_lag, lag)
        on_time += lag <= 0.0
    return on_time / ticks, worst_lag


def through_service(streams: list[tuple[Array, Array]], duration_s: float) -> dict[str, float]:
    """``kobo perception serve`` in its own process behind an in-process router, fed at 150 Hz.

    Every accepted frame yields a GoalBelief, so beliefs received = frames processed; the
    rest were dropped (newest wins) or lost by the unreliable stream transport. Latency is
    wrist publish -> belief received, through the router both ways.
    """
    ticks = min(int(duration_s * RATE_HZ), min(len(t) for t, _ in streams))
    subjects = [f"s{i:02d}" for i in range(len(streams))]
    index = {name: i for i, name in enumerate(subjects)}
    sent_at: list[dict[float, float]] = [{} for _ in subjects]
    latencies_ms: list[float] = []
    received = [0]
    lock = threading.Lock()

    def on_belief(belief: GoalBelief, _key: str) -> None:
        now = time.perf_counter()
        i = index.get(belief.subject)
        if i is None:
            return
        with lock:
            sent = sent_at[i].pop(belief.stamp_s, None)
            if sent is not None:
                received[0] += 1
                latencies_ms.append((now - sent) * 1e3)

    kobo = Path(sys.executable).with_name("kobo")
    with (
        TemporaryDirectory() as state_dir,
        in_process_router(free_endpoint()) as endpoint,
        open_session(BusConfig(connect=(endpoint,))) as session,
    ):
        bus = Bus(session, service="bench")
        up = threading.Event()
        bus.watch_alive(lambda name, alive: up.set() if name == "perception" and alive else None)
        command = [str(kobo), "perception", "serve", "--connect", endpoint, "--log-level"]
        config = write_config(
            Path(state_dir) / "perception.toml",
            PerceptionServiceConfig(state_dir=state_dir),
            "perception",
        )
        command += ["info", "--config", str(config)]
        server = subprocess.Popen(command)
        try:
            if not up.wait(30.0):
                raise RuntimeError("perception service did not come up")
            for name in subjects:
                bus.subscribe(bus.keys.belief(name), on_belief)
            keys = [bus.keys.wrist(name) for name in subjects]
            for key in keys:
                assert wait_for_subscriber(bus, key)
            for i, key in enumerate(keys):  # warm-up: every subject known to the service
                x0 = streams[i][1][0]
                stamp = float(streams[i][0][0]) - 1.0
                with lock:
                    sent_at[i][stamp] = time.perf_counter()
                pose = WristPose(
                    subject=subjects[i],
                    stamp_s=stamp,
                    position_m=(float(x0[0]), float(x0[1]), float(x0[2])),
                )
                bus.publish(key.with_delivery(EVENT), pose)  # warm-up: every one must arrive
            wait_until(lambda: received[0] >= len(subjects), timeout_s=10.0)
            with lock:
                received[0] = 0
                latencies_ms.clear()
            period = 1.0 / RATE_HZ
            start = time.perf_counter()
            worst_lag = 0.0
            for n in range(ticks):
                release = start + n * period
                now = time.perf_counter()
                if now < release:
                    time.sleep(release - now)
                worst_lag = max(worst_lag, time.perf_counter() - release - period)
                for i, key in enumerate(keys):
                    x = streams[i][1][n]
                    stamp = float(streams[i][0][n])
                    with lock:
                        sent_at[i][stamp] = time.perf_counter()
                    bus.publish(
                        key,
                        WristPose(
                            subject=subjects[i],
                            stamp_s=stamp,
                            position_m=(float(x[0]), float(x[1]), float(x[2])),
                            seq=n,
                        ),
                    )
            elapsed = time.perf_counter() - start
            # drain: stop once no belief arrived for 0.5 s (bounded by 5 s)
            last, deadline = -1, time.monotonic() + 5.0
            while time.monotonic() < deadline and received[0] != last:
                last = received[0]
                time.sleep(0.5)
        finally:
            server.send_signal(signal.SIGTERM)
            server.wait(timeout=10.0)
            bus.close()
    offered = ticks * len(subjects)
    return {
        "offered_fps": offered / elapsed,
        "processed_fps": received[0] / elapsed,
        "processed_share": received[0] / offered,
        "latency_p50_ms": pct(latencies_ms, 50),
        "latency_p99_ms": pct(latencies_ms, 99),
        "publisher_lag_ms": 1e3 * max(worst_lag, 0.0),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--subjects", type=int, default=20)
    parser.add_argument("--duration-s", type=float, default=20.0)
    parser.add_argument("--no-service", action="store_true", help="skip the bus measurement")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args()
    report = Report("perception_throughput", json_output=args.json)
    duration = 6.0 if args.quick else args.duration_s
    paced_s = 2.0 if args.quick else 5.0
    streams = []
    for i in range(args.subjects):
        stream = pickplace_stream(100 + i, duration).sampled.stream
        streams.append((stream.times_s, stream.positions_m))
    need = args.subjects * RATE_HZ
    report.out(
        f"perception, {args.subjects} subjects x 150 Hz = {need:.0f} frames/s needed; "
        f"{duration:.0f} s streams; predictions M=50 x S=20 at {PREDICT_HZ:.0f} Hz per subject"
    )
    rows = []
    with threadpool_limits(1):
        for name, make in (("vectorised (Kobo)", Perception), ("naive Python loops", NaiveTracker)):
            fps, frame_us, predict_us = capacity(make, streams)
            share, lag = paced(make, streams, paced_s)
            rows.append((name, fps, frame_us, predict_us, share, lag))
    report.out(
        f"{'tracker':<22} {'frames/s':>10} {'x real time':>11} {'frame p50':>10} "
        f"{'frame p99':>10} {'predict p50':>12} {'predict p99':>12} {'paced on-time':>14} "
        f"{'max lag':>9}"
    )
    for name, fps, frame_us, predict_us, share, lag in rows:
        report.out(
            f"{name:<22} {fps:10.0f} {fps / need:11.2f} {pct(frame_us, 50):8.1f}us "
            f"{pct(frame_us, 99):8.1f}us {pct(predict_us, 50):10.1f}us "
            f"{pct(predict_us, 99):10.1f}us {100 * share:13.1f}% {1e3 * max(lag, 0.0):7.1f}ms"
        )
    if not args.no_service:
        r = through_service(streams, paced_s)
        report.out(
            f"\nkobo perception serve (own process) behind the router, {paced_s:.0f} s at 150 Hz:"
            f" offered {r['offered_fps']:.0f} frames/s, processed {r['processed_fps']:.0f}/s "
            f"({100 * r['processed_share']:.1f}%; the rest dropped newest-wins or lost), "
            f"wrist -> belief latency p50 {r['latency_p50_ms']:.2f} ms, "
            f"p99 {r['latency_p99_ms']:.2f} ms (publisher max lag {r['publisher_lag_ms']:.1f} ms)"
        )
        report.figure("service_processed_share", r["processed_share"])
        report.figure("service_latency_p99_ms", r["latency_p99_ms"])
    fps = rows[0][1]
    report.figure("frames_per_s", fps)
    # 20 people at 150 Hz must fit on one core with room to spare
    report.target("vectorised capacity / needed", fps / need, ">=", 1.0, "x real time")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
