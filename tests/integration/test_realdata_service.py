"""The real-data benchmark through the service, on a small synthetic multi-driver file."""

from __future__ import annotations

import pandas as pd
import pytest

from service.bench import realdata_service
from tests.conftest import idm_follower

pytestmark = [pytest.mark.slow, pytest.mark.sumo, pytest.mark.timeout(600)]


def _cars_csv(tmp_path, runs):  # type: ignore[no-untyped-def]
    """A multi-driver CSV of IDM followers: (driver, T, run, seed, samples) per episode."""
    parts = []
    for driver, T, run, seed, samples in runs:
        part = idm_follower(samples, T=T, seed=seed)
        part.insert(0, "episode_id", f"{run}-{driver}-0")
        part.insert(0, "driver_id", driver)
        parts.append(part)
    path = tmp_path / "cars.csv"
    pd.concat(parts).to_csv(path, index=False)
    return path


def test_realdata_via_service_with_cross_episode(tmp_path) -> None:  # type: ignore[no-untyped-def]
    runs = [
        (driver, T, run, seed, 300)
        for driver, T in (("d1", 1.0), ("d2", 2.0))
        for run, seed in (("runA", 1), ("runB", 2))
    ]
    path = _cars_csv(tmp_path, runs)
    result = realdata_service.run(
        str(path),
        algorithms=("idm", "idm_default"),
        cross_episode=True,
        closed_loop="sumo",
        workers=2,
    )
    assert result["episodes"] == 4 and result["closed_loop"] == "sumo"
    # The followers are IDM: calibrated IDM must fit them closely, better than the default.
    calibrated = result["algorithms"]["idm_calibrated"]["median_spacing_rmspe"]
    default = result["algorithms"]["idm_default"]["median_spacing_rmspe"]
    assert calibrated < 0.05 and calibrated < default
    # The reference protocol runs beside it on the same episodes (numpy, its own search).
    reference = result["reference_protocol"]
    assert reference["idm_calibrated_median_spacing_rmspe"] < 0.05
    assert isinstance(result["idm_calibrated_at_least_reference"], bool)
    cross = result["cross_episode"]
    assert cross["folds"] == 4  # two drivers, each run held out once
    assert cross["algorithms"]["idm_calibrated"]["episodes"] == 4
    assert cross["algorithms"]["idm_calibrated"]["median_spacing_rmspe"] < 0.05
    # Episode by episode against calibrated IDM, on both protocols: the default IDM is worse.
    for paired in (result["paired_with_idm_calibrated"], cross["paired_with_idm_calibrated"]):
        default_vs = paired["idm_default"]
        assert default_vs["episodes"] == 4 and default_vs["better"] + default_vs["worse"] <= 4
        assert default_vs["median_log_ratio"] > 0 and default_vs["ratio_of_medians"] > 1


def test_grouped_protocol_gives_each_driver_a_population_that_never_saw_them(tmp_path) -> None:  # type: ignore[no-untyped-def]
    from service.bench.local_service import LocalService

    drivers = (("d1", 1.0), ("d2", 1.4), ("d3", 1.8), ("d4", 2.2))
    path = _cars_csv(tmp_path, [(d, T, "runA", k, 200) for k, (d, T) in enumerate(drivers)])
    env = realdata_service._service_env("local", 2, None, 600.0)
    with LocalService(tmp_path / "svc", env) as service:
        client = service.client()
        imported = client.import_demonstrations(str(path))
        drivers = [item.driver for item in imported.drivers]
        population_of, described = realdata_service._fold_populations(client, drivers, 0, 600.0)
        assert described["protocol"] == "grouped-kfold-driver" and described["folds"] == 5
        for driver in drivers:
            model = client.population(population_of[driver.id])
            assert driver.id not in model.meta["driver_ids"]
        body = realdata_service._train_body(drivers[0].id, ["dem_x"], "gbirl", 0, population_of)
        assert body["population"] == population_of[drivers[0].id]
        solo = realdata_service._train_body(
            drivers[0].id, ["dem_x"], "gbirl_solo", 0, population_of
        )
        assert solo["algorithm"] == "gbirl" and "population" not in solo
        with pytest.raises(ValueError, match="at least 3 drivers outside every fold"):
            realdata_service._fold_populations(client, drivers[:3], 0, 600.0)
