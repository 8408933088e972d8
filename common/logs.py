"""structlog configuration: coloured console lines for people, JSON lines for machines.

Every process calls :func:`configure_logging` once at start. Libraries and pure modules
only call ``structlog.get_logger(__name__)``.
"""

from __future__ import annotations

import logging
import sys
from typing import Literal

import structlog

__all__ = ["LOG_LEVELS", "LogFormat", "configure_logging"]

LogFormat = Literal["console", "json"]
LOG_LEVELS = ("debug", "info", "warning", "error", "critical")  # the --log-level choices


def configure_logging(
    log_format: LogFormat = "console", level: str = "info", service: str | None = None
) -> None:
    """Route structlog (and stdlib logging) to stderr in the chosen format."""
    if level.lower() not in LOG_LEVELS:
        raise ValueError(f"unknown log level {level!r} (expected one of {', '.join(LOG_LEVELS)})")
    numeric_level = logging.getLevelName(level.upper())
    shared: list[structlog.types.Processor] = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    renderer: structlog.types.Processor
    if log_format == "json":
        renderer = structlog.processors.JSONRenderer()
        shared.append(structlog.processors.format_exc_info)
    else:
        renderer = structlog.dev.ConsoleRenderer(colors=sys.stderr.isatty())
    structlog.configure(
        processors=[*shared, renderer],
        wrapper_class=structlog.make_filtering_bound_logger(numeric_level),
        logger_factory=structlog.PrintLoggerFactory(file=sys.stderr),
        cache_logger_on_first_use=False,
    )
    structlog.contextvars.clear_contextvars()
    if service is not None:
        structlog.contextvars.bind_contextvars(service=service)
    logging.basicConfig(level=max(numeric_level, logging.WARNING), stream=sys.stderr)
