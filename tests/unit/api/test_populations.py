"""Population models through the API in-process: bounds, hostile names and ids, the minimum
refused before any work, accounts never mixed, the shipped default missing or present, and
train requests that name a population. The population job's own work runs here in-process
(its kind's ``run`` and commit, as a worker calls them); tests/e2e runs it in a real worker."""

from __future__ import annotations

import json
from contextlib import AbstractContextManager
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import select

from service.config import Settings
from service.domain import populations
from service.errors import InvalidInput
from service.irl.population import (
    PopulationModel,
    driver_samples,
    fit_population,
    population_idm_config,
)
from service.storage.models import Account, Population
from tests.conftest import idm_follower

# Drivers who differ in their time gap and acceleration, one short demonstration each.
STYLES = [(0.9, 1.6), (1.2, 1.2), (1.5, 1.0), (1.8, 0.9), (2.1, 0.8), (1.3, 1.4)]


@pytest.fixture(scope="module")
def artifact() -> dict[str, Any]:
    """A population model fitted here on synthetic drivers: the stand-in for the package's
    shipped default."""
    from service.irl import Episode

    idm = population_idm_config()
    samples = []
    for i, (T, a) in enumerate(STYLES[:3]):
        frame = idm_follower(300, T=T, a=a, seed=i)
        episode = Episode.from_columns({c: frame[c].to_numpy() for c in frame}, name=f"d{i}")
        samples.extend(driver_samples(f"d{i}", [episode], idm))
    meta = {"sources": ["synthetic IDM drivers (test)"], "created": "2027-01-01T00:00:00+00:00"}
    return fit_population(samples, idm, meta=meta).to_dict()


@pytest.fixture
def no_default(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(populations, "DEFAULT_FILE", tmp_path / "missing" / "default.json")


@pytest.fixture
def shipped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, artifact: dict[str, Any]) -> Path:
    path = tmp_path / "population_default.json"
    path.write_text(json.dumps(artifact))
    monkeypatch.setattr(populations, "DEFAULT_FILE", path)
    return path


def _account(app_client: Any, name: str) -> dict[str, str]:
    created = app_client.post("/v1/accounts", json={"name": name}).json()
    return {"Authorization": f"Bearer {created['api_key']}"}


def _drivers(app_client: Any, headers: dict[str, str], count: int, prefix: str) -> list[str]:
    """``count`` drivers of the account, each with one demonstration of its own style."""
    ids = []
    for i in range(count):
        driver = app_client.post("/v1/drivers", json={"name": f"{prefix}{i}"}, headers=headers)
        driver_id = driver.json()["id"]
        T, a = STYLES[i % len(STYLES)]
        upload = app_client.post(
            f"/v1/drivers/{driver_id}/demonstrations",
            content=idm_follower(300, T=T, a=a, seed=i).to_csv(index=False),
            headers={**headers, "Content-Type": "text/csv"},
        )
        assert upload.status_code == 201, upload.text
        ids.append(driver_id)
    return ids


def _jobs(app_client: Any, headers: dict[str, str]) -> int:
    return int(app_client.get("/v1/jobs", headers=headers).json()["count"])


class InProcessAttempt:
    """What a job's ``run`` sees, on the app's own services (no worker process)."""

    def __init__(self, services: Any, job: dict[str, Any], account_id: str) -> None:
        self.services, self.job_id, self.account_id, self.attempt = (
            services,
            job["id"],
            account_id,
            1,
        )
        self.blobs = services.blobs
        self.phases: list[tuple[str, float]] = []

    @property
    def settings(self) -> Any:
        return self.services.settings

    def tx(self) -> AbstractContextManager[Any]:
        return self.services.tx()

    def read(self) -> AbstractContextManager[Any]:
        return self.services.read()

    def progress(self, phase: str, fraction: float, *_: Any, **__: Any) -> None:
        self.phases.append((phase, fraction))

    def log(self, message: str, level: str = "info") -> None:
        pass


def _run_population_job(app_client: Any, job: dict[str, Any]) -> tuple[dict[str, Any], Any]:
    services = app_client.app.state.services
    with services.read() as db:
        from service.storage.models import Job

        row = db.get(Job, job["id"])
        account_id, request = row.account_id, dict(row.request)
    attempt = InProcessAttempt(services, job, account_id)
    commit = populations.KIND.run(attempt, request)
    with services.tx() as db:
        return commit(db), attempt


