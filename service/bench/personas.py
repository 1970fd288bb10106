"""Synthetic personas benchmark: can each learned controller tell three driving styles apart?

    persona bench personas [--json] [--seed S]

Three IDM personas (aggressive T=0.8 s a=2.5; normal T=1.5 s; cautious T=2.2 s b=1.0) are each
"recorded" for 5 min behind a stop-and-go leader. Every algorithm is fitted on each recording
and scored in closed loop behind a HELD-OUT stop-and-go leader against the persona's own
behaviour there (spacing RMSPE). Personalisation: for every ordered pair (A, B), A != B, the
controller learned from A must reproduce A's held-out behaviour better than B's controller.
``record_fn(params, leader_speed, dt, seed) -> columns`` can be replaced by a SUMO recorder.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from service.bench.progress import BenchProgress
from service.bench.synthetic import PERSONAS, idm_record, stop_and_go
from service.irl import Episode, closed_loop, fit, spacing_rmspe, speed_rmse
from service.irl.idm import equilibrium_gap

__all__ = ["PERSONAS", "RECORDERS", "idm_record", "run", "stop_and_go", "sumo_record"]

DEFAULT_ALGORITHMS = ("gbirl", "idm", "bc")
REPORT_NAME = {"idm": "idm_calibrated"}


def sumo_record(
    params: Mapping[str, float], leader_speed: np.ndarray, dt: float, seed: int
) -> dict[str, np.ndarray]:
    """SUMO's own IDM drives the ego in ``leader_replay`` behind ``leader_speed``, from the
    same equilibrium gap as :func:`idm_record` (the benchmark's "recorded in leader_replay")."""
    from service.sim.persona import record_persona

    v0 = float(leader_speed[0])
    s_eq = equilibrium_gap(v0, params)
    sumo_params = {
        "tau": params["T"],
        "accel": params["a"],
        "decel": params["b"],
        "minGap": params["s0"],
        "maxSpeed": params["v0"],
        "delta": 4.0,
    }
    columns = record_persona(
        "leader_replay",
        model="IDM",
        params=sumo_params,
        duration=len(leader_speed) * dt,
        seed=seed,
        step_length=dt,
        leader_profile=[float(v) for v in leader_speed],
        ego={"depart_speed": v0, "gap": float(s_eq)},
    )
    n = len(leader_speed)
    out = {
        k: np.array([np.nan if x is None else x for x in columns[k][:n]], dtype=float)
        for k in ("t", "speed", "gap", "leader_speed", "accel")
    }
    out["t"] = out["t"] - out["t"][0]
    return out


RECORDERS = {"numpy": idm_record, "sumo": sumo_record}


RecordFn = Callable[[Mapping[str, float], np.ndarray, float, int], Mapping[str, Any]]


def run(
    seed: int = 0,
    duration_s: float = 300.0,
    dt: float = 0.1,
    algorithms: Sequence[str] = DEFAULT_ALGORITHMS,
    configs: dict[str, dict[str, Any]] | None = None,
    record_fn: RecordFn | None = None,
    progress: bool = False,
) -> dict[str, Any]:
    """The benchmark; with ``progress``, fit i of n and the time left on stderr."""
    configs = configs or {}
    rec = record_fn or idm_record
    train_leader = stop_and_go(duration_s, dt, seed)
    test_leader = stop_and_go(duration_s, dt, seed + 1000)
    train = {
        n: Episode.from_columns(rec(p, train_leader, dt, seed), name=f"{n}-train", driver=n)
        for n, p in PERSONAS.items()
    }
    test = {
        n: Episode.from_columns(rec(p, test_leader, dt, seed + 1), name=f"{n}-test", driver=n)
        for n, p in PERSONAS.items()
    }
    names = list(PERSONAS)
    out_alg: dict[str, Any] = {}
    report = BenchProgress("fit", len(algorithms) * len(names)) if progress else None
    for alg in algorithms:
        ctrls, secs, params = {}, {}, {}
        for n in names:
            t0 = time.perf_counter()
            res = fit(alg, [train[n]], {"seed": seed, **configs.get(alg, {})})
            secs[n] = time.perf_counter() - t0
            ctrls[n] = res.controller
            params[n] = {k: v["value"] for k, v in res.controller.parameters.items()}
            if report:
                report.step(f"{alg} on {n} ({secs[n]:.1f} s)")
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
        wins = [
            mat[j, j] < mat[i, j] for j in range(len(names)) for i in range(len(names)) if i != j
        ]
        name = REPORT_NAME.get(alg, alg)
        out_alg[name] = {
            "median_spacing_rmspe": float(np.median([own[n]["spacing_rmspe"] for n in names])),
            "seconds_per_driver": float(np.mean(list(secs.values()))),
            "per_persona": own,
            "parameters": params,
            "matrix": mat.tolist(),
            "personalisation_win_rate": float(np.mean(wins)),
        }
    head = out_alg.get("gbirl", next(iter(out_alg.values())))
    return {
        "recorder": next((k for k, f in RECORDERS.items() if f is rec), "custom"),
        "personas": PERSONAS,
        "duration_s": duration_s,
        "dt": dt,
        "matrix_rows": "controller learned from persona",
        "matrix_cols": "persona whose held-out behaviour is scored",
        "order": names,
        "algorithms": out_alg,
        "personalisation_win_rate": head["personalisation_win_rate"],
        "targets": {"gbirl_spacing_rmspe": 0.10, "personalisation_win_rate": 0.9},
    }
