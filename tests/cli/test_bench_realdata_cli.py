"""``persona bench realdata --algorithms``: checked before any episode is read, and passed to
the protocol in one process and through the service alike."""

from __future__ import annotations

from typing import Any

import pytest
from typer.testing import CliRunner

from service.cli import app


def _bench_realdata(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, ["bench", "realdata", *args], env={"COLUMNS": "200"})
    assert "Traceback" not in result.output
    return result.exit_code, result.output


@pytest.mark.parametrize(
    ("algorithms", "says"),
    [
        ("gbirl,foo", "unknown foo; choose from gbirl, gbirl_solo, idm, idm_default, bc"),
        ("gbirl,", "empty algorithm name"),
        ("idm,idm", "listed twice"),
    ],
)
def test_a_bad_algorithms_list_is_a_usage_error(algorithms: str, says: str) -> None:
    # The file does not exist: the list is refused before anything reads it.
    code, output = _bench_realdata("--data", "missing.csv", "--algorithms", algorithms)
    assert code == 2, output
    assert "--algorithms" in output and says in output


@pytest.mark.parametrize("via_service", [False, True])
def test_the_algorithms_reach_the_protocol(
    monkeypatch: pytest.MonkeyPatch, via_service: bool
) -> None:
    from service.bench import realdata, realdata_service

    seen: dict[str, Any] = {}

    def protocol(*args: Any, **kwargs: Any) -> dict[str, Any]:
        seen.update(kwargs)
        return {"algorithms": {}}

    monkeypatch.setattr(realdata_service if via_service else realdata, "run", protocol)
    flags = ["--via-service", "--cross-episode"] if via_service else []
    code, output = _bench_realdata(
        "--data", "cars.csv", "--algorithms", "gbirl,gbirl_solo,idm", "--json", *flags
    )
    assert code == 0, output
    assert seen["algorithms"] == ("gbirl", "gbirl_solo", "idm")
    if via_service:
        assert seen["cross_episode"] is True