def test_bad_bodies_are_refused_and_queue_nothing(app_client: Any) -> None:
    headers = _account(app_client, "bounds")
    bad = [
        {"driver_ids": []},
        {"driver_ids": [f"drv_{i:016x}" for i in range(1001)]},
        {"name": ""},
        {"name": "x" * 201},
        {"name": "   "},
        {"name": "fleet\x1b[31m"},
        {"name": "fleet\nnext"},
        {"driver_ids": "drv_1"},
        {"unknown": 1},
        {"kind": "train"},
    ]
    for body in bad:
        answer = app_client.post("/v1/populations", json=body, headers=headers)
        assert answer.status_code == 422, (body, answer.text)
    jobs = app_client.post(
        "/v1/jobs", json={"kind": "population", "driver_ids": []}, headers=headers
    )
    assert jobs.status_code == 422
    assert _jobs(app_client, headers) == 0


def test_too_few_drivers_are_refused_before_any_work(app_client: Any) -> None:
    headers = _account(app_client, "few")
    ids = _drivers(app_client, headers, 4, "few")
    # a fifth driver without demonstrations does not count
    app_client.post("/v1/drivers", json={"name": "empty"}, headers=headers)
    for body in ({}, {"driver_ids": ids}):
        answer = app_client.post("/v1/populations", json=body, headers=headers)
        assert answer.status_code == 422, answer.text
        detail = answer.json()["detail"]
        assert "at least 5 drivers with demonstrations" in detail and "found 4" in detail
    assert _jobs(app_client, headers) == 0


def test_the_minimum_is_a_setting_of_at_least_three(tmp_path: Path) -> None:
    assert Settings(data_dir=tmp_path, population_min_drivers=3).population_min_drivers == 3
    with pytest.raises(ValueError, match="population_min_drivers"):
        Settings(data_dir=tmp_path, population_min_drivers=2)


def test_another_accounts_drivers_and_models_are_not_found(
    app_client: Any, no_default: None
) -> None:
    alice, bob = _account(app_client, "alice"), _account(app_client, "bob")
    alices = _drivers(app_client, alice, 5, "a")
    bobs = _drivers(app_client, bob, 5, "b")

    # Bob naming one of Alice's drivers hears what an unknown id hears.
    theirs = app_client.post(
        "/v1/populations", json={"driver_ids": [*bobs, alices[0]]}, headers=bob
    )
    unknown = app_client.post(
        "/v1/populations", json={"driver_ids": [*bobs, "drv_0123456789abcdef"]}, headers=bob
    )
    assert theirs.status_code == unknown.status_code == 404
    assert theirs.json()["error"] == unknown.json()["error"] == "not_found"
    hostile = app_client.post(
        "/v1/populations", json={"driver_ids": ["../../etc/passwd"]}, headers=bob
    )
    assert hostile.status_code == 404

    # Alice's default "every driver with demonstrations" is hers only, decided at submit.
    job = app_client.post("/v1/populations", json={"name": "Alice's fleet"}, headers=alice)
    assert job.status_code == 202, job.text
    assert job.json()["kind"] == "population"
    assert sorted(job.json()["request"]["driver_ids"]) == sorted(alices)
    result, attempt = _run_population_job(app_client, job.json())
    population_id = result["population_id"]
    assert population_id.startswith("pop_") and result["drivers"] == 5
    # progress per batch of demonstrations (five are one batch), the last at all of them
    assert [f for p, f in attempt.phases if p == "samples"] == [0.0, 1.0]
    assert result["samples"] > 5  # several per demonstration: one per prefix and the whole

    shown = app_client.get(f"/v1/populations/{population_id}", headers=alice).json()
    assert shown["name"] == "Alice's fleet" and not shown["read_only"]
    assert shown["samples"] == result["samples"]
    assert set(shown["prior"]) == {"v0", "T", "s0", "a", "b"}
    assert all(p["width"] > 0 for p in shown["prior"].values())
    assert sorted(shown["meta"]["driver_ids"]) == sorted(alices)
    assert shown["meta"]["job_id"] == job.json()["id"]
    listed = app_client.get("/v1/populations", headers=alice).json()
    assert [p["id"] for p in listed["data"]] == [population_id] and listed["count"] == 1
    data = app_client.get(f"/v1/populations/{population_id}/artifact", headers=alice).json()
    assert PopulationModel.from_dict(data).drivers == 5

    # Bob sees nothing of it, and cannot use, read or delete it.
    assert app_client.get("/v1/populations", headers=bob).json() == {"data": [], "count": 0}
    for path in (f"/v1/populations/{population_id}", f"/v1/populations/{population_id}/artifact"):
        assert app_client.get(path, headers=bob).status_code == 404
    assert app_client.delete(f"/v1/populations/{population_id}", headers=bob).status_code == 404
    train = _train(app_client, bob, bobs[0], population_id)
    assert app_client.post("/v1/jobs", json=train, headers=bob).status_code == 404

    # Alice's train job with it stores the id; deleting it leaves a job that fails clearly.
    mine = _train(app_client, alice, alices[0], population_id)
    queued = app_client.post("/v1/jobs", json=mine, headers=alice)
    assert queued.status_code == 202, queued.text
    assert queued.json()["request"]["population"] == population_id
    services = app_client.app.state.services
    with services.read() as db:
        sha = db.get(Population, population_id).sha256
    assert services.blobs.exists(sha)
    assert app_client.delete(f"/v1/populations/{population_id}", headers=alice).status_code == 204
    assert not services.blobs.exists(sha)  # its artifact goes with its only reference
    assert app_client.get(f"/v1/populations/{population_id}", headers=alice).status_code == 404
    with services.read() as db, pytest.raises(InvalidInput, match="was deleted"):
        populations.load(db, services.blobs, "acc_any", population_id)


