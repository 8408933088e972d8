"""Hostile traffic against a live `kobo up`: restarts, memory growth, malformed counters.

Our own hostile client (seeded numpy RNG, no project strategies): on every key a service
consumes, and on made-up keys, it sends garbage bytes, valid messages of the wrong type,
NaN / inf / 1e300 / 1e12-stamp fields, subjects that cannot name a file (``a b``, 300
characters, ``../x``), arrays whose shape lies (10^6 x 10^6 x 3 with 24 bytes) or is
huge but honest, deeply nested unknown fields, and payloads of 5-40 MB. Baseline in the
same run: the same number of seconds of clean traffic (valid wrist poses, predictions,
plans, teacher input). Reported per service: resident memory after the baseline and after
the hostile phase, supervisord restarts (target 0), and the malformed count each service
logged at shutdown.

    .venv/bin/python benchmarks/fuzz.py [--quick] [--seconds S] [--json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from kobo.bench.faults import Stack, watching
from kobo.bench.report import Report
from kobo.common import messages as m
from kobo.common.bus import Bus
from kobo.common.keys import EVENT, Keys

SERVICES = ("sim", "bridge", "perception", "skills", "adaptation", "learner", "teach")
K = Keys()
TARGETS = [
    K.wrist("alice").key,
    K.wrist("mallory").key,
    K.sim_command.key,
    K.sim_joint_state.key,
    K.adaptation_plan.key,
    K.prediction("alice").key,
    K.demonstrations.key,
    K.learner_input.key,
    K.sim_events.key,
]
STRANGE = [
    "kobo/lab/mocap/a b/wrist",
    f"kobo/lab/mocap/{'x' * 300}/wrist",
    "kobo/lab/mocap/..x/wrist",
]


def _pose(rng: np.random.Generator, subject: str = "mallory") -> m.WristPose:
    p = rng.uniform(-0.5, 0.5, 3)
    position = (float(p[0]), float(p[1]), float(p[2]))
    return m.WristPose(subject=subject, stamp_s=time.time(), position_m=position)


def _clean(rng: np.random.Generator) -> tuple[str, bytes]:
    kind = rng.integers(4)
    if kind == 0:
        return K.wrist("mallory").key, m.encode(_pose(rng))
    if kind == 1:
        particles = rng.uniform(-0.5, 0.5, (50, 20, 3))
        msg: Any = m.HumanPrediction(
            subject="mallory",
            stamp_s=time.time(),
            times_s=m.NDArray.of(time.time() + 0.05 * np.arange(20)),
            particles_m=m.NDArray.of(particles),
        )
        return K.prediction("mallory").key, m.encode(msg)
    if kind == 2:
        msg = m.TeacherInput(kind="suggest", episode=0, step=0, action=0)
        return K.learner_input.key, m.encode(msg)
    msg = m.TaskEvent(name="clean", stamp_s=time.time())
    return K.sim_events.key, m.encode(msg)


def _hostile(rng: np.random.Generator) -> tuple[str, bytes, str]:
    """(key, payload, category)."""
    key = str(rng.choice(TARGETS + STRANGE)) if rng.random() < 0.9 else "kobo/lab/made/up"
    kind = int(rng.integers(8))
    base = msgspec.to_builtins(_pose(rng))
    if kind == 0:
        return key, rng.bytes(int(rng.integers(1, 512))), "garbage"
    if kind == 1:  # valid, wrong type for the key
        other: Any = m.JointTarget(position_rad=tuple(float(q) for q in rng.uniform(-100, 100, 7)))
        return key, m.encode(other), "wrong type"
    if kind == 2:
        base[str(rng.choice(["stamp_s", "position_m"]))] = (
            [float("nan")] * 3 if rng.random() < 0.5 else float(rng.choice([1e12, 1e300, -1e300]))
        )
        return key, msgspec.msgpack.encode(base), "nan/huge value"
    if kind == 3:
        base["subject"] = str(rng.choice(["a b", "x" * 300, "../x", "", "\n"]))
        return key, msgspec.msgpack.encode(base), "strange subject"
    if kind == 4:  # a prediction whose shape lies
        lie = {
            "type": "human_prediction@1",
            "subject": "alice",
            "stamp_s": time.time(),
            "times_s": [b"\x00" * 8, "<f8", [1_000_000]],
            "particles_m": [b"\x00" * 24, "<f8", [1_000_000, 1_000_000, 3]],
        }
        return K.prediction("alice").key, msgspec.msgpack.encode(lie), "lying shape"
    if kind == 5:
        base["junk"] = []
        deep = msgspec.msgpack.encode(base)[:-1] + b"\x91" * int(rng.integers(1000, 100_000))
        return key, deep + b"\xc0", "deep nesting"
    if kind == 6 and rng.random() < 0.1:  # rare: they are big
        size = int(rng.integers(5, 40)) * 1024 * 1024
        return key, b"\x00" * size, "huge payload"
    base["unexpected"] = {"a": [1, 2, {"b": "c" * 1000}]}
    return key, msgspec.msgpack.encode(base), "unknown fields"


def _drive(bus: Bus, seconds: float, hostile: bool, rng: np.random.Generator) -> dict[str, int]:
    sent: dict[str, int] = {}
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        if hostile:
            key, payload, category = _hostile(rng)
        else:
            key, payload = _clean(rng)
            category = "clean"
        bus.session.put(key, payload)
        sent[category] = sent.get(category, 0) + 1
        time.sleep(0.002)  # ~300 messages/s: a pace, not a synchronisation
    return sent


def _malformed_logged(stack: Stack) -> dict[str, int]:
    """Each service's ``service.stopped`` malformed count (its log, after `kobo down`)."""
    out: dict[str, int] = {}
    for name in SERVICES:
        log = stack.run_dir / "logs" / f"{name}.log"
        for line in log.read_text(errors="replace").splitlines() if log.exists() else []:
            if '"service.stopped"' in line:
                try:
                    out[name] = out.get(name, 0) + int(json.loads(line).get("malformed", 0))
                except ValueError:
                    continue
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 s per phase")
    parser.add_argument("--seconds", type=float, default=60.0, help="seconds per phase")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args()
    report = Report("fuzz", json_output=args.json)
    seconds = 10.0 if args.quick else args.seconds
    rng = np.random.default_rng(11)
    stack = Stack(
        Path(tempfile.mkdtemp(prefix="kobo-fuzz-")),
        SERVICES,
        extra=("--inject", "pickplace"),
        injectors=("inject-alice",),
    )
    stack.up()
    try:
        with watching(stack) as watch:
            bus = watch.bus
            bus.publish(K.wrist("mallory").with_delivery(EVENT), _pose(rng))
            start = {n: stack.rss_mb(n) for n in SERVICES}
            clean = _drive(bus, seconds, False, rng)
            after_clean = {n: stack.rss_mb(n) for n in SERVICES}
            hostile = _drive(bus, seconds, True, rng)
            time.sleep(2.0)  # let the last payloads drain before measuring memory
            after_hostile = {n: stack.rss_mb(n) for n in SERVICES}
            alive = watch.wait(set(SERVICES), True, 30.0) is not None
        spawns = stack.spawns()
    finally:
        stack.down()
    malformed = _malformed_logged(stack)
    restarts = {n: spawns.get(n, 0) - 1 for n in ("router", *SERVICES)}

    report.out(f"clean phase {seconds:.0f} s: {sum(clean.values())} messages")
    report.out(f"hostile phase {seconds:.0f} s: {hostile}")
    report.out(
        f"\n{'service':<12} {'RSS start MB':>12} {'+clean MB':>10} {'+hostile MB':>12} "
        f"{'restarts':>9} {'malformed':>10}"
    )
    for n in SERVICES:
        report.out(
            f"{n:<12} {start[n]:12.1f} {after_clean[n] - start[n]:10.1f} "
            f"{after_hostile[n] - after_clean[n]:12.1f} {restarts.get(n, 0):9d} "
            f"{malformed.get(n, 0):10d}"
        )
    growth = {n: after_hostile[n] - after_clean[n] for n in SERVICES}
    clean_growth = {n: after_clean[n] - start[n] for n in SERVICES}
    report.figure("sent_clean", clean)
    report.figure("sent_hostile", hostile)
    report.figure("rss_growth_hostile_mb", growth)
    report.figure("rss_growth_clean_mb", clean_growth)
    report.figure("restarts", restarts)
    report.figure("malformed", malformed)
    report.target("restarts", sum(max(0, r) for r in restarts.values()), "==", 0, "", "issue 11")
    report.target("every service alive at the end", float(alive), "==", 1.0)
    # the clean phase is the baseline: what a service grows anyway (caches, recording)
    report.figure("worst_rss_growth_clean_mb", max(clean_growth.values()))
    report.target(
        "worst RSS growth in the hostile phase",
        max(growth.values()),
        "<=",
        50.0,
        "MB",
        "was 170-490 MB",
    )
    report.target("malformed counted", sum(malformed.values()), ">", 0)
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
