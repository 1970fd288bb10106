"""Synthetic personas benchmark: can each learned controller tell driving styles apart?

    persona bench personas [--json] [--seed S] [--models IDM,Krauss,EIDM,ACC,W99]

By default, three IDM personas (aggressive T=0.8 s a=2.5; normal T=1.5 s; cautious T=2.2 s
b=1.0) are each "recorded" for 5 min behind a stop-and-go leader. ``--models`` adds drivers
that are not IDMs: two parameter sets of each of SUMO's other car-following models
(:data:`MODEL_PERSONAS`), recorded by SUMO itself. Every algorithm is fitted on each recording
and scored in closed loop behind a HELD-OUT stop-and-go leader against the persona's own
behaviour there (spacing RMSPE). Personalisation: for every ordered pair (A, B), A != B, the
controller learned from A must reproduce A's held-out behaviour better than B's controller.
``record_fn(params, leader_speed, dt, seed) -> columns`` can be replaced by a SUMO recorder;
for a persona of another model it is called with ``model=`` as well.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from service.bench.progress import BenchProgress
from service.bench.realdata import family_fields
from service.bench.synthetic import PERSONAS, idm_record, stop_and_go
from service.irl import Episode, closed_loop, fit, spacing_rmspe, speed_rmse
from service.irl.idm import equilibrium_gap

__all__ = [
    "MODEL_PERSONAS",
    "PERSONAS",
    "RECORDERS",
    "idm_record",
    "parse_models",
    "persona_table",
    "run",
    "stop_and_go",
    "sumo_record",
]

DEFAULT_ALGORITHMS = ("gbirl", "idm", "bc")
REPORT_NAME = {"idm": "idm_calibrated"}
DEFAULT_MODELS = ("IDM",)

# Two drivers (calm, sporty) of each of SUMO's other car-following models, in SUMO's own vType
# attributes (all in the allow-list of service.sim.vtype, which the tests check). Every value
# starts from the model's documented default (SUMO's user documentation, "Car-Following
# Models", and the defaults in its source) and moves the headway, acceleration and deceleration
# to either side of it, as the IDM personas do around the textbook IDM. Randomness SUMO would
# add is switched off where the model has a switch (Krauss sigma, EIDM's estimation errors),
# so the held-out recording differs from the fitted one by its leader only; W99 draws a random
# term per step that has no switch, so its recordings carry that noise.
_CALM = {"maxSpeed": 30.0, "minGap": 2.5}
_SPORTY = {"maxSpeed": 30.0, "minGap": 1.5}
MODEL_PERSONAS: dict[str, dict[str, dict[str, float]]] = {
    "IDM": PERSONAS,  # IDM notation (v0, T, s0, a, b): today's three personas, unchanged
    # Krauss: SUMO's default (tau 1 s, accel 2.6, decel 4.5, sigma 0.5). Calm: a long
    # headway and gentle pedals; sporty: a short headway at the default pedals.
    "Krauss": {
        "krauss-calm": {**_CALM, "tau": 1.6, "accel": 1.2, "decel": 2.5, "sigma": 0.0},
        "krauss-sporty": {**_SPORTY, "tau": 0.8, "accel": 2.6, "decel": 4.5, "sigma": 0.0},
    },
    # EIDM (Salles et al.): IDM with a reaction time (treaction, default 0.5 s), a bounded
    # jerk (jerkmax, default 3 m/s³) and estimation errors (sigmaleader/gap/error, set to 0).
    "EIDM": {
        "eidm-calm": {
            **_CALM,
            "tau": 1.6,
            "accel": 1.2,
            "decel": 2.0,
            "treaction": 0.8,
            "jerkmax": 2.0,
            "sigmaleader": 0.0,
            "sigmagap": 0.0,
            "sigmaerror": 0.0,
        },
        "eidm-sporty": {
            **_SPORTY,
            "tau": 0.9,
            "accel": 2.5,
            "decel": 3.5,
            "treaction": 0.3,
            "jerkmax": 5.0,
            "sigmaleader": 0.0,
            "sigmagap": 0.0,
            "sigmaerror": 0.0,
        },
    },
    # ACC (Milanes & Shladover; Xiao et al.): linear speed, gap-closing and gap control laws
    # towards a spacing of tau * speed. Calm: SUMO's default gains at a long time gap (1.8 s,
    # the longest setting of production ACCs); sporty: 1.0 s and a gap-closing law twice as
    # strong on the space error.
    "ACC": {
        "acc-calm": {**_CALM, "tau": 1.8, "accel": 1.5, "decel": 2.5},
        "acc-sporty": {
            **_SPORTY,
            "tau": 1.0,
            "accel": 2.6,
            "decel": 4.5,
            "gapClosingControlGainSpeed": 1.0,
            "gapClosingControlGainSpace": 0.08,
        },
    },
    # Wiedemann 99 (cc0 is minGap, cc1 the headway, cc2 the following variation, cc8 the
    # standstill acceleration, cc9 the one at 80 km/h). Calm: SUMO's defaults (cc1 1.3 s,
    # cc2 8 m, cc8 2.0); sporty: the freeway defaults W99 is usually shipped with (cc0 1.5 m,
    # cc1 0.9 s, cc2 4 m, cc3 -8, cc4 -0.35, cc6 11.44, cc8 3.5).
    "W99": {
        "w99-calm": {**_CALM, "decel": 3.0, "cc1": 1.3, "cc2": 8.0, "cc3": -12.0, "cc8": 2.0},
        "w99-sporty": {
            **_SPORTY,
            "decel": 4.5,
            "cc1": 0.9,
            "cc2": 4.0,
            "cc3": -8.0,
            "cc4": -0.35,
            "cc6": 11.44,
            "cc8": 3.5,
        },
    },
}


def parse_models(text: str) -> tuple[str, ...]:
    """``"IDM,Krauss"`` -> ``("IDM", "Krauss")``, or ValueError naming the models on offer."""
    names = tuple(part.strip() for part in text.split(","))
    known = ", ".join(MODEL_PERSONAS)
    if not all(names):
        raise ValueError(f"empty model name in {text!r}; use a comma-separated list of {known}")
    for name in names:
        if name not in MODEL_PERSONAS:
            raise ValueError(f"no personas for model {name!r}; use one of {known}")
    if len(set(names)) != len(names):
        raise ValueError(f"model listed twice in {text!r}")
    return names


def persona_table(
    models: Sequence[str] = DEFAULT_MODELS,
) -> dict[str, tuple[str, dict[str, float]]]:
    """Persona name -> (car-following model, its parameters), in the order of ``models``."""
    return {n: (m, p) for m in models for n, p in MODEL_PERSONAS[m].items()}


def _start_gap(model: str, params: Mapping[str, float], speed: float) -> float:
    """The gap a persona keeps at ``speed`` in steady following, so recordings start settled:
    IDM's equilibrium, otherwise the standstill gap plus the model's time headway."""
    if model == "IDM":
        return float(equilibrium_gap(speed, params))
    headway = params["cc1"] if model == "W99" else params["tau"]
    return float(params["minGap"] + headway * speed)


def sumo_record(
    params: Mapping[str, float],
    leader_speed: np.ndarray,
    dt: float,
    seed: int,
    model: str = "IDM",
) -> dict[str, np.ndarray]:
    """SUMO's ``model`` drives the ego in ``leader_replay`` behind ``leader_speed``, from its
    steady gap (the benchmark's "recorded in leader_replay"). IDM ``params`` are in IDM
    notation, as for :func:`idm_record`; other models' are SUMO vType attributes."""
    from service.sim.persona import record_persona

    v0 = float(leader_speed[0])
    if model == "IDM":
        sumo_params = {
            "tau": params["T"],
            "accel": params["a"],
            "decel": params["b"],
            "minGap": params["s0"],
            "maxSpeed": params["v0"],
            "delta": 4.0,
        }
    else:
        sumo_params = dict(params)
    columns = record_persona(
        "leader_replay",
        model=model,
        params=sumo_params,
        duration=len(leader_speed) * dt,
        seed=seed,
        step_length=dt,
        leader_profile=[float(v) for v in leader_speed],
        ego={"depart_speed": v0, "gap": _start_gap(model, params, v0)},
    )
    n = len(leader_speed)
    out = {
        k: np.array([np.nan if x is None else x for x in columns[k][:n]], dtype=float)
        for k in ("t", "speed", "gap", "leader_speed", "accel")
    }
    out["t"] = out["t"] - out["t"][0]
    return out


RecordFn = Callable[..., Mapping[str, Any]]
RECORDERS: dict[str, RecordFn] = {"numpy": idm_record, "sumo": sumo_record}


def _record(
    rec: RecordFn, model: str, params: Mapping[str, float], leader: np.ndarray, dt: float, seed: int
) -> Mapping[str, Any]:
    # IDM personas call the recorder exactly as before models existed, so any recorder works.
    if model == "IDM":
        return rec(params, leader, dt, seed)
    return rec(params, leader, dt, seed, model=model)


def _score(
    ctrls: Mapping[str, Any], test: Mapping[str, Episode], names: Sequence[str], dt: float
) -> tuple[np.ndarray, dict[str, dict[str, float]], float]:
    """The personalisation matrix, each persona's own-controller figures and the win rate."""
    # matrix[i][j]: controller of persona i scored against persona j's held-out behaviour
    mat = np.zeros((len(names), len(names)))
    own = {}
    for i, a in enumerate(names):
        for j, b in enumerate(names):
            ep = test[b]
            sim = closed_loop(ctrls[a], ep.leader_speed, v0=ep.speed[0], s0=ep.gap[0], dt=dt)
            mat[i, j] = spacing_rmspe(sim["gap"], ep.gap)
            if i == j:
                own[a] = {
                    "spacing_rmspe": mat[i, j],
                    "speed_rmse": speed_rmse(sim["speed"], ep.speed),
                }
    wins = [mat[j, j] < mat[i, j] for j in range(len(names)) for i in range(len(names)) if i != j]
    return mat, own, float(np.mean(wins))


def _models_summary(
    table: Mapping[str, tuple[str, dict[str, float]]],
    models: Sequence[str],
    out_alg: Mapping[str, Any],
) -> dict[str, Any]:
    """The ``models`` object: which model each persona is, and the medians per model and over
    the personas that are not IDMs (the issue's target is GBIRL below calibrated IDM there)."""

    def median_over(alg: str, personas: Sequence[str]) -> float | None:
        own = out_alg[alg]["per_persona"]
        return float(np.median([own[n]["spacing_rmspe"] for n in personas])) if personas else None

    non_idm = [n for n, (m, _) in table.items() if m != "IDM"]
    gbirl, idm = out_alg.get("gbirl"), out_alg.get("idm_calibrated")
    below = (
        [
            n
            for n in non_idm
            if gbirl["per_persona"][n]["spacing_rmspe"] < idm["per_persona"][n]["spacing_rmspe"]
        ]
        if gbirl and idm
        else None
    )
    return {
        "list": list(models),
        "per_persona": {n: {"model": m, "parameters": p} for n, (m, p) in table.items()},
        "median_spacing_rmspe": {
            alg: {
                m: median_over(alg, [n for n, (pm, _) in table.items() if pm == m]) for m in models
            }
            for alg in out_alg
        },
        "non_idm": {
            "personas": non_idm,
            "median_spacing_rmspe": {alg: median_over(alg, non_idm) for alg in out_alg},
            # the personas on which GBIRL's own error is below calibrated IDM's
            "gbirl_below_idm_calibrated": below,
        },
        "targets": {
            "gbirl_non_idm_spacing_rmspe": 0.05,
            "personalisation_win_rate": 0.95,
        },
    }


def run(
    seed: int = 0,
    duration_s: float = 300.0,
    dt: float = 0.1,
    algorithms: Sequence[str] = DEFAULT_ALGORITHMS,
    configs: dict[str, dict[str, Any]] | None = None,
    record_fn: RecordFn | None = None,
    progress: bool = False,
    models: Sequence[str] = DEFAULT_MODELS,
) -> dict[str, Any]:
    """The benchmark; with ``progress``, fit i of n and the time left on stderr."""
    configs = configs or {}
    rec = record_fn or idm_record
    table = persona_table(models)
    if rec is idm_record and any(m != "IDM" for m in models):
        raise ValueError("the numpy recorder drives IDM only; record other models with SUMO")
    train_leader = stop_and_go(duration_s, dt, seed)
    test_leader = stop_and_go(duration_s, dt, seed + 1000)
    train = {
        n: Episode.from_columns(
            _record(rec, m, p, train_leader, dt, seed), name=f"{n}-train", driver=n
        )
        for n, (m, p) in table.items()
    }
    test = {
        n: Episode.from_columns(
            _record(rec, m, p, test_leader, dt, seed + 1), name=f"{n}-test", driver=n
        )
        for n, (m, p) in table.items()
    }
    names = list(table)
    out_alg: dict[str, Any] = {}
    report = BenchProgress("fit", len(algorithms) * len(names)) if progress else None
    for alg in algorithms:
        ctrls, secs, params, kinds, to_intent = {}, {}, {}, {}, {}
        for n in names:
            t0 = time.perf_counter()
            res = fit(alg, [train[n]], {"seed": seed, **configs.get(alg, {})})
            secs[n] = time.perf_counter() - t0
            ctrls[n] = res.controller
            params[n] = {k: v["value"] for k, v in res.controller.parameters.items()}
            family = family_fields(res)  # GBIRL: a Q-policy, or Krauss on overwhelming evidence
            kinds[n] = family["controller_kind"]
            if "krauss_to_intent" in family:  # how near it came (the switch: below 0.2)
                to_intent[n] = family["krauss_to_intent"]
            if report:
                report.step(f"{alg} on {n} ({secs[n]:.1f} s)")
        mat, own, win_rate = _score(ctrls, test, names, dt)
        name = REPORT_NAME.get(alg, alg)
        out_alg[name] = {
            "median_spacing_rmspe": float(np.median([own[n]["spacing_rmspe"] for n in names])),
            "seconds_per_driver": float(np.mean(list(secs.values()))),
            "per_persona": own,
            "parameters": params,
            "controller_kind": kinds,
            **({"krauss_to_intent": to_intent} if to_intent else {}),
            "matrix": mat.tolist(),
            "personalisation_win_rate": win_rate,
        }
    head = out_alg.get("gbirl", next(iter(out_alg.values())))
    return {
        "recorder": next((k for k, f in RECORDERS.items() if f is rec), "custom"),
        "personas": {n: p for n, (_, p) in table.items()},
        "duration_s": duration_s,
        "dt": dt,
        "matrix_rows": "controller learned from persona",
        "matrix_cols": "persona whose held-out behaviour is scored",
        "order": names,
        "algorithms": out_alg,
        "personalisation_win_rate": head["personalisation_win_rate"],
        "targets": {"gbirl_spacing_rmspe": 0.10, "personalisation_win_rate": 0.9},
        "models": _models_summary(table, models, out_alg),
    }
