"""Where injected samples come from: a CSV file or a built-in scenario (pure code).

Scenario subjects: ``salad`` uses the profile (start, workspace scale, speed, personal
goal biases) of :func:`salad_profile`: ``subject<K>`` with seed S is the same person as
``subject<K>`` of ``kobo generate salad --seed S`` (so a library learned from generated
demonstrations can be tried on that person's live stream); any other name gets its own
person drawn from (seed, name). ``pickplace`` runs the task of thesis fig. 3.5 with the
layout of :mod:`kobo.scenarios.pickplace`.
"""

from __future__ import annotations

import dataclasses
import itertools
import re
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from kobo.common.formats import WristStream, read_stream
from kobo.scenarios.motion import (
    RATE_HZ,
    MarkerNoise,
    Piece,
    SampledStream,
    StreamSampler,
)
from kobo.scenarios.pickplace import PickPlaceHuman
from kobo.scenarios.salad import SubjectProfile, salad_segments, salad_subjects
from kobo.services.mocap.injector import Sample, chunk_samples, looped, stream_samples

__all__ = [
    "SCENARIOS",
    "file_samples",
    "profile_generator",
    "salad_profile",
    "scenario_pieces",
    "scenario_samples",
    "scenario_stream",
    "take",
]

SCENARIOS = ("salad", "pickplace")


def file_samples(path: Path | str, *, loop: bool = False) -> Iterator[Sample]:
    """Samples of a wrist-stream CSV (raises FormatError on a bad file)."""
    stream = read_stream(path)
    return looped(stream) if loop else stream_samples(stream)


def salad_profile(subject: str, seed: int) -> SubjectProfile:
    """The salad-task person called ``subject`` for ``seed`` (see the module docstring)."""
    match = re.fullmatch(r"subject([1-9][0-9]{0,3})", subject)
    if match:
        # The same derivation as `kobo generate salad` (profiles from the first child).
        k = int(match.group(1))
        return salad_subjects(k, profile_generator(seed))[k - 1]
    rng = np.random.default_rng([seed, zlib.crc32(subject.encode())])
    return dataclasses.replace(salad_subjects(1, rng)[0], name=subject)


def profile_generator(seed: int) -> np.random.Generator:
    """The generator salad profiles are drawn from for ``seed`` (the data use another)."""
    return np.random.default_rng(seed).spawn(2)[0]


def scenario_pieces(
    scenario: str, subject: str, seed: int, rng: np.random.Generator
) -> Iterator[Piece]:
    """The endless segment sequence of a scenario for one subject; motion drawn from ``rng``."""
    if scenario == "salad":
        return salad_segments(salad_profile(subject, seed), rng)
    if scenario == "pickplace":
        return PickPlaceHuman(rng).segments()
    raise ValueError(f"unknown scenario {scenario!r}; known: {', '.join(SCENARIOS)}")


def _sampler(noise_std_m: float, rng: np.random.Generator) -> StreamSampler:
    noise = MarkerNoise(rng, std_m=noise_std_m, white_std_m=min(0.002, noise_std_m))
    return StreamSampler(noise, RATE_HZ)


def scenario_sampled(
    scenario: str, subject: str, seed: int, duration_s: float, *, noise_std_m: float = 0.01
) -> SampledStream:
    """``duration_s`` of a scenario with its clean positions and segments."""
    motion_rng, noise_rng = np.random.default_rng(seed).spawn(2)
    pieces = scenario_pieces(scenario, subject, seed, motion_rng)
    return _sampler(noise_std_m, noise_rng).collect(pieces, duration_s)


def scenario_stream(
    scenario: str, subject: str, seed: int, duration_s: float, *, noise_std_m: float = 0.01
) -> WristStream:
    """``duration_s`` of a scenario as a finite stream (what ``kobo generate stream`` writes)."""
    return scenario_sampled(scenario, subject, seed, duration_s, noise_std_m=noise_std_m).stream


def scenario_samples(
    scenario: str,
    subject: str,
    seed: int,
    *,
    duration_s: float = 0.0,
    loop: bool = False,
    noise_std_m: float = 0.01,
) -> Iterator[Sample]:
    """Samples of a scenario: endless when ``duration_s`` is 0, else ``duration_s`` long
    (repeated when ``loop``). The same seed gives the same samples either way."""
    if duration_s > 0:
        stream = scenario_stream(scenario, subject, seed, duration_s, noise_std_m=noise_std_m)
        return looped(stream) if loop else stream_samples(stream)
    motion_rng, noise_rng = np.random.default_rng(seed).spawn(2)
    pieces = scenario_pieces(scenario, subject, seed, motion_rng)
    chunks = ((t, x) for t, x, _, _ in _sampler(noise_std_m, noise_rng).chunks(pieces))
    return chunk_samples(chunks)


def take(samples: Iterator[Sample], n: int) -> list[Sample]:
    """The first ``n`` samples (a convenience for tools and tests)."""
    return list(itertools.islice(samples, n))
