"""How far behind live the bridge's web viewer is, and how its memory grows, per logging mode.

The load is what ``kobo up`` produces at its default rates, published at real time with
live stamps through an in-process zenoh router to a ``kobo bridge --serve --record``
process (the bridge as deployed, its own interpreter):

- per subject (``--subjects``, default 2): wrist poses at 150 Hz, goal beliefs at 150 Hz
  (perception publishes one per frame), predictions at 10 Hz (50 particles x 20 steps),
  skill activations at 10 Hz, a goal model at 1 Hz;
- joint states at 200 Hz (sim), an adapted trajectory and a task trajectory command at 20 Hz
  (adaptation's replan rate), a plan result and a task event at 1 Hz.

Headless Chromium (Debian's, as the browser tests use) opens the viewer's URL as a user
would, and is given one message of every kind before the timed load: its one-time start-up
on first data (shader compilation in software, 20-40 s here) is not lag. Every
``--probe-period`` seconds the page's own viewer handle reports the newest
time it holds per timeline (``viewer_state()``, the Viewer Control API's state); the lag is
wall time now minus the newest ``sim_time`` (the sim's clock runs at real time here, and
only the published joint states carry it -- the bridge's own counters, on ``wall_time``,
would hide a backlog in its queue).

Rows, each in the same run on the same load:

- ``auto layout, per-message`` (baseline): as the bridge logged before, one ``log`` call per
  entity and message, no blueprint (Rerun's automatic grid of views, every plot over the
  whole history), the file streamed with its footer and not compacted --
  ``BridgeConfig(batch_period_s=0, blueprint=False, compact_on_close=False,
  view_rates=False)``;
- ``blueprint, per-message``: Kobo's blueprint (plots over the last 30 s), per-message
  logging, footer streamed, no compaction;
- ``batched`` (the default): the blueprint, rows gathered per entity and sent with
  ``send_columns`` (the file every ``batch_period_s``, the viewer every
  ``live_batch_period_s``), the file streamed without footer and compacted
  on close by the bridge; the viewer gets a stream of its own at the view rates
  (``BridgeConfig.live_mapping``: wrist 30 Hz, joints 25 Hz, belief 10 Hz, predictions 5 Hz
  of <= 500 points, about a fifth of the rows) while the file keeps every sample (chunks
  streamed: the viewer's, its ``bridge/chunks_sent``, during the timed load);
- ``batched, full-rate live``: as ``batched`` with ``view_rates=False`` (one stream, the
  file's rates, to both): whether fewer rows help a viewer that cannot keep up.

With ``--stages``, where the lag comes from (the default mode otherwise):

- ``batched, no 3D view``: the blueprint without its 3D view (the software rasteriser's
  share of each frame);
- ``batched, no 3D, plots empty``: and its plots 1 ms wide (what is left is the viewer's
  ingestion and its frame around it);
- ``batched, live every 0.5 s``: the viewer's stream sent every 0.5 s instead of the
  default 0.2 s (half the chunks: the viewer ingests about 10 ms of them per frame it
  draws, and draws 1-3 frames a second in software on this machine).

Per row also: the viewer's one-time start-up on the warm-up data (``startup_s``), the
page's frame rate (its own requestAnimationFrame loop, frames between two probes) and its
longest frame, and what a probe's state call costs the page (not counted as lag: the
page's clock is read before the state is taken).

All rows use today's entity layout (one plot entity per source, e.g. the 7 joints in one).

The browser renders with SwiftShader on the CPU (no GPU here), so its viewport is kept small
(``--viewport``, 640x360): at 1280x720 the rendering alone takes most of a core of this
2-core machine and the lag measures the rasteriser more than the bridge or the viewer's
ingestion.

Figures: lag p50 / p95 / max after a warm-up (the first quarter of the run), chunks the
bridge sent per second (what the viewer must ingest), and the resident memory of the bridge
and of its viewer at the start and end of the run with the growth per minute (least squares
over the samples after warm-up). ``--duration 3600`` is the one-hour memory run of issue 11.

Target: lag p95 < 1 s with the default (batched) mode.

    .venv/bin/python benchmarks/bridge_viewer_lag.py [--quick] [--duration S] [--json]
"""

