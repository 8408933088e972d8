"""``kobo skills``: serve the skills service, learn/show a library file, evaluate.

- ``kobo skills serve [bus flags] [--config FILE] [--set key=value]``
- ``kobo skills learn DIR --library FILE``: learn every demonstration CSV below ``DIR`` (in
  sorted order, labels unseen) into ``FILE`` (created, or extended when it exists). A
  ``calibration.csv`` in a directory sets the workspace (eq. 2.15) of the demonstrations
  below it, named after that directory; without any, the bounding box of all demonstrations
  stands in for a calibration.
- ``kobo skills show FILE [--json]``
- ``kobo skills eval --train DIR [--test DIR] [--observe FRACTION] [--folds K] [--seed N]
  [--json]``: ``DIR/<label>/*.csv``; ``DIR/calibration.csv`` when present. Test
  demonstrations without a calibration use the training one (else the training bounding
  box, for both). ``--folds K`` pools TRAIN (and TEST) and cross-validates in K stratified
  folds (Table 2.1). Figures: recognition, ``robot_rmse`` (ours, conditioned),
  ``robot_rmse_unconditioned`` and ``robot_rmse_labeled`` (one ML ProMP per true label),
  all on the same observed fraction (``kobo.services.skills.evaluation``).
- ``kobo skills record --human NAME --guide NAME [--label NAME]``: record the next motion of
  NAME while the guide's wrist drives the sim (kinesthetic teaching), and teach the coupled
  demonstration (``kobo.services.skills.record``).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import click
import numpy as np
from threadpoolctl import threadpool_limits

from kobo.common.config import ConfigError, load_config
from kobo.common.flags import ServiceOptions, bus_config_from, bus_flags, service_options
from kobo.common.formats import (
    CALIBRATION_FILE,
    Demonstration,
    FormatError,
    find_calibrations,
    labeled_demonstrations,
    read_calibration,
    read_dataset,
)
from kobo.services.skills.config import LibraryConfig, SkillsConfig
from kobo.services.skills.library import LibraryError, SkillLibrary, bounding_workspace
from kobo.services.skills.normalize import Workspace

__all__ = ["skills"]

_DIR = click.Path(exists=True, file_okay=False, path_type=Path)


@click.group()
def skills() -> None:
    """Skill library of Interaction ProMPs (thesis ch. 2)."""


@skills.command()
@service_options
def serve(options: ServiceOptions) -> None:
    """Run the skills service on the bus."""
    from kobo.common.service import run_service
    from kobo.services.skills.service import SkillsService

    config = options.load(SkillsConfig, section="skills")
    try:
        service = SkillsService(config)
        raise SystemExit(run_service(service, options.bus))
    except (LibraryError, FormatError) as exc:
        raise click.ClickException(str(exc)) from exc


def _library_config(config_path: Path | None, overrides: tuple[str, ...]) -> LibraryConfig:
    try:
        return load_config(LibraryConfig, config_path, overrides, section="library")
    except ConfigError as exc:
        raise click.UsageError(str(exc)) from exc


def _workspace(points: np.ndarray, config: LibraryConfig) -> Workspace:
    return Workspace.from_recording(points, z_range_fraction=config.z_range_fraction)


def _bounding_workspace(demos: list[Demonstration], config: LibraryConfig) -> Workspace:
    return bounding_workspace(demos)


_config_flags = [
    click.option(
        "--config",
        "config_path",
        type=click.Path(exists=True, dir_okay=False, path_type=Path),
        help="TOML file; its [library] table sets the hyperparameters.",
    ),
    click.option("--set", "overrides", multiple=True, help="Override a hyperparameter: key=value."),
]


F = TypeVar("F", bound=Callable[..., Any])


def _with_config(func: F) -> F:
    for flag in reversed(_config_flags):
        func = flag(func)
    return func


@skills.command()
@click.argument("directory", type=_DIR)
@click.option("--library", "library_path", required=True, type=click.Path(path_type=Path))
@_with_config
def learn(
    directory: Path, library_path: Path, config_path: Path | None, overrides: tuple[str, ...]
) -> None:
    """Learn the demonstrations below DIRECTORY into the library FILE."""
    try:
        if library_path.exists():
            lib = SkillLibrary.load(library_path)
        else:
            lib = SkillLibrary(_library_config(config_path, overrides))
        calibrations = find_calibrations(directory)
        for folder, path in calibrations.items():
            _, points = read_calibration(path)
            lib.set_workspace(folder.name, _workspace(points, lib.config))
        demos = read_dataset(directory)
        if not demos:
            raise click.ClickException(f"{directory}: no demonstration CSVs found")
        if not calibrations and lib.workspace_for("") is None:
            lib.set_workspace("", _bounding_workspace(demos, lib.config))
        kinds = {"new": 0, "update": 0}
        with threadpool_limits(1):  # small matrices: multithreaded BLAS only adds overhead
            for d in demos:
                kinds[lib.learn(d).kind] += 1
        lib.save(library_path)
    except (FormatError, LibraryError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(
        f"learned {len(demos)} demonstrations ({kinds['new']} new components, "
        f"{kinds['update']} updates): {lib.components} components in {library_path}"
    )


@skills.command()
@click.argument("file", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
def show(file: Path, as_json: bool) -> None:
    """Print the components of a library file."""
    try:
        lib = SkillLibrary.load(file)
    except LibraryError as exc:
        raise click.ClickException(str(exc)) from exc
    rows = lib.describe()
    info = {
        "path": str(file),
        "components": lib.components,
        "demonstrations": lib.demonstrations,
        "human_columns": list(lib.human_columns),
        "robot_columns": list(lib.robot_columns),
        "workspaces": {k: [list(w.lower), list(w.upper)] for k, w in lib.workspaces.items()},
        "table": rows,
    }
    if as_json:
        click.echo(json.dumps(info))
        return
    click.echo(
        f"{file}: {lib.components} components from {lib.demonstrations} demonstrations; "
        f"human {','.join(lib.human_columns)}; robot {','.join(lib.robot_columns) or '-'}"
    )
    click.echo(f"{'id':>4} {'support':>8} {'age':>5} {'alpha':>7} {'demos':>6}")
    for r in rows:
        click.echo(
            f"{r['id']:>4} {r['support']:>8} {r['age']:>5} {r['alpha']:>7} {r['demonstrations']:>6}"
        )


@skills.command("eval")
@click.option("--train", "train_dir", required=True, type=_DIR)
@click.option("--test", "test_dir", default=None, type=_DIR)
@click.option("--observe", default=1.0, show_default=True, help="Observed fraction of each test.")
@click.option("--folds", default=0, show_default=True, help="K-fold cross-validation (K >= 2).")
@click.option("--seed", default=0, show_default=True, help="Shuffles the training order.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@_with_config
def evaluate_command(
    train_dir: Path,
    test_dir: Path | None,
    observe: float,
    folds: int,
    seed: int,
    as_json: bool,
    config_path: Path | None,
    overrides: tuple[str, ...],
) -> None:
    """Learn on TRAIN (labels unseen), classify TEST (Table 2.1 form)."""
    from kobo.services.skills.evaluation import cross_validate, evaluate

    if not 0.0 < observe <= 1.0:
        raise click.UsageError(f"--observe must be in (0, 1], got {observe}")
    if folds == 1 or folds < 0:
        raise click.UsageError(f"--folds must be 0 (off) or >= 2, got {folds}")
    if test_dir is None and not folds:
        raise click.UsageError("give --test DIR, or --folds K to cross-validate on --train")
    config = _library_config(config_path, overrides)
    try:
        workspaces: dict[str, Workspace] = {}
        subjects: dict[str, str] = {}
        folders = {"train": train_dir, **({"test": test_dir} if test_dir else {})}
        for name, folder in folders.items():
            cal = folder / CALIBRATION_FILE
            if cal.exists():
                workspaces[name] = _workspace(read_calibration(cal)[1], config)
                subjects[name] = name
        if "test" in folders and "test" not in subjects:
            # No calibration of their own: the training calibration (never their own
            # bounding box, which would normalise every test to the full range).
            subjects["test"] = subjects.get("train", "")
        subjects.setdefault("train", "")
        train = labeled_demonstrations(train_dir, subject=subjects["train"])
        test = labeled_demonstrations(test_dir, subject=subjects["test"]) if test_dir else []
        if "" in subjects.values():
            workspaces[""] = _bounding_workspace([d for _, d in train], config)
        with threadpool_limits(1):
            if folds:
                result = cross_validate(
                    train + test, folds, config, observe=observe, seed=seed, workspaces=workspaces
                )
            else:
                result = evaluate(
                    train, test, config, observe=observe, seed=seed, workspaces=workspaces
                )
    except (FormatError, LibraryError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    if as_json:
        click.echo(json.dumps(result))
        return
    click.echo(f"{'label':<12} {'correct':>8} {'wrong':>8} {'unknown':>8}")
    for label, f in result["per_label"].items():
        click.echo(f"{label:<12} {f['correct']:>8.2f} {f['wrong']:>8.2f} {f['unknown']:>8.2f}")
    o = result["overall"]
    click.echo(f"{'overall':<12} {o['correct']:>8.2f} {o['wrong']:>8.2f} {o['unknown']:>8.2f}")

    def fmt(key: str) -> str:
        v = result[key]
        return "-" if v is None else f"{v:.4f}"

    click.echo(
        f"components {result['components']}; robot RMSE (rad, first {observe:.0%} observed): "
        f"{fmt('robot_rmse')} conditioned, {fmt('robot_rmse_unconditioned')} prior mean, "
        f"{fmt('robot_rmse_labeled')} labeled ML ProMP"
    )


@skills.command()
@click.option("--human", required=True, help="The person whose next motion is recorded.")
@click.option("--guide", required=True, help="The person guiding the robot (a wrist stream).")
@click.option("--label", default="", help="A name for the demonstration (its id).")
@click.option("--timeout", "timeout_s", default=30.0, show_default=True, help="Seconds to wait.")
@click.option(
    "--offset",
    "offset_m",
    nargs=3,
    type=float,
    default=(0.0, 0.0, 0.0),
    show_default=True,
    help="Added to the guide's wrist to give the end-effector target (m).",
)
@bus_flags
def record(
    human: str,
    guide: str,
    label: str,
    timeout_s: float,
    offset_m: tuple[float, float, float],
    **kwargs: Any,
) -> None:
    """Record HUMAN's next motion while GUIDE's wrist drives the sim; teach the pair."""
    from kobo.common.bus import Bus, BusError, open_session
    from kobo.common.keys import Keys, check_chunk
    from kobo.common.logs import configure_logging
    from kobo.services.skills.record import RecordError, record_demonstration

    configure_logging(kwargs.pop("log_format"), kwargs.pop("log_level"))
    config = bus_config_from(kwargs)
    try:
        check_chunk("--human", human)
        check_chunk("--guide", guide)
        if label:
            check_chunk("--label", label)
    except ValueError as exc:
        raise click.UsageError(str(exc)) from exc
    if not timeout_s > 0:
        raise click.UsageError(f"--timeout must be > 0, got {timeout_s}")
    try:
        with open_session(config) as session:
            bus = Bus(session, service="skills-record", keys=Keys(config.cell))
            result = record_demonstration(
                bus, human, guide, label=label, timeout_s=timeout_s, offset_m=offset_m
            )
    except (RecordError, BusError) as exc:
        raise click.ClickException(str(exc)) from exc
    click.echo(
        f"taught {result.demo_id}: {result.samples} samples over {result.duration_s:.2f} s, "
        f"logged as record {result.sequence}; the library has {result.components} components"
    )
