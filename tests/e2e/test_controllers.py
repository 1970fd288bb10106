"""Controllers end to end: train per driver, drive sessions with them, evaluate them.

Through ``persona serve`` on loopback with the embedded job workers, real SUMO, real SQLite.
"""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest

from service.irl.artifact import Controller
from tests.conftest import start_service

pytestmark = [pytest.mark.sumo, pytest.mark.slow]

PERSONAS = {
    "aggressive": {"tau": 0.8, "accel": 2.5, "decel": 3.0, "minGap": 1.5},
    "normal": {"tau": 1.5, "accel": 1.5, "decel": 2.5, "minGap": 2.5},
    "cautious": {"tau": 2.2, "accel": 1.0, "decel": 1.0, "minGap": 4.0},
}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):  # type: ignore[no-untyped-def]
    """Three synthetic personas, each with a calibrated-IDM and a GBIRL controller."""
    running = start_service(
        tmp_path_factory.mktemp("ctl") / "data",
        env={"PERSONA_EXECUTOR": "local", "PERSONA_WORKERS": "2"},
    )
    try:
        client = running.client()
        drivers, demos, jobs = {}, {}, []
        for name, params in PERSONAS.items():
            driver = client.create_driver(name)
            drivers[name] = driver.id
            demos[name] = client.record_persona(
                driver.id, model="IDM", params=params, duration_s=300, seed=1
            ).id
            for algorithm, config in (("idm", {}), ("gbirl", {})):
                jobs.append(
                    client.create_job(
                        {
                            "kind": "train",
                            "driver_id": driver.id,
                            "demonstration_ids": [demos[name]],
                            "algorithm": algorithm,
                            "config": config,
                        }
                    )
                )
        finished = [client.wait_job(j["id"], timeout=900) for j in jobs]
        yield running, client, drivers, demos, finished
    finally:
        running.stop()


def test_each_train_job_makes_exactly_one_controller(trained) -> None:  # type: ignore[no-untyped-def]
    running, client, drivers, _, jobs = trained
    assert all(j["status"] == "succeeded" for j in jobs), [j.get("error") for j in jobs]
    listed = client.list_controllers()
    assert listed["count"] == len(jobs)
    assert sorted(c["job_id"] for c in listed["data"]) == sorted(j["id"] for j in jobs)
    for driver_id in drivers.values():
        mine = client.list_controllers(driver_id)["data"]
        assert len(mine) == 2 and sum(c["current"] for c in mine) == 1
        gbirl = next(c for c in mine if c["algorithm"] == "gbirl")
        assert gbirl["lineage"]["demonstration_ids"] and gbirl["parameters"]
        assert all({"value", "unit"} <= set(p) for p in gbirl["parameters"].values())
        # Activate the GBIRL one; the driver now points at it.
        client._http.post(f"/v1/controllers/{gbirl['id']}/activate").raise_for_status()
        assert client.get_driver(driver_id).current_controller_id == gbirl["id"]
        # The artifact loads with numpy alone and acts.
        data = client._http.get(f"/v1/controllers/{gbirl['id']}/download").content
        controller = Controller.from_bytes(data)
        a = controller.act(gap=10.0, speed=8.0, leader_speed=8.0, prev_accel=0.0)
        assert np.isfinite(a) and -9 <= a <= 3
    other = running.client(running.client().create_account("other").api_key)
    assert other.list_controllers()["count"] == 0
    with pytest.raises(Exception, match="404"):
        other.get_controller(listed["data"][0]["id"])


@pytest.mark.parametrize("scenario", ["ring_road", "highway_straight"])
def test_controller_drives_other_scenarios(trained, scenario) -> None:  # type: ignore[no-untyped-def]
    _, client, drivers, _, _ = trained
    controller_id = client.get_driver(drivers["normal"]).current_controller_id
    session = client.create_session(
        scenario, seed=2, ego={"controller_id": controller_id, "depart_speed": 5.0}
    )
    try:
        assert session.controller_id == controller_id
        with client.stream(session.id) as stream:
            speeds = []
            for k in range(600):
                # A human takes over for a few steps (braking), then gives back.
                obs = stream.step(acceleration=-1.0) if 200 <= k < 210 else stream.step()
                assert not obs["collision"], obs
                speeds.append(obs["speed"])
        assert max(speeds) > 3.0, "the controller drove"
        assert not obs["done"]
        assert "interventions" in obs
    finally:
        client.delete_session(session.id)