from __future__ import annotations

import argparse
import base64
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from kobo.common import messages as m
from kobo.common.config import write_config
from kobo.common.keys import Keys
from kobo.common.net import free_port
from kobo.common.testing import CHROMIUM, CHROMIUM_ARGS, client_bus, in_process_router, wait_alive
from kobo.services.bridge.config import BridgeConfig
from kobo.services.bridge.recording import compact
from kobo.services.bridge.viewer import grpc_url, web_url
from kobo.services.bridge.viewer_state import STATE_JS, newest_times

TARGET_LAG_S = 1.0
MODES = ("auto layout, per-message", "blueprint, per-message", "batched", "batched, full-rate live")
# --stages: where the lag comes from, on the default mode -- without the 3D view (the
# software rasteriser's share), and with plots 1 ms wide as well (the viewer's
# ingestion alone).
STAGES = ("batched, no 3D view", "batched, no 3D, plots empty", "batched, live every 0.5 s")
KOBO = [sys.executable, "-c", "from kobo.cli.main import main; main()"]


# The page's frame rate: a requestAnimationFrame loop of its own runs once per frame the
# viewer draws (eframe draws in animation frames too), so frames counted between two probes
# and the longest interval between them are the viewer's frame rate and worst frame time.
FRAMES_JS = """(() => {
  window._koboFrames = {n: 0, maxMs: 0};
  let last = null;
  const tick = (t) => {
    if (last !== null) window._koboFrames.maxMs = Math.max(window._koboFrames.maxMs, t - last);
    last = t;
    window._koboFrames.n += 1;
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
})();"""
# The viewer's state with the page's clock read *before* it is taken (the state is what the
# viewer held then: nothing is ingested during the call) and what the call itself cost --
# the probe's own share of the page's time, which a probe must not count as lag.
TIMED_STATE_JS = """() => {
  const before = performance.now();
  const stamp = Date.now() / 1000;
  const bytes = window._handle.viewer_state();
  const callMs = performance.now() - before;
  let text = '';
  for (let i = 0; i < bytes.length; i += 8192) {
    text += String.fromCharCode.apply(null, bytes.subarray(i, i + 8192));
  }
  return [stamp, btoa(text), callMs];
}"""
TAKE_FRAMES_JS = """() => {
  const f = window._koboFrames;
  const out = [f.n, f.maxMs];
  f.n = 0; f.maxMs = 0;
  return out;
}"""


# --- the load ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Event:
    due_s: float
    kind: str
    subject: str = ""


def schedule(duration_s: float, subjects: int) -> list[Event]:
    events: list[Event] = []

    def every(rate_hz: float, kind: str, subject: str = "", phase_s: float = 0.0) -> None:
        n = int(duration_s * rate_hz)
        events.extend(Event(phase_s + i / rate_hz, kind, subject) for i in range(n))

    for k in range(subjects):
        s = f"person{k}"
        every(150.0, "wrist", s, k * 1e-3)
        every(150.0, "belief", s, k * 1e-3 + 2e-4)
        every(10.0, "prediction", s, k * 1e-3 + 0.03)
        every(10.0, "activation", s, k * 1e-3 + 0.06)
        every(1.0, "goals", s, 0.5 + k * 0.01)
    every(200.0, "joint_state")
    every(20.0, "adapted", phase_s=0.011)
    every(20.0, "command", phase_s=0.012)
    every(1.0, "result", phase_s=0.7)
    every(1.0, "event", phase_s=0.8)
    events.sort(key=lambda e: e.due_s)
    return events


