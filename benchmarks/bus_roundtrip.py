"""Bus round trip through the router: 1 KB request -> echo -> reply, p50/p99.

Two client sessions (pinger, echoer) connected to an in-process router, as services are in
production. Baseline in the same run: the same ping-pong between two subscribers of one
session (no network hop), which bounds what zenoh itself costs in-process.

    .venv/bin/python benchmarks/bus_roundtrip.py [--quick]
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time

import zenoh

from kobo.bench.report import Report
from kobo.common.bus import BusConfig, open_session
from kobo.common.testing import free_endpoint, in_process_router


def ping_pong(ping_session: zenoh.Session, echo_session: zenoh.Session, n: int) -> list[float]:
    payload = b"x" * 1024
    got = threading.Event()
    echo_pub = echo_session.declare_publisher("bench/pong", express=True)
    echo_sub = echo_session.declare_subscriber("bench/ping", lambda s: echo_pub.put(s.payload))
    ping_pub = ping_session.declare_publisher("bench/ping", express=True)
    ping_sub = ping_session.declare_subscriber("bench/pong", lambda _s: got.set())
    deadline = time.monotonic() + 5.0
    while not ping_pub.matching_status.matching and time.monotonic() < deadline:  # type: ignore[attr-defined]
        time.sleep(0.01)
    samples = []
    for i in range(n + 50):
        got.clear()
        start = time.perf_counter()
        ping_pub.put(payload)
        if not got.wait(1.0):
            continue
        if i >= 50:  # warm-up
            samples.append((time.perf_counter() - start) * 1e3)
    for entity in (ping_sub, ping_pub, echo_sub, echo_pub):
        entity.undeclare()  # type: ignore[no-untyped-call]
    return samples


def pct(values: list[float], q: float) -> float:
    return statistics.quantiles(values, n=100)[int(q) - 1] if len(values) > 1 else float("nan")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("-n", type=int, default=2000)
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args()
    report = Report("bus_roundtrip", json_output=args.json)
    n = 300 if args.quick else args.n
    with in_process_router(free_endpoint()) as endpoint:
        cfg = BusConfig(connect=(endpoint,))
        with open_session(cfg) as a, open_session(cfg) as b:
            routed = ping_pong(a, b, n)
        with open_session(cfg) as a:
            local = ping_pong(a, a, n)
    report.out(f"bus round trip, 1 KB payload, {n} samples (ms)")
    report.out(f"{'path':<40} {'p50':>8} {'p99':>8} {'max':>8}")
    for name, values in (
        ("client -> router -> client (Kobo)", routed),
        ("same session, local (baseline)", local),
    ):
        report.out(f"{name:<40} {pct(values, 50):8.3f} {pct(values, 99):8.3f} {max(values):8.3f}")
    report.figure("routed_p50_ms", pct(routed, 50))
    report.figure("routed_p99_ms", pct(routed, 99))
    report.figure("local_p50_ms", pct(local, 50))
    # docs/shared DESIGN measured ~0.35 ms median on these machines; 1 ms leaves room for load
    report.target("routed round trip p50", pct(routed, 50), "<=", 1.0, "ms", "DESIGN ~0.35 ms")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
