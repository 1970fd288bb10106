"""``persona sessions``: live SUMO sessions."""

from __future__ import annotations

from rich.table import Table

from service.cli._common import (
    JsonOpt,
    client,
    emit,
    run_client,
    sessions_app,
)

# Sessions --------------------------------------------------------------------------------------


@sessions_app.command("list")
def sessions_list(as_json: JsonOpt = False) -> None:
    result = run_client(lambda: client().list_sessions())
    table = Table("id", "scenario", "steps", "pid", "alive")
    for sn in result.data:
        table.add_row(sn.id, sn.scenario, str(sn.steps), str(sn.pid), str(sn.alive))
    emit(result, as_json, table)


@sessions_app.command("create")
def sessions_create(scenario: str, seed: int | None = None, as_json: JsonOpt = False) -> None:
    result = run_client(lambda: client().create_session(scenario, seed=seed))
    emit(result, as_json, text=result.id)


@sessions_app.command("step")
def sessions_step(
    session_id: str,
    acceleration: float | None = None,
    throttle: float | None = None,
    brake: float | None = None,
    lane_change: int | None = None,
    steps: int = 1,
    as_json: JsonOpt = False,
) -> None:
    command = {
        k: v
        for k, v in dict(
            acceleration=acceleration,
            throttle=throttle,
            brake=brake,
            lane_change=lane_change,
            steps=steps,
        ).items()
        if v is not None
    }
    emit(run_client(lambda: client().step(session_id, **command)), as_json)


@sessions_app.command("close")
def sessions_close(session_id: str) -> None:
    run_client(lambda: client().delete_session(session_id))
