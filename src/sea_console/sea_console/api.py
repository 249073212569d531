"""The console's web app (FastAPI): the page, the fixed API, the live WebSocket; services behind an interface."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from fastapi import FastAPI, HTTPException, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse, Response
from fastapi.staticfiles import StaticFiles
from pydantic import BaseModel, ConfigDict, ValidationError

from sea_console.live import FRAME_PERIOD_S, LiveModel, Outbox
from sea_console.security import Guard

STATIC_DIR = Path(__file__).resolve().parent / "static"
COOKIE_NAME = "sea_console_token"
MAX_BODY_BYTES = 1024  # the largest control request is ~60 bytes
WS_AUTH_TIMEOUT_S = 5.0  # a WebSocket must send its token this soon after connecting
WS_MAX_MESSAGE_BYTES = 1024  # also given to uvicorn (ws_max_size), which closes on bigger frames itself
WS_MAX_MESSAGES_PER_S = 10  # a client sends nothing after its token; more than this is a flood
WS_SEND_TIMEOUT_S = 10.0  # a browser that has not taken a frame in this long is dropped
# Close codes of /ws (4000-4999 are the application's own).
WS_CLOSE_UNAUTHORIZED = 4401
WS_CLOSE_LOCKED_OUT = 4429
WS_CLOSE_POLICY = 1008  # RFC 6455 policy violation: flood, malformed or oversized messages

audit = logging.getLogger("sea_console.audit")


@dataclass(frozen=True)
class ServiceResult:
    """What a service answered."""

    success: bool
    message: str
    state: int | None = None


class ServiceUnavailableError(RuntimeError):
    """The service is not offered, or did not answer in time; the message says which."""


class ServiceCaller(Protocol):
    """The stand's three services (the ROS node implements it; tests inject a fake)."""

    def shutoff(self) -> ServiceResult: ...

    def rearm(self, area_clear: bool, encoder_recalibrated: bool, operator_note: str) -> ServiceResult: ...

    def estop_switch(self, pressed: bool) -> ServiceResult: ...


class RearmBody(BaseModel):
    """POST /api/rearm: the two confirmations /safety/rearm needs, nothing else."""

    model_config = ConfigDict(extra="forbid", strict=True)
    area_clear: bool
    encoder_recalibrated: bool


class EstopSwitchBody(BaseModel):
    """POST /api/estop_switch (simulator only): press (true) or release (false) the switch."""

    model_config = ConfigDict(extra="forbid", strict=True)
    pressed: bool


class BodyLimitMiddleware:
    """Refuses a request body over MAX_BODY_BYTES with 413 before any of it reaches a route.

    Checks the declared Content-Length and, for chunked bodies, counts what arrives.
    """

    def __init__(self, app: Any, max_bytes: int = MAX_BODY_BYTES) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: dict, receive: Callable[[], Awaitable[dict]],
                       send: Callable[[dict], Awaitable[None]]) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = dict(scope.get("headers") or []).get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_bytes):
            await _too_large(scope, send, self.max_bytes)
            return
        seen = 0
        too_large = False

        async def counted_receive() -> dict:
            nonlocal seen, too_large
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    too_large = True
                    raise _BodyTooLargeError
            return message

        try:
            await self.app(scope, counted_receive, send)
        except _BodyTooLargeError:
            if too_large:
                await _too_large(scope, send, self.max_bytes)


class _BodyTooLargeError(Exception):
    pass


async def _too_large(scope: dict, send: Callable[[dict], Awaitable[None]], max_bytes: int) -> None:
    response = JSONResponse({"detail": f"request body over {max_bytes} bytes"}, status_code=413)
    await response(scope, _no_receive, send)


async def _no_receive() -> dict:
    return {"type": "http.disconnect"}


def client_address(request: Request | WebSocket) -> str:
    return request.client.host if request.client else "unknown"


def _bearer(header: str | None) -> str | None:
    if not header:
        return None
    scheme, _, value = header.partition(" ")
    return value.strip() if scheme.lower() == "bearer" and value.strip() else ""


def _parse_json_object(body: bytes, empty_ok: bool = False) -> dict[str, Any]:
    """The body as a JSON object; HTTPException(400) naming the problem otherwise."""
    if not body.strip():
        if empty_ok:
            return {}
        raise HTTPException(400, "malformed JSON: empty body (expected a JSON object)")
    try:
        value = json.loads(body)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise HTTPException(400, f"malformed JSON: {exc}") from None
    if not isinstance(value, dict):
        raise HTTPException(400, f"malformed JSON: expected an object, got {type(value).__name__}")
    return value


