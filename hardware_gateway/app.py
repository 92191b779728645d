"""The gateway's HTTP + WebSocket API (FastAPI), for the backend and the browser.

Routes are thin: each authenticates the bearer token (the gateway's own, held by the operator, or a
facecloning user's API token: hardware_gateway/users.py), hands the request to the
`GatewayController` and turns a refusal into one error model, `{"detail", "code"}` (422 for a
command that can never be valid, 409 for one the current state forbids, 503 while the head is
unreachable, 401 without a valid token, 403 for a reset by a user who is not an admin). The audit
trail names the caller (`user@ip:port`). `/api/ws` streams the status (actual positions, faults) at
the poll rate; browsers cannot set headers on a WebSocket, so it also takes the token as `?token=`.
"""

# No `from __future__ import annotations`: FastAPI evaluates the routes' Annotated dependencies at
# import time, and string annotations would hide the module's names from it.

import asyncio
import contextlib
import secrets
from collections.abc import AsyncIterator
from typing import Annotated, Any

from fastapi import APIRouter, Depends, FastAPI, Query, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, Field

from hardware_gateway.audit import AuditLog
from hardware_gateway.config import GatewaySettings
from hardware_gateway.controller import ControllerTiming, GatewayController
from hardware_gateway.head_client import HeadClient
from hardware_gateway.latch import PersistedLatch
from hardware_gateway.limits import BodySizeLimit, SequenceLimits
from hardware_gateway.register_map import RegisterMap, load_register_map
from hardware_gateway.safety import CommandRejected
from hardware_gateway.users import OPERATOR, Caller, UserDirectory, UsersUnavailable

# Refusals that depend on the current state rather than on the request itself.
_STATUS_OF_CODE = {
    "estop_latched": 409,
    "sequence_playing": 409,
    "stale": 409,
    "reset_failed": 409,
    "head_fault": 409,
    "head_disconnected": 503,
}
WS_POLICY_VIOLATION = 1008


class PoseRequest(BaseModel):
    values: dict[str, Any] = Field(description="actuator name -> value in the actuator's unit")
    issued_at_s: float | None = Field(
        None, description="Unix time the pose was issued; older than the stale timeout is refused"
    )


class SequenceRequest(BaseModel):
    actuators: list[str] | None = Field(
        None, description="names of the frame columns; default all, in map order"
    )
    frames: list[Any] = Field(description="one list of values per frame, one value per actuator")
    rate_hz: float | None = Field(None, description="frames per second (give this or times_s)")
    times_s: list[float] | None = Field(None, description="time of each frame from the start")
    start_at_s: float | None = Field(None, description="Unix time of frame 0; default now")


def _error(status: int, code: str, detail: str, headers: dict[str, str] | None = None) -> JSONResponse:
    return JSONResponse({"detail": detail, "code": code}, status_code=status, headers=headers)


class Unauthorized(Exception):
    """A request without the right bearer token."""


def create_app(settings: GatewaySettings, register_map: RegisterMap | None = None) -> FastAPI:
    """Build the gateway app; the controller starts with the app (lifespan) and stops with it."""
    app = FastAPI(title="facecloning hardware gateway", version="0.1.0", lifespan=_lifespan)
    app.state.settings = settings
    app.state.token = settings.effective_token()
    app.state.register_map = (
        register_map if register_map is not None else load_register_map(settings.register_map)
    )
    app.state.users = UserDirectory(settings.users_url, settings.user_cache_s)
    # Outermost: a body over the limit is refused before anything reads or parses it.
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    # The browser app calls the gateway directly; CORS answers its preflight (the token still guards
    # every route, and a preflight carries none).
    app.add_middleware(
        CORSMiddleware,
        allow_origins=settings.cors_origin_list(),
        allow_methods=["GET", "PUT", "POST"],
        allow_headers=["Authorization", "Content-Type"],
    )
    for error, handler in _ERROR_HANDLERS.items():
        app.add_exception_handler(error, handler)
    app.include_router(_public)
    app.include_router(_api)
    app.include_router(_stream)
    return app


@contextlib.asynccontextmanager
async def _lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: GatewaySettings = app.state.settings
    register_map: RegisterMap = app.state.register_map
    timing = ControllerTiming(
        control_period_s=settings.control_period_s,
        poll_period_s=settings.poll_period_s,
        stale_after_s=settings.stale_after_s,
        reconnect_min_s=settings.reconnect_min_s,
        reconnect_max_s=settings.reconnect_max_s,
    )
    head = HeadClient(register_map, settings.head_host, settings.head_port, settings.request_timeout_s)
    limits = SequenceLimits(
        settings.max_sequence_frames, settings.max_sequence_duration_s, settings.max_sequence_start_ahead_s
    )
    controller = GatewayController(
        register_map, head, AuditLog(settings.audit_log), timing, limits, PersistedLatch(settings.estop_latch)
    )
    await controller.start()
    app.state.controller = controller
    try:
        yield
    finally:
        await controller.stop()
        await app.state.users.close()


# --- errors: one model, {"detail", "code"} -------------------------------------------------------------


async def _unauthorized(_request: Request, _error_: Unauthorized) -> JSONResponse:
    return _error(401, "unauthorized", "missing or wrong bearer token", {"WWW-Authenticate": "Bearer"})


async def _users_unavailable(_request: Request, error: UsersUnavailable) -> JSONResponse:
    return _error(503, "users_unavailable", f"cannot check the token: {error}")


