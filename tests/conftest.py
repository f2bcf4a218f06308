"""Shared fixtures and hypothesis settings for the whole suite."""

from __future__ import annotations

import os
import tempfile

import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, settings

from nav_core.scenario import load_scenario
from server.api import create_app
from server.service import SimulationService

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
settings.register_profile("dev", max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
# CI runs a fixed set of examples (reproducible); local runs draw new ones each time.
settings.load_profile("ci" if os.environ.get("CI") else "dev")

# `nfatc serve` processes started by the tests record into a throw-away run store, never the user's
os.environ.setdefault("NFATC_DATA_DIR", tempfile.mkdtemp(prefix="nfatc-test-data-"))


@pytest.fixture()
def service() -> SimulationService:
    """A paused service on the bundled stream_crossing scenario (a test module may define its own)."""
    return SimulationService(load_scenario("stream_crossing"), paused=True)


@pytest.fixture()
def client(service: SimulationService) -> TestClient:
    """The app over ``service``, without a viewer or an access policy (test_api and test_security
    define their own)."""
    return TestClient(create_app(service))
