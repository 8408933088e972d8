"""Record and replay in MCAP: does ``kobo replay`` give back the wrist stream at its rate?

Setup, as a user runs it: an in-process router; ``kobo inject --scenario pickplace`` streams
a 150 Hz wrist for ``--duration`` seconds while ``kobo record --keys 'mocap/**'`` writes it
to an MCAP file (both real CLI processes). Then a fresh router; a subscriber of this
process counts what arrives while ``kobo replay FILE --keys 'mocap/**'`` republishes the
file. Baseline in the same run: the recording itself (its message count and its rate, from
the log times the recorder stamped at arrival).

Figures: recorded count and rate; replayed count and rate at the subscriber (first to last
arrival); their ratios; the worst gap between arrivals. Target (issue 13): count and rate
within 2 % of the recording's.

    .venv/bin/python benchmarks/replay_rate.py [--quick] [--duration S] [--speed X] [--json]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from kobo.bench.report import Report
from kobo.cli.record import read_mcap
from kobo.common.logs import configure_logging
from kobo.common.testing import client_bus, free_endpoint, in_process_router

KOBO = str(Path(sys.executable).with_name("kobo"))
SUBJECT = "alice"


def _kobo(*args: str) -> list[str]:
    return [KOBO, *args, "--log-level", "warning"]


def record_stream(endpoint: str, path: Path, duration_s: float) -> None:
    """``kobo inject`` into ``kobo record`` through a router at ``endpoint``."""
    recorder = subprocess.Popen(
        _kobo("record", str(path), "--keys", "mocap/**", "--connect", endpoint),
        stdout=sys.stderr,  # stdout is the report's (one JSON object under --json)
    )
    try:
        # The injector starts streaming once the recorder subscribes (it starts slower).
        subprocess.run(
            _kobo(
                "inject",
                "--scenario",
                "pickplace",
                "--duration",
                f"{duration_s:g}",
                "--subject",
                SUBJECT,
                "--connect",
                endpoint,
                "--set",
                "wait_subscriber_s=60",
            ),
            check=True,
            timeout=duration_s * 3 + 30,
            stdout=sys.stderr,
        )
        time.sleep(0.5)  # the last samples reach the recorder
    finally:
        recorder.terminate()  # SIGTERM: the recorder writes its summary and index
        recorder.wait(timeout=30)


def replay_and_count(endpoint: str, path: Path, speed: float) -> np.ndarray:
    """Arrival times (monotonic, s) of the wrist samples ``kobo replay`` republishes."""
    arrivals: list[float] = []
    lock = threading.Lock()

    def arrived(_key: str, _payload: bytes) -> None:
        now = time.monotonic()
        with lock:
            arrivals.append(now)

    with client_bus(endpoint, service="bench") as bus:
        bus.subscribe_raw(bus.keys.wrist(SUBJECT), arrived)
        subprocess.run(
            _kobo(
                "replay",
                str(path),
                "--keys",
                "mocap/**",
                "--speed",
                f"{speed:g}",
                "--connect",
                endpoint,
            ),
            check=True,
            timeout=600,
            stdout=sys.stderr,
        )
        time.sleep(0.5)  # the last samples arrive
        with lock:
            return np.array(arrivals)


def _rate_hz(times_s: np.ndarray) -> float:
    return float((len(times_s) - 1) / (times_s[-1] - times_s[0])) if len(times_s) > 1 else 0.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a 5 s recording")
    parser.add_argument("--duration", type=float, default=30.0, help="recording length, s")
    parser.add_argument("--speed", type=float, default=1.0, help="replay speed factor")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if args.duration <= 0 or args.speed <= 0:
        parser.error("--duration and --speed must be positive")
    report = Report("replay_rate", json_output=args.json)
    configure_logging("console", "warning")
    duration_s = 5.0 if args.quick else args.duration
    with tempfile.TemporaryDirectory(prefix="kobo-replay-") as tmp:
        path = Path(tmp) / "session.mcap"
        with in_process_router(free_endpoint()) as endpoint:
            record_stream(endpoint, path, duration_s)
        log_times_s = np.array([r.log_time_ns / 1e9 for r in read_mcap(path)])
        with in_process_router(free_endpoint()) as endpoint:
            arrivals_s = replay_and_count(endpoint, path, args.speed)
    recorded_n, replayed_n = len(log_times_s), len(arrivals_s)
    recorded_hz = _rate_hz(log_times_s) * args.speed
    replayed_hz = _rate_hz(arrivals_s)
    worst_gap_ms = float(np.diff(arrivals_s).max() * 1e3) if replayed_n > 1 else float("nan")
    report.out(f"\nwrist stream, {duration_s:g} s recorded, replayed at x{args.speed:g}\n")
    report.out(f"{'':<22}{'count':>8}{'rate Hz':>10}")
    report.out(f"{'recorded (baseline)':<22}{recorded_n:>8}{recorded_hz:>10.1f}")
    report.out(f"{'replayed':<22}{replayed_n:>8}{replayed_hz:>10.1f}")
    report.out(f"worst gap between replayed samples: {worst_gap_ms:.1f} ms\n")
    for name, value in (
        ("recorded_count", recorded_n),
        ("replayed_count", replayed_n),
        ("recorded_rate_hz", recorded_hz),
        ("replayed_rate_hz", replayed_hz),
        ("worst_gap_ms", worst_gap_ms),
    ):
        report.figure(name, value)
    count_ratio = replayed_n / recorded_n if recorded_n else float("nan")
    rate_ratio = replayed_hz / recorded_hz if recorded_hz else float("nan")
    report.target("recorded samples", recorded_n, ">", 0.9 * 150.0 * duration_s)
    report.target("replayed / recorded count", abs(count_ratio - 1.0), "<=", 0.02, note="issue 13")
    report.target("replayed / recorded rate", abs(rate_ratio - 1.0), "<=", 0.02, note="issue 13")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