class Publisher:
    """Publishes the schedule at real time with live stamps (``sim_time_s`` = since start)."""

    def __init__(self, bus: Any, events: list[Event]) -> None:
        self.bus = bus
        self.keys: Keys = bus.keys
        self.events = events
        self.published = 0
        self.start_wall_s = 0.0
        self._rng = np.random.default_rng(0)
        self._seq: dict[str, int] = {}

    def message(self, event: Event, t_s: float, now_s: float) -> tuple[Any, Any]:
        s, keys = event.subject, self.keys
        angle = 0.8 * t_s + hash(s) % 7
        wrist = (0.5 + 0.2 * math.cos(angle), 0.3 * math.sin(angle), 0.2 + 0.05 * math.sin(3 * t_s))
        if event.kind == "wrist":
            seq = self._seq[s] = self._seq.get(s, 0) + 1
            return keys.wrist(s), m.WristPose(subject=s, stamp_s=now_s, position_m=wrist, seq=seq)
        if event.kind == "belief":
            p = np.array([0.5 + 0.4 * math.sin(t_s), 0.3, 0.2 - 0.1 * math.sin(t_s)])
            p = np.clip(p, 0.01, None) / np.clip(p, 0.01, None).sum()
            return keys.belief(s), m.GoalBelief(
                subject=s,
                stamp_s=now_s,
                probabilities=m.NDArray.of(p),
                goal_ids=(0, 1, 2),
                velocity_m_s=(0.1, 0.0, 0.0),
            )
        if event.kind == "prediction":
            steps = np.linspace(0.0, 1.0, 20)[None, :, None]
            particles = np.array(wrist)[None, None, :] + steps * self._rng.normal(
                0.0, 0.1, size=(50, 1, 3)
            )
            return keys.prediction(s), m.HumanPrediction(
                subject=s,
                stamp_s=now_s,
                times_s=m.NDArray.of(now_s + np.linspace(0.0, 1.0, 20)),
                particles_m=m.NDArray.of(particles),
            )
        if event.kind == "activation":
            r = 0.5 + 0.5 * math.sin(t_s)
            return keys.activation(s), m.SkillActivation(
                subject=s,
                stamp_s=now_s,
                state="skill" if r > 0.5 else "observing",
                skill_id=0 if r > 0.5 else -1,
                responsibilities=m.NDArray.of([r, 1.0 - r]),
                phase=(t_s / 3.0) % 1.0,
            )
        if event.kind == "goals":
            means = np.array([[0.6, 0.3, 0.1], [0.6, -0.3, 0.1], [0.3, 0.0, 0.3]])
            return keys.goals(s), m.GoalModel(
                subject=s,
                stamp_s=now_s,
                means_m=m.NDArray.of(means),
                covariances_m2=m.NDArray.of(np.stack([np.eye(3) * 1e-3] * 3)),
                supports=m.NDArray.of([5.0, 5.0, 5.0]),
                goal_ids=(0, 1, 2),
            )
        if event.kind == "joint_state":
            q = tuple(0.3 * math.sin(0.5 * t_s + j) for j in range(7))
            return keys.sim_joint_state, m.JointState(
                sim_time_s=t_s,
                stamp_s=now_s,
                position_rad=q,
                velocity_rad_s=(0.0,) * 7,
                ee_position_m=(0.4, 0.1 * math.sin(t_s), 0.4),
                mode="task",
            )
        times = np.linspace(0.0, 2.0, 40)
        path = np.column_stack((0.4 + 0.1 * times, 0.1 * np.sin(times + t_s), 0.4 + 0 * times))
        if event.kind == "adapted":
            return keys.adapted_trajectory, m.AdaptedTrajectory(
                stamp_s=now_s,
                mode="spatial",
                times_s=m.NDArray.of(times),
                positions_m=m.NDArray.of(path),
                phase=(t_s / 5.0) % 1.0,
                min_separation_m=0.2 + 0.1 * math.sin(t_s),
                protective_distance_m=0.15,
                plan_id=int(t_s // 5),
            )
        if event.kind == "command":
            return keys.sim_command, m.TaskTrajectory(
                times_s=m.NDArray.of(times), positions_m=m.NDArray.of(path)
            )
        if event.kind == "result":
            return keys.plan_result, m.PlanResult(
                plan_id=int(t_s), outcome="done", stamp_s=now_s, skill="refill"
            )
        return keys.sim_events, m.TaskEvent(name="tick", stamp_s=now_s, source="bench")

    def warm_up(self) -> None:
        """One message of every kind, at the present (sim time 1 ms: the viewer's state
        leaves a timeline's bound out when it is 0, protobuf's default, so a warm-up at sim
        time 0 was never seen arrive and every run waited out the whole deadline)."""
        now_s = time.time()
        for kind in dict.fromkeys(e.kind for e in self.events):
            subject = next(e.subject for e in self.events if e.kind == kind)
            topic, message = self.message(Event(0.0, kind, subject), 1e-3, now_s)
            self.bus.publish(topic, message)

    def run(self, stop: threading.Event) -> None:
        start = time.perf_counter()
        self.start_wall_s = time.time()
        for event in self.events:
            delay_s = start + event.due_s - time.perf_counter()
            if delay_s > 0 and stop.wait(delay_s):  # pacing at the streams' real rate
                return
            t_s = time.perf_counter() - start
            topic, message = self.message(event, t_s, self.start_wall_s + t_s)
            self.bus.publish(topic, message)
            self.published += 1


# --- processes ---------------------------------------------------------------------------
def rss_mib(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def children(pid: int) -> list[int]:
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            found += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            continue
    return found


_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far (nan if gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) * _TICK_S


def descendants(pid: int) -> list[int]:
    found, todo = [], [pid]
    while todo:
        kids = children(todo.pop())
        found += kids
        todo += kids
    return found


def roles(bridge_pid: int) -> dict[str, list[int]]:
    """This benchmark's processes by role: the bridge, its viewer (the rerun CLI: gRPC
    proxy and web server), the browser's renderer (the viewer's wasm: ingestion, queries,
    UI) and its GPU process (SwiftShader: the rasteriser)."""
    out: dict[str, list[int]] = {"bridge": [bridge_pid], "viewer": descendants(bridge_pid)}
    for pid in descendants(os.getpid()):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        if b"--type=gpu-process" in cmd:
            out.setdefault("browser gpu", []).append(pid)
        elif b"--type=renderer" in cmd and b"--top-chrome-webui" not in cmd:
            out.setdefault("browser renderer", []).append(pid)
    return out


def cpu_by_role(pids: dict[str, list[int]]) -> dict[str, float]:
    return {role: sum(cpu_s(p) for p in ps) for role, ps in pids.items()}


@dataclass
class Run:
    name: str
    lags_s: list[float] = field(default_factory=list)
    fps: list[float] = field(default_factory=list)  # the page's frame rate between probes
    frame_max_ms: list[float] = field(default_factory=list)  # its longest frame between probes
    state_ms: list[float] = field(default_factory=list)  # what each probe's state call took
    probe_times_s: list[float] = field(default_factory=list)
    rss: dict[str, list[tuple[float, float]]] = field(default_factory=dict)
    chunks_per_s: float = float("nan")
    startup_s: float = float("nan")  # the viewer's one-time start-up on its first data
    cores: dict[str, float] = field(default_factory=dict)  # CPU cores used during the load
    load_start_wall_s: float = 0.0
    send_lags_s: list[float] = field(default_factory=list)
    chunks: int = 0
    chunks_compacted: int = 0
    compact_s: float = float("nan")
    published: int = 0
    rrd_mib: float = float("nan")

    def after_warmup(self, values: list[float], times: list[float], total_s: float) -> list[float]:
        return [v for v, t in zip(values, times, strict=True) if t >= total_s / 4]


def growth_mib_min(samples: list[tuple[float, float]], total_s: float) -> float:
    kept = [(t, v) for t, v in samples if t >= total_s / 4 and math.isfinite(v)]
    if len(kept) < 3:
        return float("nan")
    t = np.array([k[0] for k in kept])
    v = np.array([k[1] for k in kept])
    slope = np.polyfit(t, v, 1)[0]
    return float(slope * 60.0)


def sample_memory(bridge_pid: int, result: Run, publisher: threading.Thread) -> None:
    """RSS of the bridge and of its viewer every second while ``publisher`` runs."""
    started = time.monotonic()
    viewer_pids: list[int] = []
    while publisher.is_alive() or time.monotonic() - started < 1.0:
        elapsed_s = time.monotonic() - started
        viewer_pids = viewer_pids or children(bridge_pid)
        result.rss.setdefault("bridge", []).append((elapsed_s, rss_mib(bridge_pid)))
        if viewer_pids:
            viewer_mib = sum(rss_mib(p) for p in viewer_pids)
            result.rss.setdefault("viewer", []).append((elapsed_s, viewer_mib))
        publisher.join(timeout=1.0)  # the sampling period


def probe(
    bridge_pid: int,
    url: str,
    viewport: tuple[int, int],
    probe_s: float,
    publisher: Publisher,
    thread: threading.Thread,
    sampler: threading.Thread,
    result: Run,
    verbose: bool,
) -> None:
    """Open ``url`` in headless Chromium; while ``thread`` publishes, sample the lag."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
        page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
        page.add_init_script(FRAMES_JS)
        page.goto(url)
        page.wait_for_function("window._handle !== undefined", timeout=60_000)
        # The viewer's first data costs it a one-time start-up (in software: shader
        # compilation, 20-40 s on this machine; a GPU browser takes about a second): done
        # on one message of each kind before the timed load, which would otherwise start
        # behind by that much and never catch up.
        publisher.warm_up()
        warm_started = time.monotonic()
        deadline = warm_started + 600.0  # minutes under load, in software
        while time.monotonic() < deadline:
            _, encoded = page.evaluate(STATE_JS)
            if "sim_time" in newest_times(base64.b64decode(encoded)):
                break
            page.evaluate("() => new Promise(r => requestAnimationFrame(r))")
        for _ in range(3):
            page.evaluate("() => new Promise(r => requestAnimationFrame(r))")
        result.startup_s = time.monotonic() - warm_started
        page.evaluate(TAKE_FRAMES_JS)
        last_stamp_s = time.time()
        pids = roles(bridge_pid)
        cpu_before, wall_before = cpu_by_role(pids), time.monotonic()
        thread.start()
        sampler.start()
        started = time.monotonic()
        while thread.is_alive():
            elapsed_s = time.monotonic() - started
            stamp_s, encoded, call_ms = page.evaluate(TIMED_STATE_JS)  # waits for the page
            frames, frame_max_ms = page.evaluate(TAKE_FRAMES_JS)
            newest = newest_times(base64.b64decode(encoded))
            if "sim_time" in newest and publisher.start_wall_s:
                lag_s = stamp_s - publisher.start_wall_s - newest["sim_time"] / 1e9
                fps = frames / max(stamp_s - last_stamp_s, 1e-3)
                result.lags_s.append(lag_s)
                result.fps.append(fps)
                result.frame_max_ms.append(frame_max_ms)
                result.state_ms.append(call_ms)
                result.probe_times_s.append(elapsed_s)
                if verbose:
                    print(
                        f"  t={elapsed_s:6.1f} s  lag {lag_s:6.2f} s  {fps:5.1f} fps  "
                        f"longest frame {frame_max_ms:6.0f} ms  probe {call_ms:5.0f} ms",
                        file=sys.stderr,
                    )
            last_stamp_s = stamp_s
            thread.join(timeout=probe_s)  # the probe's sampling period
        cpu_after, took_s = cpu_by_role(pids), time.monotonic() - wall_before
        result.cores = {r: (cpu_after[r] - cpu_before[r]) / took_s for r in cpu_before}
        browser.close()


def run_variant(
    name: str,
    config: BridgeConfig,
    duration_s: float,
    subjects: int,
    probe_s: float,
    viewport: tuple[int, int],
    tmp: Path,
    browse: bool = True,
    verbose: bool = False,
) -> Run:
    result = Run(name)
    web_port, grpc_port = free_port(), free_port()
    record = tmp / f"{name}.rrd"
    config = BridgeConfig(
        **{
            **{f: getattr(config, f) for f in config.__struct_fields__},
            "record_path": str(record),
            "serve": browse or config.serve,
            "web_port": web_port,
            "grpc_port": grpc_port,
        }
    )
    config_file = write_config(tmp / f"{name}.toml", config, "bridge")
    events = schedule(duration_s, subjects)
    stop = threading.Event()
    with in_process_router() as endpoint:
        bridge = subprocess.Popen(
            [*KOBO, "bridge", "--connect", endpoint, "--config", str(config_file)],
            stdout=subprocess.DEVNULL,
            stderr=(tmp / f"{name}.log").open("wb"),
        )
        try:
            with client_bus(endpoint, "bench") as bus:
                if not wait_alive(bus, "bridge", timeout_s=60.0):
                    raise RuntimeError(f"bridge did not come up (see {tmp / name}.log)")
                url = web_url("127.0.0.1", web_port, grpc_url("127.0.0.1", grpc_port))
                publisher = Publisher(bus, events)
                thread = threading.Thread(target=publisher.run, args=(stop,), daemon=True)
                sampler = threading.Thread(
                    target=sample_memory, args=(bridge.pid, result, thread), daemon=True
                )
                if browse:
                    probe(
                        bridge.pid,
                        url,
                        viewport,
                        probe_s,
                        publisher,
                        thread,
                        sampler,
                        result,
                        verbose,
                    )
                else:
                    thread.start()
                    sampler.start()
                    thread.join()
                sampler.join()
                result.published = publisher.published
                result.load_start_wall_s = publisher.start_wall_s
        finally:
            stop.set()
            bridge.send_signal(signal.SIGTERM)
            try:
                bridge.wait(timeout=120)
            except subprocess.TimeoutExpired:
                bridge.kill()
                bridge.wait()
    if record.exists():
        result.send_lags_s = scalar_column(record, "/bridge/send_lag_s")
        result.rrd_mib = record.stat().st_size / 2**20
        if config.compact_on_close:  # compacted by the bridge: it counted what it streamed
            # to the viewer; only what it sent during the timed load (not the warm-up's)
            start_ns = int(result.load_start_wall_s * 1e9)
            end_ns = int((result.load_start_wall_s + duration_s) * 1e9)
            sent = scalar_rows(record, "/bridge/chunks_sent")
            during = [v for t, v in sent if start_ns <= t <= end_ns]
            result.chunks = int(during[-1] - during[0]) if len(during) > 1 else 0
            duration_s = (len(during) - 1) * config.stats_period_s if len(during) > 1 else 1.0
        else:  # as the bridge wrote it; compacted here to compare
            result.chunks = count_chunks(record)
            started_s = time.perf_counter()
            compact(record)
            result.compact_s = time.perf_counter() - started_s
        result.chunks_per_s = result.chunks / duration_s
        result.chunks_compacted = count_chunks(record)
    return result


def scalar_column(record: Path, entity: str) -> list[float]:
    """The values logged on a one-value Scalars entity, in time order."""
    return [v for _, v in scalar_rows(record, entity)]


def scalar_rows(record: Path, entity: str) -> list[tuple[int, float]]:
    """(wall time ns, value) of a one-value Scalars entity, in time order."""
    import rerun as rr

    rows: list[tuple[int, float]] = []
    for chunk in rr.chunk.RrdReader(record).stream().to_chunks():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        times = batch.column("wall_time").cast("int64").to_pylist()
        values = batch.column("Scalars:scalars").to_pylist()
        rows += [(t, v[0]) for t, v in zip(times, values, strict=True) if v]
    return sorted(rows)


def count_chunks(record: Path) -> int:
    import rerun as rr

    return sum(1 for _ in rr.chunk.RrdReader(record).stream().to_chunks())


def finite_or_none(value: Any) -> Any:
    """JSON has no NaN: figures that could not be measured are null."""
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 s per mode")
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per mode")
    parser.add_argument("--subjects", type=int, default=2)
    parser.add_argument("--probe-period", type=float, default=0.5)
    parser.add_argument(
        "--only", choices=MODES + STAGES, action="append", help="run this mode (repeatable)"
    )
    parser.add_argument("--stages", action="store_true", help="also the rows of STAGES")
    parser.add_argument("--viewport", default="640x360", help="browser viewport WxH")
    parser.add_argument(
        "--no-browser", action="store_true", help="memory and bridge lag only (long runs)"
    )
    parser.add_argument("--verbose", action="store_true", help="print every probe")
    parser.add_argument(
        "--server-memory-limit",
        default=BridgeConfig().server_memory_limit,
        help="what the viewer's proxy may buffer",
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    if shutil.which(CHROMIUM) is None:
        print(f"needs Debian's chromium at {CHROMIUM} (make setup installs it)", file=sys.stderr)
        return 2
    duration_s = 20.0 if args.quick else args.duration
    viewport = tuple(int(v) for v in args.viewport.split("x"))
    assert len(viewport) == 2, "--viewport WxH"
    limit = args.server_memory_limit
    variants = {
        "auto layout, per-message": BridgeConfig(
            batch_period_s=0.0,
            blueprint=False,
            compact_on_close=False,
            server_memory_limit=limit,
            view_rates=False,
        ),
        "blueprint, per-message": BridgeConfig(
            batch_period_s=0.0, compact_on_close=False, server_memory_limit=limit, view_rates=False
        ),
        "batched": BridgeConfig(server_memory_limit=limit),  # the default: view rates
        "batched, full-rate live": BridgeConfig(server_memory_limit=limit, view_rates=False),
    }
    variants["batched, no 3D view"] = BridgeConfig(server_memory_limit=limit, view_3d=False)
    variants["batched, live every 0.5 s"] = BridgeConfig(
        server_memory_limit=limit, live_batch_period_s=0.5
    )
    variants["batched, no 3D, plots empty"] = BridgeConfig(
        server_memory_limit=limit, view_3d=False, plot_window_s=1e-3
    )
    runs: list[Run] = []
    with tempfile.TemporaryDirectory(prefix="kobo-lag-") as tmp:
        for name, config in variants.items():
            if (args.only and name not in args.only) or (
                name in STAGES and not args.stages and not args.only
            ):
                continue
            print(f"{name}: {duration_s:g} s ...", file=sys.stderr, flush=True)
            runs.append(
                run_variant(
                    name,
                    config,
                    duration_s,
                    args.subjects,
                    args.probe_period,
                    (viewport[0], viewport[1]),
                    Path(tmp),
                    browse=not args.no_browser,
                    verbose=args.verbose,
                )
            )
    figures: dict[str, Any] = {}
    for run in runs:
        lags = run.after_warmup(run.lags_s, run.probe_times_s, duration_s)
        send_lags = run.send_lags_s[len(run.send_lags_s) // 4 :]  # after the warm-up
        fps = run.after_warmup(run.fps, run.probe_times_s, duration_s)
        frame_ms = run.after_warmup(run.frame_max_ms, run.probe_times_s, duration_s)
        figures[run.name] = {
            "startup_s": run.startup_s,
            **{f"cores_{role.replace(' ', '_')}": v for role, v in run.cores.items()},
            "fps_p50": percentile(fps, 50),
            "frame_max_ms_p50": percentile(frame_ms, 50),
            "probe_call_ms_p50": percentile(
                run.after_warmup(run.state_ms, run.probe_times_s, duration_s), 50
            ),
            "lag_p50_s": percentile(lags, 50),
            "lag_p95_s": percentile(lags, 95),
            "lag_max_s": max(lags) if lags else float("nan"),
            "bridge_send_lag_p50_s": percentile(send_lags, 50),
            "bridge_send_lag_max_s": max(send_lags) if send_lags else float("nan"),
            "probes": len(lags),
            "published": run.published,
            "chunks_per_s": run.chunks_per_s,
            "chunks": run.chunks,
            "chunks_after_compaction": run.chunks_compacted,
            "compaction_s": run.compact_s,
            "rrd_mib": run.rrd_mib,
            **{
                f"{who}_rss_mib_start": (s[0][1] if s else float("nan"))
                for who, s in run.rss.items()
            },
            **{
                f"{who}_rss_mib_end": (s[-1][1] if s else float("nan"))
                for who, s in run.rss.items()
            },
            **{
                f"{who}_growth_mib_min": growth_mib_min(s, duration_s) for who, s in run.rss.items()
            },
        }
    main_row = figures.get("batched", {})
    ok = bool(main_row) and main_row["lag_p95_s"] < TARGET_LAG_S
    verdict = "PASS" if ok else "FAIL"
    if args.json:
        print(
            json.dumps(
                {
                    "duration_s": duration_s,
                    "subjects": args.subjects,
                    "target": {"lag_p95_s": TARGET_LAG_S},
                    "verdict": verdict,
                    "modes": finite_or_none(figures),
                },
                indent=2,
            )
        )
        return 0 if ok else 1
    print(
        f"viewer lag behind live: {duration_s:g} s per mode, {args.subjects} subjects at the "
        f"default rates, headless Chromium probing every {args.probe_period:g} s"
    )
    header = (
        f"{'mode':<36} {'lag p50':>8} {'p95':>7} {'max':>7} {'probes':>7} {'fps':>5} "
        f"{'frame':>7} {'bridge':>7} "
        f"{'max':>6} {'chunks/s':>9} {'rrd MiB':>8} "
        f"{'bridge MiB':>12} {'+MiB/min':>9} {'viewer MiB':>12} {'+MiB/min':>9}"
    )
    print(header)
    print("-" * len(header))
    for name, f in figures.items():
        label = name + (" (baseline)" if name == MODES[0] else "")
        print(
            f"{label:<36} {f['lag_p50_s']:>7.2f}s {f['lag_p95_s']:>6.2f}s {f['lag_max_s']:>6.2f}s "
            f"{f['probes']:>7} {f['fps_p50']:>5.1f} {f['frame_max_ms_p50']:>5.0f}ms "
            f"{f['bridge_send_lag_p50_s']:>6.2f}s "
            f"{f['bridge_send_lag_max_s']:>5.2f}s "
            f"{f['chunks_per_s']:>9.0f} {f['rrd_mib']:>8.1f} "
            f"{f.get('bridge_rss_mib_end', math.nan):>12.0f} "
            f"{f.get('bridge_growth_mib_min', math.nan):>9.1f} "
            f"{f.get('viewer_rss_mib_end', math.nan):>12.0f} "
            f"{f.get('viewer_growth_mib_min', math.nan):>9.1f}"
        )
    print()
    print("recording compacted on close (rerun rrd optimize):")
    for name, f in figures.items():
        took = "by the bridge" if math.isnan(f["compaction_s"]) else f"in {f['compaction_s']:.1f} s"
        print(f"  {name:<34} {f['chunks']:>7} chunks -> {f['chunks_after_compaction']:>5} {took}")
    print()
    print("where the time goes (CPU cores during the load; viewer start-up on first data):")
    for name, f in figures.items():
        cores = "  ".join(
            f"{k[6:].replace('_', ' ')} {v:4.2f}" for k, v in f.items() if k.startswith("cores_")
        )
        print(f"  {name:<34} start-up {f['startup_s']:6.1f} s  {cores}")
    print(f"target: lag p95 < {TARGET_LAG_S:g} s (batched) -> {verdict}")
    return 0 if ok else 1


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
