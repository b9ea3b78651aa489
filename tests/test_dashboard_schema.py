"""Property-based run of schemathesis over the dashboard's OpenAPI schema: no 5xx and no response that violates its
own schema, on generated requests (bounded examples; evaluations and attacks are kept cheap by small limits)."""

from __future__ import annotations

import tempfile
from pathlib import Path

import pytest
import schemathesis
from hypothesis import HealthCheck, settings

from app.jobs import JobManager
from app.main import create_app
from app.service import AppService
from app.settings import Settings

_settings = Settings(data_dir=Path(tempfile.mkdtemp(prefix="batlab-schema-")), max_games=2, max_steps=10,
                     start_viser=False)
_service = AppService(_settings)
JobManager(_service, start=False)  # jobs are validated and stored; none runs
_app = create_app(_settings, service=_service)
_service.create_scenario("coordination_ring", [], name="seed")
schema = schemathesis.openapi.from_asgi("/openapi.json", _app)


@schema.parametrize()
@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
@pytest.mark.slow
def test_no_server_errors_and_responses_match_the_schema(case) -> None:
    from schemathesis.checks import not_a_server_error
    from schemathesis.specs.openapi.checks import response_schema_conformance

    case.call_and_validate(checks=[not_a_server_error, response_schema_conformance])


TOKEN = "schema-token-of-24-chars"
_token_settings = Settings(data_dir=Path(tempfile.mkdtemp(prefix="batlab-schema-token-")), max_games=2, max_steps=10,
                           start_viser=False, host="0.0.0.0", token=TOKEN)
_token_service = AppService(_token_settings)
JobManager(_token_service, start=False)
token_schema = schemathesis.openapi.from_asgi("/openapi.json", create_app(_token_settings, service=_token_service))


@token_schema.parametrize()
@settings(max_examples=3, deadline=None, suppress_health_check=list(HealthCheck))
@pytest.mark.slow
def test_with_the_token_off_loopback_no_server_errors_and_no_refusal_of_the_token(case) -> None:
    """The same run against a server bound off loopback, every request carrying its token: none is refused 401,
    none is a server error."""
    from schemathesis.checks import not_a_server_error
    from schemathesis.specs.openapi.checks import response_schema_conformance

    response = case.call_and_validate(headers={"Authorization": f"Bearer {TOKEN}"},
                                      checks=[not_a_server_error, response_schema_conformance])
    assert response.status_code != 401, response.text
