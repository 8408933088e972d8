"""The service graph as data: which processes make up Kobo, how they start, what they keep.

This table is the one list of services: ``kobo up`` turns it into a supervisord
configuration, ``kobo demo`` starts the same nodes as child processes of an in-process
router, the ``kobo`` command group takes each node's command from it, and the services table
of ``docs/architecture.md`` is generated from it (what each node consumes and publishes is
the topics' manifest in :mod:`kobo.common.keys`). A node whose package is not installed
(``module`` not importable) is skipped with a log line.

Start order is ``priority`` ascending (router -> sim -> services -> injectors); stop order
is the reverse.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass

__all__ = ["GRAPH", "Node", "available", "nodes", "service_table"]


@dataclass(frozen=True, slots=True)
class Node:
    name: str  # supervisord program name and liveliness token name
    args: tuple[str, ...]  # arguments of the `kobo` command
    priority: int  # lower starts first, stops last
    module: str  # the node runs only if this module is importable
    connects: bool = True  # takes --connect/--cell bus flags
    stop_timeout_s: float = 10.0  # SIGTERM -> SIGKILL grace (supervisord stopwaitsecs)
    command: str = ""  # "module:attribute" of the click command behind args[0]
    summary: str = ""  # one line for `kobo --help` and the docs
    state: str = "—"  # what survives a restart
    # For `kobo colocate` (several services in one process): "module:Class" of the service
    # and of its typed config, built as Class(Config) from the [section] of a TOML file.
    service: str = ""
    config: str = ""


GRAPH: tuple[Node, ...] = (
    Node(
        "router",
        ("router",),
        10,
        "kobo.cli.router",
        connects=False,
        command="kobo.cli.router:router",
        summary="Run the embedded zenoh router.",
    ),
    Node(
        "sim",
        ("sim",),
        20,
        "kobo.services.sim.service",
        command="kobo.services.sim.cli:sim",
        summary="Run the MuJoCo Panda simulator service.",
        service="kobo.services.sim.service:SimService",
        config="kobo.services.sim.config:SimConfig",
    ),
    # The bridge flushes and completes its recording on SIGTERM (flush_timeout_s 20 s).
    Node(
        "bridge",
        ("bridge",),
        30,
        "kobo.services.bridge.service",
        stop_timeout_s=25.0,
        command="kobo.services.bridge.cli:bridge",
        summary="Log everything on the bus to Rerun.",
        state="the recording",
    ),
    Node(
        "perception",
        ("perception", "serve"),
        40,
        "kobo.services.perception.service",
        command="kobo.services.perception.cli:perception",
        summary="Goals, belief, prediction.",
        state="goal model per subject",
        service="kobo.services.perception.service:PerceptionService",
        config="kobo.services.perception.config:PerceptionServiceConfig",
    ),
    Node(
        "skills",
        ("skills", "serve"),
        40,
        "kobo.services.skills.service",
        command="kobo.services.skills.cli:skills",
        summary="Skill library: serve, learn, show, eval.",
        state="library + write-ahead demonstration log",
        service="kobo.services.skills.service:SkillsService",
        config="kobo.services.skills.config:SkillsConfig",
    ),
    Node(
        "adaptation",
        ("adaptation", "serve"),
        50,
        "kobo.services.adaptation.service",
        command="kobo.services.adaptation.cli:adaptation",
        summary="Online trajectory adaptation.",
        service="kobo.services.adaptation.service:AdaptationService",
        config="kobo.services.adaptation.config:AdaptationConfig",
    ),
    Node(
        "learner",
        ("learner",),
        60,
        "kobo.services.learner.service",
        command="kobo.services.learner.cli:learner",
        summary="Run the interactive RL learner service.",
        state="Q and advice tables",
        service="kobo.services.learner.service:LearnerService",
        config="kobo.services.learner.config:LearnerConfig",
    ),
    Node(
        "teach",
        ("teach",),
        70,
        "kobo.services.learner.console.app",
        command="kobo.services.learner.cli:teach",
        summary="Serve the web teacher console.",
    ),
)


def available(node: Node) -> bool:
    """True when the node's implementation is installed."""
    try:
        return importlib.util.find_spec(node.module) is not None
    except ModuleNotFoundError:
        return False


def nodes(only: tuple[str, ...] = (), *, include_router: bool = True) -> list[Node]:
    """Available nodes in start order, optionally restricted to ``only`` (by name)."""
    unknown = set(only) - {n.name for n in GRAPH}
    if unknown:
        raise ValueError(f"unknown service(s): {', '.join(sorted(unknown))}")
    chosen = [
        n
        for n in GRAPH
        if (not only or n.name in only or n.name == "router")
        and (include_router or n.name != "router")
        and available(n)
    ]
    return sorted(chosen, key=lambda n: n.priority)


def service_table() -> str:
    """The markdown services table of ``docs/architecture.md``, from :data:`GRAPH`."""
    rows = [
        "| service | command | start priority | what it does | state that survives |",
        "|---|---|---|---|---|",
    ]
    for n in sorted(GRAPH, key=lambda n: n.priority):
        rows.append(
            f"| {n.name} | `kobo {' '.join(n.args)}` | {n.priority} | {n.summary} | {n.state} |"
        )
    return "\n".join(rows) + "\n"
