"""The README's examples run as written: files they use are made first, paths are the ones
the services load."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from kobo.services.skills.config import SkillsConfig

README = Path(__file__).resolve().parents[2] / "README.md"


def _commands() -> list[list[str]]:
    blocks = re.findall(r"```sh\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    lines = [line.split("#", 1)[0].strip() for block in blocks for line in block.splitlines()]
    return [shlex.split(line) for line in lines if "kobo" in line.split(" ")[0]]


def test_every_file_an_example_injects_is_made_by_an_example_before() -> None:
    made: set[str] = set()
    for words in _commands():
        if "--out" in words:
            made.add(words[words.index("--out") + 1])
        if words[1:2] == ["inject"] and len(words) > 2 and not words[2].startswith("-"):
            assert words[2] in made, f"{' '.join(words)}: nothing in the README makes {words[2]}"


def test_the_library_the_examples_learn_into_is_the_one_the_service_loads() -> None:
    learned = [w[w.index("--library") + 1] for w in _commands() if w[1:3] == ["skills", "learn"]]
    assert learned, "no `kobo skills learn` example"
    assert all(path == SkillsConfig().library_path for path in learned), learned
