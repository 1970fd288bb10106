"""The population model shipped with the package reads, names its sources, and predicts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import service.irl
from service.irl.population import DEFAULT_RIDGE, DEFAULT_STRENGTH, FEATURES, PopulationModel

SHIPPED = Path(service.irl.__file__).parent / "data" / "population_default.json"


def test_the_shipped_default_reads_and_names_its_sources() -> None:
    model = PopulationModel.from_dict(json.loads(SHIPPED.read_text()))
    assert model.drivers >= 20
    assert any("Tucson" in s for s in model.meta["sources"])
    assert any("OpenACC" in s for s in model.meta["sources"])
    centre, width = model.predict(model.feature_mean)  # an average driver
    params = np.exp(centre)
    assert len(FEATURES) == len(model.feature_mean)
    assert 0.3 < params[1] < 3.5 and (width > 0).all()  # a plausible time headway T [s]
    # built with the choice the grouped CV made, samples at several lengths per demonstration
    assert (model.strength, model.ridge) == (DEFAULT_STRENGTH, DEFAULT_RIDGE)
    assert model.meta["samples"] > model.meta["demonstrations"]
    assert (model.feature_lo <= model.feature_mean).all()
    assert (model.feature_mean <= model.feature_hi).all()
