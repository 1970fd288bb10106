"""``persona bench fuzz``: schemathesis against the service's own OpenAPI schema.

Every operation, valid and invalid data, sent to a ``persona serve`` on loopback (no job
executor, few SUMO sessions) with the admin key and with a second account's key. Counted:
answers of 5xx and answers that differ from the schema (status code, content type, body,
headers). Generation is derandomized, so a run is reproducible; it is bounded by examples per
operation and by a time budget. The same schema, bounds and checks drive the in-suite fuzz
(``tests/security/test_fuzz.py``, pytest integration).
"""

from __future__ import annotations

import itertools
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

# A fuzzed service: no job runs (jobs only queue), at most two SUMO sessions that idle out
# quickly, so valid session requests mostly meet the limit (429) instead of starting SUMO.
FUZZ_ENV = {
    "PERSONA_EXECUTOR": "none",
    "PERSONA_MAX_SESSIONS": "2",
    "PERSONA_SESSION_IDLE_TIMEOUT_S": "5",
}
# Simulated seconds of a persona recording the fuzzer may ask for: the schema allows 7200,
# which is a minute of SUMO per valid request; the bound itself is tested elsewhere.
MAX_FUZZ_RECORDING_S = 5.0
# Headers that frame the HTTP message itself: a generated "Content-Length: B4Vw2" is refused by
# the HTTP server (uvicorn's plain-text 400) before the application ever sees the request.
FRAMING_HEADERS = frozenset({"content-length", "transfer-encoding", "host", "connection"})
# A job's event stream stays open up to timeout_s (3600 allowed) when the job exists.
MAX_FUZZ_STREAM_S = 1.0
CHECK_NAMES = (
    "not_a_server_error",
    "status_code_conformance",
    "content_type_conformance",
    "response_schema_conformance",
    "response_headers_conformance",
    "unsupported_method",
)
REQUEST_TIMEOUT_S = 60.0


def load_schema(max_examples: int) -> Any:
    """The app's OpenAPI schema, derandomized, positive and negative data, no shrinking."""
    import schemathesis
    from schemathesis import GenerationMode

    from service.app import create_app
    from service.config import Settings

    # Building the schema needs no storage: the app is created, never started.
    settings = Settings(data_dir=Path(tempfile.gettempdir()) / "persona-fuzz", executor="none")
    schema = schemathesis.openapi.from_dict(create_app(settings).openapi())
    schema.config.generation.update(
        modes=[GenerationMode.POSITIVE, GenerationMode.NEGATIVE],
        max_examples=max_examples,
        deterministic=True,
        no_shrink=True,
    )
    return schema


def checks() -> list[Any]:
    from schemathesis import checks as st_checks

    return [getattr(st_checks, name) for name in CHECK_NAMES]


def _clamp(values: Any, key: str, most: float) -> None:
    value = values.get(key) if isinstance(values, dict) else None
    if isinstance(value, int | float) and not isinstance(value, bool):
        values[key] = min(value, most)


def bound_case(case: Any, ids: dict[str, str] | None = None) -> None:
    """Keep a valid persona recording and an event stream short; invalid values (wrong types,
    out of range below) stay as generated. With ``ids``, path ids name real objects (random
    ids only ever reach the 404 of the lookup); DELETE keeps its random id, so that the
    objects stay for the cases after it."""
    for name in list(case.headers or {}):
        if name.lower() in FRAMING_HEADERS:
            del case.headers[name]
    if ids and case.method.upper() != "DELETE":
        for name in list(case.path_parameters or {}):
            if name in ids:
                case.path_parameters[name] = ids[name]
    if case.path.endswith("/demonstrations/persona"):
        _clamp(case.body, "duration_s", MAX_FUZZ_RECORDING_S)
    if case.path.endswith("/events"):
        _clamp(case.query, "timeout_s", MAX_FUZZ_STREAM_S)


def failure_kinds(exc: BaseException) -> list[str]:
    """The titles of schemathesis' failures in ``exc`` (one failure or a group)."""
    from schemathesis.core.failures import Failure

    if isinstance(exc, BaseExceptionGroup):
        return [k for e in exc.exceptions for k in failure_kinds(e)]
    if isinstance(exc, Failure):
        return [exc.title]
    return [type(exc).__name__]


def second_account(url: str, admin_key: str) -> str:
    import httpx

    response = httpx.post(
        f"{url}/v1/accounts",
        json={"name": "fuzz-other"},
        headers={"Authorization": f"Bearer {admin_key}"},
        timeout=30,
    )
    response.raise_for_status()
    return str(response.json()["api_key"])


