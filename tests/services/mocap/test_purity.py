"""The algorithmic mocap modules never import zenoh (only service.py and cli.py may)."""

from __future__ import annotations

import subprocess
import sys

PURE = (
    "services.mocap.streams",
    "services.mocap.injector",
    "services.mocap.sources",
    "services.mocap.config",
    "services.mocap.scenarios.motion",
    "services.mocap.scenarios.salad",
    "services.mocap.scenarios.pickplace",
)


def test_pure_modules_do_not_import_zenoh() -> None:
    code = (
        "import sys\n"
        + "".join(f"import {name}\n" for name in PURE)
        + "print('zenoh' in sys.modules, 'common.bus' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
