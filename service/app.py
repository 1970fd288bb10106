"""The FastAPI application: ``create_app()`` wires settings, storage, sessions and jobs."""

from __future__ import annotations

import logging
import sys
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles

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
    )

    @app.exception_handler(PersonaError)
    async def persona_error(_: Request, exc: PersonaError) -> JSONResponse:
        return JSONResponse({"error": exc.code, "detail": exc.message}, status_code=exc.status_code)

    @app.exception_handler(RequestValidationError)
    async def validation_error(_: Request, exc: RequestValidationError) -> JSONResponse:
        detail = [
            {k: v for k, v in error.items() if k in ("loc", "msg", "type")}
            for error in exc.errors()
        ]
        return JSONResponse({"error": "invalid_input", "detail": detail}, status_code=422)

    from service.api.routes import (
        accounts as accounts_routes,
    )
    from service.api.routes import (
        controllers,
        demonstrations,
        drivers,
        evaluations,
        jobs,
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
    ):
        app.include_router(module.router)

    if WEB_DIR.is_dir():
        app.mount("/web", StaticFiles(directory=WEB_DIR, html=True), name="web")

        @app.get("/", include_in_schema=False)
        def index() -> RedirectResponse:
            return RedirectResponse("/web/")

    return app
