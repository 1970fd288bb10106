from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path
from persona_client.models import ScenariosPublic

from service.api.deps import AccountDep
from service.sim import scenarios

router = APIRouter(prefix="/v1/scenarios", tags=["scenarios"])


@router.get("")
def list_scenarios(_: AccountDep) -> ScenariosPublic:
    data = [s.to_public() for s in scenarios.list_scenarios()]
    return ScenariosPublic(data=data, count=len(data))


@router.get("/{name}")
def get_scenario(
    name: Annotated[str, Path(max_length=100, description="A scenario's name.")], _: AccountDep
) -> dict[str, Any]:
    """The scenario's metadata and ``geometry``: its lanes as polylines (x, y in metres, as
    the observations' ``x``/``y``), so a client can draw the road."""
    info = scenarios.get_scenario(name)
    return {**info.to_public(), "geometry": scenarios.net_geometry(info).to_public()}
