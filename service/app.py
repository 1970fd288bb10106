"""The FastAPI application: ``create_app()`` wires settings, storage, sessions and jobs."""

from __future__ import annotations

import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from http import HTTPStatus
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles
from persona_client.models import ErrorBody
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import compile_path

from service import __version__
from service.config import Settings, get_settings
from service.domain import accounts
from service.errors import PersonaError
from service.state import Services

log = logging.getLogger("persona")
WEB_DIR = Path(__file__).with_name("web")


def _unique_id(route: APIRoute) -> str:
    # Clean operation ids ("list_drivers") make generated clients readable.
    return route.name


# Every 4xx the service gives, documented with the one body it really sends, so that generated
# clients and schema checks (schemathesis in tests/security/test_fuzz.py) agree with the wire.
ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    status: {"model": ErrorBody, "description": HTTPStatus(status).phrase}
    for status in (400, 401, 404, 405, 409, 413, 415, 422, 429)
}

# The longest message a validation answer spells out; the field list holds the rest.
MAX_DETAIL_CHARS = 2000


def validation_body(exc: RequestValidationError) -> dict[str, Any]:
    """``{"error": "invalid_input", "detail": "query.offset: ...", "errors": [...]}``."""
    errors = []
    for error in exc.errors():
        loc = [p if isinstance(p, int) else str(p) for p in error.get("loc", ())]
        errors.append({"loc": loc, "msg": str(error.get("msg", "")), "type": str(error["type"])})
    # The input itself is never echoed back: it may be megabytes, or another account's secret.
    detail = "; ".join(f"{'.'.join(map(str, e['loc'])) or 'body'}: {e['msg']}" for e in errors)
    if len(detail) > MAX_DETAIL_CHARS:
        detail = detail[: MAX_DETAIL_CHARS - 3] + "..."
    return {"error": "invalid_input", "detail": detail or "invalid input", "errors": errors}


def _allowed_methods(request: Request) -> list[str]:
    # Read from the OpenAPI document (built once, cached by FastAPI): unlike the router's
    # internals, it is a stable public view of every path and its methods.
    app = request.app
    table = getattr(app.state, "allowed_methods", None)
    if table is None:
        table = [
            (compile_path(path)[0], {m.upper() for m in item})
            for path, item in app.openapi().get("paths", {}).items()
        ]
        app.state.allowed_methods = table
    path = request.scope.get("path", "")
    return sorted({m for regex, methods in table if regex.match(path) for m in methods})


def bootstrap(services: Services) -> None:
    """Create the admin account; print a newly generated admin key once."""
    settings = services.settings
    with services.tx() as db:
        key = accounts.ensure_admin(db, settings.admin_key, settings.admin_key_file)
    if key:
        print(
            f"persona: generated the admin API key (stored in {settings.admin_key_file}):\n  {key}",
            file=sys.stderr,
            flush=True,
        )


def create_app(settings: Settings | None = None, *, start_executor: bool = True) -> FastAPI:
    settings = settings or get_settings()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        services = Services.create(settings)
        bootstrap(services)
        app.state.services = services
        services.sessions.start_reaper()
        if start_executor and settings.executor != "none":
            from service.jobs.executors import start_executor as start

            services.executor = start(services)
        log.info("service.started version=%s data_dir=%s", __version__, settings.data_dir)
        try:
            yield
        finally:
            if services.executor is not None:
                services.executor.stop()
            await services.sessions.stop()
            services.engine.dispose()
            log.info("service.stopped")

    app = FastAPI(
        title="Persona",
        version=__version__,
        description="Learn how one person drives and drive like them inside SUMO traffic.",
        lifespan=lifespan,
        generate_unique_id_function=_unique_id,
        responses=ERROR_RESPONSES,
    )

    _add_error_handlers(app)
    _include_routes(app)
    return app


def _add_error_handlers(app: FastAPI) -> None:
    """Every error leaves the service as ``{"error": code, "detail": message}``."""

    @app.exception_handler(PersonaError)
    async def persona_error(_: Request, exc: PersonaError) -> JSONResponse:
        return JSONResponse({"error": exc.code, "detail": exc.message}, status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse(validation_body(exc), status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # Starlette's own refusals (unknown path, wrong method) get the service's body too.
        phrase = HTTPStatus(exc.status_code).phrase if 100 <= exc.status_code < 600 else ""
        code = phrase.lower().replace(" ", "_").replace("-", "_") or "http_error"
        detail = exc.detail if isinstance(exc.detail, str) else phrase
        headers = dict(exc.headers or {})
        if exc.status_code == 405:
            # Starlette lists the methods of the first route that matched the path only; one
            # path has a route per method here, so Allow is gathered from all of them.
            headers["Allow"] = ", ".join(_allowed_methods(request))
        return JSONResponse({"error": code, "detail": detail}, exc.status_code, headers)


def _include_routes(app: FastAPI) -> None:
    from service.api.routes import (
        accounts as accounts_routes,
    )
    from service.api.routes import (
        controllers,
        demonstrations,
        drivers,
        evaluations,
        jobs,
        populations,
        runs,
        scenarios,
        sessions,
    )

    for module in (
        accounts_routes,
        scenarios,
        drivers,
        demonstrations,
        sessions,
        jobs,
        controllers,
        evaluations,
        runs,
        populations,
    ):
        app.include_router(module.router)

    if WEB_DIR.is_dir():
        app.mount("/web", StaticFiles(directory=WEB_DIR, html=True), name="web")

        @app.get("/", include_in_schema=False)
        def index() -> RedirectResponse:
            return RedirectResponse("/web/")
