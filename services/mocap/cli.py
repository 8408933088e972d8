"""``kobo inject`` (replay a wrist stream onto the bus) and ``kobo generate`` (write data).

Files written by ``kobo generate``:

* ``salad --out DIR``: ``DIR/<subject>/<label>/<nnn>.csv`` (demonstration CSVs, ``t``,
  ``h_x,h_y,h_z``, ``r_q1..r_q7``), ``DIR/<subject>/calibration.csv`` (wrist stream) and
  ``DIR/subjects.json`` (the generated profiles and each demonstration's true goal).
* ``pickplace --out FILE.csv``: the wrist stream plus ``FILE.json`` with the layout, the
  true goals (D, E, B, C) and the visited-goal sequence with arrival/leave times.
* ``stream --scenario S --out FILE.csv``: a wrist stream of either scenario plus
  ``FILE.json`` listing its segments (kind, label, start, end).

All files are written atomically; ``--seed`` makes every output reproducible.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import click
import msgspec
import numpy as np

from kobo.common.flags import ServiceOptions, service_options
from kobo.common.formats import FormatError, write_demonstration, write_stream
from kobo.common.keys import Keys
from kobo.common.persist import atomic_write_text
from kobo.scenarios.motion import RATE_HZ
from kobo.scenarios.pickplace import LAYOUT, visits_of
from kobo.scenarios.salad import (
    calibration_stream,
    salad_demonstrations,
    salad_subjects,
)
from kobo.services.mocap.config import InjectConfig
from kobo.services.mocap.sources import (
    SCENARIOS,
    file_samples,
    profile_generator,
    scenario_sampled,
    scenario_samples,
)

__all__ = ["generate", "inject"]


def _check_subject(subject: str) -> None:
    try:
        Keys().wrist(subject)
    except ValueError as exc:
        raise click.UsageError(f"--subject: {exc}") from exc


@click.command()
@click.argument("file", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--subject", help="Subject name (key chunk) [default: alice].")
@click.option("--marker", help="FILE.c3d: the marker to stream (e.g. RWRA).")
@click.option("--speed", type=float, help="Replay speed factor [default: 1].")
@click.option("--loop/--no-loop", default=None, help="Repeat the stream instead of ending.")
@click.option("--scenario", type=click.Choice(SCENARIOS), help="Stream a built-in scenario.")
@click.option("--seed", type=int, help="Scenario seed [default: 0].")
@click.option("--duration", type=float, help="Scenario length in seconds [default: endless].")
@service_options
def inject(
    options: ServiceOptions,
    file: Path | None,
    subject: str | None,
    marker: str | None,
    speed: float | None,
    loop: bool | None,
    scenario: str | None,
    seed: int | None,
    duration: float | None,
) -> None:
    """Publish a wrist stream (FILE.csv, FILE.c3d --marker M, or --scenario) on
    kobo/<cell>/mocap/<subject>/wrist."""
    from kobo.common.service import run_service
    from kobo.services.mocap.service import InjectorService

    config = options.load(InjectConfig, section="inject")
    given: dict[str, Any] = {
        "subject": subject,
        "speed": speed,
        "loop": loop,
        "scenario": scenario,
        "seed": seed,
        "duration_s": duration,
    }
    try:
        config = msgspec.convert(
            {
                **msgspec.structs.asdict(config),
                **{k: v for k, v in given.items() if v is not None},
            },
            InjectConfig,
        )
    except msgspec.ValidationError as exc:
        raise click.UsageError(f"bad option: {exc}") from exc
    _check_subject(config.subject)
    if (file is None) == (not config.scenario):
        raise click.UsageError("give either FILE.csv or --scenario, not both or neither")
    is_c3d = file is not None and file.suffix.lower() == ".c3d"
    if marker is not None and not is_c3d:
        raise click.UsageError("--marker is for C3D files (FILE.c3d)")
    if is_c3d and file is not None:
        if marker is None:
            raise click.UsageError("a C3D file needs --marker NAME (e.g. --marker RWRA)")
        from kobo.services.mocap.c3d import read_c3d_marker
        from kobo.services.mocap.injector import looped, stream_samples

        try:
            found = read_c3d_marker(file, marker, subject)
        except FormatError as exc:
            raise click.ClickException(str(exc)) from exc
        click.echo(
            f"{file}: marker {found.label} at {found.rate_hz:g} Hz ({found.units} -> m), "
            f"{found.frames} frames, {found.gaps} gaps dropped",
            err=True,
        )
        stream = found.stream
        samples = looped(stream) if config.loop else stream_samples(stream)
    elif file is not None:
        try:
            samples = file_samples(file, loop=config.loop)
        except FormatError as exc:
            raise click.ClickException(str(exc)) from exc
    else:
        samples = scenario_samples(
            config.scenario,
            config.subject,
            config.seed,
            duration_s=config.duration_s,
            loop=config.loop,
            noise_std_m=config.noise_std_m,
        )
    raise SystemExit(run_service(InjectorService(config, samples), options.bus))


@click.group()
def generate() -> None:
    """Write generated demonstrations and wrist streams to disk."""


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise click.UsageError(f"{name} must be positive, got {value}")


def _vector(a: Any) -> list[float]:
    return [round(float(v), 6) for v in np.asarray(a).reshape(-1)]


@generate.command("salad")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=Path))
@click.option("--subjects", default=3, show_default=True, help="Number of subjects.")
@click.option("--per-skill", default=10, show_default=True, help="Demonstrations per skill.")
@click.option("--seed", default=0, show_default=True)
@click.option("--noise-std", "noise_std_m", default=0.01, show_default=True, help="Metres.")
def generate_salad(out: Path, subjects: int, per_skill: int, seed: int, noise_std_m: float) -> None:
    """Salad demonstrations (5 skills) and a calibration recording per subject."""
    if subjects < 1 or per_skill < 1:
        raise click.UsageError("--subjects and --per-skill must be >= 1")
    if noise_std_m < 0:
        raise click.UsageError("--noise-std must be >= 0")
    # profile_generator(seed) is the first child: `kobo inject --scenario salad
    # --subject subject<K> --seed S` streams the same person as subject<K> here.
    data_rng = np.random.default_rng(seed).spawn(2)[1]
    profiles = salad_subjects(subjects, profile_generator(seed))
    manifest: dict[str, Any] = {"seed": seed, "rate_hz": RATE_HZ, "subjects": []}
    count = 0
    for profile, rng in zip(profiles, data_rng.spawn(len(profiles)), strict=True):
        demo_rng, calibration_rng = rng.spawn(2)
        demos = salad_demonstrations(profile, per_skill, demo_rng, noise_std_m=noise_std_m)
        entry: dict[str, Any] = {**msgspec.to_builtins(profile), "demonstrations": []}
        for labeled in demos:
            name = f"{labeled.label}/{labeled.index:03d}.csv"
            write_demonstration(out / profile.name / name, labeled.demo)
            entry["demonstrations"].append({"file": name, "goal_m": _vector(labeled.goal_m)})
            count += 1
        calibration = calibration_stream(profile, calibration_rng, noise_std_m=noise_std_m)
        write_stream(out / profile.name / "calibration.csv", calibration)
        manifest["subjects"].append(entry)
    atomic_write_text(out / "subjects.json", json.dumps(manifest, indent=1) + "\n")
    click.echo(f"wrote {count} demonstrations and {len(profiles)} calibrations to {out}")


@generate.command("pickplace")
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--duration", default=120.0, show_default=True, help="Seconds.")
@click.option("--seed", default=0, show_default=True)
@click.option("--noise-std", "noise_std_m", default=0.01, show_default=True, help="Metres.")
def generate_pickplace(out: Path, duration: float, seed: int, noise_std_m: float) -> None:
    """A pick-and-place wrist stream plus FILE.json with true goals and visits."""
    _positive("--duration", duration)
    from kobo.scenarios.pickplace import pickplace_stream

    scenario = pickplace_stream(seed, duration, noise_std_m=noise_std_m)
    write_stream(out, scenario.sampled.stream)
    sidecar = {
        "seed": seed,
        "duration_s": duration,
        "rate_hz": RATE_HZ,
        "noise_std_m": noise_std_m,
        "layout_m": {k: list(v) for k, v in dataclasses.asdict(LAYOUT).items()},
        "goals_m": {k: _vector(v) for k, v in scenario.goals_m.items()},
        "visits": [
            {
                "goal": v.goal,
                "arrive_s": round(v.arrive_s, 6),
                "leave_s": round(v.leave_s, 6),
                "position_m": _vector(v.position_m),
            }
            for v in scenario.visits
        ],
    }
    atomic_write_text(out.with_suffix(".json"), json.dumps(sidecar, indent=1) + "\n")
    click.echo(
        f"wrote {len(scenario.sampled.stream)} samples, {len(scenario.visits)} visits to {out}"
    )


@generate.command("stream")
@click.option("--scenario", required=True, type=click.Choice(SCENARIOS))
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--subject", default="alice", show_default=True)
@click.option("--duration", default=60.0, show_default=True, help="Seconds.")
@click.option("--seed", default=0, show_default=True)
@click.option("--noise-std", "noise_std_m", default=0.01, show_default=True, help="Metres.")
def generate_stream(
    scenario: str, out: Path, subject: str, duration: float, seed: int, noise_std_m: float
) -> None:
    """A scenario wrist stream (what `kobo inject --scenario` sends) plus FILE.json segments."""
    _positive("--duration", duration)
    _check_subject(subject)
    sampled = scenario_sampled(scenario, subject, seed, duration, noise_std_m=noise_std_m)
    write_stream(out, sampled.stream)
    sidecar = {
        "scenario": scenario,
        "subject": subject,
        "seed": seed,
        "duration_s": duration,
        "rate_hz": RATE_HZ,
        "segments": [
            {
                "kind": p.kind,
                "label": p.label,
                "start_s": round(p.t_start_s, 6),
                "end_s": round(p.t_end_s, 6),
            }
            for p in sampled.segments
        ],
        "visits": [
            {"goal": v.goal, "arrive_s": round(v.arrive_s, 6), "leave_s": round(v.leave_s, 6)}
            for v in visits_of(sampled)
        ],
    }
    atomic_write_text(out.with_suffix(".json"), json.dumps(sidecar, indent=1) + "\n")
    click.echo(f"wrote {len(sampled.stream)} samples to {out}")


@generate.command("skills")
@click.option("--task", type=click.Choice(["sorting", "kitchen"]), required=True)
@click.option("--out", required=True, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--per-skill", default=8, show_default=True, help="Demonstrations per skill.")
@click.option("--seed", default=0, show_default=True)
def generate_skills(task: str, out: Path, per_skill: int, seed: int) -> None:
    """Task-space skills of every learner action (ProMPs from generated demonstrations).

    FILE is the library the adaptation service executes named skills from and the learner
    plans with (format: kobo.common.promp.task.save_promps).
    """
    from kobo.common.promp.task import save_promps
    from kobo.scenarios.robot_tasks import learn_task_skills

    if per_skill < 2:
        raise click.UsageError(f"--per-skill must be at least 2, got {per_skill}")
    promps = learn_task_skills(task, np.random.default_rng(seed), per_skill)
    save_promps(out, promps)
    click.echo(f"wrote {len(promps)} {task} skills to {out}")
