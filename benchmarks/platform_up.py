"""`kobo up` as a user sees it: rates on the bus and restart time after `kill -9` of the sim.

Starts `kobo up --only sim --inject pickplace` on a free port, watches it with a plain zenoh
client session (no project code), measures wrist-pose and joint-state rates over a window,
kills the sim with SIGKILL and measures how long its liveliness token is gone and how long
until joint states flow again. Baseline: the nominal rates (injector 150 Hz, sim config).

    .venv/bin/python benchmarks/platform_up.py [--window-s 5]
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh

from kobo.bench.report import Report

BIN = Path(sys.executable).parent


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--window-s", type=float, default=5.0)
    parser.add_argument("--quick", action="store_true", help="2 s window")
    parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    args = parser.parse_args()
    report = Report("platform_up", json_output=args.json)
    window_s = 2.0 if args.quick else args.window_s
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    run_dir = Path(tempfile.mkdtemp(prefix="kobo-up-"))
    up = [str(BIN / "kobo"), "up", "--listen", endpoint, "--only", "sim", "--inject", "pickplace"]
    subprocess.run([*up, "--run-dir", str(run_dir)], check=True, capture_output=True)
    lock = threading.Lock()
    counts = {"wrist": 0, "joint": 0}
    token: dict[str, float] = {}
    try:
        config = zenoh.Config()
        config.insert_json5("mode", '"client"')
        config.insert_json5("connect/endpoints", f'["{endpoint}"]')
        config.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(config) as session:

            def bump(name: str) -> None:
                with lock:
                    counts[name] += 1

            def on_token(sample: zenoh.Sample) -> None:
                if str(sample.key_expr).endswith("/sim"):
                    kind = "put" if sample.kind == zenoh.SampleKind.PUT else "delete"
                    token[kind] = time.monotonic()

            session.declare_subscriber("kobo/lab/mocap/*/wrist", lambda _s: bump("wrist"))
            session.declare_subscriber("kobo/lab/sim/joint_state", lambda _s: bump("joint"))
            session.liveliness().declare_subscriber("kobo/lab/@alive/*", on_token, history=True)
            time.sleep(1.0)  # let both streams settle before the window
            with lock:
                start = dict(counts)
            t0 = time.monotonic()
            time.sleep(window_s)
            with lock:
                rates = {k: (counts[k] - start[k]) / (time.monotonic() - t0) for k in counts}
            pid = subprocess.run(
                [str(BIN / "supervisorctl"), "-c", str(run_dir / "supervisord.conf"), "pid", "sim"],
                capture_output=True,
                text=True,
                check=True,
            ).stdout.strip()
            token.clear()
            killed = time.monotonic()
            os.kill(int(pid), signal.SIGKILL)
            while "put" not in token and time.monotonic() - killed < 30:
                time.sleep(0.005)
            with lock:
                before = counts["joint"]
            while time.monotonic() - killed < 30:
                with lock:
                    if counts["joint"] > before + 10:
                        break
                time.sleep(0.005)
            flowing = time.monotonic()
    finally:
        subprocess.run([str(BIN / "kobo"), "down", "--run-dir", str(run_dir)], capture_output=True)
    report.out(f"kobo up, plain zenoh client on {endpoint}, {window_s:.0f} s window")
    report.out(f"{'figure':<36} {'measured':>10} {'target':>10}")
    report.out(f"{'wrist poses (Hz)':<36} {rates['wrist']:10.1f} {'>= 140':>10}")
    report.out(f"{'joint states (Hz)':<36} {rates['joint']:10.1f} {'>= 100':>10}")
    gone = token.get("delete", float("nan")) - killed
    back = token.get("put", float("nan")) - killed
    report.out(f"{'sim token gone after kill (s)':<36} {gone:10.3f}")
    report.out(f"{'sim token back after kill (s)':<36} {back:10.2f} {'<= 5':>10}")
    report.out(f"{'joint states flowing again (s)':<36} {flowing - killed:10.2f}")
    report.figure("wrist_hz", rates["wrist"])
    report.figure("joint_hz", rates["joint"])
    report.target("wrist poses", rates["wrist"], ">=", 140.0, "Hz", "injector 150 Hz")
    report.target("joint states", rates["joint"], ">=", 100.0, "Hz", "sim >= 100 Hz")
    report.target("sim token back after kill -9", back, "<=", 5.0, "s")
    report.target("joint states flowing again", flowing - killed, "<=", 10.0, "s")
    return report.finish()


if __name__ == "__main__":
    raise SystemExit(main())
