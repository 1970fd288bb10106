from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from service.api.deps import AccountDep
from service.domain.schemas import ScenariosPublic
from service.sim import scenarios

router = APIRouter(prefix="/v1/scenarios", tags=["scenarios"])


@router.get("")
def list_scenarios(_: AccountDep) -> ScenariosPublic:
    data = [s.to_public() for s in scenarios.list_scenarios()]
    return ScenariosPublic(data=data, count=len(data))


@router.get("/{name}")
def get_scenario(name: str, _: AccountDep) -> dict[str, Any]:
    return scenarios.get_scenario(name).to_public()
