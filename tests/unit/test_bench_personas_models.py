"""The personas benchmark's drivers that are not IDMs: the persona table stays inside what the
service lets SUMO load, ``--models`` is parsed strictly, and a SUMO-recorded persona of another
model really drives differently from an IDM."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pytest

from service.bench import personas
from service.bench.synthetic import PERSONAS, idm_record
from service.sim import vtype


def test_every_persona_is_a_loadable_sumo_vtype_with_two_parameter_sets_per_model() -> None:
    assert personas.MODEL_PERSONAS["IDM"] is PERSONAS  # today's three, untouched
    for model, table in personas.MODEL_PERSONAS.items():
        assert vtype.check_model(model) == model
        if model == "IDM":
            continue
        assert len(table) == 2, model
        for name, params in table.items():
            assert name.startswith(model.lower() + "-"), name
            # Known attributes inside their bounds: check_params would refuse anything else,
            # and returns every value unchanged when all are fine.
            assert vtype.check_params(params) == params, name
            assert "minGap" in params  # the start gap is computed from it
    # The two drivers of a model differ in their headway, the style the benchmark separates.
    for model in ("Krauss", "EIDM", "ACC"):
        calm, sporty = personas.MODEL_PERSONAS[model].values()
        assert calm["tau"] > sporty["tau"]
    w99_calm, w99_sporty = personas.MODEL_PERSONAS["W99"].values()
    assert w99_calm["cc1"] > w99_sporty["cc1"]


def test_parse_models_keeps_order_and_refuses_unknown_empty_or_repeated_names() -> None:
    assert personas.parse_models("IDM") == ("IDM",)
    assert personas.parse_models("W99, Krauss") == ("W99", "Krauss")
    with pytest.raises(ValueError, match="no personas for model 'Kraus'.*Krauss"):
        personas.parse_models("IDM,Kraus")
    # A model SUMO knows but the benchmark has no personas for is named as such.
    with pytest.raises(ValueError, match="no personas for model 'CACC'"):
        personas.parse_models("CACC")
    with pytest.raises(ValueError, match="empty model name"):
        personas.parse_models("IDM,")
    with pytest.raises(ValueError, match="listed twice"):
        personas.parse_models("ACC,ACC")


def test_persona_table_follows_the_models_order() -> None:
    table = personas.persona_table(("W99", "IDM"))
    assert list(table) == ["w99-calm", "w99-sporty", *PERSONAS]
    assert table["normal"] == ("IDM", PERSONAS["normal"])


def test_the_numpy_recorder_is_refused_for_models_it_cannot_drive() -> None:
    with pytest.raises(ValueError, match="numpy recorder drives IDM only"):
        personas.run(models=("IDM", "ACC"), record_fn=idm_record, duration_s=10.0)


def test_run_asks_the_recorder_for_each_personas_model_and_reports_it() -> None:
    calls: list[str | None] = []

    def recorder(
        params: Mapping[str, float], leader: np.ndarray, dt: float, seed: int, **kw: Any
    ) -> dict[str, np.ndarray]:
        calls.append(kw.get("model"))
        # Any IDM stands in for the other model: this test is about the wiring, not SUMO.
        return idm_record(PERSONAS["normal"] if "model" in kw else params, leader, dt, seed)

    out = personas.run(
        duration_s=20.0, algorithms=("idm",), record_fn=recorder, models=("IDM", "Krauss")
    )
    # IDM personas are recorded exactly as before models existed (no model argument).
    assert calls == [None, None, None, "Krauss", "Krauss"] * 2
    assert out["order"] == [*PERSONAS, "krauss-calm", "krauss-sporty"]
    assert out["recorder"] == "custom"
    models = out["models"]
    assert models["list"] == ["IDM", "Krauss"]
    assert models["per_persona"]["krauss-sporty"] == {
        "model": "Krauss",
        "parameters": personas.MODEL_PERSONAS["Krauss"]["krauss-sporty"],
    }
    idm_own = out["algorithms"]["idm_calibrated"]["per_persona"]
    krauss = [idm_own[n]["spacing_rmspe"] for n in ("krauss-calm", "krauss-sporty")]
    assert models["median_spacing_rmspe"]["idm_calibrated"]["Krauss"] == pytest.approx(
        np.median(krauss)
    )
    assert models["non_idm"]["personas"] == ["krauss-calm", "krauss-sporty"]
    assert models["non_idm"]["gbirl_below_idm_calibrated"] is None  # gbirl was not run
    assert len(out["algorithms"]["idm_calibrated"]["matrix"]) == 5
    assert out["algorithms"]["idm_calibrated"]["controller_kind"] == dict.fromkeys(
        out["order"], "idm"
    )
    assert "krauss_to_intent" not in out["algorithms"]["idm_calibrated"]  # GBIRL's alone


def test_a_krauss_persona_recorded_in_sumo_drives_unlike_an_idm() -> None:
    dt = 0.1
    # Eight seconds at 12 m/s, then a firm stop: where Krauss's safe speed and IDM part ways.
    leader = np.concatenate([np.full(40, 12.0), np.maximum(12.0 - 0.25 * np.arange(1, 61), 0.0)])
    krauss = personas.MODEL_PERSONAS["Krauss"]["krauss-sporty"]
    same_idm = {"v0": 30.0, "T": krauss["tau"], "s0": krauss["minGap"], "a": 2.6, "b": 4.5}
    by_krauss = personas.sumo_record(krauss, leader, dt, seed=0, model="Krauss")
    by_idm = personas.sumo_record(same_idm, leader, dt, seed=0, model="IDM")
    for rec in (by_krauss, by_idm):
        assert len(rec["gap"]) == len(leader)
        assert not np.isnan(rec["gap"]).any()
        np.testing.assert_allclose(rec["leader_speed"], leader, atol=1e-6)
    # Krauss starts at its own steady gap: the standstill gap plus its headway.
    assert by_krauss["gap"][0] == pytest.approx(krauss["minGap"] + krauss["tau"] * 12.0, abs=0.05)
    # Same headway, standstill gap and pedals, other model: another driver.
    assert np.max(np.abs(by_krauss["accel"] - by_idm["accel"])) > 0.5
    assert np.max(np.abs(by_krauss["speed"] - by_idm["speed"])) > 0.5
    # Deterministic (sigma 0): the same seed and leader record the same drive.
    again = personas.sumo_record(krauss, leader, dt, seed=0, model="Krauss")
    np.testing.assert_array_equal(again["gap"], by_krauss["gap"])
