"""The README's examples run as written: files they use are made first, paths are the ones
the services load."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from kobo.cli.supervise import DEFAULT_RUN_DIR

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
        # a CSV stream can be generated; a C3D recording comes from a real lab
        if words[1:2] == ["inject"] and len(words) > 2 and words[2].endswith(".csv"):
            assert words[2] in made, f"{' '.join(words)}: nothing in the README makes {words[2]}"


def test_the_library_the_examples_learn_into_is_one_kobo_up_serves() -> None:
    commands = _commands()
    learned = [w[w.index("--library") + 1] for w in commands if w[1:3] == ["skills", "learn"]]
    served = {
        w[w.index("--library") + 1] for w in commands if w[1:2] == ["up"] and "--library" in w
    }
    served.add(str(DEFAULT_RUN_DIR / "state" / "skills" / "library.kobo"))  # kobo up's default
    assert learned, "no `kobo skills learn` example"
    assert all(path in served for path in learned), (learned, served)
