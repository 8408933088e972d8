"""The algorithmic mocap modules never import zenoh (only service.py and cli.py may)."""

from __future__ import annotations

import subprocess
import sys

PURE = (
    "kobo.common.formats",
    "kobo.services.mocap.injector",
    "kobo.services.mocap.sources",
    "kobo.services.mocap.config",
    "kobo.scenarios.motion",
    "kobo.scenarios.salad",
    "kobo.scenarios.pickplace",
)


def test_pure_modules_do_not_import_zenoh() -> None:
    code = (
        "import sys\n"
        + "".join(f"import {name}\n" for name in PURE)
        + "print('zenoh' in sys.modules, 'kobo.common.bus' in sys.modules)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