def _validation_reason(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        where = ".".join(str(p) for p in err["loc"]) or "body"
        if err["type"] == "extra_forbidden":
            parts.append(f"unknown field {where!r}")
        elif err["type"] == "missing":
            parts.append(f"missing field {where!r}")
        else:
            parts.append(f"{where}: {err['msg'].lower()}")
    return "; ".join(parts)


def create_app(model: LiveModel, caller: ServiceCaller, guard: Guard, *,
               frame_period_s: float = FRAME_PERIOD_S, send_timeout_s: float = WS_SEND_TIMEOUT_S) -> FastAPI:
    """The app. `caller` is the only way to the motor; every call through it is logged."""
    clients: dict[int, tuple[Outbox, asyncio.Event]] = {}
    app = FastAPI(title="sea_console", lifespan=_lifespan(model, clients, frame_period_s),
                  docs_url=None, redoc_url=None, openapi_url=None)
    app.add_middleware(BodyLimitMiddleware)
    app.middleware("http")(_security_headers)
    _add_read_routes(app, model, guard)
    _add_control_routes(app, caller, guard)

    @app.websocket("/ws")
    async def ws(socket: WebSocket) -> None:
        await _serve_socket(socket, model, guard, clients, send_timeout_s)

    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    return app


def _lifespan(model: LiveModel, clients: dict[int, tuple[Outbox, asyncio.Event]],
              frame_period_s: float) -> Callable[[FastAPI], contextlib.AbstractAsyncContextManager[None]]:
    """The app's lifespan: broadcasts a frame to every client each `frame_period_s` while it runs."""

    async def broadcast() -> None:
        while True:
            frame = model.frame()  # taken even with no client: the rows are the next client's history
            for outbox, ready in list(clients.values()):
                outbox.put(frame)
                ready.set()
            await asyncio.sleep(frame_period_s)

    @contextlib.asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        task = asyncio.create_task(broadcast())
        try:
            yield
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task

    return lifespan


async def _security_headers(request: Request, call_next: Callable[[Request], Awaitable[Response]]) -> Response:
    """HTTP middleware: the headers every response carries (and no caching of the API)."""
    response = await call_next(request)
    # The page loads nothing from elsewhere and must not be framed (a hidden shutoff button).
    response.headers["Content-Security-Policy"] = (
        "default-src 'self'; img-src 'self' data: blob:; style-src 'self' 'unsafe-inline'; "
        "connect-src 'self'; frame-ancestors 'none'")
    response.headers["X-Frame-Options"] = "DENY"
    response.headers["Referrer-Policy"] = "no-referrer"
    response.headers["X-Content-Type-Options"] = "nosniff"
    if request.url.path.startswith("/api/"):
        response.headers["Cache-Control"] = "no-store"
    return response


def _authorize(guard: Guard, request: Request, *, control: bool) -> str:
    """The client's address if its token is right; else HTTPException 401 (or 429 when locked out).

    Control requests (POST) need the token in the Authorization header; a cookie alone is
    what another site could make a browser send, so it only opens the GET routes.
    """
    client = client_address(request)
    what = f"{request.method} {request.url.path}"
    left = guard.locked_out(client)
    if left > 0:
        if control:
            audit.warning(f"{client} {what}: refused (locked out for {left:.0f} s more)")
        raise HTTPException(429, f"too many wrong tokens from {client}: locked out for {left:.0f} s",
                            headers={"Retry-After": str(int(left) + 1)})
    token = _bearer(request.headers.get("authorization"))
    if token is None and not control:
        token = request.cookies.get(COOKIE_NAME)
    if not guard.check(client, token):
        if control:
            why = "no token in the Authorization header" if token is None else "wrong token"
            audit.warning(f"{client} {what}: refused (401, {why})")
        raise HTTPException(401, "missing or wrong token", headers={"WWW-Authenticate": "Bearer"})
    return client


def _call(client: str, what: str, fn: Callable[[], ServiceResult]) -> JSONResponse:
    """Calls a service (in a worker thread) and logs the outcome; 200 done, 409 refused, 503 unavailable."""
    try:
        result = fn()
    except ServiceUnavailableError as exc:
        audit.error(f"{client} {what}: FAILED ({exc})")
        raise HTTPException(503, str(exc)) from None
    outcome = "done" if result.success else "refused"
    log = audit.warning if result.success else audit.error
    message = result.message.removeprefix(f"{outcome}: ")  # the supervisor's refusals say "refused: ..."
    log(f"{client} {what}: {outcome}: {message}")
    return JSONResponse({"success": result.success, "message": result.message, "state": result.state},
                        status_code=200 if result.success else 409)


def _add_read_routes(app: FastAPI, model: LiveModel, guard: Guard) -> None:
    """The page and the GET routes (token by header or cookie): status and camera."""

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", headers={"Cache-Control": "no-store"})

    @app.get("/api/status")
    def get_status(request: Request) -> JSONResponse:
        _authorize(guard, request, control=False)
        status = model.status()
        if status is None:
            raise HTTPException(503, "no /safety/status received yet (is sea_safety running?)")
        return JSONResponse(status)

    @app.get("/api/camera")
    def get_camera(request: Request) -> Response:
        _authorize(guard, request, control=False)
        frame = model.camera()
        if frame is None:
            raise HTTPException(404, "no sensor_msgs/CompressedImage topic seen")
        _topic, fmt, data = frame
        media = "image/png" if "png" in fmt.lower() else "image/jpeg"
        return Response(data, media_type=media)


def _add_control_routes(app: FastAPI, caller: ServiceCaller, guard: Guard) -> None:
    """The POST routes to the stand's services (token in the Authorization header only), each call audited."""

    @app.post("/api/shutoff")
    async def post_shutoff(request: Request) -> JSONResponse:
        client = _authorize(guard, request, control=True)
        body = await request.body()
        try:
            if _parse_json_object(body, empty_ok=True):
                raise HTTPException(400, "POST /api/shutoff takes no fields (send no body or {})")
        except HTTPException as exc:
            audit.warning(f"{client} POST /api/shutoff: refused ({exc.status_code}, {exc.detail})")
            raise
        return await asyncio.to_thread(_call, client, "POST /api/shutoff", caller.shutoff)

    @app.post("/api/rearm")
    async def post_rearm(request: Request) -> JSONResponse:
        client = _authorize(guard, request, control=True)
        parsed = _parse_body(client, "POST /api/rearm", await request.body(), RearmBody)
        note = f"sea_console from {client}"
        return await asyncio.to_thread(
            _call, client, f"POST /api/rearm (area_clear={parsed.area_clear}, "
            f"encoder_recalibrated={parsed.encoder_recalibrated})",
            lambda: caller.rearm(parsed.area_clear, parsed.encoder_recalibrated, note))

    @app.post("/api/estop_switch")
    async def post_estop_switch(request: Request) -> JSONResponse:
        client = _authorize(guard, request, control=True)
        parsed = _parse_body(client, "POST /api/estop_switch", await request.body(), EstopSwitchBody)
        return await asyncio.to_thread(_call, client, f"POST /api/estop_switch (pressed={parsed.pressed})",
                                       lambda: caller.estop_switch(parsed.pressed))


def _parse_body(client: str, what: str, body: bytes, schema: type[BaseModel]) -> Any:
    try:
        try:
            return schema.model_validate(_parse_json_object(body))
        except ValidationError as exc:
            raise HTTPException(422, _validation_reason(exc)) from None
    except HTTPException as exc:
        audit.warning(f"{client} {what}: refused ({exc.status_code}, {exc.detail})")
        raise


async def _serve_socket(socket: WebSocket, model: LiveModel, guard: Guard,
                        clients: dict[int, tuple[Outbox, asyncio.Event]], send_timeout_s: float) -> None:
    """Token first (as a message: browsers cannot set headers on a WebSocket), then frames until it goes."""
    client = client_address(socket)
    await socket.accept()
    left = guard.locked_out(client)
    if left > 0:
        await socket.close(WS_CLOSE_LOCKED_OUT, f"too many wrong tokens: locked out for {left:.0f} s")
        return
    try:
        first = await asyncio.wait_for(socket.receive_text(), WS_AUTH_TIMEOUT_S)
        token = json.loads(first).get("token") if first.startswith("{") else None
    except (TimeoutError, json.JSONDecodeError, AttributeError, KeyError, WebSocketDisconnect, RuntimeError):
        token = None
    if not isinstance(token, str) or not guard.check(client, token):
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await socket.close(WS_CLOSE_UNAUTHORIZED, "missing or wrong token")
        return
    outbox, ready = Outbox(), asyncio.Event()
    outbox.put(model.snapshot())
    ready.set()
    key = id(outbox)
    clients[key] = (outbox, ready)
    reader = asyncio.create_task(_read_until_flood(socket))
    try:
        while not reader.done():
            waiter = asyncio.create_task(ready.wait())
            await asyncio.wait({waiter, reader}, return_when=asyncio.FIRST_COMPLETED)
            waiter.cancel()
            if reader.done():
                break
            ready.clear()
            frame = outbox.take()
            if frame is None:
                continue
            try:
                await asyncio.wait_for(socket.send_text(json.dumps(frame, separators=(",", ":"))),
                                       send_timeout_s)
            except TimeoutError:
                logging.getLogger("sea_console").warning(
                    f"{client}: WebSocket dropped (took no frame in {send_timeout_s:g} s)")
                break
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass
    finally:
        clients.pop(key, None)
        reader.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await reader
        why = reader.result() if reader.done() and not reader.cancelled() and reader.exception() is None else None
        with contextlib.suppress(RuntimeError, WebSocketDisconnect, OSError, asyncio.CancelledError):
            if why:
                await socket.close(WS_CLOSE_POLICY, why)
            else:
                await socket.close()


async def _read_until_flood(socket: WebSocket) -> str | None:
    """Reads what the client sends (nothing is expected); returns why to close it (None: it went away)."""
    loop = asyncio.get_running_loop()
    window_start, count = loop.time(), 0
    while True:
        try:
            message = await socket.receive()
        except (WebSocketDisconnect, RuntimeError):
            return None
        if message["type"] == "websocket.disconnect":
            return None
        size = len(message.get("text") or "") + len(message.get("bytes") or b"")
        if size > WS_MAX_MESSAGE_BYTES:
            return f"message over {WS_MAX_MESSAGE_BYTES} bytes"
        now = loop.time()
        if now - window_start >= 1.0:
            window_start, count = now, 0
        count += 1
        if count > WS_MAX_MESSAGES_PER_S:
            return f"flood: more than {WS_MAX_MESSAGES_PER_S} messages in a second"