def _train(
    app_client: Any, headers: dict[str, str], driver_id: str, population: str
) -> dict[str, Any]:
    """A GBIRL train body for the driver's first demonstration, naming ``population``."""
    listed = app_client.get("/v1/demonstrations", params={"driver_id": driver_id}, headers=headers)
    demo_id = listed.json()["data"][0]["id"]
    return {
        "kind": "train",
        "driver_id": driver_id,
        "demonstration_ids": [demo_id],
        "population": population,
    }


def test_without_a_shipped_default_it_is_neither_listed_nor_usable(
    app_client: Any, no_default: None
) -> None:
    headers = _account(app_client, "nodefault")
    (driver_id,) = _drivers(app_client, headers, 1, "n")
    assert app_client.get("/v1/populations", headers=headers).json()["count"] == 0
    assert app_client.get("/v1/populations/pop_default", headers=headers).status_code == 404
    train = _train(app_client, headers, driver_id, "default")
    answer = app_client.post("/v1/jobs", json=train, headers=headers)
    assert answer.status_code == 422 and "no default population model" in answer.json()["detail"]
    assert _jobs(app_client, headers) == 0


def test_the_shipped_default_is_listed_read_only_and_usable(app_client: Any, shipped: Path) -> None:
    headers = _account(app_client, "withdefault")
    (driver_id,) = _drivers(app_client, headers, 1, "w")
    listed = app_client.get("/v1/populations", headers=headers).json()
    assert listed["count"] == 1
    (default,) = listed["data"]
    assert default["id"] == "pop_default" and default["read_only"] is True
    assert default["sources"] == ["synthetic IDM drivers (test)"] and default["drivers"] == 3
    assert default["created_at"].startswith("2027-01-01")
    shown = app_client.get("/v1/populations/pop_default", headers=headers).json()
    assert shown["prior"] == default["prior"]
    artifact = app_client.get("/v1/populations/pop_default/artifact", headers=headers)
    assert artifact.content == shipped.read_bytes()
    refused = app_client.delete("/v1/populations/pop_default", headers=headers)
    assert refused.status_code == 409 and "read-only" in refused.json()["detail"]
    assert shipped.exists()

    train = _train(app_client, headers, driver_id, "default")
    queued = app_client.post("/v1/jobs", json=train, headers=headers)
    assert queued.status_code == 202, queued.text
    assert queued.json()["request"]["population"] == "pop_default"
    services = app_client.app.state.services
    with services.read() as db:
        loaded = populations.load(db, services.blobs, "acc_any", "pop_default")
    assert loaded.lineage()["id"] == "pop_default" and loaded.model.drivers == 3


