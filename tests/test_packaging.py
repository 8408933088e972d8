"""Packaging: collision-free import names, every package shipped, typed."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).parents[1]


def test_a_foreign_common_or_services_package_does_not_shadow_kobo(tmp_path: Path) -> None:
    for name in ("common", "services"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text("")
        (tmp_path / name / "messages.py").write_text("MINE = True\n")
    script = tmp_path / "script.py"
    script.write_text(
        "import common.messages, services.messages\n"
        "from kobo.common.messages import WristPose\n"
        "from kobo.services.sim.config import SimConfig\n"
        "print(common.messages.MINE, services.messages.MINE, WristPose.__name__, SimConfig())\n"
    )
    out = subprocess.run(
        [sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, check=False
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("True True WristPose SimConfig(")


def test_every_package_folder_is_shipped_under_its_kobo_name() -> None:
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = setuptools["package-dir"]
    declared = set(setuptools["packages"])
    found = set()
    for package, folder in folders.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            parts = init.parent.relative_to(ROOT / folder).parts
            found.add(".".join((package, *parts)))
        assert (ROOT / folder / "py.typed").is_file(), f"{folder}/py.typed missing"
    assert found == declared, f"add to [tool.setuptools] packages: {sorted(found - declared)}"
