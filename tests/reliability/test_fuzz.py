"""schemathesis over the served OpenAPI document, with authentication, every check, and the
stateful links prior -> register -> plan -> path, on SQLite and PostgreSQL: no server error, no
undocumented status, no schema-valid request refused by validation."""

from __future__ import annotations

import copy
import json
import os

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings

from fuzz import ADDITIONAL, EXCLUDED, auth, load, settings_of
from reliability_testlib import ENV
from tpvp_service.cli import openapi_document

pytestmark = pytest.mark.slow

#: Examples per operation: 15 in CI; ``tpvp bench reliability --fuzz-examples N`` runs more and
#: collects every answer's status in ``TPVP_FUZZ_LOG``.
EXAMPLES = int(os.environ.get("TPVP_FUZZ_EXAMPLES", "15"))
LOG = os.environ.get("TPVP_FUZZ_LOG")


def _logged(response, case) -> None:  # noqa: ANN001 - schemathesis objects
    if LOG:
        with open(LOG, "a") as f:
            mode = case.meta.generation.mode.value if case.meta else None
            f.write(json.dumps({"operation": case.operation.label, "mode": mode, "status": response.status_code}) + "\n")


#: The document the server serves (``test_the_fuzzed_document_is_the_served_one`` checks it): built
#: in-process with the servers' settings (their limits are its bounds), so that the cases exist
#: at collection time, before any server runs (schemathesis gets a copy: it rewrites its document).
DOCUMENT = openapi_document(settings_of(ENV))
schema = load(copy.deepcopy(DOCUMENT))


def test_the_fuzzed_document_is_the_served_one(each_store):
    assert httpx.get(each_store.url + "/openapi.json").json() == DOCUMENT


@schema.parametrize()
@settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
          suppress_health_check=list(HealthCheck))
def test_every_operation(case, each_store):
    response = case.call(base_url=each_store.url, headers=auth(each_store.key_a), timeout=60)
    _logged(response, case)
    case.validate_response(response, headers=auth(each_store.key_a), excluded_checks=EXCLUDED,
                           additional_checks=ADDITIONAL)


def test_stateful_links(each_store):
    machine = schema.as_state_machine()

    class Links(machine):  # type: ignore[misc, valid-type]
        def get_call_kwargs(self, case):  # noqa: ANN001, ANN201 - schemathesis API
            return {"base_url": each_store.url, "headers": auth(each_store.key_a), "timeout": 60}

        def validate_response(self, response, case, additional_checks=(), **kwargs):  # noqa: ANN001, ANN201
            _logged(response, case)
            case.validate_response(response, headers=auth(each_store.key_a), excluded_checks=EXCLUDED,
                                   additional_checks=ADDITIONAL)

    schemathesis.stateful.run_state_machine_as_test(
        Links, settings=settings(max_examples=max(10, EXAMPLES // 4), stateful_step_count=6, deadline=None, derandomize=True,
                                 suppress_health_check=list(HealthCheck)))