async def _rejected(_request: Request, error: CommandRejected) -> JSONResponse:
    return _error(_STATUS_OF_CODE.get(error.code, 422), error.code, error.detail)


async def _invalid(_request: Request, error: RequestValidationError) -> JSONResponse:
    first = error.errors()[0] if error.errors() else {"loc": (), "msg": "invalid request"}
    where = ".".join(str(part) for part in first.get("loc", ()))
    return _error(422, "invalid_request", f"{where}: {first.get('msg')}")


_ERROR_HANDLERS = {
    Unauthorized: _unauthorized,
    UsersUnavailable: _users_unavailable,
    CommandRejected: _rejected,
    RequestValidationError: _invalid,
}


# --- who is calling ---------------------------------------------------------------------------------------
# The dependencies are coroutines on purpose: FastAPI runs plain `def` dependencies in a thread pool,
# and those three thread hops were the largest cost in a profile of PUT /api/pose.

_bearer = HTTPBearer(auto_error=False)


async def _caller_for(app: FastAPI, offered: str) -> Caller:
    if secrets.compare_digest(offered.encode(), app.state.token.encode()):
        return OPERATOR
    caller = await app.state.users.caller(offered)
    if caller is None:
        raise Unauthorized()
    return caller


async def _authenticated(
    request: Request, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> Caller:
    if credentials is None:
        raise Unauthorized()
    return await _caller_for(request.app, credentials.credentials)


async def _controller_of(request: Request) -> GatewayController:
    return request.app.state.controller


Authenticated = Annotated[Caller, Depends(_authenticated)]


async def _source_of(request: Request, caller: Authenticated) -> str:
    address = f"{request.client.host}:{request.client.port}" if request.client else "unknown"
    return f"{caller.name}@{address}"


Controller = Annotated[GatewayController, Depends(_controller_of)]
Source = Annotated[str, Depends(_source_of)]


# --- routes -----------------------------------------------------------------------------------------------

_public = APIRouter()


@_public.get("/api/health", operation_id="gateway_health")
async def health() -> dict[str, bool]:
    """Liveness only (no state, no token), for process supervisors."""
    return {"ok": True}


_api = APIRouter(prefix="/api", dependencies=[Depends(_authenticated)])


@_api.get("/status", operation_id="gateway_status")
async def status(controller: Controller) -> dict[str, Any]:
    return controller.status()


@_api.get("/register-map", operation_id="gateway_register_map")
async def register_map_json(controller: Controller) -> dict[str, Any]:
    return controller.map.as_json()


@_api.put("/pose", operation_id="gateway_set_pose")
async def set_pose(body: PoseRequest, controller: Controller, source: Source) -> dict[str, Any]:
    return await controller.set_pose(body.values, body.issued_at_s, source)


@_api.post("/sequence", operation_id="gateway_play_sequence", status_code=202)
async def play_sequence(body: SequenceRequest, controller: Controller, source: Source) -> dict[str, Any]:
    return await controller.play_sequence(
        body.actuators, body.frames, body.rate_hz, body.times_s, body.start_at_s, source
    )


@_api.post("/stop", operation_id="gateway_stop")
async def stop(controller: Controller, source: Source) -> dict[str, Any]:
    return await controller.stop_sequence(source)


@_api.post("/estop", operation_id="gateway_estop")
async def estop(controller: Controller, source: Source) -> dict[str, Any]:
    return await controller.estop(source)


@_api.post("/reset", operation_id="gateway_reset")
async def reset(controller: Controller, source: Source, caller: Authenticated) -> Any:
    # Anyone may stop the head; letting it move again is the operator's or an admin's decision.
    if not caller.may_reset:
        detail = "only an admin (or the gateway's operator token) may reset the e-stop"
        controller.audit.record("reset", source, False, code="forbidden", detail=detail)
        return _error(403, "forbidden", detail)
    return await controller.reset(source)


@_api.get("/audit", operation_id="gateway_audit")
async def audit(
    controller: Controller, limit: Annotated[int, Query(ge=1, le=1000)] = 100
) -> list[dict[str, Any]]:
    return list(controller.audit.recent)[-limit:]


_stream = APIRouter()


@_stream.websocket("/api/ws")
async def stream(
    websocket: WebSocket, token_param: Annotated[str | None, Query(alias="token")] = None
) -> None:
    header = websocket.headers.get("authorization", "")
    offered = header.removeprefix("Bearer ").strip() if header.startswith("Bearer ") else token_param
    try:
        if offered is None:
            raise Unauthorized()
        await _caller_for(websocket.app, offered)
    except (Unauthorized, UsersUnavailable):
        await websocket.close(code=WS_POLICY_VIOLATION, reason="missing or wrong token")
        return
    controller: GatewayController = websocket.app.state.controller
    await websocket.accept()
    queue = controller.subscribe()
    # Reading detects the browser leaving; its messages are otherwise ignored.
    reader = asyncio.create_task(_drain(websocket))
    try:
        await websocket.send_json({"type": "status", **controller.status()})
        while not reader.done():
            getter = asyncio.create_task(queue.get())
            done, _ = await asyncio.wait({getter, reader}, return_when=asyncio.FIRST_COMPLETED)
            if getter not in done:
                getter.cancel()
                break
            await websocket.send_json({"type": "status", **getter.result()})
    except (WebSocketDisconnect, RuntimeError):
        pass
    finally:
        controller.unsubscribe(queue)
        reader.cancel()


async def _drain(websocket: WebSocket) -> None:
    with contextlib.suppress(WebSocketDisconnect, RuntimeError):
        while True:
            await websocket.receive_text()