def real_ids(url: str, admin_key: str) -> dict[str, str]:
    """A driver with an uploaded demonstration and a queued job, as path parameters."""
    import httpx

    headers = {"Authorization": f"Bearer {admin_key}"}
    with httpx.Client(base_url=url, headers=headers, timeout=60) as client:
        driver = client.post("/v1/drivers", json={"name": "fuzz"}).raise_for_status().json()
        csv = "t,speed,gap,leader_speed\n" + "".join(
            f"{i / 10:.1f},10.0,20.0,10.0\n" for i in range(200)
        )
        demo = client.post(
            f"/v1/drivers/{driver['id']}/demonstrations",
            content=csv,
            headers={"Content-Type": "text/csv"},
        ).raise_for_status()
        job = client.post(
            "/v1/jobs", json={"kind": "record", "driver_id": driver["id"], "duration_s": 5}
        ).raise_for_status()
    return {
        "driver_id": driver["id"],
        "demo_id": demo.json()["id"],
        "job_id": job.json()["id"],
        "name": "leader_replay",
    }


class _OutOfTime(BaseException):
    """Ends hypothesis' loop when the time budget is spent (not a test failure)."""


@dataclass
class _Tally:
    url: str
    deadline: float
    totals: dict[str, int] = field(
        default_factory=lambda: {"cases": 0, "server_errors": 0, "schema_mismatches": 0}
    )
    found: dict[str, dict[str, Any]] = field(default_factory=dict)


def _one_test(
    tally: _Tally,
    operation: Any,
    mode: Any,
    settings: Any,
    who: str,
    key: str,
    ids: dict[str, str] | None,
) -> Callable[[], None]:
    """One hypothesis test: ``settings.max_examples`` cases of ``operation`` in ``mode``."""
    import hypothesis

    headers = {"Authorization": f"Bearer {key}"}
    totals = tally.totals

    @settings
    @hypothesis.given(case=operation.as_strategy(generation_mode=mode))
    def one(case: Any) -> None:
        if time.monotonic() > tally.deadline:
            raise _OutOfTime
        bound_case(case, ids)
        response = case.call(base_url=tally.url, headers=headers, timeout=REQUEST_TIMEOUT_S)
        totals["cases"] += 1
        server_error = response.status_code >= 500
        totals["server_errors"] += server_error
        try:
            case.validate_response(response, checks=checks(), headers=headers)
        except (AssertionError, BaseExceptionGroup) as exc:
            kinds = [k for k in failure_kinds(exc) if k != "Server error"]
            totals["schema_mismatches"] += bool(kinds)
            entry = tally.found.setdefault(operation.label, {"server_errors": 0, "mismatches": {}})
            entry["server_errors"] += server_error
            for kind in kinds:
                entry["mismatches"][kind] = entry["mismatches"].get(kind, 0) + 1
            if "example" not in entry:
                entry["example"] = {
                    "status": response.status_code,
                    "as": who,
                    "failures": sorted(set(failure_kinds(exc))),
                    "curl": case.as_curl_command(),
                }

    return one


def run(
    max_examples: int = 100,
    seconds: float = 1800.0,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Fuzz every operation as both accounts, with random and with real path ids."""
    import hypothesis
    from hypothesis import HealthCheck, Phase
    from schemathesis import GenerationMode

    from service.bench.local_service import BENCH_KEY, LocalService

    say = progress or (lambda message: print(message, file=sys.stderr, flush=True))
    schema = load_schema(max_examples)
    operations = [r.ok() for r in schema.get_all_operations()]
    started = time.monotonic()
    settings = hypothesis.settings(
        max_examples=max_examples,
        derandomize=True,
        database=None,
        deadline=None,
        phases=[Phase.explicit, Phase.generate],
        suppress_health_check=list(HealthCheck),
    )
    out_of_time = False
    done = 0
    with tempfile.TemporaryDirectory() as tmp, LocalService(Path(tmp), FUZZ_ENV) as service:
        tally = _Tally(service.url, started + seconds)
        keys = {"admin": BENCH_KEY, "account": second_account(service.url, BENCH_KEY)}
        ids = real_ids(service.url, BENCH_KEY)
        modes = (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)
        for operation in operations:
            for (who, key), mode, path_ids in itertools.product(keys.items(), modes, (None, ids)):
                try:
                    _one_test(tally, operation, mode, settings, who, key, path_ids)()
                except _OutOfTime:
                    out_of_time = True
                    break
                except hypothesis.errors.Unsatisfiable:
                    continue  # no invalid request exists (an operation without parameters)
            done += not out_of_time
            t = tally.totals
            say(
                f"[{done}/{len(operations)}] {operation.label}: {t['cases']} cases, "
                f"{t['server_errors']} 5xx, {t['schema_mismatches']} mismatches"
            )
            if out_of_time:
                say(f"time budget of {seconds} s spent")
                break
    return {
        "operations": len(operations),
        "operations_done": done,
        "accounts": list(keys),
        "max_examples": max_examples,
        **tally.totals,
        "seconds": round(time.monotonic() - started, 1),
        "out_of_time": out_of_time,
        "checks": list(CHECK_NAMES),
        "failures": tally.found,
    }
