"""``persona bench personas --models``: a bad list is a usage error (exit 2) naming the option
and the choices, before any recording or fit starts."""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from service.cli import app


def _bench_personas(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, ["bench", "personas", *args], env={"COLUMNS": "200"})
    assert "Traceback" not in result.output
    return result.exit_code, result.output


@pytest.mark.parametrize(
    ("models", "says"),
    [
        ("IDM,Kraus", "no personas for model 'Kraus'"),
        ("CACC", "no personas for model 'CACC'"),
        ("IDM,", "empty model name"),
        ("W99,W99", "listed twice"),
    ],
)
def test_a_bad_models_list_is_a_usage_error_naming_the_choices(models: str, says: str) -> None:
    code, output = _bench_personas("--models", models)
    assert code == 2, output
    assert "--models" in output
    assert says in output
    if "no personas" in says:
        assert "IDM, Krauss, EIDM, ACC, W99" in output


def test_other_models_need_the_sumo_recorder() -> None:
    code, output = _bench_personas("--recorder", "numpy", "--models", "IDM,Krauss")
    assert code == 2, output
    assert "--recorder" in output and "numpy recorder drives IDM only" in output


def test_an_unknown_recorder_or_a_duration_out_of_bounds_is_a_usage_error() -> None:
    code, output = _bench_personas("--recorder", "carla")
    assert code == 2, output
    assert "--recorder" in output and "numpy | sumo" in output
    for seconds in ("5", "1e9", "nan"):
        code, output = _bench_personas("--duration-s", seconds)
        assert code == 2, (seconds, output)
        assert "--duration-s" in output
