"""What every benchmark prints: its figures, each target with a PASS/FAIL word, and ``--json``.

    report = Report("sim_rtf", json_output=args.json)
    report.figure("real_time_factor", 3.2)                  # a measured number
    report.target("real_time_factor", 3.2, ">=", 1.0)       # prints: target ... PASS
    raise SystemExit(report.finish())                       # 0 if every target passed

Without ``--json`` the lines go to stdout as the benchmark prints them; with ``--json`` the
benchmark's own table goes to stderr (:meth:`Report.out`) and stdout carries one JSON object
``{"benchmark", "figures", "targets": [{"name", "value", "op", "bound", "unit", "pass"}],
"pass"}``, for scripts and CI.
"""

from __future__ import annotations

import json
import math
import sys
from dataclasses import asdict, dataclass, field
from typing import Any, Literal, TextIO

__all__ = ["Report", "Target"]

Op = Literal["<", "<=", ">", ">=", "=="]


@dataclass(frozen=True)
class Target:
    name: str
    value: float
    op: Op
    bound: float
    unit: str = ""
    note: str = ""  # where the target comes from (the thesis, the issue, Franka)

    @property
    def passed(self) -> bool:
        v, b = self.value, self.bound
        if isinstance(v, float) and math.isnan(v):
            return False
        return {"<": v < b, "<=": v <= b, ">": v > b, ">=": v >= b, "==": v == b}[self.op]

    def line(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        note = f" ({self.note})" if self.note else ""
        verdict = "PASS" if self.passed else "FAIL"
        measured = f"{self.value:.4g}{unit} {self.op} {self.bound:g}{unit}"
        return f"target {self.name}: {measured}{note}: {verdict}"


@dataclass
class Report:
    benchmark: str
    json_output: bool = False
    figures: dict[str, Any] = field(default_factory=dict)
    targets: list[Target] = field(default_factory=list)

    @property
    def stream(self) -> TextIO:
        return sys.stderr if self.json_output else sys.stdout

    def out(self, text: str = "") -> None:
        """Print a line of the benchmark's own table (stderr under ``--json``)."""
        print(text, file=self.stream, flush=True)

    def figure(self, name: str, value: Any) -> None:
        self.figures[name] = value

    def target(
        self, name: str, value: float, op: Op, bound: float, unit: str = "", note: str = ""
    ) -> bool:
        target = Target(name, float(value), op, float(bound), unit, note)
        self.targets.append(target)
        self.out(target.line())
        return target.passed

    @property
    def passed(self) -> bool:
        return all(t.passed for t in self.targets)

    def finish(self) -> int:
        """Print the verdict (or the JSON object); the exit code: 0 if every target passed."""
        verdict = "PASS" if self.passed else "FAIL"
        self.out(f"{self.benchmark}: {len(self.targets)} targets: {verdict}")
        if self.json_output:
            document = {
                "benchmark": self.benchmark,
                "figures": self.figures,
                "targets": [{**asdict(t), "pass": t.passed} for t in self.targets],
                "pass": self.passed,
            }
            print(json.dumps(document, default=float), flush=True)
        return 0 if self.passed else 1
