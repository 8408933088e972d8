"""``kobo adaptation serve``: the online adaptation service (thesis 3.2.1-3.2.2)."""

from __future__ import annotations

import click

from kobo.common.flags import ServiceOptions, service_options

__all__ = ["adaptation"]


@click.group()
def adaptation() -> None:
    """Online adaptation of task-space ProMPs to predicted people (thesis 3.2.1-3.2.2)."""


@adaptation.command()
@service_options
def serve(options: ServiceOptions) -> None:
    """Run the adaptation service on the bus."""
    from kobo.common.service import run_service
    from kobo.services.adaptation.config import AdaptationConfig
    from kobo.services.adaptation.service import AdaptationService

    config = options.load(AdaptationConfig, section="adaptation")
    raise SystemExit(run_service(AdaptationService(config), options.bus))
