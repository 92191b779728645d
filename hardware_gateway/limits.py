"""Bounds on what one request may make the gateway do, checked before the work is done.

The gateway's event loop also sends the heartbeat the head's watchdog waits for and relays the e-stop:
a request that makes it parse or validate without bound (measured: a `POST /api/sequence` of 10^6
frames, about 7 MB, held the loop for seconds) starves both. The body is refused by its size before
it is read; what fits is bounded in frames, duration and how far ahead it may start.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class SequenceLimits:
    """The largest sequence the gateway schedules."""

    max_frames: int = 36_000  # 10 min at 60 frames a second
    max_duration_s: float = 600.0  # from frame 0 to the last
    max_start_ahead_s: float = 10.0  # a start further ahead than this is a mistake or a stale plan


class BodySizeLimit:
    """ASGI middleware: 413 for a request body over `max_bytes`, judged by Content-Length when given
    and by the bytes received otherwise (a chunked body stops being read at the limit)."""

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope.get("headers") or []).get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > self.max_bytes):
            await self._refuse(send)
            return
        received = 0

        async def bounded_receive() -> dict:
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > self.max_bytes:
                raise _TooLarge()
            return message

        try:
            await self.app(scope, bounded_receive, send)
        except _TooLarge:
            await self._refuse(send)

    async def _refuse(self, send: Any) -> None:
        body = json.dumps({"detail": f"request body over {self.max_bytes} bytes", "code": "too_large"})
        await send(
            {
                "type": "http.response.start",
                "status": 413,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body.encode()})


class _TooLarge(Exception):
    """A body that grew past the limit while it was read."""
