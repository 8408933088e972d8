"""Kobo's pytest plugin (entry point ``pytest11``): fixtures for tests against real routers.

Loaded by pytest wherever Kobo is installed; the helpers themselves are plain functions in
:mod:`kobo.common.testing`, so the library never imports pytest.

- ``router``: the endpoint (e.g. ``tcp/127.0.0.1:40123``) of a fresh in-process zenoh router
  on an ephemeral port, closed after the test.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from kobo.common.testing import in_process_router

__all__ = ["router"]


@pytest.fixture
def router() -> Iterator[str]:
    """Endpoint of a fresh in-process router, closed after the test."""
    with in_process_router() as endpoint:
        yield endpoint
