"""Faults against a real `kobo up`: kill -9 and SIGSTOP of every service, router included.

Starts every service under supervisord with the pick-and-place person injected, measures
the stream rates, then for each service: kill -9 (time until its token is gone, back, and
its data flows again) and SIGSTOP for 5 s then SIGCONT (token gone within the lease? back
after SIGCONT?), the sim's braking time when adaptation stalls, and last kill -9 of the
router (every token back, the streams' rates again). Baseline: the rates before any fault
and the lease (2 s). Restarts are supervisord's spawn counts.

    .venv/bin/python benchmarks/faults.py [--quick] [--json]

``--quick`` kills only router, sim and perception and pauses only adaptation.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from kobo.bench.faults import (
    Recovery,
    Stack,
    brake_time_when_adaptation_stalls,
    kill_and_recover,
    pause_and_resume,
    probe_for,
    stream_rate_hz,
    watching,
)
from kobo.bench.report import Report
from kobo.common import messages as m

SERVICES = ("sim", "bridge", "perception", "skills", "adaptation", "learner", "teach")
STREAMS = ("sim/joint_state", "mocap/alice/wrist", "perception/alice/prediction")
LEASE_S = 2.0


def _rate(rates: dict[str, float], path: str) -> float:
    return rates.get(f"kobo/lab/{path}", 0.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--pause-s", type=float, default=5.0)
    parser.add_argument("--settle-s", type=float, default=3.0, help="after the router is back")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args()
    report = Report("faults", json_output=args.json)
    kills = ("sim", "perception") if args.quick else SERVICES
    pauses = ("adaptation",) if args.quick else SERVICES
    stack = Stack(
        Path(tempfile.mkdtemp(prefix="kobo-faults-")),
        SERVICES,
        extra=("--inject", "pickplace"),
        injectors=("inject-alice",),
    )
    up_s = stack.up()
    rows: list[Recovery] = []
    try:
        with watching(stack) as watch:
            bus = watch.bus
            before = stream_rate_hz(bus, 5.0)
            for name in kills:
                rows.append(kill_and_recover(stack, watch, name, probe_for(name, bus)))
            brake_s = brake_time_when_adaptation_stalls(stack, watch)
            for name in pauses:
                rows.append(
                    pause_and_resume(stack, watch, name, probe_for(name, bus), args.pause_s)
                )
            rtf_before = bus.query(bus.keys.sim_status, m.SimStatusRequest()).real_time_factor
            router = kill_and_recover(stack, watch, "router", probe_for("sim", bus))
            rows.append(router)
            time.sleep(args.settle_s)  # routes re-form after the reconnect: then the window
            after = stream_rate_hz(bus, 5.0)
            rtf_after = bus.query(bus.keys.sim_status, m.SimStatusRequest()).real_time_factor
        spawns = stack.spawns()
    finally:
        stack.down()

    report.out(f"kobo up of {len(SERVICES)} services + injector: {up_s:.1f} s")
    report.out(f"\n{'fault':<24} {'token gone s':>12} {'token back s':>12} {'data back s':>12}")
    fmt = lambda v: f"{v:12.2f}" if v is not None else f"{'never':>12}"  # noqa: E731
    for r in rows:
        report.out(
            f"{r.fault + ' ' + r.service:<24} {fmt(r.token_gone_s)} {fmt(r.token_back_s)} "
            f"{fmt(r.data_back_s)}"
        )
        report.figure(f"{r.fault} {r.service}", r.__dict__)
    report.out("(SIGSTOP: back times from SIGCONT; kill -9: from the kill)")
    report.out(f"\nsim brakes after adaptation stalls: {fmt(brake_s).strip()} s")
    report.out(f"\n{'stream (Hz)':<36} {'before':>8} {'after router kill':>18}")
    for path in STREAMS:
        report.out(f"{path:<36} {_rate(before, path):8.1f} {_rate(after, path):18.1f}")
    report.out(f"{'sim real-time factor':<36} {rtf_before:8.2f} {rtf_after:18.2f}")
    expected_spawns = {name: 1 + (name in kills) for name in ("router", *SERVICES)}
    expected_spawns["router"] = 2
    restarts = {n: spawns.get(n, 0) - expected_spawns.get(n, 1) for n in expected_spawns}
    report.out(f"\nunexpected restarts (crashes): {restarts}")
    report.figure("rates_before_hz", before)
    report.figure("rates_after_hz", after)
    report.figure("unexpected_restarts", restarts)

    for r in rows:
        if r.fault == "kill -9" and r.service != "router":
            back = r.data_back_s if r.data_back_s is not None else float("inf")
            report.target(f"kill -9 {r.service}: data again", back, "<=", 10.0, "s")
        elif r.fault == "SIGSTOP":
            gone = r.token_gone_s if r.token_gone_s is not None else float("inf")
            report.target(
                f"SIGSTOP {r.service}: token gone", gone, "<=", LEASE_S + 1.0, "s", "lease 2 s"
            )
            back = r.data_back_s if r.data_back_s is not None else float("inf")
            report.target(f"SIGSTOP {r.service}: data after SIGCONT", back, "<=", 10.0, "s")
    back = router.token_back_s if router.token_back_s is not None else float("inf")
    report.target("kill -9 router: every service back", back, "<=", 10.0, "s", "issue 11")
    for path in STREAMS:
        ratio = _rate(after, path) / max(_rate(before, path), 1e-9)
        report.target(f"{path} rate after / before", ratio, ">=", 0.9)
    report.target("sim brakes when adaptation stalls", brake_s or float("inf"), "<=", 1.0, "s")
    report.target("crash restarts", sum(max(0, v) for v in restarts.values()), "==", 0)
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
