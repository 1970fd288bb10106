"""The client's exception tree mirrors the service's error codes.

PersonaError
├── TransportError          the service could not be reached
└── APIError                the service answered with an error
    ├── BadRequestError         400
    ├── AuthenticationError     401
    ├── NotFoundError           404
    ├── ConflictError           409
    ├── PayloadTooLargeError    413
    ├── ValidationError         422 (also invalid_demonstration)
    ├── RateLimitError          429
    └── ServerError             5xx
"""

from __future__ import annotations

from typing import Any


class PersonaError(Exception):
    """Base of every error this client raises."""


class TransportError(PersonaError):
    """The request did not get an answer (connection refused, timeout...)."""


class APIError(PersonaError):
    """The service answered ``{"error": code, "detail": ...}`` with an error status."""

    def __init__(self, status_code: int, code: str, detail: Any) -> None:
        super().__init__(f"{status_code} {code}: {detail}")
        self.status_code = status_code
        self.code = code
        self.detail = detail


class BadRequestError(APIError):
    pass


class AuthenticationError(APIError):
    pass


class NotFoundError(APIError):
    pass


class ConflictError(APIError):
    pass


class PayloadTooLargeError(APIError):
    pass


class ValidationError(APIError):
    pass


class RateLimitError(APIError):
    pass


class ServerError(APIError):
    pass


_BY_STATUS: dict[int, type[APIError]] = {
    400: BadRequestError,
    401: AuthenticationError,
    404: NotFoundError,
    409: ConflictError,
    413: PayloadTooLargeError,
    422: ValidationError,
    429: RateLimitError,
}


def error_for(status_code: int, body: Any) -> APIError:
    code, detail = "error", body
    if isinstance(body, dict):
        code = str(body.get("error", code))
        detail = body.get("detail", body)
    cls = _BY_STATUS.get(status_code, ServerError if status_code >= 500 else APIError)
    return cls(status_code, code, detail)
