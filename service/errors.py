"""One error tree for the whole service.

Domain code raises these; one handler in :mod:`service.app` turns them into
``{"error": <code>, "detail": <message>}`` with the class's status code.
Nothing under ``service.domain`` raises ``HTTPException``.

PersonaError (500)
├── BadRequest (400)
├── Unauthorized (401)
├── NotFound (404)
├── Conflict (409)
├── PayloadTooLarge (413)
├── InvalidInput (422)
│   └── InvalidDemonstration (422)
├── TooManyRequests (429)
└── SimulationError (500)
    └── SumoNotFound (500)
"""

from __future__ import annotations


class PersonaError(Exception):
    """Base of every error the service answers with."""

    status_code: int = 500
    code: str = "internal_error"

    def __init__(self, message: str, status_code: int | None = None) -> None:
        super().__init__(message)
        self.message = message
        if status_code is not None:
            self.status_code = status_code


class BadRequest(PersonaError):
    status_code = 400
    code = "bad_request"


class Unauthorized(PersonaError):
    status_code = 401
    code = "unauthorized"


class NotFound(PersonaError):
    status_code = 404
    code = "not_found"


class Conflict(PersonaError):
    status_code = 409
    code = "conflict"


class PayloadTooLarge(PersonaError):
    status_code = 413
    code = "payload_too_large"


class InvalidInput(PersonaError):
    status_code = 422
    code = "invalid_input"


class InvalidDemonstration(InvalidInput):
    code = "invalid_demonstration"


class TooManyRequests(PersonaError):
    status_code = 429
    code = "too_many_requests"


class SimulationError(PersonaError):
    status_code = 500
    code = "simulation_error"


class SumoNotFound(SimulationError):
    code = "sumo_not_found"
