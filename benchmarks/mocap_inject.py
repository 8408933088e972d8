"""Mocap injection: achieved publish rate and jitter at 150 Hz for 1 and 20 subjects.

Setup: an in-process router; N injectors (threads of this process, one client session
each, the real :class:`InjectorService` with its monotonic-deadline pacer) stream the
pick-and-place scenario; one subscriber session records the arrival time and ``seq`` of
every WristPose. Baseline in the same run: the naive loop ``publish(); time.sleep(1/150)``,
which drifts by the publish cost and the sleep overshoot of every sample.

Figures per configuration: achieved rate at the subscriber (mean and worst subject) vs the
nominal 150 Hz, inter-arrival jitter (std and p99 of |gap - 1/150|), samples lost (seq
gaps: "drop" is the default best-effort publishing, "block" sets block_on_congestion), and
how many samples the pacer found late (then caught up at <= 2x rate) and its rebases
(> 0.5 s behind: schedule shifted).

    .venv/bin/python benchmarks/mocap_inject.py [--quick] [--duration S]
"""

from __future__ import annotations

import argparse
import collections
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack

import numpy as np
import zenoh

from kobo.bench.report import Report
from kobo.common import messages as m
from kobo.common.bus import Bus, BusConfig, open_session
from kobo.common.keys import Keys
from kobo.common.logs import configure_logging
from kobo.common.testing import free_endpoint
from kobo.services.mocap.config import InjectConfig
from kobo.services.mocap.injector import Sample, stream_samples
from kobo.services.mocap.service import InjectorService
from kobo.services.mocap.sources import scenario_stream

NOMINAL_HZ = 150.0


class Recorder:
    """Arrival times (monotonic) and seq per subject, from raw samples."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.arrivals: dict[str, list[tuple[float, int]]] = collections.defaultdict(list)

    def on_sample(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        pose = m.decode(sample.payload.to_bytes(), m.WristPose)
        with self.lock:
            self.arrivals[pose.subject].append((now, pose.seq))


def naive_worker(bus: Bus, subject: str, samples: Iterator[Sample], stop: threading.Event) -> None:
    key = bus.keys.wrist(subject)
    for seq, s in enumerate(samples):
        if stop.is_set():
            return
        bus.publish(
            key, m.WristPose(subject=subject, stamp_s=time.time(), position_m=s.position_m, seq=seq)
        )
        time.sleep(1.0 / NOMINAL_HZ)


def run(
    endpoint: str, subjects: int, duration_s: float, paced: bool, block: bool = False
) -> dict[str, float]:
    recorder = Recorder()
    stream = scenario_stream("pickplace", "bench", 1, duration_s)
    names = [f"s{i:02d}" for i in range(subjects)]
    rebases = late = 0
    with ExitStack() as stack:
        sub_session = stack.enter_context(open_session(BusConfig(connect=(endpoint,))))
        subscriber = sub_session.declare_subscriber(Keys().wrist_any.key, recorder.on_sample)
        stop = threading.Event()
        threads: list[threading.Thread] = []
        services: list[InjectorService] = []
        for name in names:
            session = stack.enter_context(open_session(BusConfig(connect=(endpoint,))))
            bus = Bus(session, service=f"inject-{name}")
            if paced:
                service = InjectorService(
                    InjectConfig(subject=name, wait_subscriber_s=5.0, block_on_congestion=block),
                    stream_samples(stream),
                )
                service.start(bus)
                services.append(service)
                thread = threading.Thread(target=service.run, args=(stop,), daemon=True)
            else:
                thread = threading.Thread(
                    target=naive_worker, args=(bus, name, stream_samples(stream), stop), daemon=True
                )
            threads.append(thread)
        # wait for routes before starting (as the injector itself does)
        time.sleep(0.5)
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=duration_s * 3 + 10)
        stop.set()
        time.sleep(0.2)  # let the last samples arrive before the subscriber closes
        subscriber.undeclare()  # type: ignore[no-untyped-call]
        rebases = sum(s.stats.rebases for s in services)
        late = sum(s.stats.late for s in services)
    rates, stds, p99s, lost = [], [], [], 0
    for name in names:
        arrivals = np.array(recorder.arrivals.get(name, []), dtype=float)
        if len(arrivals) < 2:
            rates.append(0.0)
            continue
        t, seq = arrivals[:, 0], arrivals[:, 1]
        gaps = np.diff(t)
        rates.append((len(t) - 1) / (t[-1] - t[0]))
        stds.append(float(gaps.std()))
        p99s.append(float(np.quantile(np.abs(gaps - 1 / NOMINAL_HZ), 0.99)))
        missing = sorted(set(range(len(stream))) - set(seq.astype(int).tolist()))
        lost += len(missing)
    return {
        "rate_mean": float(np.mean(rates)),
        "rate_min": float(np.min(rates)),
        "jitter_std_ms": 1e3 * float(np.mean(stds)) if stds else float("nan"),
        "jitter_p99_ms": 1e3 * float(np.max(p99s)) if p99s else float("nan"),
        "lost": float(lost),
        "rebases": float(rebases),
        "late": float(late),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 s per configuration")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per configuration")
    parser.add_argument("--subjects", type=int, nargs="+", default=[1, 20])
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args()
    report = Report("mocap_inject", json_output=args.json)
    configure_logging("console", "warning")
    duration = 3.0 if args.quick else args.duration
    endpoint = free_endpoint()
    rows = []
    with open_session(BusConfig(mode="router", listen=(endpoint,), connect=())):
        for n in args.subjects:
            for label, paced, block in (
                ("pacer, drop", True, False),
                ("pacer, block", True, True),
                ("naive sleep", False, False),
            ):
                rows.append((n, label, run(endpoint, n, duration, paced, block)))
    report.out(f"\nmocap injection, nominal {NOMINAL_HZ:.0f} Hz, {duration:.0f} s per row\n")
    header = (
        f"{'subjects':>8}  {'pacing':<13} {'rate mean Hz':>12} {'rate min Hz':>11} "
        f"{'gap std ms':>10} {'p99 |gap-T| ms':>14} {'lost':>5} {'late':>6} {'rebases':>7}"
    )
    report.out(header)
    report.out("-" * len(header))
    for n, label, f in rows:
        report.out(
            f"{n:>8}  {label:<13} {f['rate_mean']:>12.1f} {f['rate_min']:>11.1f} "
            f"{f['jitter_std_ms']:>10.2f} {f['jitter_p99_ms']:>14.2f} {f['lost']:>5.0f} "
            f"{f['late']:>6.0f} {f['rebases']:>7.0f}"
        )
        report.figure(f"rate_mean_hz[{n} {label}]", f["rate_mean"])
    for n, label, f in rows:
        if label == "pacer, drop":
            report.target(
                f"{n} subjects paced mean rate", f["rate_mean"], ">=", 0.95 * NOMINAL_HZ, "Hz"
            )
        if label == "pacer, block":
            report.target(f"{n} subjects blocking pacer lost", f["lost"], "==", 0)
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
