"""Run every benchmark in this folder, one after the other, and print their figures.

    .venv/bin/python benchmarks/run_all.py [--quick] [NAME ...]

``--quick`` passes ``--quick`` to each script (shorter runs, noisier figures). NAME limits
the run to scripts whose file name contains it (e.g. ``skills``). Scripts run in their
own interpreter so one benchmark's threads or BLAS settings never colour another's.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("names", nargs="*")
    args = parser.parse_args()
    scripts = sorted(p for p in HERE.glob("*.py") if p.name != Path(__file__).name)
    if args.names:
        scripts = [p for p in scripts if any(n in p.stem for n in args.names)]
    failed = []
    for script in scripts:
        print(f"\n=== {script.stem} ===", flush=True)
        started = time.monotonic()
        command = [sys.executable, str(script), *(["--quick"] if args.quick else [])]
        result = subprocess.run(command, cwd=HERE.parent, check=False)
        print(f"--- {script.stem}: exit {result.returncode}, {time.monotonic() - started:.0f} s")
        if result.returncode != 0:
            failed.append(script.stem)
    if failed:
        print(f"\nfailed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
