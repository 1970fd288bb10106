"""Typed Python client for the Persona service (sync and async, httpx), and the API's wire
models in :mod:`persona_client.models` (the service validates with the same models).

>>> from persona_client import Client
>>> with Client("http://127.0.0.1:8000", api_key="pk_...") as client:
...     driver = client.create_driver("alice")
"""

from persona_client._client import (
    AsyncClient,
    AsyncSessionStream,
    Client,
    SessionStream,
    default_api_key,
)
from persona_client._config import (
    Credentials,
    config_path,
    find_credentials,
    read_config,
    remove_config,
    write_config,
)
from persona_client.errors import (
    APIError,
    AuthenticationError,
    BadRequestError,
    ConflictError,
    NotFoundError,
    PayloadTooLargeError,
    PersonaError,
    RateLimitError,
    ServerError,
    TransportError,
    ValidationError,
)

__all__ = [
    "APIError",
    "AsyncClient",
    "AsyncSessionStream",
    "AuthenticationError",
    "BadRequestError",
    "Client",
    "ConflictError",
    "Credentials",
    "NotFoundError",
    "PayloadTooLargeError",
    "PersonaError",
    "RateLimitError",
    "ServerError",
    "SessionStream",
    "TransportError",
    "ValidationError",
    "config_path",
    "default_api_key",
    "find_credentials",
    "read_config",
    "remove_config",
    "write_config",
]
