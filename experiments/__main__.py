"""``python -m experiments NAME --data A.csv [--data B.csv] ...`` (NAME: margin, intent-prior,
prior-form, intent-choice, network, crossrun,
length-check, short-holdout, ridge-check, hierarchical-prior, delay-prior, weight-prior,
weight-prior-population, ensemble, bagshape, bag-shrinkage, recency,
blocked-choice, intent-family)"""

from __future__ import annotations

import importlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True)
DataOpt = Annotated[list[Path], typer.Option(help="Car-following CSV (repeat for several).")]
LimitOpt = Annotated[int | None, typer.Option(help="Episodes per file (random subset).")]
WorkersOpt = Annotated[int | None, typer.Option(help="Processes (default: one per core).")]
OutOpt = Annotated[Path | None, typer.Option(help="Also write the JSON here.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print JSON.")]


def _run(
    run: Callable[..., dict[str, Any]],
    data: list[Path],
    limit: int | None,
    seed: int,
    workers: int | None,
    as_json: bool,
    out: Path | None,
) -> None:
    result = run(
        [str(d) for d in data],
        limit=limit,
        seed=seed,
        workers=workers,
        progress=lambda m: print(m, file=sys.stderr, flush=True),
    )
    text = json.dumps(result, indent=2, default=float)
    if out:
        out.write_text(text + "\n")
    if as_json or not out:
        sys.stdout.write(text + "\n")


def _command(name: str, module: str, doc: str) -> None:
    """``python -m experiments NAME``: ``experiments.MODULE.run`` over the files given."""

    def command(
        data: DataOpt,
        limit: LimitOpt = None,
        seed: int = 0,
        workers: WorkersOpt = None,
        as_json: JsonOpt = False,
        out: OutOpt = None,
    ) -> None:
        experiment = importlib.import_module(f"experiments.{module}")
        _run(experiment.run, data, limit, seed, workers, as_json, out)

    command.__doc__ = doc
    app.command(name)(command)


for _name, _module, _doc in (
    ("margin", "margin", "GBIRL's selection margin chosen on calibration data only."),
    ("intent-prior", "intent_prior", "The prior strength of GBIRL's IDM intent."),
    ("prior-form", "prior_form", "The form of the intent's prior (additive, relative, per s)."),
    ("intent-choice", "intent_choice", "The intent's prior chosen per driver on held-out data."),
    ("network", "network", "A neural parameter network's prediction against the ridge's."),
    ("crossrun", "crossrun", "What a fit on several runs should hold out for its choices."),
    ("length-check", "length_check", "The population's check choosing its prior per length."),
    ("short-holdout", "short_holdout", "GBIRL against its intent alone on 10 s and 30 s of data."),
    ("ridge-check", "ridge_check", "The ridge's prior above 17.3 s, chosen by a nested check."),
    ("hierarchical-prior", "hierarchical_prior", "An empirical-Bayes prior over the IDM intent."),
    ("delay-prior", "delay_prior", "A population prior over the reaction delay."),
    ("weight-prior", "weight_prior", "A population prior over GBIRL's policy weight."),
    (
        "weight-prior-population",
        "weight_prior_population",
        "weight-prior with the population's intent.",
    ),
    ("ensemble", "ensemble", "Intents bagged and averaged in the action against one intent."),
    (
        "bagshape",
        "bagshape",
        "How many blocks a bag of the intent has, and how many it leaves out.",
    ),
    (
        "bag-shrinkage",
        "bag_shrinkage",
        "The bagged intent pulled towards the population by its own spread.",
    ),
    ("recency", "recency", "The intent fitted on, or weighted towards, the end of the data."),
    (
        "blocked-choice",
        "blocked_choice",
        "The intent's prior strength chosen by the bag's own left-out blocks.",
    ),
    (
        "intent-family",
        "intent_family",
        "A Krauss- or Gipps-type intent beside IDM, and the family chosen per driver.",
    ),
):
    _command(_name, _module, _doc)


if __name__ == "__main__":
    app()
