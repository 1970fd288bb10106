"""The grouped protocol: every episode's prior comes from a population that never saw its
driver, the benchmark's JSON says so, and the choice of strength reads no test part."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.bench import population, realdata
from service.bench.synthetic import idm_record, stop_and_go
from service.irl import Episode
from service.irl.population import WIDTHS

HEADWAYS = {"d1": 0.9, "d2": 1.2, "d3": 1.5, "d4": 1.8, "d5": 2.1}
SMALL_GBIRL = {
    "inner": {"n_patterns": 300},
    "outer": {"restarts": 2, "refine": 1, "outer_steps": 2},
}


def _episode(driver: str, T: float, seed: int, seconds: float = 40.0) -> Episode:
    params = {"v0": 25.0, "T": T, "s0": 2.0, "a": 1.2, "b": 1.8}
    cols = idm_record(params, stop_and_go(seconds, 0.1, seed, v_max=12.0), 0.1, seed)
    return Episode.from_columns(cols, name=f"{driver}-{seed}", driver=driver)


def _csv(path: Path) -> Path:
    rows = ["driver_id,episode_id,t,speed,gap,leader_speed,accel"]
    for k, (driver, T) in enumerate(HEADWAYS.items()):
        ep = _episode(driver, T, k)
        for i in range(len(ep)):
            vals = (ep.t[i], ep.speed[i], ep.gap[i], ep.leader_speed[i], ep.accel[i])
            rows.append(f"{driver},{ep.name}," + ",".join(f"{float(x):.5f}" for x in vals))
    path.write_text("\n".join(rows) + "\n")
    return path


def test_folds_hold_every_driver_out_once() -> None:
    folds = population.driver_folds(["a", "b", "c", "a", "d", "e", "f"], folds=5, seed=3)
    assert sorted(folds) == ["a", "b", "c", "d", "e", "f"]
    assert set(folds.values()) == set(range(5))
    assert folds == population.driver_folds(["f", "e", "d", "c", "b", "a"], folds=5, seed=3)


def test_no_episode_gets_a_prior_from_its_own_driver() -> None:
    eps = [_episode(d, T, s, 20.0) for s in (1, 2) for d, T in HEADWAYS.items()]
    grouped = population.GroupedPopulation(eps, seed=0)
    for i, ep in enumerate(eps):
        model = grouped.model_for(i)
        same_fold = {d for d, k in grouped.fold_of.items() if k == grouped.fold_of[ep.driver]}
        assert model.drivers == len(HEADWAYS) - len(same_fold)
        prior = grouped.intent_prior(i)
        assert prior.source == f"fold{grouped.fold_of[ep.driver]}" and prior.combine == "add"
        # one sample per prefix shorter than the first part (14 s: 10 s), and the whole part
        assert [round(s.seconds) for s in grouped.episode_samples[i]] == [10, 14]
    assert grouped.describe()["samples"] == 2 * len(eps)


@pytest.mark.slow
def test_realdata_reports_gbirl_with_and_without_a_population(tmp_path: Path) -> None:
    data = _csv(tmp_path / "five.csv")
    result = realdata.run(
        str(data),
        algorithms=("gbirl", "gbirl_solo", "idm"),
        configs={"gbirl": SMALL_GBIRL, "gbirl_solo": SMALL_GBIRL},
    )
    assert set(result["algorithms"]) == {"gbirl", "gbirl_solo", "idm_calibrated"}
    assert result["population"]["protocol"] == "grouped-kfold-driver"
    assert result["population"]["folds"] == 5 and result["population"]["drivers"] == 5
    for row in result["per_episode"]:
        assert np.isfinite(row["gbirl"]["spacing_rmspe"])
        assert np.isfinite(row["gbirl_solo"]["spacing_rmspe"])
        assert row["gbirl"]["controller_kind"] == "qpolicy"
        assert row["idm_calibrated"]["controller_kind"] == "idm"
        # under a minute of data: Krauss is not even searched, so nothing is reported
        assert "krauss_to_intent" not in row["gbirl"]
    assert "krauss_controllers" not in result["algorithms"]["gbirl"]
    paired = result["paired_with_idm_calibrated"]
    assert set(paired) == {"gbirl", "gbirl_solo"}
    assert paired["gbirl"]["episodes"] == result["episodes"]


def test_the_choice_reads_only_calibration_parts(monkeypatch: pytest.MonkeyPatch) -> None:
    eps = [_episode(d, T, s, 30.0) for s in (1, 2) for d, T in HEADWAYS.items()]
    seen: list[int] = []
    split = Episode.split

    def recording_split(self: Episode, fraction: float = 0.7) -> tuple[Episode, Episode]:
        seen.append(len(self))
        return split(self, fraction)

    monkeypatch.setattr(Episode, "split", recording_split)
    out = population.choose(
        {"five": eps}, ridges=(1.0,), strengths=(0.0, 0.01, 0.1), centres=("textbook",)
    )
    full = {len(ep) for ep in eps}
    # the whole episodes are split once each (into calibration and test parts), never scored
    assert seen.count(len(eps[0])) == len(eps) and full == {len(eps[0])}
    table = out["files"]["five"]
    assert out["best"]["strength"] in (0.0, 0.01, 0.1) and out["best"]["width"] in WIDTHS
    # strength 0 once, then each strength at each width
    assert [(r["strength"], r["width"]) for r in table["rows"]] == [
        (0.0, "global"),
        (0.01, "global"),
        (0.1, "global"),
        (0.01, "length"),
        (0.1, "length"),
    ]
    # every row is scored at every length, against the textbook prior alone
    assert out["seconds"] == [10.0, 30.0, "all"] and len(table["solo_median"]) == 3
    zero = table["rows"][0]
    assert zero["strength"] == 0.0 and zero["ratio_to_solo"] == [1.0, 1.0, 1.0]
    assert all(len(r["median_holdout_spacing_rmspe"]) == 3 for r in table["rows"])


def test_the_rule_keeps_the_textbook_prior_when_the_population_loses_somewhere() -> None:
    def rows(*ratios: list[float]) -> list[dict]:
        return [
            {"ridge": 1.0, "strength": s, "ratio_to_solo": r}
            for s, r in zip((0.0, 0.01, 0.1), ratios, strict=True)
        ]

    table = {
        "a": {"rows": rows([1.0, 1.0], [0.9, 1.01], [0.99, 0.98])},
        "b": {"rows": rows([1.0, 1.0], [0.8, 0.8], [0.99, 1.0])},
    }
    best = population._best(table)
    assert best["strength"] == 0.1 and best["loses_nowhere"]
    table["b"]["rows"][2]["ratio_to_solo"] = [0.99, 1.02]
    assert population._best(table)["strength"] == 0.0


@pytest.mark.slow
def test_coldstart_curve_has_aligned_lists(tmp_path: Path) -> None:
    from service.bench import coldstart

    data = _csv(tmp_path / "five.csv")
    result = coldstart.run(
        str(data),
        seconds=[10.0, "all"],
        configs={"gbirl": SMALL_GBIRL, "gbirl_solo": SMALL_GBIRL},
    )
    assert result["seconds"] == [10.0, "all"]
    assert set(result["algorithms"]) == {"gbirl", "gbirl_solo", "idm_calibrated"}
    for figures in result["algorithms"].values():
        assert len(figures["median_spacing_rmspe"]) == 2
        assert all(np.isfinite(figures["median_spacing_rmspe"]))
    assert result["population"]["protocol"] == "grouped-kfold-driver"
    paired = result["paired_with_idm_calibrated"]
    assert set(paired) == {"gbirl", "gbirl_solo"}
    for name, per_length in paired.items():
        assert len(per_length) == 2
        for j, figures in enumerate(per_length):
            ours = np.array([row[name][j] for row in result["per_episode"]])
            ref = np.array([row["idm_calibrated"][j] for row in result["per_episode"]])
            assert figures["better"] == int(np.sum(ours < ref))
            assert figures["median_log_ratio"] == pytest.approx(np.median(np.log(ours / ref)))


def test_coldstart_lengths_are_checked() -> None:
    from service.bench.coldstart import parse_seconds

    assert parse_seconds("10, 30,all") == [10.0, 30.0, "all"]
    for bad in ("0", "-5", "1e9", "nan", "ten", ",".join(["10"] * 11)):
        with pytest.raises(ValueError):
            parse_seconds(bad)


def test_the_default_recipe_names_its_sources() -> None:
    eps = [_episode(d, T, 1, 20.0) for d, T in HEADWAYS.items()]
    model = population.build({"ring_road_tucson.csv": eps})
    assert model.drivers == len(HEADWAYS)
    assert "Tucson" in model.meta["files"]["ring_road_tucson.csv"]["source"]


def test_too_few_drivers_are_refused_before_any_sample() -> None:
    from service.irl.population import PopulationError

    eps = [_episode(d, T, s, 20.0) for s in (1, 2) for d, T in list(HEADWAYS.items())[:3]]
    with pytest.raises(PopulationError, match="outside every fold; these episodes have 3"):
        population.GroupedPopulation(eps, seed=0)


def test_training_time_cuts_distinct_one_minute_drivers() -> None:
    files = {"five": [_episode(d, T, k, 50.0) for k, (d, T) in enumerate(HEADWAYS.items())]}
    demos = population.one_minute_drivers(files, drivers=8, seconds=20.0)
    # the first 20 s of each of the five episodes, then the second 20 s of three of them
    assert len(demos) == 8 and len({d.driver for d in demos}) == 8
    assert all(len(d) == 200 for d in demos)
    np.testing.assert_array_equal(demos[5].speed, files["five"][0].speed[200:400])
    with pytest.raises(population.PopulationError, match="fewer than 20 stretches"):
        population.one_minute_drivers(files, drivers=20, seconds=20.0)
    out = population.training_time(files, drivers=5, seconds=20.0)
    assert out["drivers"] == 5 and out["samples"] == 10  # a 10 s prefix and all of each 14 s
    assert 0 < out["fit_seconds"] < out["total_seconds"] and out["target_met"] is None
