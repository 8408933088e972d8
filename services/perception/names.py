"""File names derived from subject names: safe, reversible, distinct on every file system.

A subject is a key chunk (``CHUNK_PATTERN``: letters, digits, ``_ . -``, at most 64), which
the bus checks before perception sees it. Its file stem still goes through an encoding of
its own, so that a state file can never be named by outside input: lower-case letters,
digits and ``-`` stay, every other character becomes ``_`` and two hex digits (``Alice`` ->
``_41lice``, ``a.b`` -> ``a_2eb``). The stem is at most 192 characters (a file system's 255
leaves room for suffixes), two subjects that differ only in case get two files on
case-insensitive file systems, and the stem decodes back to the subject at start.
"""

from __future__ import annotations

import re

from kobo.common.keys import check_chunk

__all__ = ["file_stem", "subject_of_stem"]

_KEPT = re.compile(r"[a-z0-9-]")
_STEM = re.compile(r"(?:[a-z0-9-]|_[0-9a-f]{2})+")


def file_stem(subject: str) -> str:
    """The file stem of ``subject`` (ValueError unless it is a valid key chunk)."""
    check_chunk("subject", subject)
    return "".join(c if _KEPT.fullmatch(c) else f"_{ord(c):02x}" for c in subject)


def subject_of_stem(stem: str) -> str | None:
    """The subject :func:`file_stem` made ``stem`` from, or None for any other name."""
    if not _STEM.fullmatch(stem):
        return None
    name = re.sub(r"_([0-9a-f]{2})", lambda m: chr(int(m.group(1), 16)), stem)
    try:
        check_chunk("subject", name)
    except ValueError:
        return None
    return name if file_stem(name) == stem else None
