"""Commands: ``kobo learner`` (the service), ``kobo rl bench`` (R6-R9), ``kobo teach``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from kobo.common.flags import ServiceOptions, bus_config_from, bus_flags, service_options

__all__ = ["learner", "rl", "teach"]


@click.command()
@service_options
def learner(options: ServiceOptions) -> None:
    """Run MINT-RL episodes live: proposals out, teacher input in, the Panda moves."""
    from kobo.common.service import run_service
    from kobo.services.learner.config import LearnerConfig
    from kobo.services.learner.service import LearnerService

    config = options.load(LearnerConfig, section="learner")
    try:
        service = LearnerService(config)
    except ValueError as exc:
        raise click.ClickException(str(exc)) from exc
    raise SystemExit(run_service(service, options.bus))


@click.group()
def rl() -> None:
    """Interactive reinforcement learning (thesis ch. 4) without the bus."""


@rl.command()
@click.option("--task", type=click.Choice(["kitchen", "sorting"]), required=True)
@click.option(
    "--oracle",
    "oracles",
    multiple=True,
    metavar="KIND[:P]",
    help="Simulated human, repeatable: none, advice:P, reject, feedback:P, subgoals, "
    "structure, structure-feedback, wrong-advice:P, wrong-feedback:P, refuse:P, modify:P.",
)
@click.option(
    "--subgoal",
    "subgoals",
    multiple=True,
    metavar="VAR=VALUE[,VAR=VALUE]",
    help="A subgoal reward the person defines (eq. 4.3-4.4), repeatable, in the state "
    "variables the console shows, e.g. bowl=SUGAR or holding=yes.",
)
@click.option(
    "--confidence",
    type=click.Choice(["off", "heuristic", "state"]),
    default="off",
    show_default=True,
)
@click.option("--runs", type=click.IntRange(min=1), default=None, help="Seeds [thesis: 50 / 100].")
@click.option("--episodes", type=click.IntRange(min=1), default=None, help="Episodes per run.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--eval-policy",
    type=click.Choice(["shared", "q"]),
    default="shared",
    show_default=True,
    help="Evaluate Alg. 5 without exploration, or greedy Q alone.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@click.option(
    "--plot",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="Write the learning curve (mean +- std) as a PNG.",
)
def bench(
    task: str,
    oracles: tuple[str, ...],
    subgoals: tuple[str, ...],
    confidence: str,
    runs: int | None,
    episodes: int | None,
    seed: int,
    eval_policy: str,
    as_json: bool,
    plot: Path | None,
) -> None:
    """Learning curve and episodes to 80 % (kitchen) / 100 % (sorting) of the max reward."""
    from kobo.services.learner.choices import params_for
    from kobo.services.learner.evaluation import Experiment, run_experiment
    from kobo.services.learner.mintrl import Confidence
    from kobo.services.learner.oracles import Oracle, parse_oracle
    from kobo.services.learner.subgoals import parse_subgoal, subgoal_masks
    from kobo.services.learner.tasks import make_task

    params = params_for(task)
    tables = make_task(task)
    try:
        specs = tuple(parse_oracle(o) for o in oracles)
        Oracle(list(specs), tables)  # validates the combination
    except ValueError as exc:  # one line, naming the flag
        raise click.ClickException(f"--oracle: {exc}") from exc
    try:
        goals = tuple(tuple(parse_subgoal(g).items()) for g in subgoals)
        subgoal_masks(tables, [dict(g) for g in goals])
    except ValueError as exc:
        raise click.ClickException(f"--subgoal: {exc}") from exc
    experiment = Experiment(
        task=task,
        oracles=specs,
        confidence=Confidence(confidence),
        runs=runs or params.default_runs,
        episodes=episodes or params.default_episodes,
        seed=seed,
        eval_policy=eval_policy,
        subgoals=goals,
    )

    def progress(episode: int, total: int, reward: float) -> None:
        if episode == total or episode % max(1, total // 50) == 0:
            end = "\n" if episode == total else "\r"
            sys.stderr.write(f"episode {episode}/{total}  mean reward {reward:8.2f}{end}")
            sys.stderr.flush()

    result = run_experiment(experiment, progress)
    if plot is not None:
        from kobo.services.learner.plots import plot_panels

        label = "+".join(str(s) for s in specs) or "none"
        plot_panels([(f"{task}, confidence {confidence}", [(label, result)])], plot)
        click.echo(f"wrote {plot}", err=True)
    data = result.to_json()
    if as_json:
        click.echo(json.dumps(data))
        return
    summary = result.summary()
    curve = result.rewards.mean(axis=0)
    click.echo(f"task {task}  oracles {data['settings']['oracles']}  confidence {confidence}")  # type: ignore[index]
    click.echo(f"runs {experiment.runs}  episodes {experiment.episodes}  {result.seconds:.1f} s")
    click.echo(
        f"episodes to {params.threshold_fraction:.0%} of max reward: median {summary['median']}"
        f"  q25 {summary['q25']}  q75 {summary['q75']}  never {summary['never']}"
        f"  ({eval_policy} evaluation)"
    )
    other = "q" if eval_policy == "shared" else "shared"
    also = result.summary(other)
    click.echo(
        f"  {other} evaluation: median {also['median']}  q25 {also['q25']}  "
        f"q75 {also['q75']}  never {also['never']}"
    )
    marks = [e for e in (1, 5, 10, 20, 50, 100, 200, 400) if e <= curve.size]
    click.echo("mean reward after episode: " + "  ".join(f"{e}:{curve[e - 1]:.1f}" for e in marks))


@rl.command()
@click.option("--task", type=click.Choice(["kitchen", "sorting"]), required=True)
@click.option("--mode", type=click.Choice(["A", "B", "both"]), default="both", show_default=True)
@click.option("--subjects", type=click.IntRange(min=1), default=20, show_default=True)
@click.option("--episodes", type=click.IntRange(min=1), default=None, help="[thesis: 10 / 20]")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--confidence",
    type=click.Choice(["off", "heuristic", "state"]),
    default=None,
    help="[default: heuristic for sorting (thesis 4.3.2), off for the kitchen]",
)
@click.option("--json", "as_json", is_flag=True, help="Print the per-subject results as JSON.")
@click.option("--plot", type=click.Path(dir_okay=False, path_type=Path), default=None)
def study(
    task: str,
    mode: str,
    subjects: int,
    episodes: int | None,
    seed: int,
    confidence: str | None,
    as_json: bool,
    plot: Path | None,
) -> None:
    """Simulated user study per subject (thesis fig. 4.6 / 4.11): teachers of different
    engagement, reliability and response time, one curve each."""
    import numpy as np

    from kobo.services.learner.mintrl import Confidence
    from kobo.services.learner.study import draw_subjects, plot_study, run_study

    chosen = Confidence(confidence or ("heuristic" if task == "sorting" else "off"))
    modes = ["A", "B"] if mode == "both" else [mode]
    people_rng = np.random.default_rng(seed)
    results = []
    for mode_name in modes:
        people = draw_subjects(subjects, mode_name, people_rng)  # type: ignore[arg-type]
        results.append(
            (f"{task}, Mode {mode_name}", run_study(task, people, episodes, seed, chosen))
        )
    if plot is not None:
        click.echo(f"wrote {plot_study(results, str(plot))}", err=True)
    if as_json:
        click.echo(json.dumps({title: r.to_json() for title, r in results}))
        return
    for title, r in results:
        final = r.rewards[:, -1]
        click.echo(
            f"{title}: {len(r.subjects)} subjects, {r.rewards.shape[1]} episodes; reward after "
            f"the last: median {np.median(final):.1f}  min {final.min():.1f}  max "
            f"{final.max():.1f}; at the maximum: {int((final >= r.max_reward - 1e-9).sum())}"
        )


@click.command()
@bus_flags
@click.option("--port", type=click.IntRange(1, 65535), default=8765, show_default=True)
@click.option(
    "--token-file",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="Read the console's access token from this file [default: a new one, printed].",
)
@click.option(
    "--ui-mode",
    type=click.Choice(["A", "B", "AB"]),
    default="A",
    show_default=True,
    help="Initial mode (thesis fig. 4.5): A = suggest / reject / don't know; "
    "B = reject, then feedback; AB = both. Switchable in the page.",
)
def teach(port: int, ui_mode: str, token_file: Path | None, **kwargs: object) -> None:
    """Serve the web teacher console on http://127.0.0.1:PORT (touch friendly)."""
    import secrets

    from kobo.common.logs import configure_logging
    from kobo.services.learner.console.app import ConsoleError, console_url, serve

    configure_logging(kwargs.pop("log_format"), kwargs.pop("log_level"))  # type: ignore[arg-type]
    bus = bus_config_from(kwargs)
    if token_file is not None:
        token = token_file.read_text(encoding="utf-8").strip()
        if not token:
            raise click.UsageError(f"--token-file {token_file}: empty")
    else:
        token = secrets.token_urlsafe(24)
        click.echo(f"console: {console_url(port, token)}")
    try:
        raise SystemExit(serve(bus, port=port, mode=ui_mode, token=token))
    except ConsoleError as exc:
        raise click.ClickException(str(exc)) from exc
