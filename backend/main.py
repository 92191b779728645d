"""The FastAPI application: routers under `/api`, one error model, CORS, and the frontend's build.

Run with `uvicorn backend.main:app`. Every error leaves as `{"detail": str, "code": str}` (validation
errors add `errors`). With `auto_migrate` (the default) the database is upgraded at start-up, so a
fresh `FACECLONING_DATA_DIR` works at once. When `frontend/dist` exists it is served at `/`.
"""

from __future__ import annotations

import gc
import logging
import re
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from http import HTTPStatus

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from backend.api.routes import files, health, jobs, projects, users
from backend.core.config import Settings, get_settings
from backend.db import migrate
from backend.schemas import ErrorOut

CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    409: "conflict",
    411: "length_required",
    413: "too_large",
    415: "unsupported_media_type",
    422: "validation_error",
}


# What every response says about how a browser may use it: never sniff a download into HTML, never
# frame a page (clickjacking), run scripts only from this origin. Connections may go anywhere: the
# actuation view talks to a hardware gateway at an address the user types in. The Swagger page
# (`/api/docs`) loads its scripts from a CDN and inlines one, so it alone goes without the CSP.
SECURITY_HEADERS = [
    (b"x-content-type-options", b"nosniff"),
    (b"x-frame-options", b"DENY"),
    (b"referrer-policy", b"no-referrer"),
]
CONTENT_SECURITY_POLICY = (
    b"default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    b"img-src 'self' data: blob:; worker-src 'self' blob:; connect-src 'self' http: https: ws: wss:; "
    b"object-src 'none'; base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)
NO_CSP_PATHS = ("/api/docs",)


class SecurityHeaders:
    """ASGI middleware adding `SECURITY_HEADERS` (and the CSP) to every HTTP response; plain ASGI, so
    the SSE stream passes through unbuffered."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        extra = list(SECURITY_HEADERS)
        if not scope["path"].startswith(NO_CSP_PATHS):
            extra.append((b"content-security-policy", CONTENT_SECURITY_POLICY))

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", []), *extra]
            await send(message)

        await self.app(scope, receive, send_with_headers)


def _error(
    status: int, detail: str, code: str | None = None, headers: dict[str, str] | None = None, **extra: object
) -> JSONResponse:
    body = {
        "detail": detail,
        "code": code or CODES.get(status, HTTPStatus(status).phrase.lower().replace(" ", "_")),
    }
    return JSONResponse({**body, **extra}, status_code=status, headers=headers)


class RedactTokens(logging.Filter):
    """Blanks `access_token=` values in log records: the progress stream takes a token in its query
    string (EventSource cannot set headers), and uvicorn's access log writes the whole path."""

    PATTERN = re.compile(r"(access_token=)[^&\s\"]*")

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(
                self.PATTERN.sub(r"\1***", arg) if isinstance(arg, str) else arg for arg in record.args
            )
        if isinstance(record.msg, str):
            record.msg = self.PATTERN.sub(r"\1***", record.msg)
        return True


def _redact_access_log() -> None:
    access = logging.getLogger("uvicorn.access")
    if not any(isinstance(f, RedactTokens) for f in access.filters):
        access.addFilter(RedactTokens())


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    _redact_access_log()

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        for directory in (settings.blob_dir, settings.checkpoint_dir, settings.scratch_dir):
            directory.mkdir(parents=True, exist_ok=True)
        if settings.auto_migrate:
            migrate(settings)
        # Everything imported so far lives as long as the process. Frozen, the ~100k objects are left out
        # of every later collection; unfrozen, each full collection walked them all (50–200 ms measured on
        # the 2-core machine), stalling every request in flight.
        gc.collect()
        gc.freeze()
        yield
        gc.unfreeze()  # an app that stops inside a longer-lived process (the tests) leaks nothing

    app = FastAPI(
        title="facecloning",
        version="0.1.0",
        lifespan=lifespan,
        openapi_url="/api/openapi.json",
        docs_url="/api/docs",
        redoc_url=None,
        responses={
            status: {"model": ErrorOut, "description": code}
            for status, code in [
                (400, "bad_request"),
                (401, "unauthorized"),
                (404, "not_found"),
                (422, "validation_error"),
            ]
        },
    )
    app.state.settings = settings

    @app.exception_handler(StarletteHTTPException)
    async def http_error(_request: Request, error: StarletteHTTPException) -> JSONResponse:
        return _error(error.status_code, str(error.detail), getattr(error, "code", None), error.headers)

    @app.exception_handler(RequestValidationError)
    async def validation_error(_request: Request, error: RequestValidationError) -> JSONResponse:
        problems = [
            {"loc": list(item.get("loc", ())), "msg": str(item.get("msg", ""))} for item in error.errors()
        ]
        first = problems[0] if problems else {"loc": [], "msg": "invalid request"}
        where = ".".join(str(part) for part in first["loc"])
        return _error(
            422, f"{where}: {first['msg']}" if where else first["msg"], "validation_error", errors=problems
        )

    app.add_middleware(
        CORSMiddleware,
        allow_origins=settings.cors_origin_list,
        allow_credentials=False,
        allow_methods=["*"],
        allow_headers=["Authorization", "Content-Type", "Last-Event-ID"],
        expose_headers=["X-Total-Count", "Content-Disposition"],
    )
    app.add_middleware(SecurityHeaders)
    for module in (health, users, projects, files, jobs):
        app.include_router(module.router, prefix="/api")
    if (settings.frontend_dist / "index.html").is_file():
        app.mount("/", StaticFiles(directory=settings.frontend_dist, html=True), name="frontend")
    return app


app = create_app()
