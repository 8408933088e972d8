"""The service graph as data: which processes make up Kobo and in which order they start.

``kobo up`` turns this table into a supervisord configuration; ``kobo demo`` starts the
same nodes as child processes of an in-process router. A node whose package is not
installed (``module`` not importable) is skipped with a log line, so the graph can name
every service of the architecture.

Start order is ``priority`` ascending (router -> sim -> services -> injectors); stop order
is the reverse. What each node consumes and publishes is in ``docs/architecture.md``.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass

__all__ = ["GRAPH", "Node", "available", "nodes"]


@dataclass(frozen=True, slots=True)
class Node:
    name: str  # supervisord program name and liveliness token name
    args: tuple[str, ...]  # arguments of the `kobo` command
    priority: int  # lower starts first, stops last
    module: str  # the node runs only if this module is importable
    connects: bool = True  # takes --connect/--cell bus flags
    stop_timeout_s: float = 10.0  # SIGTERM -> SIGKILL grace (supervisord stopwaitsecs)


GRAPH: tuple[Node, ...] = (
    Node("router", ("router",), 10, "kobo.cli.router", connects=False),
    Node("sim", ("sim",), 20, "kobo.services.sim.service"),
    # The bridge flushes and completes its recording on SIGTERM (flush_timeout_s 20 s).
    Node("bridge", ("bridge",), 30, "kobo.services.bridge.service", stop_timeout_s=25.0),
    Node("perception", ("perception", "serve"), 40, "kobo.services.perception.service"),
    Node("skills", ("skills", "serve"), 40, "kobo.services.skills.service"),
    Node("adaptation", ("adaptation", "serve"), 50, "kobo.services.adaptation.service"),
    Node("learner", ("learner",), 60, "kobo.services.learner.service"),
    Node("teach", ("teach",), 70, "kobo.services.learner.console.app"),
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
