"""The wire models with the server's own checks added.

Every request and answer model lives in the client package (:mod:`persona_client.models`),
so that the client installs without the service. What only the service can check stays here,
on subclasses of the same name (the API documents them under that name): a persona's
``params`` become attributes of a SUMO vType file, so their keys and values are checked
against the allow-list of :mod:`service.sim.vtype` before any SUMO starts.
"""

from __future__ import annotations

from typing import Any

from persona_client import models as wire
from pydantic import field_validator

from service.sim.vtype import check_params


class PersonaRecord(wire.PersonaRecord):
    __doc__ = wire.PersonaRecord.__doc__  # the API documents the wire model's words

    @field_validator("params", mode="before")
    @classmethod
    def _known_bounded_params(cls, value: Any) -> dict[str, float | int]:
        # Keys and values reach SUMO's vType file: allow-list and bounds (service.sim.vtype).
        return check_params(value)


class RecordRequest(wire.RecordRequest, PersonaRecord):
    __doc__ = wire.RecordRequest.__doc__
