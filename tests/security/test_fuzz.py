"""Fuzzing in CI: schemathesis against the app's own OpenAPI schema.

Every operation, valid and invalid data (derandomized, so CI runs are reproducible), sent to a
real ``persona serve`` on loopback with the admin key and with a second account's key. Each
answer must not be a 5xx and must conform to the schema: status code, content type, body
(the documented ``ErrorBody`` for every 4xx) and headers. Bounded to about three minutes on two
cores; ``persona bench fuzz`` runs the same schema and checks longer.

Before the hardening, this found answers of 500 to client input on the list routes
(``offset`` past 2**63), the event cursor and ``Last-Event-ID``, and error bodies that did not
match the documented 422 schema.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from service.bench import fuzz
from tests.conftest import RunningService, start_service

# Cases per operation and data mode (valid, invalid); CI keeps the default.
MAX_EXAMPLES = int(os.environ.get("PERSONA_FUZZ_EXAMPLES", "20"))

# Operations whose 5xx belong to work in progress elsewhere: their failures are reported as
# XFAIL with the failing request (not hidden), and an XPASS shows when one is fixed.
KNOWN_ELSEWHERE: dict[str, str] = {}

schema = fuzz.load_schema(MAX_EXAMPLES)

pytestmark = [pytest.mark.slow, pytest.mark.timeout(600)]

# The service, the keys of both accounts, real ids by path parameter name.
Fuzzed = tuple[RunningService, dict[str, str], dict[str, str]]


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Fuzzed]:
    data = tmp_path_factory.mktemp("fuzz") / "data"
    running = start_service(Path(data), env=dict(fuzz.FUZZ_ENV))
    try:
        keys = {
            "admin": running.admin_key,
            "account": fuzz.second_account(running.url, running.admin_key),
        }
        yield running, keys, fuzz.real_ids(running.url, running.admin_key)
    finally:
        running.stop()


# Every other case names the admin's real driver, demonstration and job in its path (a random
# id only reaches the lookup's 404); as the second account those must still be 404.
_turn = itertools.count()


def _call(case: Any, service: RunningService, key: str, ids: dict[str, str]) -> None:
    fuzz.bound_case(case, ids if next(_turn) % 2 else None)
    headers = {"Authorization": f"Bearer {key}"}
    try:
        case.call_and_validate(
            base_url=service.url,
            headers=headers,
            checks=fuzz.checks(),
            timeout=fuzz.REQUEST_TIMEOUT_S,
        )
    except (AssertionError, BaseExceptionGroup) as exc:
        reason = KNOWN_ELSEWHERE.get(case.operation.label)
        if reason:
            pytest.xfail(f"{reason}: {exc}")
        raise


@schema.parametrize()
def test_fuzz_as_admin(case: Any, fuzzed: Fuzzed) -> None:
    service, keys, ids = fuzzed
    _call(case, service, keys["admin"], ids)


@schema.parametrize()
def test_fuzz_as_another_account(case: Any, fuzzed: Fuzzed) -> None:
    service, keys, ids = fuzzed
    _call(case, service, keys["account"], ids)