def test_evaluation_metrics_plots_and_personalisation(trained) -> None:  # type: ignore[no-untyped-def]
    """Every controller on every persona's held-out driving. The personas are IDM, so the
    calibrated-IDM controllers must each win on their own persona's data: a known answer
    that checks the matrix end to end. GBIRL's policy class contains IDM (its reward's intent),
    and its own controllers win too -- by a wide margin (own error ~0.01, another persona's
    controller >= 0.2 in ``persona bench personas``), so the assertion is not a coin flip."""
    running, client, drivers, demos, _ = trained
    controllers = client.list_controllers()["data"]
    gbirl = [c["id"] for c in controllers if c["algorithm"] == "gbirl"]
    response = client._http.post(
        "/v1/evaluations",
        json={
            "controller_ids": [c["id"] for c in controllers],
            "demonstration_ids": list(demos.values()),
            "split": 0.7,
            "closed_loop": "sumo",
        },
    )
    assert response.status_code == 202, response.text
    job = client.wait_job(response.json()["id"], timeout=600)
    assert job["status"] == "succeeded", job.get("error")
    result = job["result"]
    assert result["closed_loop"] == "sumo" and len(result["pairs"]) == 18
    for pair in result["pairs"]:
        assert {"spacing_rmspe", "speed_rmse", "accel_ks", "jerk_ks", "min_ttc_s"} <= set(pair)
    matrix = result["personalisation"]
    assert matrix["pairs"] == 12
    by_algorithm = matrix["own_controller_win_rate_by_algorithm"]
    assert by_algorithm["idm"] == 1.0, matrix
    assert by_algorithm["gbirl"] == 1.0, matrix
    names = set(result["artifacts"])
    assert "personalisation_matrix.png" in names and "evaluation.json" in names
    assert sum(n.startswith("trajectories_") for n in names) == 3
    assert all(f"training_{c}.png" in names and f"weights_{c}.png" in names for c in gbirl)
    png = httpx.get(
        running.url + result["artifacts"]["personalisation_matrix.png"],
        headers={"Authorization": f"Bearer {running.admin_key}"},
    )
    assert png.content.startswith(b"\x89PNG")
    listed = client._http.get(f"/v1/jobs/{job['id']}/artifacts").json()
    assert listed["count"] == len(names)


def test_a_fit_on_two_demonstrations_judges_its_choices_on_the_last(trained) -> None:  # type: ignore[no-untyped-def]
    """Several demonstrations: GBIRL's holdout choices are made on all but the last and judged
    on the last, whole; the controller says so, and keeps both in its lineage."""
    _, client, drivers, demos, _ = trained
    driver_id = drivers["normal"]
    later = client.record_persona(
        driver_id, model="IDM", params=PERSONAS["normal"], duration_s=90, seed=2
    ).id
    small = {"n_patterns": 500, "restarts": 2, "refine": 1, "outer_steps": 2}
    ids = [demos["normal"], later]
    job = client.wait_job(
        client.create_job(
            {
                "kind": "train",
                "driver_id": driver_id,
                "demonstration_ids": ids,
                "algorithm": "gbirl",
                "config": small,
            }
        )["id"],
        timeout=900,
    )
    assert job["status"] == "succeeded", job.get("error")
    controller = client.get_controller(job["result"]["controller_id"])
    assert controller["metrics"]["holdout_last_episode"] == 1.0
    assert controller["metrics"]["selection_margin"] == 0.0  # judged on a whole episode
    assert controller["lineage"]["demonstration_ids"] == ids
    assert controller["lineage"]["config"]["selection"]["holdout_last_episode"] is True
    # the later run is held out whole (90 s): the intent keeps its prior (across runs the
    # choice loses), so no row without it was even calibrated
    assert controller["metrics"]["intent_prior_strength"] == 0.3
    (history,) = [a for a in client.list_artifacts(job["id"]).data if a.name == "history.json"]
    table = json.loads(client.download_artifact(history.id))["reaction_delay"]
    assert {row["intent_prior_strength"] for row in table} == {0.3}


def test_a_long_demonstration_lets_its_driver_choose_the_intents_prior(trained) -> None:  # type: ignore[no-untyped-def]
    """A 5-minute demonstration holds out 90 s, past the prior's gate: each GBIRL fit also
    calibrated its intent without the textbook prior, chose between the two on the held-out
    part, reports the choice and keeps the table it chose from in its history."""
    _, client, _, _, jobs = trained
    controllers = [(j, client.get_controller(j["result"]["controller_id"])) for j in jobs]
    fits = [(j, c) for j, c in controllers if c["algorithm"] == "gbirl"]
    assert len(fits) == len(PERSONAS)
    for job, controller in fits:
        assert controller["metrics"]["intent_prior_strength"] in (0.0, 0.3)
        assert controller["lineage"]["config"]["selection"]["intent_prior_strengths"] == [0.0]
        (history,) = [a for a in client.list_artifacts(job["id"]).data if a.name == "history.json"]
        table = json.loads(client.download_artifact(history.id))["reaction_delay"]
        assert {row["intent_prior_strength"] for row in table} == {0.3, 0.0}
        best = min(table, key=lambda row: row["holdout_spacing_rmspe"])
        if controller["metrics"]["intent_prior_strength"] == 0.0:  # it beat the prior there
            assert best["intent_prior_strength"] == 0.0
