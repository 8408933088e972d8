"""``kobo skills``: serve the skills service, learn/show a library file, evaluate.

- ``kobo skills serve [bus flags] [--config FILE] [--set key=value]``
- ``kobo skills learn DIR --library FILE``: learn every demonstration CSV below ``DIR`` (in
  sorted order, labels unseen) into ``FILE`` (created, or extended when it exists). A
  ``calibration.csv`` in a directory sets the workspace (eq. 2.15) of the demonstrations
  below it, named after that directory; without any, the bounding box of all demonstrations
  stands in for a calibration.
- ``kobo skills show FILE [--json]``
- ``kobo skills eval --train DIR --test DIR [--observe FRACTION] [--seed N] [--json]``:
  ``DIR/<label>/*.csv``; ``DIR/calibration.csv`` when present, else the training bounding box.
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
from kobo.common.flags import ServiceOptions, service_options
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
from kobo.services.skills.library import LibraryError, SkillLibrary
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
    points = np.concatenate([d.human for d in demos])
    return Workspace(tuple(points.min(axis=0)), tuple(points.max(axis=0)))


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
@click.option("--test", "test_dir", required=True, type=_DIR)
@click.option("--observe", default=1.0, show_default=True, help="Observed fraction of each test.")
@click.option("--seed", default=0, show_default=True, help="Shuffles the training order.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@_with_config
def evaluate_command(
    train_dir: Path,
    test_dir: Path,
    observe: float,
    seed: int,
    as_json: bool,
    config_path: Path | None,
    overrides: tuple[str, ...],
) -> None:
    """Learn on TRAIN (labels unseen), classify TEST (Table 2.1 form)."""
    from kobo.services.skills.evaluation import evaluate

    if not 0.0 < observe <= 1.0:
        raise click.UsageError(f"--observe must be in (0, 1], got {observe}")
    config = _library_config(config_path, overrides)
    try:
        workspaces: dict[str, Workspace] = {}
        subjects = {}
        for name, folder in (("train", train_dir), ("test", test_dir)):
            cal = folder / CALIBRATION_FILE
            if cal.exists():
                workspaces[name] = _workspace(read_calibration(cal)[1], config)
                subjects[name] = name
            else:
                subjects[name] = ""
        train = labeled_demonstrations(train_dir, subject=subjects["train"])
        test = labeled_demonstrations(test_dir, subject=subjects["test"])
        if "" in subjects.values():
            workspaces[""] = _bounding_workspace([d for _, d in train], config)
        with threadpool_limits(1):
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
    rmse, rmse_u = result["robot_rmse"], result["robot_rmse_unconditioned"]
    click.echo(
        f"components {result['components']}; robot RMSE "
        f"{'-' if rmse is None else f'{rmse:.4f}'} rad conditioned, "
        f"{'-' if rmse_u is None else f'{rmse_u:.4f}'} rad prior mean"
    )
