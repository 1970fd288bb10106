"""GBIRL's grouped config still reads the flat requests train jobs stored before the grouping."""

import json
from pathlib import Path

import pytest
from pydantic import ValidationError

from service.irl import make_config
from service.irl.config import REMOVED_GBIRL_OPTIONS, GBIRLConfig

# The resolved config a train job stored (its request and its controller's lineage) while the
# options were flat, and before the options that only ever ran at one value were removed.
STORED_FLAT = json.loads((Path(__file__).parent / "gbirl_config_before_grouping.json").read_text())


def test_a_stored_flat_default_config_reads_as_todays_default():
    assert make_config("gbirl", STORED_FLAT) == GBIRLConfig()


def test_flat_keys_land_in_their_groups_and_groups_merge():
    cfg = make_config("gbirl", {"restarts": 3, "refine": 1, "outer": {"lr": 0.1}, "gamma": 0.9})
    assert isinstance(cfg, GBIRLConfig)
    assert (cfg.outer.restarts, cfg.outer.refine, cfg.outer.lr) == (3, 1, 0.1)
    assert cfg.inner.gamma == 0.9
    assert make_config("gbirl", cfg.model_dump(mode="json")) == cfg


def test_a_stored_flat_custom_config_keeps_its_values():
    stored = {**STORED_FLAT, "n_patterns": 400, "shrinkage_weights": [0.0, 1.0], "seed": 4}
    cfg = make_config("gbirl", stored)
    assert isinstance(cfg, GBIRLConfig)
    assert cfg.inner.n_patterns == 400 and cfg.seed == 4
    assert cfg.selection.shrinkage_weights == (0.0, 1.0)


@pytest.mark.parametrize("key", sorted(REMOVED_GBIRL_OPTIONS))
def test_a_removed_option_is_refused_away_from_the_value_it_always_had(key):
    other = {"plan_dt": 0.2, "state_features": "raw", "optimizer": "sgd", "loss": "policy"}
    value = other.get(key, 7.0 if isinstance(REMOVED_GBIRL_OPTIONS[key], float) else "mae")
    if key == "warm_iterations":
        value = 61
    elif key in ("comfort_limits", "policy_loss"):
        value = {"comfort_limits": "data", "policy_loss": "mae"}[key]
    with pytest.raises(ValidationError, match=f"{key} was removed"):
        make_config("gbirl", {key: value})


def test_unknown_keys_and_bad_ranges_are_refused_in_any_group():
    for bad in ({"no_such_key": 1}, {"inner": {"no_such_key": 1}}, {"gamma": 1.5}):
        with pytest.raises(ValidationError):
            make_config("gbirl", bad)
    with pytest.raises(ValidationError, match="refine must be <= restarts"):
        make_config("gbirl", {"restarts": 2, "refine": 3})
