"""``kobo sim``: the simulated Panda on the bus."""

from __future__ import annotations

import click

from kobo.common.flags import ServiceOptions, service_options
from kobo.common.service import run_service

__all__ = ["sim"]


@click.command()
@service_options
def sim(options: ServiceOptions) -> None:
    """Run the MuJoCo Panda: commands on kobo/<cell>/sim/command, joint states out.

    Config fields are those of kobo.services.sim.config.SimConfig (TOML table [sim] of
    --config), e.g. --set publish_rate_hz=250 or --set limits.velocity_scale=0.5.
    """
    from kobo.services.sim.config import SimConfig
    from kobo.services.sim.service import SimService

    config = options.load(SimConfig, section="sim")
    raise SystemExit(run_service(SimService(config), options.bus))
