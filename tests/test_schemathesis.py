"""The REST API against its own OpenAPI schema, fuzzed by schemathesis (a short run: a few dozen cases per
operation, fixed seed in CI).  Every response must be documented (status code, content type, headers,
body schema), no request may get a 5xx, and a request that breaks the schema must be refused.

One check is left out, with its reason: ``positive_data_acceptance`` (ST202) expects every
schema-valid request to succeed, but several rules depend on the world that is loaded and cannot be
stated in a static JSON Schema -- a fix or a spawn position must lie inside *this* sector, the
sensing range must be smaller than the sector radius, a scheduled event must name one of the
scenario's callsigns, a callsign must exist or be free.  Those get a 404/409/422 naming the field,
which the other checks still validate against the schema.
"""

from __future__ import annotations

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import positive_data_acceptance

from nav_core.scenario import parse_scenario
from server.api import create_app
from server.service import SimulationService

# a small world, so that even the largest step count the schema allows (10000) stays quick
SMALL_WORLD = {"name": "fuzz", "units": "unitless", "sector_radius": 20, "sensing_range": 3, "dt": 0.05,
               "aircraft": [{"callsign": "A1", "x": -10, "y": 0, "speed": 1, "radius": 0.5, "target": {"x": 10, "y": 0}},
                            {"callsign": "OB1", "x": 0, "y": 0.4, "speed": 0, "radius": 1, "priority": 0,
                             "mode": "obstacle"}]}
service = SimulationService(parse_scenario(SMALL_WORLD), paused=True)
schema = schemathesis.openapi.from_asgi("/openapi.json", create_app(service))


@schema.parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_every_operation_keeps_to_its_schema(case) -> None:
    case.call_and_validate(excluded_checks=[positive_data_acceptance], timeout=120)
