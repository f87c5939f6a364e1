"""Fixtures shared by the service tests."""

import pytest

from services.runtime.router import free_endpoint, open_router


@pytest.fixture
def router():
    """A zenoh router on a free loopback port for one test; yields its endpoint."""
    endpoint = free_endpoint()
    session = open_router(endpoint)
    yield endpoint
    session.close()
