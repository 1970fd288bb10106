"""Population models end to end (issue 18): a population job learns from five synthetic IDM
drivers, a GBIRL train job uses it, and the controller's lineage names it.

Through ``persona serve`` on loopback with its job worker, real SQLite, and SUMO for the
controller's closed-loop check.
"""

from __future__ import annotations

import pytest

from service.irl.population import CHECK_ROWS, DEFAULT_STRENGTH, PopulationModel
from tests.conftest import idm_follower, start_service

pytestmark = [pytest.mark.sumo, pytest.mark.slow]

# Five drivers who differ in time gap and acceleration (what a population has to tell apart).
STYLES = {"quick": (0.9, 1.6), "brisk": (1.2, 1.3), "mid": (1.5, 1.0), "calm": (1.8, 0.9)}
STYLES["slow"] = (2.1, 0.8)
# A small GBIRL fit (about 20 s on one core), as the gym suites use.
SMALL_GBIRL = {"n_patterns": 300, "restarts": 2, "refine": 1, "outer_steps": 2}


def test_population_job_then_a_train_job_that_uses_it(tmp_path) -> None:  # type: ignore[no-untyped-def]
    running = start_service(
        tmp_path / "data", env={"PERSONA_EXECUTOR": "local", "PERSONA_WORKERS": "1"}
    )
    try:
        client = running.client()
        demos = {}
        for i, (name, (T, a)) in enumerate(STYLES.items()):
            driver = client.create_driver(name)
            csv = idm_follower(600, T=T, a=a, seed=i).to_csv(index=False).encode()
            demos[name] = (driver.id, client.upload_demonstration(driver.id, csv, format="csv").id)

        job = client.create_population("five synthetic drivers")
        assert job.kind == "population" and job.status == "queued"
        finished = client.wait_job(job.id, timeout=600)
        assert finished["status"] == "succeeded", finished.get("error")
        population_id = finished["result"]["population_id"]
        # several samples per demonstration: one per prefix of its first part, and the whole
        assert finished["result"]["drivers"] == 5 and finished["result"]["samples"] > 5
        assert finished["links"]["population"] == f"/v1/populations/{population_id}"
        events = client._http.get(f"/v1/jobs/{job.id}/events", params={"follow": False})
        assert "samples" in events.text  # progress per demonstration, like train

        listed = client.populations()
        assert population_id in [p.id for p in listed.data]
        shown = client.population(population_id)
        assert shown.name == "five synthetic drivers" and shown.drivers == 5
        assert sorted(shown.meta["driver_ids"]) == sorted(d for d, _ in demos.values())
        model = PopulationModel.from_dict(client.population_artifact(population_id))
        assert model.drivers == 5
        # the check's choice per length of data: every 42-s first part is longer than its rows
        assert model.pooled is not None and shown.meta["pooled"]["by_length"] == [
            row.to_dict() for row in model.pooled.by_length
        ]
        assert [(row.seconds, row.up_to_s, row.episodes) for row in model.pooled.by_length] == [
            (seconds, up_to, 5) for seconds, up_to in CHECK_ROWS
        ]

        driver_id, demo_id = demos["calm"]
        train = client.train(driver_id, [demo_id], config=SMALL_GBIRL, population=population_id)
        trained = client.wait_job(train.id, timeout=900)
        assert trained["status"] == "succeeded", trained.get("error")
        assert trained["result"]["population_id"] == population_id
        controller = client.controller(trained["result"]["controller_id"])
        lineage = controller.lineage
        assert lineage["population_id"] == population_id
        assert lineage["population"]["name"] == "five synthetic drivers"
        assert lineage["population"]["created_at"]
        prior = lineage["config"]["reward"]["intent_prior"]
        assert prior["source"] == population_id and prior["combine"] == "add"
        assert lineage["config"]["reward"]["intent_prior_strength"] == 0.3  # kept, added to
        assert set(prior["centre"]) == {"v0", "T", "s0", "a", "b"}
        # a population job trains at the strength the grouped CV chose (0: it adds nothing)
        assert (prior["strength"] > 0) == (DEFAULT_STRENGTH > 0)

        # Ten seconds of a driver: the check's 10-s row says which prior, and with 3 s held
        # out GBIRL makes no holdout choice (selection.min_holdout_s): the controller is its
        # intent.
        short_csv = idm_follower(100, T=1.8, a=0.9, seed=9).to_csv(index=False).encode()
        short = client.upload_demonstration(driver_id, short_csv, format="csv")
        quick = client.train(driver_id, [short.id], config=SMALL_GBIRL, population=population_id)
        quick_done = client.wait_job(quick.id, timeout=600)
        assert quick_done["status"] == "succeeded", quick_done.get("error")
        brief = client.controller(quick_done["result"]["controller_id"])
        assert brief.metrics["policy_weight"] == 0.0 and brief.metrics["reaction_delay_s"] == 0.0
        assert 2.5 <= brief.metrics["holdout_seconds"] < 5.0
        brief_prior = brief.lineage["config"]["reward"]["intent_prior"]
        replaces, strength = model.pooled.choice_at(10.0)
        assert brief_prior["combine"] == ("replace" if replaces else "add")
        if replaces:
            assert brief_prior["strength"] == strength

        # The controller drives the driver's recorded leader in SUMO.
        evaluation = client.create_evaluation([controller.id], [demo_id], plots=False)
        scored = client.wait_job(evaluation.id, timeout=600)
        assert scored["status"] == "succeeded", scored.get("error")

        # Another account sees none of it; the owner deletes it, and it is gone.
        other = running.client(client.create_account("other").api_key)
        assert population_id not in [p.id for p in other.populations().data]
        client.delete_population(population_id)
        assert population_id not in [p.id for p in client.populations().data]
        assert client.controller(controller.id).lineage["population_id"] == population_id
    finally:
        running.stop()
