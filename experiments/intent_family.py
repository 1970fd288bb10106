"""Whether an intent from another family of car-following models than IDM drives real drivers,
or SUMO's non-IDM personas, better: SUMO's Krauss or Gipps's safe-speed model, calibrated exactly
as IDM is, the family chosen per driver by its calibration fit, or IDM and Krauss averaged.

Every lever on IDM's five parameters (priors, bags, recency, the prior's choice) has been
measured without a gain on both files; the personas that are not IDMs (Krauss, ACC) are where
IDM's fit is the limit (docs/benchmarks.md, "Personas that are not IDMs"). The two families
here have IDM's five parameters in IDM's search box (a sixth in their ``_bl`` variants), so
the search, its budget and its loop are the intent's own and only the acceleration differs:

- ``krauss``: SUMO's Krauss (sigma 0) as SUMO steps it under the ballistic update: the
  speed ``v1`` from which, reacting ``T`` late (Krauss's tau) and braking at ``b``, the
  follower stops within the gap beyond ``s0`` (its minGap) plus the leader's braking
  distance, approached over ``T``, at most ``v + a dt`` and ``v0``;
- ``gipps``: Gipps's (1981) model with the step as its reaction time: the safe speed
  ``v_safe = -b T + sqrt((b T)^2 + vl^2 + 2 b (s - s0))`` and the free-road term
  ``v + 2.5 a dt (1 - v / v0) sqrt(0.025 + v / v0)``, which eases into v0 where Krauss
  accelerates at ``a`` until its safe speed binds.

Both assume the leader brakes as hard as ``b``; ``krauss_bl`` and ``gipps_bl`` have a sixth
parameter, the leader's assumed braking ``bl`` (Gipps's b-hat; SUMO's Krauss takes the
leader's decel, at least its own).

Both step in the loop IDM's intent is calibrated and scored in (the leader moving
ballistically, the acceleration clipped to GBIRL's limits, a NaN braking fully, restarts from
observed states as the intent's objective has them). Protocol: grouped K-fold by driver (the
benchmark's folds), inside each episode's calibration part (its first 70 %; the benchmark's
test part is never read) the first 80 % plays the driver's data and the last 20 % the later
data. Each held-out episode is calibrated on the first 30 s and on all of its 80 %, and driven
on its 20 % by

- ``idm``: IDM calibrated with no prior (plain calibration, the families' like);
- ``idm_prior``: IDM under the textbook prior at GBIRL's strength (GBIRL solo's intent,
  unbagged), the reference;
- ``krauss``, ``gipps``, ``krauss_bl``, ``gipps_bl``: the families, no prior;
- ``chosen``: of ``idm`` and the four families the one with the lowest calibration error;
- ``prior_or_family``: ``idm_prior`` unless a family's calibration error is below its own
  (unpenalised) error by GBIRL's selection margin;
- ``idm_krauss_mean``: ``idm`` and ``krauss`` as fitted, averaged in the action.

No fold needs a population: nothing here is learned across drivers, so the folds only keep
the rows comparable with the other experiments'.

    python -m experiments intent-family --data ring_road_tucson.csv --data openacc_zalazone.csv
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from persona_client.runtime.krauss import krauss_accel

from service.bench.population import _held_out, part_of
from service.irl.baselines.idm import calibrate_each, config_prior
from service.irl.config import GBIRLConfig, IDMConfig
from service.irl.episode import Episode, leader_step_speeds, restart_points
from service.irl.gbirl.problem import intent_idm_config
from service.irl.idm import (
    HI,
    LO,
    NAMES,
    cross_entropy_searches,
    idm_accel,
    idm_spacing_errors,
    parameter_rows,
)
from service.irl.krauss import LEADER_BRAKING_BOX

from .length_check import FIRST, Unit, episode_tables, fold_experiment

SECONDS: tuple[float | str, ...] = (30.0, "all")
REFERENCE = "idm_prior"
# the other families: the two safe-speed models with the leader assumed to brake as hard as
# the follower (IDM's five parameters), and with a sixth, the leader's assumed braking b_l
RIVALS = ("krauss", "gipps", "krauss_bl", "gipps_bl")
FAMILIES = ("idm", *RIVALS)
MEAN = "idm_krauss_mean"  # IDM and Krauss, each calibrated alone, averaged in the action
CANDIDATES = ("idm", "idm_prior", *RIVALS, "chosen", "prior_or_family", MEAN)

# Each family's speed target for the next step: f(s, v, vl, par, dt) -> speed.
Target = Callable[[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray], float], np.ndarray]


def safe_speed(s: np.ndarray, vl: np.ndarray, par: dict[str, np.ndarray]) -> np.ndarray:
    """The Krauss/Gipps safe speed: the fastest speed from which, reacting ``T`` late and
    braking at ``b``, the follower stops ``s0`` behind a leader braking at ``bl`` (at ``b``
    where the model has no ``bl``)."""
    b = par["b"]
    bt = b * par["T"]
    room = np.maximum(s - par["s0"], 0.0)
    leader_stop = vl * vl * (b / par["bl"]) if "bl" in par else vl * vl
    return -bt + np.sqrt(bt * bt + leader_stop + 2.0 * b * room)


def krauss_target(
    s: np.ndarray, v: np.ndarray, vl: np.ndarray, par: dict[str, np.ndarray], dt: float
) -> np.ndarray:
    """SUMO's Krauss (sigma 0) under its ballistic update, as GBIRL's Krauss controller drives
    (:func:`persona_client.runtime.krauss.krauss_accel`): the speed it reaches this step."""
    return v + krauss_accel(s, v, vl, par, dt) * dt


def gipps_target(
    s: np.ndarray, v: np.ndarray, vl: np.ndarray, par: dict[str, np.ndarray], dt: float
) -> np.ndarray:
    ratio = np.maximum(v, 0.0) / par["v0"]
    free = v + 2.5 * par["a"] * dt * (1.0 - ratio) * np.sqrt(0.025 + ratio)
    return np.minimum(free, safe_speed(s, vl, par))


def idm_target(
    s: np.ndarray, v: np.ndarray, vl: np.ndarray, par: dict[str, np.ndarray], dt: float
) -> np.ndarray:
    """IDM as a speed target (the loop's own arithmetic up to rounding: a check of the loop)."""
    return v + idm_accel(s, v, vl, par, 1e9) * dt


def mean_target(
    s: np.ndarray, v: np.ndarray, vl: np.ndarray, par: dict[str, np.ndarray], dt: float
) -> np.ndarray:
    """IDM (``par``'s IDM names) and SUMO's Krauss (the same names with ``k_``) averaged in
    the action: the mean of the speeds each would reach this step."""
    krauss = {k: par[f"k_{k}"] for k in NAMES}
    return 0.5 * (idm_target(s, v, vl, par, dt) + krauss_target(s, v, vl, krauss, dt))


TARGETS: dict[str, Target] = {
    "krauss": krauss_target,
    "gipps": gipps_target,
    "krauss_bl": krauss_target,
    "gipps_bl": gipps_target,
    "idm": idm_target,
    MEAN: mean_target,
}


def parameter_names(family: str) -> tuple[str, ...]:
    if family == MEAN:
        return (*NAMES, *(f"k_{k}" for k in NAMES))
    return (*NAMES, "bl") if family.endswith("_bl") else NAMES


def search_box(family: str) -> tuple[np.ndarray, np.ndarray]:
    """IDM's box for the five parameters the families share, and b_l's own."""
    if not family.endswith("_bl"):
        return LO, HI
    return np.append(LO, LEADER_BRAKING_BOX[0]), np.append(HI, LEADER_BRAKING_BOX[1])


def run_errors(
    family: str,
    p: np.ndarray,
    episode: Episode,
    start: int,
    max_accel: float,
    max_decel: float,
) -> np.ndarray:
    """Spacing RMSPE of each candidate row of ``p`` on one closed-loop run of ``episode`` from
    sample ``start``: the step of :func:`service.irl.idm.numpy_lanes`, undelayed, with the
    family's speed target in place of IDM's acceleration."""
    par = {k: p[:, i] for i, k in enumerate(parameter_names(family))}
    par["two_sqrt_ab"] = 2 * np.sqrt(par["a"] * par["b"])
    vl = np.asarray(episode.leader_speed, float)[start:]
    lead = leader_step_speeds(np.asarray(episode.leader_speed, float), "ballistic")[start:]
    obs = np.asarray(episode.gap, float)[start:]
    dt = float(episode.dt)
    s = np.full(len(p), float(episode.gap[start]))
    v = np.full(len(p), float(episode.speed[start]))
    sq = np.zeros(len(p))
    target = TARGETS[family]
    with np.errstate(all="ignore"):
        for k in range(len(obs)):
            sq += (s - obs[k]) ** 2
            acc = (target(s, v, vl[k], par, dt) - v) / dt  # the leader's speed broadcasts
            acc = np.minimum(np.fmax(acc, -max_decel), max_accel)
            vn = np.maximum(0.0, v + acc * dt)
            s = s + (lead[k] - 0.5 * (v + vn)) * dt
            v = vn
    return np.sqrt(sq / (obs**2).sum())


def family_errors(
    family: str, p: np.ndarray, episodes: Sequence[Episode], cfg: IDMConfig
) -> np.ndarray:
    """Mean closed-loop spacing RMSPE of each row of ``p`` over every run the intent's
    objective has (each episode from its start and its restarts)."""
    err, runs = np.zeros(len(p)), 0
    for ep in episodes:
        for q in restart_points(len(ep), ep.dt, cfg.restarts, cfg.restart_min_s):
            err += run_errors(family, p, ep, q, cfg.max_accel, cfg.max_decel)
            runs += 1
    return err / max(runs, 1)


def calibrate_family(
    family: str, episodes: Sequence[Episode], cfg: IDMConfig
) -> tuple[np.ndarray, float]:
    """The intent's cross-entropy search (its budget and seed, IDM's box and b_l's) over
    ``family``'s parameters, no prior: the best of the final population and its calibration
    error."""
    best, best_e = np.full(len(parameter_names(family)), np.nan), np.inf
    for r in range(cfg.search_restarts):
        ((p, e),) = cross_entropy_searches(
            lambda ps: [family_errors(family, ps[0], episodes, cfg)],
            [np.random.default_rng(cfg.seed + r)],
            iterations=cfg.iterations,
            population=cfg.population,
            elite=cfg.elite,
            box=search_box(family),
        )
        if e < best_e:
            best, best_e = p, e
    return best, best_e


def configs() -> tuple[IDMConfig, IDMConfig, IDMConfig]:
    """GBIRL's intent calibration, the same without a prior (the families' like), and the
    same scoring one run from the start (as the held-out score does)."""
    intent = intent_idm_config(GBIRLConfig())
    plain = intent.model_copy(update={"prior_strength": 0.0})
    return intent, plain, intent.model_copy(update={"restarts": 0})


def episode_scores(
    part: list[Episode], rest: Episode, cfg: GBIRLConfig
) -> tuple[dict[str, float], dict[str, Any]]:
    """One held-out episode at one length: every candidate's spacing RMSPE on ``rest``, and
    what the choices chose."""
    intent, plain, held_out = configs()
    textbook = config_prior(intent, part)  # GBIRL solo's intent prior
    (idm, idm_fit, _), (with_prior, _, _) = calibrate_each([part, part], plain, [None, textbook])
    fits = {"idm": (parameter_rows([idm])[0], idm_fit)}
    for family in RIVALS:
        fits[family] = calibrate_family(family, part, intent)
    scores = {
        "idm": _held_out(fits["idm"][0], rest, intent),
        "idm_prior": _held_out(parameter_rows([with_prior])[0], rest, intent),
    }
    for family in RIVALS:
        scores[family] = float(family_errors(family, fits[family][0][None], [rest], held_out)[0])
    chosen = min(FAMILIES, key=lambda f: fits[f][1])
    scores["chosen"] = scores[chosen]
    both = np.concatenate([fits["idm"][0], fits["krauss"][0]])[None]
    scores[MEAN] = float(family_errors(MEAN, both, [rest], held_out)[0])
    prior_fit = float(
        idm_spacing_errors(
            parameter_rows([with_prior]),
            part,
            intent.max_accel,
            intent.max_decel,
            intent.restarts,
            intent.restart_min_s,
            leader_motion=intent.leader_motion,
        )[0]
    )
    rival = min(RIVALS, key=lambda f: fits[f][1])
    leaves = bool(fits[rival][1] < (1.0 - cfg.selection.selection_margin) * prior_fit)
    scores["prior_or_family"] = scores[rival] if leaves else scores["idm_prior"]
    choice = {
        "chosen": chosen,
        "prior_or_family": rival if leaves else "idm_prior",
        "calibration": {f: float(e) for f, (_, e) in fits.items()} | {"idm_prior": prior_fit},
        "parameters": {
            f: dict(zip(parameter_names(f), map(float, p), strict=True))
            for f, (p, _) in fits.items()
        },
    }
    return scores, choice


def fold_rows(unit: Unit) -> dict[str, Any]:
    """The held-out fold's episodes under every candidate (one row per fold)."""
    cals, fold_of, k = unit
    cfg = GBIRLConfig()
    episodes = []
    for cal in (c for c in cals if fold_of[c.driver] == k):
        first, rest = cal.split(FIRST)
        scores: dict[str, list[float]] = {c: [] for c in CANDIDATES}
        choices = []
        for length in SECONDS:
            found, choice = episode_scores(part_of(first, length), rest, cfg)
            for c in CANDIDATES:
                scores[c].append(found[c])
            choices.append(choice)
        episodes.append(
            {"episode": cal.name, "driver": cal.driver, "scores": scores, "choices": choices}
        )
    return {"episode": f"fold {k}", "fold": k, "episodes": episodes}


def summarise(by_file: dict[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """Per file, each candidate's median, its ratio to ``idm_prior`` and its paired log
    ratios, and how often each choice left IDM."""
    files = episode_tables(by_file, SECONDS, REFERENCE, REFERENCE)
    for table in files.values():
        eps = table["per_episode"]
        table["choices"] = {
            str(length): {
                key: {
                    c: sum(e["choices"][j][key] == c for e in eps)
                    for c in (*FAMILIES, "idm_prior")
                    if any(e["choices"][j][key] == c for e in eps)
                }
                for key in ("chosen", "prior_or_family")
            }
            for j, length in enumerate(SECONDS)
        }
    return {
        "protocol": "grouped-kfold-driver, inside the calibration parts (80/20)",
        "seconds": list(SECONDS),
        "reference": REFERENCE,
        "files": files,
    }


run = fold_experiment(fold_rows, summarise)


def persona_rows(models: Sequence[str] = ("Krauss", "ACC", "EIDM", "W99")) -> dict[str, Any]:
    """A check of the families themselves, not a choice: each of SUMO's non-IDM personas of
    ``persona bench personas`` (recorded by SUMO behind the bench's stop-and-go leader, 5 min,
    seed 0) calibrated by each family on its recording and driven behind the held-out one. A
    Krauss persona (sigma 0) should be driven almost exactly by the Krauss family."""
    from service.bench.personas import _record, persona_table, sumo_record
    from service.bench.synthetic import stop_and_go

    cfg, plain, held_out = configs()
    duration, dt, seed = 300.0, 0.1, 0
    leaders = stop_and_go(duration, dt, seed), stop_and_go(duration, dt, seed + 1000)
    rows = {}
    for name, (model, params) in persona_table(models).items():
        train, test = (
            Episode.from_columns(_record(sumo_record, model, params, lead, dt, s), name=name)
            for lead, s in zip(leaders, (seed, seed + 1), strict=True)
        )
        ((idm, idm_fit, _),) = calibrate_each([[train]], plain, [None])
        row: dict[str, dict[str, Any]] = {
            "idm": {
                "calibration": idm_fit,
                "held_out": _held_out(parameter_rows([idm])[0], test, cfg),
            }
        }
        for family in RIVALS:
            p, fit_e = calibrate_family(family, [train], cfg)
            row[family] = {
                "calibration": fit_e,
                "held_out": float(family_errors(family, p[None], [test], held_out)[0]),
                "parameters": dict(zip(parameter_names(family), map(float, p), strict=True)),
            }
        rows[name] = row
    return rows


def calibration_ratios(
    path: str, seconds: Sequence[float | str] = (30.0, "all")
) -> list[dict[str, Any]]:
    """How close a switch to another family "on overwhelming evidence" comes to firing on the
    data GBIRL is actually fitted on in the benchmark: per episode of ``path`` and length, the
    best family's calibration error over plain IDM's on the first ``seconds`` of its
    calibration part (the benchmark's first 70 %; its test part is never read)."""
    from service.bench.realdata import load_episodes

    from .nested import CALIBRATION_FRACTION

    intent, plain, _ = configs()
    rows = []
    for ep in load_episodes(path):
        cal = ep.split(CALIBRATION_FRACTION)[0]
        for length in seconds:
            part = part_of(cal, length)
            ((_, idm_fit, _),) = calibrate_each([part], plain, [None])
            fits = {f: calibrate_family(f, part, intent)[1] for f in RIVALS}
            best = min(fits, key=lambda f: fits[f])
            rows.append(
                {
                    "episode": ep.name,
                    "seconds": length,
                    "family": best,
                    "ratio_to_idm": float(fits[best] / idm_fit),
                }
            )
    return rows