def test_an_unknown_population_is_not_found(app_client: Any, no_default: None) -> None:
    headers = _account(app_client, "unknownpop")
    (driver_id,) = _drivers(app_client, headers, 1, "u")
    train = _train(app_client, headers, driver_id, "pop_0123456789abcdef")
    answer = app_client.post("/v1/jobs", json=train, headers=headers)
    assert answer.status_code == 404 and answer.json()["error"] == "not_found"


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"algorithm": "idm"}, "needs algorithm gbirl"),
        ({"config": {"reward": {"intent": "none"}}}, "intent 'idm'"),
        (
            {
                "config": {
                    "reward": {
                        "intent_prior": {
                            "centre": {"v0": 30, "T": 1.5, "s0": 2, "a": 1, "b": 1.5},
                            "scale": {"v0": 1, "T": 1, "s0": 1, "a": 1, "b": 1},
                            "strength": 0.1,
                        }
                    }
                }
            },
            "not both",
        ),
        ({"population": "pop_../../x"}, "population"),
        ({"population": "x" * 41}, "population"),
        ({"population": "pop_DEFAULT"}, "population"),
    ],
)
def test_train_requests_that_cannot_use_a_population_are_refused(
    app_client: Any, shipped: Path, change: dict[str, Any], words: str
) -> None:
    headers = _account(app_client, "trainchecks")
    (driver_id,) = _drivers(app_client, headers, 1, "t")
    train = {**_train(app_client, headers, driver_id, "default"), **change}
    answer = app_client.post("/v1/jobs", json=train, headers=headers)
    assert answer.status_code == 422, answer.text
    assert words in answer.json()["detail"]
    assert _jobs(app_client, headers) == 0


def test_an_unreadable_model_fails_the_job_that_loads_it(
    app_client: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps({"version": 1, "kind": "idm_intent_ridge", "features": []}))
    monkeypatch.setattr(populations, "DEFAULT_FILE", broken)
    services = app_client.app.state.services
    with services.read() as db, pytest.raises(InvalidInput, match="unreadable"):
        populations.load(db, services.blobs, "acc_any", "pop_default")
    # Listing still answers (without it); naming it says why it cannot be used.
    assert app_client.get("/v1/populations").json() == {"data": [], "count": 0}
    shown = app_client.get("/v1/populations/pop_default")
    assert shown.status_code == 422 and "unreadable" in shown.json()["detail"]


def test_pages_count_the_default_once(app_client: Any, shipped: Path) -> None:
    alice = _account(app_client, "pages")
    services = app_client.app.state.services
    with services.tx() as db:
        account = db.scalars(select(Account).where(Account.name == "pages")).one()
        for i in range(3):
            db.add(
                Population(
                    id=f"pop_{i:016x}",
                    account_id=account.id,
                    name=f"p{i}",
                    drivers=5,
                    samples=5,
                    sha256=f"{i}" * 64,
                    meta={},
                )
            )
    seen = []
    for offset in range(5):
        page = app_client.get(
            "/v1/populations", params={"offset": offset, "limit": 1}, headers=alice
        ).json()
        assert page["count"] == 4
        seen += [p["id"] for p in page["data"]]
    assert seen == ["pop_default", *(f"pop_{i:016x}" for i in range(3))]
    two = app_client.get("/v1/populations", params={"limit": 2}, headers=alice).json()
    assert [p["id"] for p in two["data"]] == seen[:2]


def test_the_prior_summary_is_the_prior_a_new_driver_gets(artifact: dict[str, Any]) -> None:
    import dataclasses

    import numpy as np

    from service.irl.idm import NAMES, TEXTBOOK_PRIOR
    from service.irl.population import PooledCentre

    model = PopulationModel.from_dict(artifact)
    flat = populations.prior_summary(model)
    assert [flat[k]["centre"] for k in NAMES] == pytest.approx(np.exp(model.intercept).tolist())
    centre = np.log([8.0, 1.1, 3.0, 0.7, 0.5])
    chosen = PooledCentre(centre=centre, strength=0.3, textbook_score=0.2, pooled_score=0.16)
    summary = populations.prior_summary(dataclasses.replace(model, pooled=chosen))
    assert [summary[k]["centre"] for k in NAMES] == pytest.approx([8.0, 1.1, 3.0, 0.7, 0.5])
    assert [summary[k]["width"] for k in NAMES] == pytest.approx(TEXTBOOK_PRIOR.scale.tolist())
    declined = dataclasses.replace(chosen, pooled_score=0.25)
    assert populations.prior_summary(dataclasses.replace(model, pooled=declined)) == flat
